//! `lightstage capture --sim --sim-fault SPEC`: each fault of the grammar
//! in `docs/simulator.md`, rehearsed from the command line, and the take it
//! leaves: its state, its counts, which frames are missing, lights off.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::{Command, Output};

use lightstage_schemas::{CameraFrameStatus, EventKind, StepRecord, TakeState};
use lightstage_simulator::faults::{camera_drops, camera_ignores};
use lightstage_take::TakeReader;

/// A 2 s Group-5 take of cameras 0, 1, 2 at 90 fps (180 frames).
const FRAMES: u64 = 180;

struct Run {
    out: Output,
    summary: serde_json::Value,
    _dir: tempfile::TempDir,
}

impl Run {
    fn take(&self) -> TakeReader {
        TakeReader::open(Path::new(self.summary["take"].as_str().unwrap())).unwrap()
    }
    fn stderr(&self) -> String {
        String::from_utf8_lossy(&self.out.stderr).into_owned()
    }
}

fn capture(seconds: &str, faults: &[&str]) -> Run {
    capture_with(&[], seconds, faults)
}

/// The simulated GigE cameras bind 127.0.1.N:3956: one such take at a time.
static ONE_GIGE_DOME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// [`capture`] with the cameras reached over GigE Vision on loopback.
fn capture_gige(seconds: &str, faults: &[&str]) -> Run {
    let _one = ONE_GIGE_DOME.lock().unwrap_or_else(|p| p.into_inner());
    capture_with(&["--gige"], seconds, faults)
}

fn capture_with(extra: &[&str], seconds: &str, faults: &[&str]) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightstage"));
    cmd.args([
        "capture",
        "--sim",
        "--pattern",
        "group5",
        "--seconds",
        seconds,
    ])
    .args(["--cameras", "0,1,2", "--quiet", "--out"])
    .arg(dir.path())
    .args(extra);
    for f in faults {
        cmd.args(["--sim-fault", f]);
    }
    let out = cmd.output().unwrap();
    let summary = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    Run {
        out,
        summary,
        _dir: dir,
    }
}

/// Frames journaled with `status` for `camera`.
fn frames_with(steps: &[StepRecord], camera: u32, status: CameraFrameStatus) -> BTreeSet<u64> {
    steps
        .iter()
        .filter(|s| s.cameras[&camera] == status)
        .map(|s| s.frame)
        .collect()
}

fn lights_off_confirmed(take: &TakeReader) -> bool {
    take.events().unwrap().iter().any(|e| {
        matches!(
            e.kind,
            EventKind::LightsOff {
                confirmed: true,
                ..
            }
        )
    })
}

/// Each triggered camera-frame is captured, missing or mismatched in the
/// summary, however the take ended (3 cameras).
fn assert_counted(run: &Run) {
    let n = |k: &str| {
        run.summary[k]
            .as_u64()
            .unwrap_or_else(|| panic!("{k}: {}", run.summary))
    };
    assert_eq!(
        n("frames_captured") + n("frames_missing") + n("frames_mismatched"),
        n("frames_triggered") * 3,
        "{}",
        run.summary
    );
}

fn assert_complete(run: &Run) {
    assert_counted(run);
    assert!(run.out.status.success(), "{}", run.stderr());
    assert_eq!(run.summary["state"], "complete", "{}", run.summary);
    assert_eq!(run.take().manifest.state, TakeState::Complete);
}

/// A failed take: its reason, and its lights went dark.
fn assert_failed(run: &Run, reason_starts: &str) -> TakeReader {
    assert!(!run.out.status.success());
    assert_eq!(run.summary["state"], "failed", "{}", run.summary);
    assert_counted(run);
    let reason = run.summary["reason"].as_str().unwrap();
    assert!(reason.starts_with(reason_starts), "{reason}");
    let take = run.take();
    assert_eq!(take.manifest.state, TakeState::Failed);
    assert!(lights_off_confirmed(&take), "no confirmed lights_off event");
    take
}

