//! The node split against one process, in the same run: K full-resolution
//! simulated GigE cameras captured by `lightstage capture --sim --gige`
//! (one process ingests them), then by the same command with `--nodes 1`
//! (a `lightstage node serve` child ingests them; the controller keeps the
//! LEDs, the trigger and, here, the simulated cameras themselves).
//!
//! Printed per run and as medians with spreads: captured GB/s (bytes
//! written over the take's trigger time), CPU seconds per GB of the
//! ingest threads (camera and writer threads, `ingest_cpu_s` of the
//! summary: the cost the split must not raise), CPU seconds per GB for all
//! the processes together, the node's own CPU per GB (from its exit line), and
//! the controller's CPU per frame with nodes (all CPU minus the node's,
//! over frames triggered; it includes the simulated cameras' sending).
//! Each CPU figure is marginal: a take at `--fps` less an equally long one
//! at a fifth of the rate, so that start-up and what costs per second
//! whatever the frames (the simulated dome's emulated LED buses and idle
//! cameras, the heartbeats) cancel, and what is left is the cost per frame.
//!
//! `cargo bench -p lightstage-daemon --bench nodes [-- --cameras K --fps F
//! --seconds S --runs R | --quick]`. Takes go under `$LIGHTSTAGE_BENCH_DIR`
//! (default: the system temp directory) and are deleted after each run.
//! The last line, `BENCH_JSON {...}`, is for `docs/regen-figures.sh`.

use std::path::Path;
use std::process::{Command, Stdio};

#[derive(Debug, Clone, Copy)]
struct Setup {
    cameras: u32,
    fps: f64,
    seconds: f64,
    runs: usize,
}

fn args() -> Setup {
    // One camera at 10 fps: the simulated camera that makes and sends the
    // frames runs on the same two cores at about 4.5 CPU s/GB, so one
    // camera at 30 fps (0.33 GB/s) already saturates them and both ways
    // drop frames: the ratio would measure contention, not the split.
    let mut setup = Setup {
        cameras: 1,
        fps: 10.0,
        seconds: 10.0,
        runs: 3,
    };
    let argv: Vec<String> = std::env::args().collect();
    let mut i = 1;
    while i < argv.len() {
        let next = || argv.get(i + 1).and_then(|v| v.parse::<f64>().ok());
        match argv[i].as_str() {
            "--quick" => {
                setup.seconds = 2.0;
                setup.runs = 1;
            }
            "--cameras" => setup.cameras = next().map_or(setup.cameras, |v| v as u32),
            "--fps" => setup.fps = next().unwrap_or(setup.fps),
            "--seconds" => setup.seconds = next().unwrap_or(setup.seconds),
            "--runs" => setup.runs = next().map_or(setup.runs, |v| v as usize),
            _ => {}
        }
        i += 1;
    }
    setup
}

/// CPU seconds of every reaped child so far.
fn children_cpu_s() -> f64 {
    use nix::sys::resource::{UsageWho, getrusage};
    let u = getrusage(UsageWho::RUSAGE_CHILDREN).expect("getrusage");
    let s = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
    s(u.user_time()) + s(u.system_time())
}

struct Measured {
    gb: f64,
    cpu_s: f64,
    /// The camera and writer threads' CPU, on whichever host ran them.
    ingest_cpu_s: f64,
    ingest_cpu_s_per_gb: f64,
    node_cpu_s: Option<f64>,
    frames: f64,
    gb_per_s: f64,
    cpu_s_per_gb: f64,
    node_cpu_s_per_gb: Option<f64>,
    controller_cpu_us_per_frame: Option<f64>,
    missing: u64,
}

