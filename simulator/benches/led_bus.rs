//! LED bus benchmark: sustained steps/s on one simulated 3 Mbaud bus
//! (through the pty and the board's wire-time model), encode time per step,
//! and bytes per step. Prints medians of several runs.
//!
//! `cargo bench -p lightstage-simulator --bench led_bus`

use std::sync::Arc;
use std::time::{Duration, Instant};

use lightstage_drivers::led::protocol::{
    self, BROADCAST, Entry, Frame, Message, StepLevels, max_steps_per_second, wire_bytes_per_step,
};
use lightstage_drivers::led::serial::SerialTransport;
use lightstage_drivers::led::{BusConfig, BusJob, BusPlan, LedBus, RigUpload, StreamConfig};
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, PlanStep, SessionConfig, SimDomeSpec, TakeLength,
};
use lightstage_simulator::latched::LatchedLog;
use lightstage_simulator::led_board::{BoardConfig, LedBoard, controllers_by_bus};
use lightstage_simulator::trigger::{TriggerEdge, TriggerLine};

const BAUD: u32 = 3_000_000;
const RUNS: usize = 5;
const STEPS: u64 = 3000;

/// The machine-readable summary line `docs/regen-figures.sh` collects.
fn summary_line(setup: &str, figures: &[(String, f64, &str)]) -> String {
    lightstage_plot::bench::summary_line("led_bus", setup, figures)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn plan_steps(dome: &DomeCalibration, kind: PatternKind, k: u32) -> Vec<PlanStep> {
    let mut config = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Frames(STEPS));
    config.photosensitivity_acknowledged = true;
    Plan::new(dome, &config).expect("plan").steps().collect()
}

/// Streams `plan` on one board and fires each edge as soon as it is ready.
fn steps_per_second(dome: &DomeCalibration, plan: &BusPlan) -> f64 {
    let line = TriggerLine::new();
    let log = LatchedLog::new();
    let specs = controllers_by_bus(dome).remove(&plan.bus).expect("bus");
    let board = LedBoard::spawn(
        plan.bus,
        specs,
        BoardConfig::default(),
        line.subscribe(),
        Arc::clone(&log),
    )
    .expect("pty");
    let transport = SerialTransport::open(board.path().to_str().unwrap(), BAUD).expect("open");
    let mut bus = LedBus::new(plan.bus, transport, BusConfig::default());
    let found = bus
        .discover(plan.addresses.iter().copied())
        .expect("discover");
    let ring_capacity = found[0].1.ring_capacity;
    let start = Instant::now();
    let upload = RigUpload::start(
        vec![BusJob {
            bus,
            plan: plan.clone(),
            ring_capacity,
        }],
        StreamConfig::default(),
    );
    let steps = plan.steps.len() as u64;
    for step in 0..steps {
        upload
            .wait_ready(step, Duration::from_secs(30))
            .expect("ready");
        line.fire(TriggerEdge {
            index: step,
            device_time_ns: 0,
        });
    }
    assert!(log.wait_for(steps - 1, 1, Duration::from_secs(30)));
    let elapsed = start.elapsed().as_secs_f64();
    for (_, r) in upload.join().expect("no panic") {
        r.expect("stream");
    }
    assert_eq!(board.stats().underruns, 0);
    steps as f64 / elapsed
}

fn encode_ns_per_step(steps: &[StepLevels]) -> f64 {
    let start = Instant::now();
    let mut bytes = 0;
    let max = steps.iter().map(StepLevels::encoded_len).max().unwrap_or(1);
    let batch = protocol::steps_per_load(max, 64);
    for (i, chunk) in steps.chunks(batch).enumerate() {
        let frame = Frame {
            address: BROADCAST,
            seq: i as u8,
            message: Message::Load {
                first_step: (i * batch) as u32,
                steps: chunk.to_vec(),
            },
        };
        bytes += protocol::encode_frame(&frame).expect("fits").len();
    }
    std::hint::black_box(bytes);
    start.elapsed().as_nanos() as f64 / steps.len() as f64
}

