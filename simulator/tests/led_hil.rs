//! Hardware in the loop over ptys: the default dome (460 controllers on 8
//! buses), each pattern family planned, uploaded through the real driver and
//! serial backend, triggered step by step; the latched log must equal the plan.

mod led_support;

use lightstage_drivers::led::{BusConfig, plan_buses};
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, PlanStep, SessionConfig, SimDomeSpec, TakeLength,
};
use lightstage_simulator::led_board::{BoardConfig, SimLedDome};
use lightstage_simulator::trigger::TriggerLine;

fn hil(kind: PatternKind, k: u32, frames: u64) {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut config = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Frames(frames));
    // 90 fps with a fully-lit frame every third is a 30 Hz flash.
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).expect("plan");
    let steps: Vec<PlanStep> = plan.steps().collect();
    assert_eq!(steps.len() as u64, frames);
    let plans = plan_buses(&dome, &steps).expect("levels are valid");
    assert_eq!(plans.len(), 8);
    let line = TriggerLine::new();
    let sim = SimLedDome::start(&dome, &line, |_| BoardConfig::default()).expect("ptys");
    // A generous reply timeout: this shared 2-core machine runs four of these
    // at once (64 threads); on a quiet bus replies take well under 1 ms.
    let bus_config = BusConfig {
        reply_timeout_ms: 500,
        retries: 3,
    };
    let results = led_support::run_plan(&sim, &line, plans, bus_config);
    led_support::assert_latched_equals_plan(&sim.log, &steps, dome.lights.len());
    for (bus, report) in &results {
        let s = bus.stats();
        assert_eq!(report.steps, frames);
        // No fault is injected here: nothing may be corrupt. (A timeout can
        // still happen on a loaded machine; it is retried.)
        assert_eq!(s.crc_errors + s.garbage_bytes + s.nacks, 0, "{s:?}");
        let board = sim.board(bus.bus()).unwrap().stats();
        assert_eq!(board.underruns, 0);
        assert_eq!(board.triggers_latched, frames);
    }
}

#[test]
fn olat_latches_the_plan_on_460_controllers() {
    hil(PatternKind::Olat, 1, 300);
}

#[test]
fn random5_latches_the_plan_on_460_controllers() {
    hil(PatternKind::Random, 5, 300);
}

#[test]
fn group5_latches_the_plan_on_460_controllers() {
    hil(PatternKind::Group, 5, 300);
}

#[test]
fn group10_latches_the_plan_on_460_controllers() {
    hil(PatternKind::Group, 10, 300);
}