fn capture(setup: &Setup, seconds: f64, dir: &Path, nodes: bool) -> Measured {
    let ids: Vec<String> = (0..setup.cameras).map(|c| c.to_string()).collect();
    let out = dir.join(if nodes { "split" } else { "single" });
    let before = children_cpu_s();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightstage"));
    cmd.args([
        "capture",
        "--sim",
        "--gige",
        "--scale",
        "1",
        "--pattern",
        "group5",
    ])
    .args(["--cameras", &ids.join(",")])
    .args([
        "--fps",
        &setup.fps.to_string(),
        "--seconds",
        &seconds.to_string(),
    ])
    .arg("--out")
    .arg(&out)
    .arg("--quiet");
    if nodes {
        cmd.args(["--nodes", "1", "--node-data"])
            .arg(dir.join("node-data"));
    }
    let result = cmd
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .output()
        .expect("capture");
    let cpu_s = children_cpu_s() - before;
    let summary: serde_json::Value = serde_json::from_slice(&result.stdout)
        .unwrap_or_else(|e| panic!("summary ({e}): {}", String::from_utf8_lossy(&result.stderr)));
    assert_eq!(summary["state"], "complete", "{summary}");
    let bytes = summary["bytes_written"].as_f64().unwrap();
    let frames = summary["frames_triggered"].as_f64().unwrap();
    let gb = bytes / 1e9;
    let node_cpu_s = String::from_utf8_lossy(&result.stderr)
        .lines()
        .find_map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            let user = w.iter().position(|t| *t == "cpu_user_s")?;
            let sys = w.iter().position(|t| *t == "cpu_system_s")?;
            Some(w.get(user + 1)?.parse::<f64>().ok()? + w.get(sys + 1)?.parse::<f64>().ok()?)
        });
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(dir.join("node-data"));
    let ingest_cpu_s = summary["ingest_cpu_s"]
        .as_f64()
        .expect("the summary has ingest_cpu_s");
    Measured {
        gb,
        cpu_s,
        ingest_cpu_s,
        ingest_cpu_s_per_gb: ingest_cpu_s / gb,
        node_cpu_s,
        frames,
        gb_per_s: gb / (frames / setup.fps),
        cpu_s_per_gb: cpu_s / gb,
        node_cpu_s_per_gb: node_cpu_s.map(|n| n / gb),
        controller_cpu_us_per_frame: node_cpu_s.map(|n| (cpu_s - n) / frames * 1e6),
        missing: summary["frames_missing"].as_u64().unwrap(),
    }
}

/// The same take at `setup.fps` less one at a fifth of it, equally long,
/// so that what costs per second whatever the frames (the simulated dome's
/// emulated buses and idle cameras, heartbeats) and start-up both cancel:
/// the CPU figures are per GB and per frame of the difference.
fn marginal(setup: &Setup, dir: &Path, nodes: bool) -> Measured {
    let slow = Setup {
        fps: setup.fps / LOW_RATE_DIVISOR,
        ..*setup
    };
    let short = capture(&slow, setup.seconds, dir, nodes);
    let long = capture(setup, setup.seconds, dir, nodes);
    let gb = long.gb - short.gb;
    let frames = long.frames - short.frames;
    let cpu_s = long.cpu_s - short.cpu_s;
    let node_cpu_s = long.node_cpu_s.zip(short.node_cpu_s).map(|(l, s)| l - s);
    let ingest_cpu_s = long.ingest_cpu_s - short.ingest_cpu_s;
    Measured {
        gb,
        cpu_s,
        ingest_cpu_s,
        ingest_cpu_s_per_gb: ingest_cpu_s / gb,
        node_cpu_s,
        frames,
        gb_per_s: long.gb_per_s,
        cpu_s_per_gb: cpu_s / gb,
        node_cpu_s_per_gb: node_cpu_s.map(|n| n / gb),
        controller_cpu_us_per_frame: node_cpu_s.map(|n| (cpu_s - n) / frames * 1e6),
        missing: long.missing + short.missing,
    }
}

/// The slower take [`marginal`] subtracts runs at this fraction of the rate.
const LOW_RATE_DIVISOR: f64 = 5.0;

fn median_spread(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() - 1] - v[0])
}

