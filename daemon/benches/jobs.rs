//! Export of a simulated 140-camera take at the CI scale (42 x 64 BayerRG8)
//! through the local executor and through Slurm, in the same run,
//! alternating: the wall time of each `lightstage export` (median and
//! spread over the runs) and the scheduler's overhead per task, `(slurm
//! wall - local wall) x parallel slots / tasks`: the slot-seconds each task
//! costs on Slurm beyond the same work on local threads (sbatch, the
//! scheduler's start of each array task, a process and the take's
//! preparation per task, squeue polling, the finish job).
//!
//! `cargo bench -p lightstage-daemon --bench jobs [-- --cameras K --frames F
//! --runs R --parallel P | --quick]`. Needs a running Slurm
//! (tests/slurm/start-slurm.sh) for the Slurm half; without one it measures
//! the local executor only and says so. Takes and exports go under
//! `$LIGHTSTAGE_BENCH_DIR` (default: the system temp directory). The last
//! line, `BENCH_JSON {...}`, is for `docs/regen-figures.sh`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use lightstage_patterns::Plan;
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec,
    StepRecord, TakeLength, TakeManifest, TakeState,
};
use lightstage_take::{FrameIndex, FrameSlot, TakeWriter};

#[derive(Debug, Clone, Copy)]
struct Setup {
    cameras: u32,
    frames: u64,
    runs: usize,
    parallel: u32,
}

fn args() -> Setup {
    let mut setup = Setup {
        cameras: 140,
        frames: 60,
        runs: 3,
        parallel: 2,
    };
    let argv: Vec<String> = std::env::args().collect();
    let mut i = 1;
    while i < argv.len() {
        let next = || argv.get(i + 1).and_then(|v| v.parse::<u64>().ok());
        match argv[i].as_str() {
            "--quick" => {
                setup.cameras = 20;
                setup.runs = 1;
            }
            "--cameras" => setup.cameras = next().map_or(setup.cameras, |v| v as u32),
            "--frames" => setup.frames = next().unwrap_or(setup.frames),
            "--runs" => setup.runs = next().map_or(setup.runs, |v| v as usize),
            "--parallel" => setup.parallel = next().map_or(setup.parallel, |v| v as u32),
            _ => {}
        }
        i += 1;
    }
    setup
}

/// The simulated dome's calibration with every camera at the CI scale.
fn write_take(root: &Path, setup: &Setup) -> PathBuf {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        cameras: setup.cameras,
        ..SimDomeSpec::default()
    });
    for c in &mut dome.cameras {
        (c.width, c.height) = (42, 64);
    }
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(setup.frames),
    );
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).expect("plan");
    let cameras: Vec<u32> = dome.cameras.iter().map(|c| c.id).collect();
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: "jobs-bench".into(),
        state: TakeState::Planned,
        reason: None,
        created_unix_ns: 0,
        updated_unix_ns: 0,
        software_version: "lightstage bench".into(),
        config: config.clone(),
        plan: plan.summarize().expect("summary"),
        calibration: dome.clone(),
        cameras: cameras.clone(),
        frames_planned: setup.frames,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    let mut take = TakeWriter::create(root, manifest).expect("take");
    take.write_pattern_table(&plan.pattern_table())
        .expect("patterns");
    for step in plan.steps() {
        let mut status = BTreeMap::new();
        for &cam in &cameras {
            status.insert(cam, CameraFrameStatus::Ok);
            let entry = FrameIndex {
                frame: step.frame,
                block_id: step.frame + 1,
                device_timestamp_ns: step.t_ns,
                trigger_counter: Some(step.frame as u32),
                slot: FrameSlot::Ok,
            };
            let data: Vec<u8> = (0..42 * 64)
                .map(|i| (20 + (i * 3 + step.frame as usize * 7 + cam as usize * 13) % 200) as u8)
                .collect();
            take.camera(cam)
                .expect("camera")
                .write_frame(&entry, &data)
                .expect("frame");
        }
        take.append_step(&StepRecord {
            frame: step.frame,
            t_ns: step.t_ns,
            pattern: step.pattern,
            cameras: status,
            ok: None,
            t_source: None,
        })
        .expect("step");
    }
    take.set_state(TakeState::Complete, None).expect("state");
    take.dir().to_owned()
}

