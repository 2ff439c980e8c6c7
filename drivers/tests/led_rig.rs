//! Plan steps to per-bus sparse steps: validation before encoding, the
//! sparse and compact forms, and the byte and rate formulas of
//! `docs/protocols/led-bus.md` checked against the encoder.

use lightstage_drivers::led::protocol::{self, *};
use lightstage_drivers::led::{LedError, plan_buses};
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, PlanStep, SessionConfig, SimDomeSpec, StepKind,
    TakeLength,
};

fn dome() -> DomeCalibration {
    DomeCalibration::simulated(&SimDomeSpec::default())
}

fn step(lights: Vec<u32>, levels: Vec<f32>) -> PlanStep {
    PlanStep {
        frame: 0,
        t_ns: 0,
        kind: StepKind::Pattern,
        pattern: 1,
        lights,
        levels,
    }
}

fn plan_steps(kind: PatternKind, k: u32, frames: u64) -> Vec<PlanStep> {
    let mut config = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Frames(frames));
    config.photosensitivity_acknowledged = true;
    Plan::new(&dome(), &config).unwrap().steps().collect()
}

#[test]
fn out_of_range_levels_are_refused_naming_light_and_value() {
    let d = dome();
    let err = plan_buses(&d, &[step(vec![3], vec![1.5])]).unwrap_err();
    assert!(matches!(err, LedError::LevelOutOfRange { light: 3, level } if level == 1.5));
    assert!(err.to_string().contains("1.5") && err.to_string().contains("light 3"));
    let err = plan_buses(&d, &[step(vec![3], vec![f32::NAN])]).unwrap_err();
    assert!(
        matches!(err, LedError::LevelOutOfRange { light: 3, .. }),
        "{err}"
    );
    let err = plan_buses(&d, &[step(vec![3], vec![-0.1])]).unwrap_err();
    assert!(
        matches!(err, LedError::LevelOutOfRange { light: 3, .. }),
        "{err}"
    );
    let err = plan_buses(&d, &[step(vec![9999], vec![0.5])]).unwrap_err();
    assert!(
        matches!(err, LedError::UnknownLight { light: 9999 }),
        "{err}"
    );
    let err = plan_buses(&d, &[step(vec![1, 2], vec![0.5])]).unwrap_err();
    assert!(
        matches!(err, LedError::MismatchedStep { index: 0, .. }),
        "{err}"
    );
}

#[test]
fn a_level_above_the_lights_max_level_is_refused() {
    let mut d = dome();
    d.lights[7].max_level = 0.5;
    let id = d.lights[7].id;
    // A later step is bad: nothing at all is produced.
    let steps = [step(vec![id], vec![0.5]), step(vec![id], vec![0.8])];
    let err = plan_buses(&d, &steps).unwrap_err();
    assert!(
        matches!(err, LedError::AboveMaxLevel { light, level, max_level } if light == id && level == 0.8 && max_level == 0.5),
        "{err}"
    );
    assert!(err.to_string().contains("0.8") && err.to_string().contains("0.5"));
}

#[test]
fn an_address_the_protocol_cannot_carry_is_refused() {
    let mut d = dome();
    d.lights[0].address = 300;
    let err = plan_buses(&d, &[step(vec![], vec![])]).unwrap_err();
    assert!(
        matches!(err, LedError::BadAddress { address: 300, .. }),
        "{err}"
    );
}

#[test]
fn steps_are_sparse_per_bus_and_fully_lit_is_compact() {
    let d = dome();
    let a = d.lights[0].clone();
    let b = d.lights[8].clone(); // same bus as light 0 in the default dome
    assert_eq!(a.bus, b.bus);
    let all: Vec<u32> = d.lights.iter().map(|l| l.id).collect();
    let steps = [
        step(vec![b.id, a.id], vec![1.0, 0.25]),
        step(all.clone(), vec![0.25; all.len()]),
        step(vec![], vec![]),
    ];
    let plans = plan_buses(&d, &steps).unwrap();
    assert_eq!(plans.len(), 8);
    for p in &plans {
        // 460 = 4 x 58 + 4 x 57, dealt round-robin.
        let per_bus = if p.bus < 4 { 58 } else { 57 };
        assert_eq!(
            p.addresses,
            (1..=per_bus).collect::<Vec<u8>>(),
            "bus {}",
            p.bus
        );
        assert_eq!(p.steps.len(), 3);
        assert_eq!(p.steps[1], StepLevels::All(16384));
        assert_eq!(p.steps[2], StepLevels::off());
        let expected = if p.bus == a.bus {
            StepLevels::Sparse(vec![
                Entry {
                    address: a.address as u8,
                    channel: 0,
                    level: 16384,
                },
                Entry {
                    address: b.address as u8,
                    channel: 0,
                    level: LEVEL_FULL,
                },
            ])
        } else {
            StepLevels::off()
        };
        assert_eq!(p.steps[0], expected, "bus {}", p.bus);
    }
}

#[test]
fn fully_lit_over_a_light_subset_stays_sparse() {
    let d = dome();
    let some: Vec<u32> = d.lights.iter().take(100).map(|l| l.id).collect();
    let plans = plan_buses(&d, &[step(some.clone(), vec![0.25; some.len()])]).unwrap();
    let lit: usize = plans
        .iter()
        .map(|p| match &p.steps[0] {
            StepLevels::Sparse(e) => e.len(),
            StepLevels::All(_) => panic!("bus {} is not fully lit", p.bus),
        })
        .sum();
    assert_eq!(lit, 100);
}

