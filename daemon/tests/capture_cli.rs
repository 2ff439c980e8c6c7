//! `lightstage capture` on the simulated dome: the JSON summary contract,
//! and a run killed mid-take.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use lightstage_schemas::TakeState;
use lightstage_take::TakeReader;

#[test]
fn a_capture_prints_the_summary_scripts_read() {
    let out_dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["capture", "--sim", "--pattern", "group10", "--seconds", "1"])
        .args(["--cameras", "0,5,7", "--out"])
        .arg(out_dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "take",
        "frames_planned",
        "frames_captured",
        "frames_missing",
        "frames_mismatched",
        "cameras",
        "fps_achieved",
        "bus_bytes_per_step",
        "late_frames",
    ] {
        assert!(summary.get(key).is_some(), "{key} missing from {summary}");
    }
    assert_eq!(summary["frames_planned"], 90);
    assert_eq!(summary["frames_captured"], 270);
    assert_eq!(summary["frames_missing"], 0);
    assert_eq!(summary["cameras"], 3);
    assert_eq!(summary["state"], "complete");
    let fps = summary["fps_achieved"].as_f64().unwrap();
    assert!((fps - 90.0).abs() < 0.5, "{fps}");
    let take = TakeReader::open(std::path::Path::new(summary["take"].as_str().unwrap())).unwrap();
    assert_eq!(take.manifest.state, TakeState::Complete);
    assert_eq!(take.manifest.cameras, vec![0, 5, 7]);

    // The captured take exports as a dataset, every frame present.
    let export = out_dir.path().join("export");
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .arg("export")
        .arg(summary["take"].as_str().unwrap())
        .arg("--out")
        .arg(&export)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for file in [
        "camera_calibration.json",
        "capture_meta.json",
        "lights/light_pattern_metadata.json",
        "lights/light_pattern_per_frame.json",
        "lights/fully_lit_neighbors.csv",
        "image/cam0.zip",
        "image/cam5.zip",
        "image/cam7.zip",
        "frame_splits_list.csv",
    ] {
        assert!(export.join(file).exists(), "{file}");
    }
    let per_frame: Vec<[u64; 2]> = serde_json::from_str(
        &std::fs::read_to_string(export.join("lights/light_pattern_per_frame.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(per_frame.len(), 90);
    let steps = take.steps().unwrap();
    for (pf, step) in per_frame.iter().zip(&steps) {
        assert_eq!(*pf, [step.frame, u64::from(step.pattern)]);
    }
    let missing = std::fs::read_to_string(export.join("missing_frames.csv")).unwrap();
    assert_eq!(missing.lines().count(), 1, "only the header: {missing}");
}

#[test]
fn software_trigger_runs_the_host_timed_fallback_and_says_so() {
    let out_dir = tempfile::tempdir().unwrap();
    let capture = |extra: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(["capture", "--sim", "--pattern", "group5", "--seconds", "1"])
            .args(["--cameras", "0,1", "--quiet", "--out"])
            .arg(out_dir.path())
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    for (extra, trigger, source) in [
        (&[][..], "hardware", "sync_clock_model"),
        (&["--software-trigger"][..], "software", "host_clock"),
    ] {
        let summary = capture(extra);
        assert_eq!(summary["trigger"], trigger, "{summary}");
        assert_eq!(summary["fps_source"], source, "{summary}");
        assert_eq!(summary["frames_captured"], 180, "{summary}");
        let fps = summary["fps_achieved"].as_f64().unwrap();
        assert!((fps - 90.0).abs() < 0.5, "{fps}");
        let take =
            TakeReader::open(std::path::Path::new(summary["take"].as_str().unwrap())).unwrap();
        let manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(take.dir.join("take.json")).unwrap())
                .unwrap();
        assert_eq!(manifest["trigger"], trigger);
        assert_eq!(manifest["outcome"]["fps_source"], source);
        assert_eq!(take.manifest.state, TakeState::Complete);
        // The capturing state names the path that ran.
        let running = take
            .events()
            .unwrap()
            .into_iter()
            .find_map(|e| match e.kind {
                lightstage_schemas::EventKind::State {
                    state: TakeState::Capturing,
                    reason,
                } => reason,
                _ => None,
            })
            .unwrap();
        let expected = if trigger == "software" {
            "software-timed frames running"
        } else {
            "triggers running"
        };
        assert_eq!(running, expected);
    }
}

#[test]
fn a_dome_on_sacn_captures_software_timed_on_the_simulator() {
    let dir = tempfile::tempdir().unwrap();
    let dome = dir.path().join("dmx.json");
    let lightstage = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
    };
    let dome_arg = dome.to_str().unwrap();
    lightstage(&[
        "dome",
        "sim",
        "--cameras",
        "4",
        "--led-output",
        "sacn://127.0.0.1",
        "--out",
        dome_arg,
    ]);
    let out_dir = dir.path().join("takes");
    let stdout = lightstage(&[
        "capture",
        "--sim",
        "--dome",
        dome_arg,
        "--render",
        "--pattern",
        "group5",
        "--seconds",
        "1",
        "--fps",
        "30",
        "--quiet",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let summary: serde_json::Value = serde_json::from_slice(&stdout).unwrap();
    assert_eq!(summary["state"], "complete", "{summary}");
    assert_eq!(summary["trigger"], "software", "{summary}");
    assert_eq!(summary["frames_captured"], 4 * 30, "{summary}");
    assert_eq!(summary["frames_missing"], 0, "{summary}");
    let take = TakeReader::open(std::path::Path::new(summary["take"].as_str().unwrap())).unwrap();
    let running = take
        .events()
        .unwrap()
        .into_iter()
        .find_map(|e| match e.kind {
            lightstage_schemas::EventKind::State {
                state: TakeState::Capturing,
                reason,
            } => reason,
            _ => None,
        });
    assert_eq!(
        running.as_deref(),
        Some("software-timed frames running: the calibration names no sync generator")
    );
    // Faster than the output's 44 Hz: refused before anything is armed.
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["capture", "--sim", "--dome", dome_arg, "--pattern", "olat"])
        .args(["--seconds", "1", "--fps", "90", "--out"])
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("max_refresh_hz is 44"), "{err}");
}

