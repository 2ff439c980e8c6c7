//! Faults as they happen in the field, against `lightstage capture --sim`
//! as a process: another process fills the disk, a signal ends the run.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use lightstage_schemas::{CameraFrameStatus, EventKind, TakeState};
use lightstage_simulator::u3v_camera::decode_test_image_index;
use lightstage_take::{FrameSlot, TakeReader};

/// A tmpfs of `mib` MiB mounted over a temporary directory, unmounted on drop.
struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    fn mount(mib: u64) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
            .arg(dir.path())
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "mounting a tmpfs needs root (CI runs as root)");
        Self { dir }
    }
    fn path(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}

/// Waits for `child` to exit; kills it and fails after `limit` (a hang).
fn wait_or_kill(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the capture was still running {limit:?} later: it hangs");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The one take directory under `root`, once its journal has `lines` steps.
fn take_with_steps(root: &Path, lines: usize, child: &mut Child) -> PathBuf {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let take = std::fs::read_dir(root)
            .ok()
            .and_then(|mut d| d.next())
            .and_then(|e| e.ok())
            .map(|e| e.path());
        if let Some(take) = take {
            let text = std::fs::read(take.join("steps.jsonl")).unwrap_or_default();
            if text.iter().filter(|b| **b == b'\n').count() >= lines {
                return take;
            }
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the capture ended before it journaled {lines} steps"
        );
        assert!(Instant::now() < deadline, "no take journaled {lines} steps");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Every step's `ok` frame is on disk and is the image of its own trigger.
fn check_frames_readable(take: &TakeReader) -> usize {
    let steps = take.steps().unwrap();
    let mut ok = 0;
    for cam in &take.manifest.cameras {
        let file = take.camera(*cam).unwrap();
        let mut buf = vec![0u8; file.frame_bytes() as usize];
        for r in &steps {
            if r.cameras[cam] != CameraFrameStatus::Ok {
                continue;
            }
            let index = file.index(r.frame).unwrap();
            assert_eq!(index.slot, FrameSlot::Ok, "camera {cam} frame {}", r.frame);
            file.read_frame(r.frame, &mut buf).unwrap();
            assert_eq!(decode_test_image_index(&buf), Some(r.frame));
            ok += 1;
        }
    }
    ok
}

/// The JSON summary an ended capture printed on stdout.
fn printed_summary(capture: &mut Child) -> serde_json::Value {
    let mut stdout = String::new();
    capture
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("the summary is printed ({e}): {stdout}"))
}

fn event_t_ns(take: &TakeReader, pick: impl Fn(&EventKind) -> bool) -> Option<u64> {
    take.events()
        .unwrap()
        .iter()
        .find(|e| pick(&e.kind))
        .map(|e| e.t_ns)
}

#[test]
fn a_disk_filled_by_another_process_fails_the_take_at_once() {
    // 720 frames x 140 cameras at the CI scale is 274 MB: the take fits
    // its 360 MiB disk when planned, until another process fills it.
    let disk = Tmpfs::mount(360);
    let takes = disk.path().join("takes");
    let mut capture = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["capture", "--sim", "--pattern", "group5", "--seconds", "8"])
        .arg("--out")
        .arg(&takes)
        .arg("--quiet")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let take_dir = take_with_steps(&takes, 180, &mut capture);
    // dd writes until the disk is full and exits on ENOSPC.
    let dd = Command::new("dd")
        .args(["if=/dev/zero", "bs=1M"])
        .arg(format!("of={}", disk.path().join("filler").display()))
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(!dd.success(), "dd fills the disk and fails on ENOSPC");
    let status = wait_or_kill(&mut capture, Duration::from_secs(20));
    assert!(!status.success(), "a failed take exits non-zero");
    let summary = printed_summary(&mut capture);
    assert_eq!(summary["state"], "failed", "{summary}");
    let reason = summary["reason"].as_str().unwrap();
    assert!(reason.starts_with("disk"), "{reason}");
    let planned = summary["frames_planned"].as_u64().unwrap();
    let cameras = summary["cameras"].as_u64().unwrap();
    assert_eq!((planned, cameras), (720, 140));
    let triggered = summary["frames_triggered"].as_u64().unwrap();
    assert!((180..planned).contains(&triggered), "{summary}");
    for counter in ["frames_captured", "frames_missing", "frames_mismatched"] {
        let n = summary[counter].as_u64().unwrap();
        assert!(
            n <= triggered * cameras,
            "{counter} {n} > {triggered} x {cameras}"
        );
    }

    let take = TakeReader::open(&take_dir).unwrap();
    assert_eq!(take.manifest.state, TakeState::Failed);
    assert!(take.manifest.reason.as_deref().unwrap().starts_with("disk"));
    // Within 2 s of the first failed write the take has its final state.
    let fault = event_t_ns(
        &take,
        |k| matches!(k, EventKind::Fault { device, .. } if device == "disk"),
    )
    .expect("a disk fault event");
    let failed = event_t_ns(
        &take,
        |k| matches!(k, EventKind::State { state, .. } if *state == TakeState::Failed),
    )
    .expect("a failed state event");
    assert!(
        failed.saturating_sub(fault) < 2_000_000_000,
        "failed {} ms after the disk fault",
        (failed - fault) / 1_000_000
    );
    // Every frame the journal says was written reads back as itself, and
    // the journal covers the frames from before the disk filled.
    let steps = take.steps().unwrap();
    assert!(steps.len() as u64 >= 180, "{} steps", steps.len());
    let ok = check_frames_readable(&take);
    assert_eq!(ok as u64, summary["frames_captured"].as_u64().unwrap());
    // The counters are the journal's: they add up to its steps' frames.
    let counted: u64 = ["frames_captured", "frames_missing", "frames_mismatched"]
        .iter()
        .map(|c| summary[c].as_u64().unwrap())
        .sum();
    assert_eq!(counted, steps.len() as u64 * cameras, "{summary}");
    let missing: u64 = steps
        .iter()
        .map(|s| {
            s.cameras
                .values()
                .filter(|c| **c == CameraFrameStatus::Missing)
                .count() as u64
        })
        .sum();
    assert_eq!(missing, summary["frames_missing"].as_u64().unwrap());
}

