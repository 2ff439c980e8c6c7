//! `lightstage export` and `lightstage olat --all-cameras` on the local
//! executor and on Slurm (docs/jobs.md): the same bytes either way, a task
//! killed mid-run resubmitted, a task that always fails named and recorded.
//!
//! The Slurm tests need a running cluster (tests/slurm/start-slurm.sh):
//! without one they print why and pass locally, and fail when `CI` is set.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use lightstage_patterns::Plan;
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec,
    StepRecord, TakeLength, TakeManifest, TakeState,
};
use lightstage_take::{FrameIndex, FrameSlot, TakeWriter};

fn lightstage(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn ok(args: &[&str]) -> Output {
    let out = lightstage(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Whether Slurm answers; `false` (with a message) locally when it does
/// not, a panic when `CI` is set.
fn slurm_running() -> bool {
    let sinfo = match std::env::var_os("LIGHTSTAGE_SLURM_BIN") {
        Some(dir) => PathBuf::from(dir).join("sinfo"),
        None => PathBuf::from("sinfo"),
    };
    let up = Command::new(&sinfo)
        .args(["-h", "-o", "%T"])
        .output()
        .map(|o| o.status.success() && !o.stdout.is_empty())
        .unwrap_or(false);
    if !up {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set but Slurm is not running: start it with tests/slurm/start-slurm.sh"
        );
        eprintln!("skipped: Slurm is not running (tests/slurm/start-slurm.sh starts it)");
    }
    up
}

/// A take of `frames` frames over 40 lights and `cameras`, each camera
/// `w` x `h` BayerRG8 with pixels that differ by camera, frame and pixel;
/// frame 11 of the second camera is missing.
fn write_take(
    root: &Path,
    kind: PatternKind,
    cameras: &[u32],
    (w, h): (u32, u32),
    frames: u64,
) -> PathBuf {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 40,
        cameras: cameras.iter().max().map_or(1, |m| m + 1),
        ..SimDomeSpec::default()
    });
    for c in &mut dome.cameras {
        (c.width, c.height) = (w, h);
    }
    let group = if kind == PatternKind::Olat { 1 } else { 5 };
    let mut config = SessionConfig::new(PatternSpec::new(kind, group), TakeLength::Frames(frames));
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).unwrap();
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: "jobs-take".into(),
        state: TakeState::Planned,
        reason: None,
        created_unix_ns: 0,
        updated_unix_ns: 0,
        software_version: "lightstage test".into(),
        config: config.clone(),
        plan: plan.summarize().unwrap(),
        calibration: dome.clone(),
        cameras: cameras.to_vec(),
        frames_planned: frames,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    let mut take = TakeWriter::create(root, manifest).unwrap();
    take.write_pattern_table(&plan.pattern_table()).unwrap();
    let pixels = (w * h) as usize;
    for step in plan.steps() {
        let mut status = BTreeMap::new();
        for (k, &cam) in cameras.iter().enumerate() {
            let lost = k == 1 && step.frame == 11;
            status.insert(
                cam,
                if lost {
                    CameraFrameStatus::Missing
                } else {
                    CameraFrameStatus::Ok
                },
            );
            if lost {
                continue;
            }
            let entry = FrameIndex {
                frame: step.frame,
                block_id: step.frame + 1,
                device_timestamp_ns: step.t_ns,
                trigger_counter: Some(step.frame as u32),
                slot: FrameSlot::Ok,
            };
            let data: Vec<u8> = (0..pixels)
                .map(|i| (20 + (i * 3 + step.frame as usize * 7 + cam as usize * 13) % 200) as u8)
                .collect();
            take.camera(cam)
                .unwrap()
                .write_frame(&entry, &data)
                .unwrap();
        }
        take.append_step(&StepRecord {
            frame: step.frame,
            t_ns: step.t_ns,
            pattern: step.pattern,
            cameras: status,
            ok: None,
            t_source: None,
        })
        .unwrap();
    }
    take.set_state(TakeState::Complete, None).unwrap();
    take.dir().to_owned()
}

