//! Soak: one long simulated take (140 cameras at CI scale, Group-5 at
//! 90 fps) through `lightstage capture --sim`, its memory and open files
//! sampled every 10 s from /proc. Prints the slope of RSS after the
//! warm-up, frames missing, and the journal's bytes an hour, then a
//! BENCH_JSON line, and plots RSS against time.
//!
//! The frames are dropped once written (`--soak-discard-frames`: each
//! write returns, then its blocks are freed), so a take longer than the
//! disk holds can run; the journal and the frame index are kept. The take
//! goes to `SOAK_DIR`, by default a scratch directory in `/dev/shm`: on
//! tmpfs freeing the blocks costs nothing, where on ext4 the kernel's
//! work punching 12,600 holes a second competed with the simulated dome
//! for the two cores (its LED boards then answered late). The figure is
//! the process's memory, not the disk's speed.
//!
//! `SOAK_MINUTES` (default 10; the long run is 60), `SOAK_PLOT`
//! (default `docs/results/soak-rss.png` under the repository).
//!
//!     cargo bench -p lightstage-daemon --bench soak
//!     SOAK_MINUTES=60 cargo bench -p lightstage-daemon --bench soak

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lightstage_plot::{LegendAt, LinearPlot, Series};

/// How often the process is sampled.
const SAMPLE_EVERY: Duration = Duration::from_secs(10);
/// The latched log fills its 16,384 edges in 182 s at 90 fps: samples
/// before this are the warm-up.
const WARM_UP_S: f64 = 240.0;

#[derive(Debug, Clone, Copy)]
struct Sample {
    t_s: f64,
    rss_mb: f64,
    fds: usize,
}

fn minutes() -> f64 {
    std::env::var("SOAK_MINUTES")
        .ok()
        .and_then(|m| m.parse::<f64>().ok())
        .filter(|m| m.is_finite() && *m > 0.0)
        .unwrap_or(10.0)
}

/// Where the take goes: `SOAK_DIR`, else tmpfs when there is one.
fn scratch() -> tempfile::TempDir {
    let parent = std::env::var_os("SOAK_DIR")
        .map(PathBuf::from)
        .or_else(|| Some(PathBuf::from("/dev/shm")).filter(|p| p.is_dir()))
        .unwrap_or_else(std::env::temp_dir);
    tempfile::tempdir_in(&parent)
        .unwrap_or_else(|e| panic!("a scratch directory in {}: {e}", parent.display()))
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// VmRSS in MB and the open descriptors of `pid`, if it is alive.
fn sample(pid: u32, t_s: f64) -> Option<Sample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count();
    Some(Sample {
        t_s,
        rss_mb: kb / 1000.0,
        fds,
    })
}

/// Least-squares slope of RSS against time, MB per second.
fn slope_mb_per_s(samples: &[Sample]) -> Option<f64> {
    let n = samples.len() as f64;
    if samples.len() < 3 {
        return None;
    }
    let mt = samples.iter().map(|s| s.t_s).sum::<f64>() / n;
    let mr = samples.iter().map(|s| s.rss_mb).sum::<f64>() / n;
    let num: f64 = samples.iter().map(|s| (s.t_s - mt) * (s.rss_mb - mr)).sum();
    let den: f64 = samples.iter().map(|s| (s.t_s - mt).powi(2)).sum();
    (den > 0.0).then(|| num / den)
}

/// The samples after the warm-up in consecutive 10-minute stretches (the
/// last may be shorter), each with its start in seconds.
fn ten_minute_stretches(warm: &[Sample]) -> Vec<(f64, &[Sample])> {
    let Some(first) = warm.first() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut rest = warm;
    let mut from_s = first.t_s;
    while !rest.is_empty() {
        let n = rest
            .iter()
            .take_while(|s| s.t_s < from_s + 600.0)
            .count()
            .max(1);
        out.push((from_s, &rest[..n]));
        rest = &rest[n..];
        from_s += 600.0;
    }
    out
}

