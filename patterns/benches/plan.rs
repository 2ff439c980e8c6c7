//! Plan generation throughput: steps per second for a 1-hour take at 90 fps
//! (324,000 steps), generation alone and with the full statistics pass.
//!
//! `cargo bench -p lightstage-patterns` runs criterion and prints `thrpt` in
//! steps/s; the target is a whole 1-hour plan with statistics in under 1 s,
//! i.e. > 324 Kelem/s.
//!
//! `cargo bench -p lightstage-patterns --bench plan -- --summary` skips
//! criterion: it times each plan with `std::time::Instant` (medians of 5
//! runs) and prints the machine-readable line (`BENCH_JSON {...}`) that
//! `docs/regen-figures.sh` collects; `-- --quick` does the same with one
//! run, as a check of the script.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, Throughput, criterion_group};
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength,
};

const PLANS: [(&str, PatternKind, u32); 4] = [
    ("olat", PatternKind::Olat, 1),
    ("random5", PatternKind::Random, 5),
    ("group5", PatternKind::Group, 5),
    ("group10", PatternKind::Group, 10),
];

fn one_hour(kind: PatternKind, k: u32) -> SessionConfig {
    let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Seconds(3600.0));
    cfg.photosensitivity_acknowledged = true;
    cfg
}

fn bench(c: &mut Criterion) {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut group = c.benchmark_group("plan_1h_90fps");
    group.sample_size(10);
    for (name, kind, k) in PLANS {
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

/// Median seconds of `runs` calls of `f`.
fn median_s(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut v: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[runs / 2]
}

/// Times every plan with `Instant` and prints the `BENCH_JSON` line.
fn summary(runs: usize) {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut figures = Vec::new();
    let mut steps = 0;
    println!("| pattern | steps only | steps/s | steps + statistics and limit checks | steps/s |");
    println!("|---|---|---|---|---|");
    for (name, kind, k) in PLANS {
        let plan = Plan::new(&dome, &one_hour(kind, k)).unwrap();
        steps = plan.frame_count();
        let gen_s = median_s(runs, || {
            black_box(plan.steps().count());
        });
        let stats_s = median_s(runs, || {
            black_box(plan.summarize().unwrap());
        });
        let n = steps as f64;
        println!(
            "| {name} | {:.0} ms | {:.2} M | {:.0} ms | {:.2} M |",
            gen_s * 1e3,
            n / gen_s / 1e6,
            stats_s * 1e3,
            n / stats_s / 1e6
        );
        figures.extend([
            (format!("{name}: steps only"), gen_s * 1e3, "ms"),
            (
                format!("{name}: steps only, rate"),
                n / gen_s / 1e6,
                "M steps/s",
            ),
            (
                format!("{name}: steps + statistics and limit checks"),
                stats_s * 1e3,
                "ms",
            ),
            (
                format!("{name}: steps + statistics, rate"),
                n / stats_s / 1e6,
                "M steps/s",
            ),
        ]);
    }
    let setup = format!(
        "one 1-hour plan at 90 fps ({steps} steps) per pattern, std::time::Instant, medians of {runs} runs, one thread"
    );
    println!(
        "{}",
        lightstage_plot::bench::summary_line("plan", &setup, &figures)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--quick") {
        summary(1);
    } else if args.iter().any(|a| a == "--summary") {
        summary(5);
    } else {
        benches();
        Criterion::default().configure_from_args().final_summary();
    }
}