/// Every file under `dir` by relative path, with its bytes.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn assert_same_files(a: &Path, b: &Path) {
    let (fa, fb) = (files(a), files(b));
    // No marker and no unfinished `.NAME.partial` outlives a finished job.
    for name in fa.keys().chain(fb.keys()) {
        assert!(
            !name.starts_with('.') && !name.contains("/."),
            "{name} left behind"
        );
    }
    assert_eq!(
        fa.keys().collect::<Vec<_>>(),
        fb.keys().collect::<Vec<_>>(),
        "the same files"
    );
    for (name, bytes) in &fa {
        assert!(
            bytes == &fb[name],
            "{name} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

fn goliath_read(export: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../dataset/tests/goliath_read.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(export)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "goliath_read.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn export_on_slurm_is_byte_identical_to_the_local_executor() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), PatternKind::Group, &[0, 2, 5], (16, 12), 30);
    let local = root.path().join("local");
    let out = ok(&[
        "export",
        s(&take),
        "--out",
        s(&local),
        "--max-parallel",
        "2",
    ]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("89 images, 1 missing"), "{said}");
    assert!(
        !local.join(".tasks").exists(),
        "the finish step removes the markers"
    );
    // The stages through the executor are the export as it always was:
    // the same bytes as one camera after the other in one call.
    let serial = root.path().join("serial");
    ok(&[
        "export",
        s(&take),
        "--out",
        s(&serial),
        "--max-parallel",
        "1",
    ]);
    assert_same_files(&local, &serial);
    if !slurm_running() {
        return;
    }
    let slurm = root.path().join("slurm");
    let logs = root.path().join("logs");
    let out = ok(&[
        "export",
        s(&take),
        "--out",
        s(&slurm),
        "--executor",
        "slurm",
        "--max-parallel",
        "2",
        "--log-dir",
        s(&logs),
    ]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("89 images, 1 missing"), "{said}");
    // The finish job removes the markers as soon as it has run: not read
    // as tasks that failed.
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(", 0 run again, 0 given up"), "{err}");
    assert_same_files(&local, &slurm);
    let report = goliath_read(&slurm);
    assert_eq!(report["images"].as_object().unwrap().len(), 3);
    assert_eq!(report["missing"], serde_json::json!([[11, 2, "missing"]]));
    assert_eq!(report["images"]["5"].as_object().unwrap().len(), 30);
}

#[test]
fn a_slurm_task_killed_mid_run_is_resubmitted_and_the_dataset_is_complete() {
    if !slurm_running() {
        return;
    }
    let root = tempfile::tempdir().unwrap();
    // Large enough frames that a camera's task runs for seconds.
    let take = write_take(root.path(), PatternKind::Group, &[1, 3], (640, 480), 40);
    let slurm = root.path().join("slurm");
    let logs = root.path().join("logs");
    let child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args([
            "export",
            s(&take),
            "--out",
            s(&slurm),
            "--executor",
            "slurm",
            "--max-parallel",
            "1",
            "--log-dir",
            s(&logs),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Camera 1's task (the first: one at a time) says where it is.
    let progress = slurm.join(".tasks/cam1.progress.json");
    let done = slurm.join(".tasks/cam1.json");
    let deadline = Instant::now() + Duration::from_secs(120);
    let pid = loop {
        assert!(
            Instant::now() < deadline,
            "camera 1's task never reported progress"
        );
        if let Ok(text) = std::fs::read_to_string(&progress) {
            let p: serde_json::Value = serde_json::from_str(&text).unwrap();
            // Evidence it is mid-run: a frame encoded, the archive unfinished.
            if p["frames_done"].as_u64().unwrap() >= 1 && !done.exists() {
                break p["pid"].as_u64().unwrap().to_string();
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let killed = Command::new("kill").args(["-KILL", &pid]).status().unwrap();
    assert!(killed.success(), "kill -KILL {pid}");
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("camera 1 (task 0) attempt 1 left no done marker"),
        "{err}"
    );
    assert!(err.contains("1 run again, 0 given up"), "{err}");
    let local = root.path().join("local");
    ok(&["export", s(&take), "--out", s(&local)]);
    assert_same_files(&local, &slurm);
}

#[test]
fn a_task_that_always_fails_is_named_and_the_dataset_says_what_is_missing() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), PatternKind::Group, &[0, 4, 6], (16, 12), 20);
    // Camera 4's frames are gone: its task fails on every attempt.
    std::fs::write(take.join("cameras/4.raw"), b"").unwrap();
    let mut outs = vec![];
    let mut runs = vec![("local", vec![])];
    if slurm_running() {
        runs.push(("slurm", vec!["--executor", "slurm"]));
    }
    for (name, extra) in runs {
        let out_dir = root.path().join(name);
        let logs = root.path().join(format!("logs-{name}"));
        let mut args = vec![
            "export",
            s(&take),
            "--out",
            s(&out_dir),
            "--max-attempts",
            "2",
            "--log-dir",
            s(&logs),
        ];
        args.extend(extra);
        let out = lightstage(&args);
        assert!(
            !out.status.success(),
            "{name}: a failed camera fails the command"
        );
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap();
        assert!(
            last.contains("camera 4 (task 1) failed 2 attempts"),
            "{name}: {err}"
        );
        assert!(last.contains("task_failed"), "{name}: {last}");
        let meta: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out_dir.join("capture_meta.json")).unwrap())
                .unwrap();
        assert_eq!(meta["failed_cameras"], serde_json::json!(["4"]), "{name}");
        let csv = std::fs::read_to_string(out_dir.join("missing_frames.csv")).unwrap();
        let failed_rows: Vec<&str> = csv
            .lines()
            .filter(|l| l.ends_with(",4,task_failed"))
            .collect();
        assert_eq!(
            failed_rows.len(),
            20,
            "{name}: every frame of camera 4\n{csv}"
        );
        assert_eq!(meta["missing_frames"], 20, "{name}");
        assert!(!out_dir.join("image/cam4.zip").exists(), "{name}");
        assert!(out_dir.join("image/cam6.zip").exists(), "{name}");
        assert!(!out_dir.join(".tasks").exists(), "{name}");
        outs.push(out_dir);
    }
    if let [local, slurm] = &outs[..] {
        assert_same_files(local, slurm);
    }
}

