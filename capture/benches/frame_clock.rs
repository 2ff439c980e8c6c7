//! Lateness of the software-timed frame clock, p50 and p99, at 90 and
//! 1000 fps. Report only: VMs here pause for up to ~190 ms, so the tails are
//! noise. `cargo bench -p lightstage-capture --bench frame_clock`.

use lightstage_capture::frame_clock::{FrameClock, FrameClockConfig, MonotonicTime};

fn percentile(sorted: &[u64], p: f64) -> u64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// The machine-readable summary line `docs/regen-figures.sh` collects.
fn summary_line(setup: &str, figures: &[(String, f64, &str)]) -> String {
    lightstage_plot::bench::summary_line("frame_clock", setup, figures)
}

fn main() {
    // `--quick`: a tenth of the frames, for checking the regeneration script.
    let div = if std::env::args().any(|a| a == "--quick") {
        10
    } else {
        1
    };
    let mut figures = Vec::new();
    let mut setup = Vec::new();
    for (fps, frames) in [(90u64, 900u64 / div), (1000, 5000 / div)] {
        let clock = FrameClock::start(
            MonotonicTime::new(),
            frames,
            move |f| f * 1_000_000_000 / fps,
            1_000_000,
            FrameClockConfig::default(),
            1024,
        )
        .unwrap();
        let mut lateness: Vec<u64> = clock.ticks().iter().map(|t| t.lateness_ns).collect();
        lateness.sort_unstable();
        let (fired, late) = clock.counts();
        println!(
            "{fps} fps, {fired} frames: lateness p50 {:.1} us, p99 {:.1} us, max {:.1} us; late (> 1 ms) {late}",
            percentile(&lateness, 0.5) as f64 / 1e3,
            percentile(&lateness, 0.99) as f64 / 1e3,
            *lateness.last().unwrap() as f64 / 1e3,
        );
        setup.push(format!("{fired} frames at {fps} fps"));
        for (what, v) in [
            ("p50", percentile(&lateness, 0.5)),
            ("p99", percentile(&lateness, 0.99)),
            ("max", *lateness.last().unwrap()),
        ] {
            figures.push((format!("{fps} fps lateness {what}"), v as f64 / 1e3, "us"));
        }
        figures.push((
            format!("{fps} fps late frames (> 1 ms)"),
            late as f64,
            "frames",
        ));
    }
    println!("{}", summary_line(&setup.join(", "), &figures));
}
