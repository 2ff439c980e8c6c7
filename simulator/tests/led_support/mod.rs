//! Shared set-up for the LED tests: the real driver over the boards' ptys.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::time::Duration;

use lightstage_drivers::led::protocol::level_code;
use lightstage_drivers::led::serial::SerialTransport;
use lightstage_drivers::led::{BusConfig, BusJob, BusPlan, LedBus, RigUpload, StreamConfig};
use lightstage_schemas::PlanStep;
use lightstage_simulator::latched::LatchedLog;
use lightstage_simulator::led_board::{LedBoard, SimLedDome};
use lightstage_simulator::trigger::{TriggerEdge, TriggerLine};

pub const WAIT: Duration = Duration::from_secs(20);
/// 90 fps.
pub const PERIOD_NS: u64 = 11_111_111;

pub fn open(board: &LedBoard, baud: u32) -> LedBus<SerialTransport> {
    let path = board.path().to_str().expect("pty path is UTF-8");
    let transport = SerialTransport::open(path, baud).expect("open pty");
    LedBus::new(board.bus(), transport, BusConfig::default())
}

/// Discovers each bus's controllers and streams `plans` while firing one
/// trigger edge per step as soon as the driver says every bus holds it.
pub fn run_plan(
    sim: &SimLedDome,
    line: &TriggerLine,
    plans: Vec<BusPlan>,
    config: BusConfig,
) -> Vec<(
    LedBus<SerialTransport>,
    lightstage_drivers::led::rig::StreamReport,
)> {
    run_plan_firing(sim, plans, config, |edge| line.fire(edge))
}

/// [`run_plan`], firing each step's edge through `fire` (e.g. on the LED
/// line, then the camera line, as the sync generator does).
pub fn run_plan_firing(
    sim: &SimLedDome,
    plans: Vec<BusPlan>,
    config: BusConfig,
    mut fire: impl FnMut(TriggerEdge),
) -> Vec<(
    LedBus<SerialTransport>,
    lightstage_drivers::led::rig::StreamReport,
)> {
    let steps = plans.first().map_or(0, |p| p.steps.len()) as u64;
    let jobs: Vec<_> = plans
        .into_iter()
        .map(|plan| {
            let board = sim.board(plan.bus).expect("a board per bus");
            let mut bus = open(board, 3_000_000);
            bus.set_config(config);
            let found = bus
                .discover(plan.addresses.iter().copied())
                .expect("discover");
            assert_eq!(found.len(), plan.addresses.len(), "bus {}", plan.bus);
            let ring_capacity = found.iter().map(|(_, id)| id.ring_capacity).min().unwrap();
            BusJob {
                bus,
                plan,
                ring_capacity,
            }
        })
        .collect();
    let buses = jobs.len();
    let upload = RigUpload::start(jobs, StreamConfig::default());
    for step in 0..steps {
        upload
            .wait_ready(step, WAIT)
            .expect("driver readies the step");
        fire(TriggerEdge {
            index: step,
            device_time_ns: step * PERIOD_NS,
        });
    }
    assert!(
        steps == 0 || sim.log.wait_for(steps - 1, buses, WAIT),
        "every bus latched the last step"
    );
    upload
        .join()
        .expect("no bus thread panicked")
        .into_iter()
        .map(|(bus, result)| (bus, result.expect("stream ends cleanly")))
        .collect()
}

/// Asserts the latched log equals the plan, step by step.
pub fn assert_latched_equals_plan(log: &LatchedLog, steps: &[PlanStep], lights: usize) {
    for (i, step) in steps.iter().enumerate() {
        let expected: BTreeMap<u32, u16> = step
            .lights
            .iter()
            .zip(&step.levels)
            .map(|(&l, &v)| (l, level_code(v)))
            .filter(|(_, c)| *c > 0)
            .collect();
        let all = log.levels_at(i as u64);
        assert_eq!(all.len(), lights, "step {i}: every channel latched");
        assert_eq!(
            log.lit_at(i as u64),
            expected,
            "step {i} (frame {})",
            step.frame
        );
        assert!(log.underruns_at(i as u64).is_empty(), "step {i} underran");
    }
}