#[test]
fn olat_all_cameras_on_slurm_is_identical_to_the_local_executor() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), PatternKind::Olat, &[0, 1, 3], (8, 6), 60);
    let local = root.path().join("local");
    ok(&["olat", s(&take), "--all-cameras", "--out", s(&local)]);
    let index: serde_json::Value =
        serde_json::from_slice(&std::fs::read(local.join("olat_cameras.json")).unwrap()).unwrap();
    assert_eq!(index["cameras"], serde_json::json!([0, 1, 3]));
    // Each directory is what `olat --camera` writes for that camera alone.
    let single = root.path().join("single3");
    ok(&["olat", s(&take), "--camera", "3", "--out", s(&single)]);
    assert_same_files(&local.join("cam3"), &single);
    if !slurm_running() {
        return;
    }
    let slurm = root.path().join("slurm");
    let logs = root.path().join("logs");
    ok(&[
        "olat",
        s(&take),
        "--all-cameras",
        "--out",
        s(&slurm),
        "--executor",
        "slurm",
        "--log-dir",
        s(&logs),
    ]);
    assert_same_files(&local, &slurm);
}

#[test]
fn a_missing_sbatch_is_a_clear_error_and_nothing_is_written() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), PatternKind::Group, &[0, 2], (8, 6), 10);
    let out_dir = root.path().join("out");
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args([
            "export",
            s(&take),
            "--out",
            s(&out_dir),
            "--executor",
            "slurm",
            "--log-dir",
            s(&root.path().join("logs")),
        ])
        .env("LIGHTSTAGE_SLURM_BIN", root.path().join("no-slurm-here"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("sbatch") && err.contains("not found") && err.contains("LIGHTSTAGE_SLURM_BIN"),
        "{err}"
    );
    assert!(
        !out_dir.exists() || files(&out_dir).is_empty(),
        "nothing written"
    );
}