fn main() {
    let setup = args();
    let root = std::env::var_os("LIGHTSTAGE_BENCH_DIR").map_or_else(std::env::temp_dir, Into::into);
    let dir = tempfile::tempdir_in(root).expect("bench dir");
    println!(
        "nodes: {} full-resolution GigE cameras at {} fps for {} s, {} run(s) of each, alternating",
        setup.cameras, setup.fps, setup.seconds, setup.runs
    );
    println!(
        "run | single GB/s | split GB/s | single ingest CPU s/GB | split ingest CPU s/GB | single CPU s/GB | split CPU s/GB | node CPU s/GB | controller CPU us/frame | missing"
    );
    let (mut single, mut split) = (Vec::new(), Vec::new());
    for run in 0..setup.runs {
        let s = marginal(&setup, dir.path(), false);
        let n = marginal(&setup, dir.path(), true);
        println!(
            "{run} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.0} | {} / {}",
            s.gb_per_s,
            n.gb_per_s,
            s.ingest_cpu_s_per_gb,
            n.ingest_cpu_s_per_gb,
            s.cpu_s_per_gb,
            n.cpu_s_per_gb,
            n.node_cpu_s_per_gb.unwrap_or(f64::NAN),
            n.controller_cpu_us_per_frame.unwrap_or(f64::NAN),
            s.missing,
            n.missing
        );
        single.push(s);
        split.push(n);
    }
    let med = |v: &[Measured], f: fn(&Measured) -> f64| median_spread(v.iter().map(f).collect());
    let (s_gbs, s_gbs_spread) = med(&single, |m| m.gb_per_s);
    let (n_gbs, n_gbs_spread) = med(&split, |m| m.gb_per_s);
    let (s_cpu, s_cpu_spread) = med(&single, |m| m.cpu_s_per_gb);
    let (n_cpu, n_cpu_spread) = med(&split, |m| m.cpu_s_per_gb);
    let (node_cpu, _) = med(&split, |m| m.node_cpu_s_per_gb.unwrap_or(f64::NAN));
    let (s_ing, s_ing_spread) = med(&single, |m| m.ingest_cpu_s_per_gb);
    let (n_ing, n_ing_spread) = med(&split, |m| m.ingest_cpu_s_per_gb);
    let ingest_ratio = s_ing / n_ing;
    let (ctl_us, ctl_spread) = med(&split, |m| {
        m.controller_cpu_us_per_frame.unwrap_or(f64::NAN)
    });
    let (s_missing, _) = med(&single, |m| m.missing as f64);
    let (n_missing, _) = med(&split, |m| m.missing as f64);
    let gbs_ratio = n_gbs / s_gbs;
    let cpu_ratio = s_cpu / n_cpu;
    println!(
        "median (spread): single {s_gbs:.3} ({s_gbs_spread:.3}) GB/s, split {n_gbs:.3} ({n_gbs_spread:.3}) GB/s: ratio {gbs_ratio:.3}"
    );
    println!(
        "median (spread): single {s_cpu:.3} ({s_cpu_spread:.3}) CPU s/GB, split {n_cpu:.3} ({n_cpu_spread:.3}) CPU s/GB: efficiency ratio {cpu_ratio:.3} (single / split)"
    );
    println!(
        "median (spread): ingest threads single {s_ing:.3} ({s_ing_spread:.3}) CPU s/GB, split {n_ing:.3} ({n_ing_spread:.3}) CPU s/GB: ingest ratio {ingest_ratio:.3} (single / split)"
    );
    println!(
        "node process {node_cpu:.3} CPU s/GB; controller {ctl_us:.0} ({ctl_spread:.0}) CPU us per frame with one node"
    );
    let setup_text = format!(
        "{} cameras 2668x4096 at {} fps, {} s, {} runs",
        setup.cameras, setup.fps, setup.seconds, setup.runs
    );
    println!(
        "{}",
        lightstage_plot::bench::summary_line(
            "nodes",
            &setup_text,
            &[
                ("single_gb_per_s", s_gbs, "GB/s"),
                ("split_gb_per_s", n_gbs, "GB/s"),
                ("gb_per_s_ratio", gbs_ratio, "ratio"),
                ("single_ingest_cpu_s_per_gb", s_ing, "CPU s/GB"),
                (
                    "single_ingest_cpu_s_per_gb_spread",
                    s_ing_spread,
                    "CPU s/GB"
                ),
                ("split_ingest_cpu_s_per_gb", n_ing, "CPU s/GB"),
                ("split_ingest_cpu_s_per_gb_spread", n_ing_spread, "CPU s/GB"),
                ("ingest_cpu_efficiency_ratio", ingest_ratio, "ratio"),
                ("single_cpu_s_per_gb", s_cpu, "CPU s/GB"),
                ("single_cpu_s_per_gb_spread", s_cpu_spread, "CPU s/GB"),
                ("split_cpu_s_per_gb", n_cpu, "CPU s/GB"),
                ("split_cpu_s_per_gb_spread", n_cpu_spread, "CPU s/GB"),
                ("cpu_efficiency_ratio", cpu_ratio, "ratio"),
                ("node_cpu_s_per_gb", node_cpu, "CPU s/GB"),
                ("controller_cpu_us_per_frame", ctl_us, "us/frame"),
                ("single_frames_missing", s_missing, "frames"),
                ("split_frames_missing", n_missing, "frames"),
            ],
        )
    );
}
