//! Ingest throughput against a `dd`-style sequential write of the same
//! bytes, measured in the same run; RSS over a soak. (Ingest copies no
//! frame bytes: see `docs/ARCHITECTURE.md`; the one copy site, previews on
//! request, is counted by `RunControl::preview_copies`.)
//!
//! `cargo bench -p lightstage-capture --bench ingest` (add `-- --soak-seconds N`
//! for a longer soak; default 30). Writes into a temporary directory under
//! `$LIGHTSTAGE_BENCH_DIR` (default: the system temp directory). `-- --quick`
//! shrinks every case (fewer frames, one run, a 3 s soak) to check
//! `docs/regen-figures.sh`; it measures little. The last line,
//! `BENCH_JSON {...}`, carries the figures for that script.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use lightstage_capture::frames::WriteJob;
use lightstage_capture::ingest::{WriterSetup, Writers};
use lightstage_capture::{RunControl, RunOptions, plan_take, rig::Rig, run_take};
use lightstage_drivers::camera::Frame;
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, PatternKind, PatternSpec, ProgressEvent, SessionConfig,
    SimDomeSpec, TakeLength,
};
use lightstage_take::{FrameIndex, FrameSlot, TakeWriter};

struct Case {
    name: &'static str,
    cameras: u32,
    scale: f64,
    frames: u64,
}

/// The machine-readable summary line `docs/regen-figures.sh` collects.
fn summary_line(setup: &str, figures: &[(String, f64, &str)]) -> String {
    lightstage_plot::bench::summary_line("ingest", setup, figures)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

fn dome(case: &Case) -> DomeCalibration {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        cameras: case.cameras,
        ..SimDomeSpec::default()
    });
    for c in &mut dome.cameras {
        *c = lightstage_capture::rig::scaled_camera(c, case.scale);
    }
    dome
}

fn config(frames: u64) -> SessionConfig {
    let mut cfg = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(frames),
    );
    cfg.photosensitivity_acknowledged = true;
    cfg.exposure_us = 8000;
    cfg
}

/// The pipeline's writer path: pool buffers through the writer threads into
/// the take's frame files, then fsync. Returns (seconds, bytes).
fn ingest_once(root: &Path, case: &Case) -> (f64, u64) {
    let dome = dome(case);
    let planned = plan_take(&dome, config(case.frames), root).expect("plans");
    let mut writer: TakeWriter = planned.writer;
    let cams = writer.manifest().cameras.clone();
    let files: Vec<_> = cams
        .iter()
        .map(|c| writer.camera_handle(*c).unwrap())
        .collect();
    let frame_bytes = files[0].frame_bytes() as usize;
    let buffers = 8usize;
    let (report_tx, report_rx) = mpsc::channel();
    let (returns, return_rxs): (Vec<_>, Vec<_>) =
        (0..cams.len()).map(|_| mpsc::channel::<Frame>()).unzip();
    let (disk_tx, _disk_rx) = mpsc::channel();
    let writers = Writers::start(WriterSetup {
        files,
        threads: 2,
        queue_len: buffers * cams.len(),
        reports: report_tx,
        returns,
        disk_errors: disk_tx,
        bytes_written: Arc::new(AtomicU64::new(0)),
        frames_ok: Arc::new(AtomicU64::new(0)),
        cpu_ns: Arc::new(AtomicU64::new(0)),
    })
    .expect("the writer threads start");
    // Each camera's pool, filled as a driver would have.
    let mut pools: Vec<Vec<Frame>> = (0..cams.len())
        .map(|k| {
            (0..buffers)
                .map(|b| {
                    let mut f = Frame::new(vec![(k * 31 + b) as u8; frame_bytes]);
                    f.payload_len = frame_bytes;
                    f.image_len = frame_bytes;
                    f
                })
                .collect()
        })
        .collect();
    let started = Instant::now();
    for frame in 0..case.frames {
        for (k, cam) in cams.iter().enumerate() {
            let f = match pools[k].pop() {
                Some(f) => f,
                None => return_rxs[k].recv().expect("a buffer comes back"),
            };
            writers
                .sender(k)
                .send(WriteJob {
                    camera_index: k,
                    camera: *cam,
                    status: CameraFrameStatus::Ok,
                    slot: frame,
                    index: FrameIndex {
                        frame,
                        block_id: frame,
                        device_timestamp_ns: frame,
                        trigger_counter: Some(frame as u32),
                        slot: FrameSlot::Ok,
                    },
                    frame: f,
                })
                .expect("the writers run");
        }
    }
    writers.join();
    writer.sync().expect("fsync");
    let secs = started.elapsed().as_secs_f64();
    let written = report_rx.try_iter().count() as u64;
    assert_eq!(written, case.frames * cams.len() as u64);
    (
        secs,
        case.frames * (frame_bytes as u64 + 32) * cams.len() as u64,
    )
}