fn main() {
    let minutes = minutes();
    let seconds = minutes * 60.0;
    let out = scratch();
    eprintln!("soak: the take goes to {}", out.path().display());
    let started = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["capture", "--sim", "--pattern", "group5", "--quiet"])
        .args(["--soak-discard-frames", "--seconds", &seconds.to_string()])
        .arg("--out")
        .arg(out.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("lightstage capture starts");
    let pid = child.id();
    let mut samples = Vec::new();
    loop {
        if child.try_wait().ok().flatten().is_some() {
            break;
        }
        if let Some(s) = sample(pid, started.elapsed().as_secs_f64()) {
            eprintln!(
                "soak: {:6.0} s  rss {:7.1} MB  fds {}",
                s.t_s, s.rss_mb, s.fds
            );
            samples.push(s);
        }
        // Sampling at a period is what this bench measures, not a wait
        // for an event.
        std::thread::sleep(SAMPLE_EVERY);
    }
    let output = child.wait_with_output().expect("the capture's summary");
    let summary: serde_json::Value =
        serde_json::from_slice(&output.stdout).expect("a JSON summary on stdout");
    report(minutes, &samples, &summary, out.path());
}

fn report(minutes: f64, samples: &[Sample], summary: &serde_json::Value, out: &Path) {
    let warm: Vec<Sample> = samples
        .iter()
        .copied()
        .filter(|s| s.t_s >= WARM_UP_S.min(minutes * 60.0 * 0.5))
        .collect();
    let slope = slope_mb_per_s(&warm);
    let journal_bytes = summary["take"]
        .as_str()
        .and_then(|t| std::fs::metadata(Path::new(t).join("steps.jsonl")).ok())
        .map_or(0, |m| m.len());
    let hours = minutes / 60.0;
    let (fd_min, fd_max) = samples.iter().fold((usize::MAX, 0), |(lo, hi), s| {
        (lo.min(s.fds), hi.max(s.fds))
    });
    let rss_max = samples.iter().map(|s| s.rss_mb).fold(0.0, f64::max);
    let per_10_min = slope.map(|s| s * 600.0);
    println!(
        "soak: {minutes} min, state {}, frames captured {}, missing {}, mismatched {}",
        summary["state"],
        summary["frames_captured"],
        summary["frames_missing"],
        summary["frames_mismatched"]
    );
    println!(
        "soak: RSS slope after warm-up {} MB per 10 min over {} samples; peak {rss_max:.1} MB; fds {fd_min}..{fd_max}",
        per_10_min.map_or("n/a".into(), |v| format!("{v:+.3}")),
        warm.len()
    );
    for (from_s, stretch) in ten_minute_stretches(&warm) {
        if let Some(v) = slope_mb_per_s(stretch) {
            println!(
                "soak: RSS slope from {from_s:.0} s, over 10 min: {:+.3} MB per 10 min ({} samples)",
                v * 600.0,
                stretch.len()
            );
        }
    }
    println!(
        "soak: journal {journal_bytes} bytes, {:.1} MB an hour",
        journal_bytes as f64 / hours / 1e6
    );
    println!(
        "BENCH_JSON {}",
        serde_json::json!({
            "bench": "soak",
            "minutes": minutes,
            "rss_slope_mb_per_10_min": per_10_min,
            "rss_peak_mb": rss_max,
            "fds_min": fd_min,
            "fds_max": fd_max,
            "frames_missing": summary["frames_missing"],
            "frames_captured": summary["frames_captured"],
            "journal_mb_per_hour": journal_bytes as f64 / hours / 1e6,
            "samples": samples.iter().map(|s| [s.t_s, s.rss_mb]).collect::<Vec<_>>(),
        })
    );
    let plot_path = std::env::var("SOAK_PLOT")
        .map(PathBuf::from)
        .unwrap_or_else(|_| repo().join("docs/results/soak-rss.png"));
    let plot = LinearPlot {
        title: format!("lightstage capture --sim, {minutes} min: memory against time"),
        x_label: "seconds into the take".into(),
        y_label: "resident set size (MB)".into(),
        series: vec![Series {
            name: "RSS".into(),
            points: samples.iter().map(|s| (s.t_s, s.rss_mb)).collect(),
        }],
        legend_at: LegendAt::LowerRight,
    };
    match plot.write_png(&plot_path) {
        Ok(()) => println!("soak: plot -> {}", plot_path.display()),
        Err(e) => eprintln!("soak: no plot: {e}"),
    }
    let _ = out;
}