fn main() {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    println!("LED bus benchmark, {BAUD} baud, {STEPS} steps, medians of {RUNS} runs");
    println!(
        "{:<14} {:>8} {:>9} {:>12} {:>12} {:>13} {:>11} {:>10}",
        "pattern",
        "max B/st",
        "mean B/st",
        "wire B/st@max",
        "wire/s@max",
        "wire/s@mean",
        "measured/s",
        "enc ns/st"
    );
    let mut figures = Vec::new();
    let families = [
        ("olat", PatternKind::Olat, 1),
        ("random5", PatternKind::Random, 5),
        ("group5", PatternKind::Group, 5),
        ("group10", PatternKind::Group, 10),
    ];
    for (name, kind, k) in families {
        let steps = plan_steps(&dome, kind, k);
        let plans = lightstage_drivers::led::plan_buses(&dome, &steps).expect("valid");
        // The busiest bus: most step bytes in total.
        let busiest = plans
            .iter()
            .max_by_key(|p| p.steps.iter().map(StepLevels::encoded_len).sum::<usize>())
            .expect("a bus");
        figures.extend(report(
            name,
            &dome,
            busiest,
            matches!(name, "olat" | "group5"),
        ));
    }
    // Worst case for Group-5: all five lights on the benchmarked bus, every step.
    let bus0: Vec<u8> = (1..=58).collect();
    let worst = BusPlan {
        bus: 0,
        addresses: bus0.clone(),
        steps: (0..STEPS as usize)
            .map(|i| {
                StepLevels::Sparse(
                    (0..5)
                        .map(|j| Entry {
                            address: bus0[(i * 5 + j) % bus0.len()],
                            channel: 0,
                            level: protocol::LEVEL_FULL,
                        })
                        .collect(),
                )
            })
            .collect(),
    };
    figures.extend(report("group5-worst", &dome, &worst, true));
    println!(
        "{}",
        summary_line(
            &format!("{BAUD} baud, {STEPS} steps, medians of {RUNS} runs, the busiest bus"),
            &figures
        )
    );
}

/// Prints one family's row; returns its figures for the summary line.
fn report(
    name: &str,
    dome: &DomeCalibration,
    plan: &BusPlan,
    measure: bool,
) -> Vec<(String, f64, &'static str)> {
    let lens: Vec<usize> = plan.steps.iter().map(StepLevels::encoded_len).collect();
    let max = *lens.iter().max().unwrap_or(&0);
    let mean = lens.iter().sum::<usize>() as f64 / lens.len() as f64;
    let shape = protocol::StreamShape {
        controllers: plan.addresses.len(),
        ..protocol::StreamShape::DEFAULT_DOME
    };
    let wire = wire_bytes_per_step(max, shape);
    let wire_max = max_steps_per_second(BAUD, max, shape);
    let wire_mean = f64::from(BAUD)
        / f64::from(protocol::BITS_PER_BYTE)
        / wire_bytes_per_step(mean.ceil() as usize, shape);
    let encode = median((0..RUNS).map(|_| encode_ns_per_step(&plan.steps)).collect());
    let measured_per_s =
        measure.then(|| median((0..RUNS).map(|_| steps_per_second(dome, plan)).collect()));
    let measured = measured_per_s.map_or_else(|| "-".into(), |v| format!("{v:.0}"));
    println!(
        "{name:<14} {max:>8} {mean:>9.2} {wire:>12.2} {wire_max:>12.0} {wire_mean:>13.0} {measured:>11} {encode:>10.1}"
    );
    let mut figures = vec![
        (format!("{name} max bytes per step"), max as f64, "B"),
        (format!("{name} mean bytes per step"), mean, "B"),
        (format!("{name} wire steps/s at max"), wire_max, "steps/s"),
        (format!("{name} wire steps/s at mean"), wire_mean, "steps/s"),
        (format!("{name} encode time per step"), encode, "ns"),
    ];
    if let Some(v) = measured_per_s {
        figures.push((format!("{name} measured steps/s"), v, "steps/s"));
    }
    figures
}