fn slurm_running() -> bool {
    Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .is_ok_and(|o| o.status.success() && !o.stdout.is_empty())
}

/// One export's wall time in seconds; the export is deleted afterwards.
fn export(take: &Path, dir: &Path, name: &str, slurm: bool, setup: &Setup) -> f64 {
    let out = dir.join(name);
    let logs = dir.join(format!("{name}-logs"));
    let parallel = setup.parallel.to_string();
    let mut args = vec![
        "export".to_owned(),
        take.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--max-parallel".into(),
        parallel,
        "--log-dir".into(),
        logs.display().to_string(),
    ];
    if slurm {
        args.extend(["--executor".into(), "slurm".into()]);
    }
    let started = Instant::now();
    let result = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(&args)
        .output()
        .expect("lightstage runs");
    let wall = started.elapsed().as_secs_f64();
    assert!(
        result.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&result.stderr)
    );
    // The executor's own line: `export: N tasks on Slurm in S s, R run again, G given up`.
    let err = String::from_utf8_lossy(&result.stderr);
    let line = err
        .lines()
        .rev()
        .find(|l| l.starts_with("export: "))
        .unwrap_or("");
    if !line.contains(" 0 run again") {
        println!("{name}: {line}");
    }
    let _ = std::fs::remove_dir_all(&logs);
    std::fs::remove_dir_all(&out).expect("remove export");
    wall
}

fn median_spread(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() - 1] - v[0])
}

fn main() {
    let setup = args();
    let root = std::env::var_os("LIGHTSTAGE_BENCH_DIR").map_or_else(std::env::temp_dir, Into::into);
    let dir = tempfile::tempdir_in(root).expect("bench dir");
    let take = write_take(dir.path(), &setup);
    let slurm = slurm_running();
    println!(
        "jobs: export of {} cameras (42x64 BayerRG8) x {} frames, {} parallel, {} run(s) of each, alternating{}",
        setup.cameras,
        setup.frames,
        setup.parallel,
        setup.runs,
        if slurm {
            ""
        } else {
            "; Slurm is not running: local only"
        }
    );
    println!("run | local s | slurm s");
    let (mut local, mut remote) = (Vec::new(), Vec::new());
    for run in 0..setup.runs {
        local.push(export(
            &take,
            dir.path(),
            &format!("local{run}"),
            false,
            &setup,
        ));
        if slurm {
            remote.push(export(
                &take,
                dir.path(),
                &format!("slurm{run}"),
                true,
                &setup,
            ));
        }
        println!(
            "{run} | {:.2} | {}",
            local[run],
            remote.get(run).map_or("-".into(), |s| format!("{s:.2}"))
        );
    }
    let (l, l_spread) = median_spread(local);
    let mut figures = vec![
        ("local_wall_s", l, "s"),
        ("local_wall_s_spread", l_spread, "s"),
    ];
    println!("median (spread): local {l:.2} ({l_spread:.2}) s");
    if slurm {
        let (s, s_spread) = median_spread(remote);
        let per_task = (s - l) * f64::from(setup.parallel) / f64::from(setup.cameras);
        println!(
            "median (spread): slurm {s:.2} ({s_spread:.2}) s; overhead {:.3} slot-s per task ({:.2} x local)",
            per_task,
            s / l
        );
        figures.extend([
            ("slurm_wall_s", s, "s"),
            ("slurm_wall_s_spread", s_spread, "s"),
            ("slurm_overhead_s_per_task", per_task, "slot-s/task"),
            ("slurm_over_local", s / l, "ratio"),
        ]);
    }
    let setup_text = format!(
        "{} cameras 42x64 x {} frames, png + mhc, {} parallel, {} runs",
        setup.cameras, setup.frames, setup.parallel, setup.runs
    );
    println!(
        "{}",
        lightstage_plot::bench::summary_line("jobs", &setup_text, &figures)
    );
}