#[test]
fn a_slow_sync_clock_reads_as_the_rate_it_really_fires_at() {
    // 500 ppm slow: 90 x (1 - 500e-6) = 89.955 frames per host second,
    // while the generator's own timestamps say 90.
    let run = capture("4", &["sync-rate-ppm=-500"]);
    assert_complete(&run);
    assert_eq!(run.summary["fps_source"], "sync_clock_model");
    let fps = run.summary["fps_achieved"].as_f64().unwrap();
    assert!((fps - 89.955).abs() <= 0.01, "{fps}");
    let outcome = run.take().manifest.outcome.unwrap();
    assert_eq!(outcome.fps_achieved, fps);
}

/// The `clock_skew` fault events of a take.
fn skew_faults(take: &TakeReader) -> usize {
    take.events()
        .unwrap()
        .iter()
        .filter(|e| matches!(&e.kind, EventKind::Fault { code, .. } if code == "clock_skew"))
        .count()
}

#[test]
fn the_rate_is_measured_across_the_whole_range_and_a_wild_clock_is_a_fault() {
    // 90 x (1 + ppm / 1e6) frames per host second, over all the fault's
    // range: beyond 1000 ppm the clock model refuses the skew, which the
    // take records as a fault, and the rate is measured all the same.
    std::thread::scope(|scope| {
        let runs: Vec<_> = [-10_000i64, -2_000, 2_000, 10_000]
            .into_iter()
            .map(|ppm| scope.spawn(move || (ppm, capture("4", &[&format!("sync-rate-ppm={ppm}")]))))
            .collect();
        for run in runs {
            let (ppm, run) = run.join().unwrap();
            assert_complete(&run);
            assert_eq!(
                run.summary["fps_source"], "sync_clock_model",
                "{ppm}: {}",
                run.summary
            );
            let fps = run.summary["fps_achieved"].as_f64().unwrap();
            let want = 90.0 * (1.0 + ppm as f64 * 1e-6);
            assert!((fps - want).abs() <= 0.01, "{ppm} ppm: {fps}, want {want}");
            let take = run.take();
            assert_eq!(skew_faults(&take), 1, "{ppm} ppm: one clock_skew fault");
            let outcome = take.manifest.outcome.unwrap();
            assert_eq!(outcome.fps_achieved, fps);
            assert_eq!(
                run.summary["clock_sample_errors"],
                outcome.clock_sample_errors
            );
        }
    });
    // Within the limit there is no fault.
    let run = capture("2", &["sync-rate-ppm=500"]);
    assert_complete(&run);
    assert_eq!(skew_faults(&run.take()), 0);
}

#[test]
fn bus_bytes_per_step_is_what_the_buses_were_sent_over_the_steps_that_fired() {
    let full = capture("2", &[]);
    assert_complete(&full);
    let per_step = full.summary["bus_bytes_per_step"].as_f64().unwrap();
    assert!(per_step > 0.0, "{}", full.summary);
    // Persisted with the take, so a status read from disk says the same.
    let outcome = full.take().manifest.outcome.unwrap();
    assert_eq!(outcome.bus_bytes_per_step, per_step);
    // A take that ends early divides by the steps that fired, not the
    // planned ones: a bus unplugged at 0.5 s.
    let early = capture("2", &["led-bus-unplug=2@0.5"]);
    let triggered = early.summary["frames_triggered"].as_u64().unwrap();
    assert!(triggered < FRAMES, "{}", early.summary);
    let early_per_step = early.summary["bus_bytes_per_step"].as_f64().unwrap();
    assert!(
        early_per_step > per_step * 0.5,
        "{early_per_step} bytes a step over {triggered} steps, against {per_step} for a whole take"
    );
    assert_eq!(
        early.take().manifest.outcome.unwrap().bus_bytes_per_step,
        early_per_step
    );
}

#[test]
fn every_step_says_where_its_time_came_from() {
    use lightstage_schemas::TimeSource;
    let run = capture("1", &[]);
    assert_complete(&run);
    let steps = run.take().steps().unwrap();
    assert!(!steps.is_empty());
    for s in &steps {
        assert_eq!(s.t_source, Some(TimeSource::SyncDevice), "{s:?}");
    }
}