#[test]
fn sigterm_aborts_the_take_with_its_lights_off_and_prints_the_summary() {
    let out = tempfile::tempdir().unwrap();
    let mut capture = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["capture", "--sim", "--pattern", "group5", "--seconds", "20"])
        .args(["--cameras", "0,1,2", "--quiet", "--out"])
        .arg(out.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let take_dir = take_with_steps(out.path(), 45, &mut capture);
    let killed = Command::new("kill")
        .args(["-TERM", &capture.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = wait_or_kill(&mut capture, Duration::from_secs(20));
    assert!(!status.success());
    let summary = printed_summary(&mut capture);
    assert_eq!(summary["state"], "aborted", "{summary}");
    assert_eq!(summary["reason"], "aborted by SIGTERM");
    let triggered = summary["frames_triggered"].as_u64().unwrap();
    assert!((45..1800).contains(&triggered), "{triggered}");
    let take = TakeReader::open(&take_dir).unwrap();
    assert_eq!(take.manifest.state, TakeState::Aborted);
    assert!(take.events().unwrap().iter().any(|e| matches!(
        e.kind,
        EventKind::LightsOff {
            confirmed: true,
            ..
        }
    )));
    assert_eq!(take.steps().unwrap().len() as u64, triggered);
    assert_eq!(check_frames_readable(&take) as u64, triggered * 3);
}

/// A pids cgroup of its own (v1 or v2), removed on drop.
struct PidsCgroup {
    dir: PathBuf,
}

impl PidsCgroup {
    fn new(max: u32) -> Option<Self> {
        let name = format!("lightstage-test-{}", std::process::id());
        for root in [
            "/sys/fs/cgroup/pids",
            "/sys/fs/cgroup/unified",
            "/sys/fs/cgroup",
        ] {
            let dir = Path::new(root).join(&name);
            if std::fs::create_dir(&dir).is_ok() {
                if std::fs::write(dir.join("pids.max"), max.to_string()).is_ok() {
                    return Some(Self { dir });
                }
                let _ = std::fs::remove_dir(&dir);
            }
        }
        None
    }
}

impl Drop for PidsCgroup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir(&self.dir);
    }
}

#[test]
fn a_thread_the_host_cannot_start_fails_the_take_cleanly() {
    // 100 tasks: the simulated dome and the pipeline start, then the
    // camera threads of 140 cameras hit the limit, as under a cgroup or
    // ulimit on a busy capture host.
    let Some(cgroup) = PidsCgroup::new(100) else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI needs a pids cgroup (root, /sys/fs/cgroup)"
        );
        eprintln!("skipped: no pids cgroup can be made here");
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let procs = cgroup.dir.join("cgroup.procs");
    let script = format!(
        "echo $$ > {} && exec \"$0\" capture --sim --pattern group5 --seconds 2 --quiet --out \"$1\"",
        procs.display()
    );
    let run = Command::new("sh")
        .args(["-c", &script, env!("CARGO_BIN_EXE_lightstage")])
        .arg(out.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(
        run.status.code(),
        Some(1),
        "a clean failure, not a panic: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout)
        .unwrap_or_else(|e| panic!("the summary is printed ({e}): {stderr}"));
    assert_eq!(summary["state"], "failed", "{summary}");
    let reason = summary["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("host: cannot start a thread"),
        "{reason}"
    );
    assert_eq!(summary["frames_triggered"], 0);
    let take = TakeReader::open(Path::new(summary["take"].as_str().unwrap())).unwrap();
    assert_eq!(take.manifest.state, TakeState::Failed);
}