#[test]
fn a_rejected_submission_quotes_sbatch() {
    if !slurm_running() {
        return;
    }
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), PatternKind::Group, &[0], (8, 6), 10);
    let out = lightstage(&[
        "export",
        s(&take),
        "--out",
        s(&root.path().join("out")),
        "--executor",
        "slurm",
        "--partition",
        "no-such-partition",
        "--log-dir",
        s(&root.path().join("logs")),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("sbatch")
            && err.contains("refused")
            && err.to_lowercase().contains("partition"),
        "{err}"
    );
}

#[test]
fn sigint_cancels_the_array_and_the_finish_job() {
    if !slurm_running() {
        return;
    }
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), PatternKind::Group, &[1, 3], (640, 480), 40);
    let out_dir = root.path().join("out");
    let logs = root.path().join("logs");
    let child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args([
            "export",
            s(&take),
            "--out",
            s(&out_dir),
            "--executor",
            "slurm",
            "--max-parallel",
            "1",
            "--log-dir",
            s(&logs),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // A task is running: the array and the finish job are both submitted.
    let progress = out_dir.join(".tasks/cam1.progress.json");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !progress.exists() {
        assert!(Instant::now() < deadline, "no task started");
        std::thread::sleep(Duration::from_millis(10));
    }
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    let last = err.lines().last().unwrap();
    assert!(
        last.contains("cancelled by a signal") && last.contains("scancel"),
        "{last}"
    );
    let ids: Vec<&str> = last
        .split("scancel ")
        .nth(1)
        .unwrap()
        .split(':')
        .next()
        .unwrap()
        .split_whitespace()
        .collect();
    assert_eq!(ids.len(), 2, "the array and the finish job: {last}");
    // scancel has been answered: nothing of them is queued or running
    // once the controller has processed it.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let q = Command::new("squeue")
            .args(["-h", "-j", &ids.join(","), "-o", "%i|%T"])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&q.stdout);
        let active = text
            .lines()
            .any(|l| l.ends_with("|PENDING") || l.ends_with("|RUNNING"));
        if !active {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "still queued after scancel: {text}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(!out_dir.join("capture_meta.json").exists());
}

/// A `LIGHTSTAGE_SLURM_BIN` for a test: Slurm's own `squeue` and `scancel`,
/// and an `sbatch` that submits an array with its batch script wrapped, so
/// that array task 0, once the task has run (its done marker written) and
/// while `gate` (a fifo) is there, writes its `ARRAY_TASK` id to `holding`
/// and blocks reading the gate: the field's "cancelled on its way out",
/// at a moment the test knows.
struct GatedSlurm {
    bin: PathBuf,
    gate: PathBuf,
    holding: PathBuf,
}

impl GatedSlurm {
    fn new(dir: &Path) -> Self {
        let bin = dir.join("slurm-bin");
        std::fs::create_dir_all(&bin).unwrap();
        let (gate, holding) = (dir.join("gate"), dir.join("holding"));
        let made = Command::new("mkfifo").arg(&gate).status().unwrap();
        assert!(made.success());
        let real = |name: &str| -> PathBuf {
            let found = match std::env::var_os("LIGHTSTAGE_SLURM_BIN") {
                Some(d) => Some(PathBuf::from(d).join(name)),
                None => std::env::split_paths(&std::env::var_os("PATH").unwrap())
                    .map(|p| p.join(name))
                    .find(|p| p.is_file()),
            };
            found.unwrap_or_else(|| panic!("{name} not found"))
        };
        for name in ["squeue", "scancel"] {
            std::os::unix::fs::symlink(real(name), bin.join(name)).unwrap();
        }
        let sbatch = format!(
            r#"#!/bin/sh
# Test fixture (daemon/tests/jobs_cli.rs, GatedSlurm): sbatch, with an
# array's batch script (the last argument) wrapped in a gate for task 0.
case " $* " in *" --array="*) ;; *) exec '{real}' "$@" ;; esac
for last; do :; done
gated="$last.gated"
cat >"$gated" <<GATED
#!/bin/sh
sh '$last' "\$@"
status=\$?
if [ "\$SLURM_ARRAY_TASK_ID" = 0 ] && [ -p '{gate}' ]; then
    mv '{gate}' '{gate}.used'
    echo "\${{SLURM_ARRAY_JOB_ID}}_\${{SLURM_ARRAY_TASK_ID}}" >'{holding}.tmp'
    mv '{holding}.tmp' '{holding}'
    read _ <'{gate}.used'
fi
exit \$status
GATED
# Every argument but the last, then the wrapped script.
n=$#
i=0
for a; do
    i=$((i + 1))
    [ "$i" -eq 1 ] && set --
    [ "$i" -lt "$n" ] && set -- "$@" "$a"
done
exec '{real}' "$@" "$gated"
"#,
            real = real("sbatch").display(),
            gate = gate.display(),
            holding = holding.display(),
        );
        let path = bin.join("sbatch");
        std::fs::write(&path, sbatch).unwrap();
        let made = Command::new("chmod").arg("+x").arg(&path).status().unwrap();
        assert!(made.success());
        Self { bin, gate, holding }
    }

    /// Waits until task 0 holds at the gate: its `ARRAY_TASK` id.
    fn holding(&self, bound: Duration, child: &mut std::process::Child) -> String {
        let deadline = Instant::now() + bound;
        loop {
            if let Ok(id) = std::fs::read_to_string(&self.holding) {
                return id.trim().to_owned();
            }
            if let Some(status) = child.try_wait().unwrap() {
                panic!("the export exited ({status}) before task 0 reached its gate");
            }
            assert!(
                Instant::now() < deadline,
                "task 0 did not reach its gate within {bound:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Lets task 0 past its gate (it holds: it has the fifo open, or is
    /// about to).
    fn release(&self) {
        let gate = PathBuf::from(format!("{}.used", self.gate.display()));
        std::fs::write(&gate, b"go\n").unwrap();
    }
}

/// Waits for `child` at most `bound`; past it the child is killed (and
/// with SIGKILL leaves its jobs queued: the test names them) and the test
/// fails saying it hung, with what it wrote to `stderr`.
fn wait_bounded(
    child: &mut std::process::Child,
    bound: Duration,
    stderr: &Path,
) -> std::process::ExitStatus {
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if started.elapsed() > bound {
            // SIGINT: the executor cancels what it submitted.
            let _ = Command::new("kill")
                .args(["-INT", &child.id().to_string()])
                .status();
            let _ = child.wait();
            panic!(
                "the export had not exited after {bound:?}: it hangs\n{}",
                std::fs::read_to_string(stderr).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `lightstage export TAKE --out OUT --executor slurm --max-parallel 1`
/// with `extra` flags through `slurm`, its stdout and stderr in files
/// under `root`.
fn spawn_export(
    root: &Path,
    take: &Path,
    out_dir: &Path,
    slurm: &GatedSlurm,
    extra: &[&str],
) -> (std::process::Child, PathBuf) {
    let stderr = root.join("export.stderr");
    let mut args = vec![
        "export",
        s(take),
        "--out",
        s(out_dir),
        "--executor",
        "slurm",
        "--max-parallel",
        "1",
    ];
    args.extend_from_slice(extra);
    let child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(&args)
        .env("LIGHTSTAGE_SLURM_BIN", &slurm.bin)
        .stdout(std::fs::File::create(root.join("export.stdout")).unwrap())
        .stderr(std::fs::File::create(&stderr).unwrap())
        .spawn()
        .unwrap();
    (child, stderr)
}

#[test]
fn a_slurm_task_cancelled_after_its_marker_does_not_hang_the_export() {
    if !slurm_running() {
        return;
    }
    let root = tempfile::tempdir().unwrap();
    // The field case (issue 27, point 17): twelve cameras one at a time,
    // and scancel of the first array task once its marker is written.
    let cameras: Vec<u32> = (0..12).collect();
    let take = write_take(root.path(), PatternKind::Group, &cameras, (8, 6), 10);
    let slurm = GatedSlurm::new(root.path());
    let out_dir = root.path().join("slurm");
    let logs = root.path().join("logs");
    let (mut child, stderr) = spawn_export(
        root.path(),
        &take,
        &out_dir,
        &slurm,
        &["--log-dir", s(&logs)],
    );
    let task0 = slurm.holding(Duration::from_secs(120), &mut child);
    assert!(
        out_dir.join(".tasks/cam0.json").exists(),
        "the marker first"
    );
    let cancel = Command::new("scancel").arg(&task0).status().unwrap();
    assert!(cancel.success(), "scancel {task0}");
    let cancelled = Instant::now();
    let status = wait_bounded(&mut child, Duration::from_secs(120), &stderr);
    let err = std::fs::read_to_string(&stderr).unwrap();
    assert!(status.success(), "{err}");
    eprintln!(
        "the export finished {:.1} s after scancel {task0}",
        cancelled.elapsed().as_secs_f64()
    );
    assert!(
        err.contains(&format!(
            "(PENDING DependencyNeverSatisfied: {task0} ended CANCELLED), though every task has its done marker; the finish step is submitted again without the dependency"
        )),
        "{err}"
    );
    assert!(err.contains("export: 12 tasks on Slurm"), "{err}");
    assert!(err.contains("0 run again, 0 given up"), "{err}");
    let local = root.path().join("local");
    ok(&["export", s(&take), "--out", s(&local)]);
    assert_same_files(&local, &out_dir);
}

#[test]
fn a_held_slurm_finish_job_fails_the_export_after_the_stuck_timeout() {
    if !slurm_running() {
        return;
    }
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), PatternKind::Group, &[0, 2], (8, 6), 10);
    let slurm = GatedSlurm::new(root.path());
    let out_dir = root.path().join("out");
    let logs = root.path().join("logs");
    let (mut child, stderr) = spawn_export(
        root.path(),
        &take,
        &out_dir,
        &slurm,
        &["--log-dir", s(&logs), "--stuck-timeout", "2"],
    );
    slurm.holding(Duration::from_secs(120), &mut child);
    // The array cannot end while task 0 holds: its finish job is held
    // before it can run. The executor named it when it submitted it.
    let said = std::fs::read_to_string(&stderr).unwrap();
    let finish = said
        .split("; finish job ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .unwrap_or_else(|| panic!("no finish job named: {said}"))
        .to_owned();
    let held = Command::new("scontrol")
        .args(["hold", &finish])
        .status()
        .unwrap();
    assert!(held.success(), "scontrol hold {finish}");
    slurm.release();
    let status = wait_bounded(&mut child, Duration::from_secs(60), &stderr);
    let err = std::fs::read_to_string(&stderr).unwrap();
    assert!(!status.success(), "{err}");
    let last = err.lines().last().unwrap();
    assert!(
        last.contains(&format!(
            "slurm job {finish} (the finish step) has been PENDING (JobHeldAdmin) for"
        )) && last.contains("past the bound of 2 s (--stuck-timeout)")
            && last.contains("scancel"),
        "{last}"
    );
    assert!(!out_dir.join("capture_meta.json").exists());
}