#[test]
fn a_dropping_camera_misses_exactly_the_frames_it_dropped() {
    let run = capture("2", &["camera-drop=1:0.25"]);
    assert_complete(&run);
    let steps = run.take().steps().unwrap();
    assert_eq!(steps.len() as u64, FRAMES);
    let dropped: BTreeSet<u64> = (0..FRAMES).filter(|f| camera_drops(1, *f, 0.25)).collect();
    assert!((25..70).contains(&dropped.len()), "{}", dropped.len());
    assert_eq!(frames_with(&steps, 1, CameraFrameStatus::Missing), dropped);
    for cam in [0, 2] {
        assert!(frames_with(&steps, cam, CameraFrameStatus::Missing).is_empty());
    }
    assert_eq!(run.summary["frames_missing"], dropped.len() as u64);
    assert_eq!(run.summary["frames_mismatched"], 0);
}

#[test]
fn a_dropping_gige_camera_misses_exactly_the_frames_it_dropped() {
    let run = capture_gige("2", &["camera-drop=1:0.25"]);
    assert_complete(&run);
    let steps = run.take().steps().unwrap();
    let dropped: BTreeSet<u64> = (0..FRAMES).filter(|f| camera_drops(1, *f, 0.25)).collect();
    assert_eq!(frames_with(&steps, 1, CameraFrameStatus::Missing), dropped);
    for cam in [0, 2] {
        assert!(frames_with(&steps, cam, CameraFrameStatus::Missing).is_empty());
    }
    assert_eq!(run.summary["frames_mismatched"], 0);
}

#[test]
fn a_gige_camera_that_ignores_triggers_misses_them() {
    let run = capture_gige("2", &["camera-ignore-trigger=2:0.1"]);
    assert_complete(&run);
    let steps = run.take().steps().unwrap();
    let ignored: BTreeSet<u64> = (0..FRAMES).filter(|f| camera_ignores(2, *f, 0.1)).collect();
    assert!(!ignored.is_empty());
    let not_ok: BTreeSet<u64> = steps
        .iter()
        .filter(|s| s.cameras[&2] != CameraFrameStatus::Ok)
        .map(|s| s.frame)
        .collect();
    assert!(
        ignored.is_subset(&not_ok),
        "{ignored:?} not all in {not_ok:?}"
    );
    for cam in [0, 1] {
        assert!(frames_with(&steps, cam, CameraFrameStatus::Missing).is_empty());
    }
}

#[test]
fn a_silent_gige_camera_refuses_the_take_before_anything_is_written() {
    let run = capture_gige("2", &["camera-silent=1"]);
    assert!(!run.out.status.success());
    let err = run.stderr();
    assert!(err.contains("camera 1"), "{err}");
    assert!(run.summary.is_null(), "no take was run");
    let takes = std::fs::read_dir(run._dir.path()).unwrap().count();
    assert_eq!(takes, 0, "nothing is written");
}

#[test]
fn a_gige_camera_that_goes_silent_mid_take_misses_every_frame_after() {
    let run = capture_gige("2", &["camera-silent=1@1"]);
    assert_counted(&run);
    let steps = run.take().steps().unwrap();
    let missing = frames_with(&steps, 1, CameraFrameStatus::Missing);
    assert!(!missing.is_empty(), "{}", run.summary);
    let first = *missing.first().unwrap();
    assert!(
        (80..=110).contains(&first),
        "silent from about 1 s: {first}"
    );
    assert!(
        frames_with(&steps, 1, CameraFrameStatus::Ok)
            .iter()
            .all(|f| *f < first)
    );
}

#[test]
fn a_camera_that_ignores_triggers_misses_them_and_shifts_nothing() {
    let run = capture("2", &["camera-ignore-trigger=2:0.1"]);
    assert_complete(&run);
    let steps = run.take().steps().unwrap();
    let ignored: BTreeSet<u64> = (0..FRAMES).filter(|f| camera_ignores(2, *f, 0.1)).collect();
    assert!(!ignored.is_empty());
    assert_eq!(frames_with(&steps, 2, CameraFrameStatus::Missing), ignored);
    assert_eq!(run.summary["frames_mismatched"], 0);
    assert_eq!(run.summary["frames_missing"], ignored.len() as u64);
}