/// `dd if=/dev/zero of=F bs=1M count=N conv=fsync`, in-process.
fn dd_once(root: &Path, bytes: u64) -> f64 {
    let path = root.join("dd.bin");
    let block = vec![7u8; 1 << 20];
    let started = Instant::now();
    let mut f = std::fs::File::create(&path).unwrap();
    let mut left = bytes;
    while left > 0 {
        let n = left.min(block.len() as u64) as usize;
        f.write_all(&block[..n]).unwrap();
        left -= n as u64;
    }
    f.sync_all().unwrap();
    let secs = started.elapsed().as_secs_f64();
    std::fs::remove_file(&path).unwrap();
    secs
}

/// A soak take; returns its figures.
fn soak(seconds: f64) -> Vec<(String, f64, &'static str)> {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut rig = Rig::open_sim(&dome, lightstage_simulator::render::CI_SCALE, 3_000_000)
        .expect("the simulated dome opens");
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(0);
    cfg.duration = TakeLength::Seconds(seconds);
    let planned = plan_take(&rig.calibration, cfg, dir.path()).expect("plans");
    let samples = std::cell::RefCell::new(Vec::new());
    let last = std::cell::Cell::new(Instant::now() - Duration::from_secs(10));
    let status = run_take(
        &mut rig,
        planned,
        &RunControl::default(),
        &RunOptions::default(),
        &|e| {
            if let ProgressEvent::Progress(s) = e
                && last.get().elapsed() >= Duration::from_secs(1)
            {
                last.set(Instant::now());
                samples.borrow_mut().push((s.frames_triggered, rss_kib()));
            }
        },
    );
    let samples = samples.into_inner();
    let first = samples.first().map_or(0, |s| s.1);
    let max = samples.iter().map(|s| s.1).max().unwrap_or(0);
    let end = samples.last().map_or(0, |s| s.1);
    println!(
        "soak: {seconds} s Group-5 take, 140 cameras at 1/64: state {:?}, {} frames, {} missing; RSS first {} MiB, max {} MiB, last {} MiB ({} samples)",
        status.state,
        status.frames_captured,
        status.frames_missing,
        first / 1024,
        max / 1024,
        end / 1024,
        samples.len()
    );
    vec![
        (
            "soak: frames captured".into(),
            status.frames_captured as f64,
            "frames",
        ),
        (
            "soak: frames missing".into(),
            status.frames_missing as f64,
            "frames",
        ),
        (
            "soak: RSS, first sample".into(),
            first as f64 / 1024.0,
            "MiB",
        ),
        ("soak: RSS, max".into(), max as f64 / 1024.0, "MiB"),
        ("soak: RSS, last sample".into(), end as f64 / 1024.0, "MiB"),
    ]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let soak_seconds = args
        .iter()
        .position(|a| a == "--soak-seconds")
        .and_then(|i| args.get(i + 1)?.parse().ok())
        .unwrap_or(if quick { 3.0 } else { 30.0 });
    let (runs, small_frames, full_frames) = if quick { (1, 90, 4) } else { (5, 900, 24) };
    let base = std::env::var_os("LIGHTSTAGE_BENCH_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let cases = [
        Case {
            name: "140 cameras at 1/64 (42x64)",
            cameras: 140,
            scale: 1.0 / 64.0,
            frames: small_frames,
        },
        Case {
            name: "4 cameras at full resolution (2668x4096)",
            cameras: 4,
            scale: 1.0,
            frames: full_frames,
        },
    ];
    let mut figures: Vec<(String, f64, &str)> = Vec::new();
    let mut setup = Vec::new();
    for case in &cases {
        let (mut ingest, mut dd) = (Vec::new(), Vec::new());
        let mut bytes = 0;
        for _ in 0..runs {
            let dir = tempfile::tempdir_in(&base).unwrap();
            let (secs, b) = ingest_once(dir.path(), case);
            bytes = b;
            ingest.push(b as f64 / secs / 1e6);
            dd.push(b as f64 / dd_once(dir.path(), b) / 1e6);
        }
        let (i, d) = (median(&mut ingest), median(&mut dd));
        println!(
            "{}, {} frames: ingest {:.0} MB/s, dd-style sequential write {:.0} MB/s (medians of {runs}, {:.0} MB each): ratio {:.2}",
            case.name,
            case.frames,
            i,
            d,
            bytes as f64 / 1e6,
            i / d,
        );
        setup.push(format!(
            "{}: {} frames, {:.0} MB",
            case.name,
            case.frames,
            bytes as f64 / 1e6
        ));
        figures.extend([
            (format!("{}: ingest", case.name), i, "MB/s"),
            (
                format!("{}: dd-style sequential write", case.name),
                d,
                "MB/s",
            ),
            (format!("{}: ratio ingest / dd", case.name), i / d, "x"),
        ]);
    }
    figures.extend(soak(soak_seconds));
    println!(
        "{}",
        summary_line(
            &format!(
                "{}; medians of {runs} runs each, ingest then a dd-style write of the same bytes \
                 in the same directory, with fsync; then a {soak_seconds} s Group-5 soak take of 140 \
                 simulated cameras at 1/64",
                setup.join("; ")
            ),
            &figures
        )
    );
}