#[test]
fn bad_arguments_are_one_line_errors_naming_the_argument() {
    let out_dir = tempfile::tempdir().unwrap();
    for (args, needle) in [
        (vec!["--pattern", "group5", "--seconds", "-1"], "--seconds"),
        (
            vec!["--pattern", "group5", "--seconds", "1", "--cameras", "0,x"],
            "--cameras",
        ),
        (
            vec!["--pattern", "group5", "--seconds", "1", "--cameras", "999"],
            "999",
        ),
        (
            vec!["--pattern", "group5", "--seconds", "1", "--scale", "2"],
            "--scale",
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(["capture", "--sim", "--out"])
            .arg(out_dir.path())
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8(out.stderr).unwrap();
        let lines: Vec<&str> = err.lines().collect();
        assert_eq!(lines.len(), 1, "{args:?}: one line, got {err:?}");
        assert!(lines[0].contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn a_killed_capture_leaves_an_interrupted_take_whose_frames_read_back() {
    let out_dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["capture", "--sim", "--pattern", "group5", "--seconds", "30"])
        .args(["--cameras", "0,1,2,3", "--out"])
        .arg(out_dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut take_dir = None;
    let stderr = BufReader::new(child.stderr.take().unwrap());
    for line in stderr.lines() {
        let line = line.unwrap();
        if let Some(path) = line.strip_prefix("take ") {
            take_dir = Some(std::path::PathBuf::from(path));
        }
        if let Some(json) = line.strip_prefix("progress ") {
            let p: serde_json::Value = serde_json::from_str(json).unwrap();
            if p["frames_triggered"].as_u64().unwrap() >= 180 {
                break;
            }
        }
    }
    // SIGKILL: no destructor, no final manifest.
    child.kill().unwrap();
    child.wait().unwrap();
    let take_dir = take_dir.expect("the capture named its take");
    let killed = TakeReader::open(&take_dir).unwrap();
    assert_eq!(killed.manifest.state, TakeState::Capturing);

    // The next start of the daemon on this directory marks it interrupted.
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args([
            "capture",
            "--sim",
            "--pattern",
            "group10",
            "--seconds",
            "0.2",
        ])
        .args(["--cameras", "0", "--out"])
        .arg(out_dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let take = TakeReader::open(&take_dir).unwrap();
    assert_eq!(take.manifest.state, TakeState::Interrupted);
    let steps = take.steps().unwrap();
    assert!(steps.len() >= 90, "{} steps journaled", steps.len());
    // Every frame its journal calls ok reads back as that trigger's frame.
    let mut buf = vec![0u8; 42 * 64];
    for cam in [0u32, 1, 2, 3] {
        let file = take.camera(cam).unwrap();
        for r in &steps {
            assert_eq!(r.cameras[&cam], lightstage_schemas::CameraFrameStatus::Ok);
            file.read_frame(r.frame, &mut buf).unwrap();
            assert_eq!(
                lightstage_simulator::u3v_camera::decode_test_image_index(&buf),
                Some(r.frame)
            );
        }
    }
}