#[test]
fn a_camera_silent_from_the_start_refuses_the_take_before_anything_is_written() {
    let run = capture("2", &["camera-silent=1"]);
    assert!(!run.out.status.success());
    let err = run.stderr();
    assert!(
        err.contains("camera 1") && err.contains("not answering"),
        "{err}"
    );
    assert!(run.summary.is_null(), "no take was run");
    let takes = std::fs::read_dir(run._dir.path()).unwrap().count();
    assert_eq!(takes, 0, "nothing is written");
}

#[test]
fn a_camera_that_goes_silent_mid_take_misses_every_frame_after() {
    let run = capture("2", &["camera-silent=1@1"]);
    assert_complete(&run);
    let steps = run.take().steps().unwrap();
    let missing = frames_with(&steps, 1, CameraFrameStatus::Missing);
    let first = *missing.first().expect("camera 1 misses frames");
    // From about 1 s (90 frames) on, every frame; none before.
    assert!((50..=130).contains(&first), "silent from frame {first}");
    assert_eq!(missing, (first..FRAMES).collect::<BTreeSet<u64>>());
    for cam in [0, 2] {
        assert!(frames_with(&steps, cam, CameraFrameStatus::Missing).is_empty());
    }
}

/// A camera whose link cannot keep up is still sending its backlog when
/// the triggers end. The host waits for it (30 s), then journals what never
/// came as missing: every triggered camera-frame is counted once, in the
/// summary and the journal (issue 27; before, the unjournaled steps were in
/// no counter).
#[test]
fn a_slow_linked_cameras_backlog_is_journaled_missing_when_the_wait_ends() {
    let run = capture("1", &["camera-slow-link=1:2"]);
    assert_counted(&run);
    let take = run.take();
    let steps = take.steps().unwrap();
    let triggered = run.summary["frames_triggered"].as_u64().unwrap();
    assert_eq!(triggered, 90, "{}", run.summary);
    assert_eq!(
        steps.len() as u64,
        triggered,
        "every triggered step is journaled"
    );
    let missing = frames_with(&steps, 1, CameraFrameStatus::Missing);
    let ok = frames_with(&steps, 1, CameraFrameStatus::Ok);
    // Two frames a second for the take and the wait: a few dozen came, the
    // rest did not, and what came is the start of the take.
    assert!(
        !ok.is_empty() && !missing.is_empty(),
        "ok {ok:?}, missing {missing:?}"
    );
    assert!(
        ok.iter().max() < missing.iter().min(),
        "ok {ok:?}, missing {missing:?}"
    );
    assert!(missing.contains(&89), "{missing:?}");
    for cam in [0, 2] {
        assert!(frames_with(&steps, cam, CameraFrameStatus::Missing).is_empty());
    }
    assert_eq!(
        run.summary["frames_missing"].as_u64().unwrap(),
        missing.len() as u64,
        "{}",
        run.summary
    );
}

#[test]
fn an_unplugged_led_bus_fails_the_take_with_the_lights_off() {
    let run = capture("2", &["led-bus-unplug=3@1"]);
    let take = assert_failed(&run, "led");
    // The bus named once (it read `led: bus 3: bus 3: ...`; issue 27).
    let reason = run.summary["reason"].as_str().unwrap();
    assert_eq!(reason.matches("bus 3").count(), 1, "{reason}");
    let triggered = run.summary["frames_triggered"].as_u64().unwrap();
    assert!((50..=130).contains(&triggered), "{triggered}");
    // Every triggered frame is journaled, and none after.
    assert_eq!(take.steps().unwrap().len() as u64, triggered);
}

#[test]
fn led_reply_crc_errors_are_retried_or_refuse_the_bus() {
    let run = capture("2", &["led-crc-rate=2:0.02"]);
    assert_complete(&run);
    assert_eq!(run.summary["frames_missing"], 0);
    let run = capture("2", &["led-crc-rate=2:1"]);
    assert!(!run.out.status.success());
    let err = run.stderr();
    assert!(err.contains("led bus 2") && err.contains("CRC"), "{err}");
}

