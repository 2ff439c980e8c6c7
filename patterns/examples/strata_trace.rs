//! Prints the stratum of each pattern frame of the first cycles: a quick look
//! at the furthest-group schedule. `cargo run -p lightstage-patterns --example strata_trace -- random 5`
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, PlanStep, SessionConfig, SimDomeSpec, TakeLength,
};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let kind = match args.get(1).map(String::as_str) {
        Some("random") => PatternKind::Random,
        Some("group") => PatternKind::Group,
        _ => PatternKind::Olat,
    };
    let k = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(5);
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut cfg = SessionConfig::new(
        PatternSpec::new(kind, k),
        TakeLength::Frames(args.get(3).and_then(|a| a.parse().ok()).unwrap_or(600)),
    );
    cfg.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &cfg).unwrap();
    let table = plan.pattern_table();
    let line: Vec<String> = plan
        .steps()
        .filter(|s: &PlanStep| s.pattern != 0)
        .map(|s| table[s.pattern as usize].stratum.unwrap().to_string())
        .collect();
    println!("{}", line.join(""));
}
