//! Plan generation throughput: steps per second for a 1-hour take at 90 fps
//! (324,000 steps), generation alone and with the full statistics pass.
//!
//! `cargo bench -p lightstage-patterns` prints `thrpt` in steps/s; the target
//! is a whole 1-hour plan with statistics in under 1 s, i.e. > 324 Kelem/s.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength,
};

fn one_hour(kind: PatternKind, k: u32) -> SessionConfig {
    let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Seconds(3600.0));
    cfg.photosensitivity_acknowledged = true;
    cfg
}

fn bench(c: &mut Criterion) {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut group = c.benchmark_group("plan_1h_90fps");
    group.sample_size(10);
    for (name, kind, k) in [
        ("olat", PatternKind::Olat, 1),
        ("random5", PatternKind::Random, 5),
        ("group5", PatternKind::Group, 5),
        ("group10", PatternKind::Group, 10),
    ] {
        let plan = Plan::new(&dome, &one_hour(kind, k)).unwrap();
        group.throughput(Throughput::Elements(plan.frame_count()));
        group.bench_function(format!("{name}/steps"), |b| b.iter(|| plan.steps().count()));
        group.bench_function(format!("{name}/summarize"), |b| {
            b.iter(|| plan.summarize().unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