#[test]
fn a_stalled_sync_generator_fails_the_take() {
    let run = capture("2", &["sync-stall@1"]);
    let take = assert_failed(&run, "sync");
    assert!(run.summary["reason"].as_str().unwrap().contains("stalled"));
    let triggered = run.summary["frames_triggered"].as_u64().unwrap();
    assert!((50..=130).contains(&triggered), "{triggered}");
    assert_eq!(take.steps().unwrap().len() as u64, triggered);
}

#[test]
fn a_skipped_pulse_fails_the_take_at_that_frame() {
    let run = capture("2", &["pulse-skip=45"]);
    let take = assert_failed(&run, "sync");
    assert!(run.summary["reason"].as_str().unwrap().contains("45..45"));
    let steps = take.steps().unwrap();
    for cam in [0, 1, 2] {
        let missing = frames_with(&steps, cam, CameraFrameStatus::Missing);
        assert_eq!(missing, BTreeSet::from([45]), "camera {cam}");
        let ok = frames_with(&steps, cam, CameraFrameStatus::Ok);
        assert!((0..45).all(|f| ok.contains(&f)), "camera {cam}");
    }
}

#[test]
fn bad_fault_specs_are_one_line_errors() {
    for (spec, needle) in [
        ("camera-drop=1:2", "0..=1"),
        ("sync-stall@1e20", "0..=86400"),
        ("camera-silent=999", "camera 999 is not in the dome"),
        ("led-bus-unplug=77@1", "LED bus 77"),
    ] {
        let run = capture("1", &[spec]);
        assert!(!run.out.status.success(), "{spec}");
        let err = run.stderr();
        assert!(err.contains(needle), "{spec}: {err}");
    }
}

/// `lightstage sim serve --gige` with `faults`, killed when dropped; the
/// device lines it printed up to `ready`.
struct SimServe(std::process::Child, Vec<String>);

impl Drop for SimServe {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn sim_serve_gige(faults: &[&str]) -> SimServe {
    use std::io::BufRead;
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightstage"));
    cmd.args(["sim", "serve", "--gige", "--seconds", "120"]);
    for f in faults {
        cmd.args(["--sim-fault", f]);
    }
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut serve = SimServe(child, Vec::new());
    for line in std::io::BufReader::new(stdout).lines() {
        let line = line.unwrap();
        if line == "ready" {
            return serve;
        }
        serve.1.push(line);
    }
    panic!("sim serve ended before ready: {:?}", serve.1);
}

fn grab(uri: &str, out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["camera", "grab", uri, "--frames", "2", "--out"])
        .arg(out)
        .args(["--width", "16", "--height", "8", "--pixel-format", "Mono8"])
        .output()
        .unwrap()
}

#[test]
fn sim_serve_gige_gives_its_cameras_their_faults_as_a_client_sees_them() {
    let _one = ONE_GIGE_DOME.lock().unwrap_or_else(|p| p.into_inner());
    let serve = sim_serve_gige(&["camera-silent=1"]);
    let uri = |id: u32| {
        serve
            .1
            .iter()
            .find_map(|l| {
                let f: Vec<&str> = l.split_whitespace().collect();
                (f.len() >= 3 && f[0] == "camera" && f[1] == id.to_string())
                    .then(|| f[2].to_owned())
            })
            .unwrap_or_else(|| panic!("camera {id} in {:?}", serve.1))
    };
    let dir = tempfile::tempdir().unwrap();
    let healthy = grab(&uri(0), dir.path());
    assert!(
        healthy.status.success(),
        "{}",
        String::from_utf8_lossy(&healthy.stderr)
    );
    let silent = grab(&uri(1), dir.path());
    assert!(!silent.status.success(), "a silent camera answered");
    let err = String::from_utf8_lossy(&silent.stderr);
    assert!(
        err.contains("gige://127.0.1.2") && err.contains("no ack"),
        "{err}"
    );
}