/// Wire bytes the encoder produces for a LOAD frame carrying `steps`.
fn encoded_load_len(steps: &[StepLevels]) -> usize {
    let frame = Frame {
        address: BROADCAST,
        seq: 1,
        message: Message::Load {
            first_step: 1234,
            steps: steps.to_vec(),
        },
    };
    encode_frame(&frame).unwrap().len()
}

#[test]
fn byte_formulas_match_the_encoder_for_every_family() {
    for (kind, k) in [
        (PatternKind::Olat, 1),
        (PatternKind::Random, 5),
        (PatternKind::Group, 5),
        (PatternKind::Group, 10),
    ] {
        let steps = plan_steps(kind, k, 300);
        let plans = plan_buses(&dome(), &steps).unwrap();
        let mut busiest = 0;
        for p in &plans {
            for s in &p.steps {
                let formula = match s {
                    StepLevels::All(_) => ALL_STEP_BYTES,
                    StepLevels::Sparse(e) => sparse_step_bytes(e.len()),
                };
                assert_eq!(s.encoded_len(), formula);
                assert_eq!(
                    encoded_load_len(std::slice::from_ref(s)),
                    load_frame_wire_len(formula)
                );
                // The per-step share a 64-step LOAD formula counts.
                busiest = busiest.max(formula);
            }
            for batch in p.steps.chunks(64) {
                let bytes: usize = batch.iter().map(StepLevels::encoded_len).sum();
                assert!(encoded_load_len(batch) <= load_frame_wire_len(bytes));
            }
        }
        let worst_lights_per_bus = (k as usize).min(58);
        assert!(
            busiest <= sparse_step_bytes(worst_lights_per_bus),
            "{kind:?}{k}"
        );
        let rate = max_steps_per_second(3_000_000, busiest, StreamShape::DEFAULT_DOME);
        assert!(rate >= 1000.0, "{kind:?}{k}: {rate} steps/s");
    }
}

#[test]
fn group5_fits_64_bytes_per_step_on_the_busiest_bus() {
    // Worst case by construction: all five lights of a group on one bus.
    let worst = sparse_step_bytes(5);
    let shape = StreamShape::DEFAULT_DOME;
    // Credit polls included.
    assert!(wire_bytes_per_step(worst, shape) <= 64.0);
    // Even one step per LOAD frame fits.
    let one = StreamShape {
        batch_steps: 1,
        ..shape
    };
    assert!(wire_bytes_per_step(worst, one) <= 64.0);
    let steps = plan_steps(PatternKind::Group, 5, 300);
    let plans = plan_buses(&dome(), &steps).unwrap();
    let measured = plans
        .iter()
        .flat_map(|p| p.steps.iter().map(StepLevels::encoded_len))
        .max()
        .unwrap();
    assert!(measured <= worst && measured <= 64, "{measured} bytes");
    assert!(protocol::max_steps_per_second(3_000_000, worst, shape) >= 1000.0);
}

#[test]
fn the_poll_size_matches_the_encoder() {
    let req = Frame {
        address: 5,
        seq: 1,
        message: Message::Status,
    };
    let reply = Frame {
        address: 5,
        seq: 1,
        message: Message::Telemetry(Telemetry {
            steps_latched: 0x0101_0101,
            loaded_until: 0x0101_0101,
            ring_fill: 0x0101,
            ring_capacity: 0x0101,
            temperature_centi_c: 0x0101,
            error_flags: 0x0101,
            underruns: 0x0101,
        }),
    };
    assert_eq!(
        encode_frame(&req).unwrap().len() + encode_frame(&reply).unwrap().len(),
        POLL_WIRE_BYTES
    );
}

#[test]
fn lights_on_a_dmx_output_are_on_no_bus_but_still_checked() {
    let mut d = dome();
    // Lights 0-9 move to a DMX output; the rest stay on their buses.
    for l in d.lights.iter_mut().filter(|l| l.id < 10) {
        l.dmx = Some(lightstage_schemas::LightDmx {
            output: 0,
            universe: 1,
            slot: 1 + 2 * l.id as u16,
            bits: 16,
            gamma: None,
        });
    }
    let splitter = lightstage_drivers::led::BusSplitter::new(&d).unwrap();
    let wired: usize = splitter
        .buses()
        .iter()
        .map(|b| splitter.addresses(*b).len())
        .sum();
    assert!(wired > 0);
    let lit = |levels: &[(u16, StepLevels)]| -> Vec<u32> {
        let mut n = Vec::new();
        for (_, l) in levels {
            if let StepLevels::Sparse(e) = l {
                n.push(e.len() as u32);
            }
        }
        n
    };
    // Light 3 (DMX) and light 200 (a bus): only light 200 is on a bus.
    let per_bus = splitter
        .split(0, &step(vec![3, 200], vec![0.5, 0.5]))
        .unwrap();
    assert_eq!(lit(&per_bus).iter().sum::<u32>(), 1, "{per_bus:?}");
    // A DMX light's level is still checked against its limits.
    let err = splitter.split(0, &step(vec![3], vec![1.5])).unwrap_err();
    assert!(
        matches!(err, LedError::LevelOutOfRange { light: 3, .. }),
        "{err}"
    );
}
