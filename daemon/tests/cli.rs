//! The CLI contract that session scripts depend on.

use std::path::Path;
use std::process::{Command, Output};

fn lightstage(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// Runs a command that must fail, and returns its one-line message.
fn refused(args: &[&str]) -> String {
    let out = lightstage(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = String::from_utf8(out.stderr).unwrap();
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one line, got {err:?}");
    lines[0].to_owned()
}

fn json_lines(out: &Output) -> Vec<serde_json::Value> {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone())
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).expect("each line is JSON"))
        .collect()
}

#[test]
fn dome_sim_writes_the_default_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dome.json");
    let out = lightstage(&["dome", "sim", "--out", path.to_str().unwrap()]);
    assert!(out.status.success());
    let dome: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(dome["lights"].as_array().unwrap().len(), 460);
    assert_eq!(dome["cameras"].as_array().unwrap().len(), 140);
    assert_eq!(dome["radius_mm"], 1100.0);
    assert_eq!(dome["lights"][3]["id"], 3);
    assert_eq!(
        dome["lights"][3]["position_mm"].as_array().unwrap().len(),
        3
    );

    let small = dir.path().join("small.json");
    let out = lightstage(&[
        "dome",
        "sim",
        "--lights",
        "40",
        "--cameras",
        "3",
        "--out",
        small.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let dome: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&small).unwrap()).unwrap();
    assert_eq!(dome["lights"].as_array().unwrap().len(), 40);
    assert_eq!(dome["cameras"].as_array().unwrap().len(), 3);

    // The written file plans like `--dome sim`.
    let from_file = lightstage(&[
        "plan",
        "--dome",
        path.to_str().unwrap(),
        "--pattern",
        "group5",
        "--frames",
        "50",
    ]);
    let from_sim = lightstage(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "group5",
        "--frames",
        "50",
    ]);
    assert_eq!(from_file.stdout, from_sim.stdout);
}

#[test]
fn jsonl_prints_one_step_per_line_with_the_contract_fields() {
    let out = lightstage(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "group10",
        "--frames",
        "30",
        "--format",
        "jsonl",
    ]);
    let steps = json_lines(&out);
    assert_eq!(steps.len(), 30);
    for (i, s) in steps.iter().enumerate() {
        let obj = s.as_object().unwrap();
        let keys: Vec<&str> = obj.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            ["frame", "kind", "levels", "lights", "pattern", "t_ns"]
        );
        assert_eq!(s["frame"], i as u64);
        assert_eq!(s["t_ns"], (i as u64 * 1_000_000_000) / 90);
        let fully = i % 3 == 0;
        assert_eq!(s["kind"], if fully { "fully_lit" } else { "pattern" });
        assert_eq!(s["pattern"] == 0, fully);
        let n = s["lights"].as_array().unwrap().len();
        assert_eq!(n, if fully { 460 } else { 10 });
        assert_eq!(s["levels"].as_array().unwrap().len(), n);
    }
}

#[test]
fn summary_holds_the_contract_fields() {
    let out = lightstage(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "group5",
        "--seconds",
        "10",
        "--format",
        "summary",
    ]);
    let s = &json_lines(&out)[0];
    for key in [
        "frames",
        "fps",
        "cycle_frames",
        "rank",
        "light_use_min",
        "light_use_max",
        "mean_consecutive_angle_deg",
        "mean_random_pair_angle_deg",
        "consecutive_spread_ratio",
        "flash_hz",
        "peak_power_w",
        "mean_power_w",
    ] {
        assert!(s.get(key).is_some(), "summary lacks {key}");
    }
    assert_eq!(s["frames"], 900);
    assert_eq!(s["cycle_frames"], 138);
    assert_eq!(s["rank"], 92);
    assert_eq!(s["flash_hz"], 30.0);
    // Furthest-group sampling spreads consecutive frames (docs/patterns.md).
    let ratio = s["consecutive_spread_ratio"].as_f64().unwrap();
    assert!(ratio >= 1.35, "spread ratio {ratio}");
    // The CLI acknowledges the 30 Hz flashes by default, with a warning.
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("warning: fully-lit frames flash at 30 Hz")
    );
}

#[test]
fn a_day_at_1000_fps_is_planned_in_bounded_work_through_the_cli() {
    let out = lightstage(&[
        "plan",
        "--dome",
        "sim",
        "--seconds",
        "86400",
        "--fps",
        "1000",
        "--pattern",
        "group5",
        "--format",
        "summary",
    ]);
    let s = &json_lines(&out)[0];
    assert_eq!(s["frames"], 86_400_000);
    assert_eq!(s["limits_checked"], "bound");
    // The statistics walked a bounded prefix, not the day.
    assert_eq!(
        s["statistics_frames"],
        lightstage_patterns::STATISTICS_FRAMES
    );
    let limits = lightstage_schemas::DomeLimits::default();
    for (bound, limit) in [
        ("bound_peak_power_w", limits.max_frame_power_w),
        ("bound_rolling_power_w", limits.max_rolling_power_w),
        ("bound_led_duty", limits.max_led_duty),
    ] {
        let b = s[bound].as_f64().unwrap();
        assert!(b > 0.0 && b <= limit, "{bound} {b} vs {limit}");
    }
}

#[test]
fn olat_and_group_ranks_through_the_cli() {
    for (pattern, extra, rank) in [
        ("olat", None, 460),
        ("group10", None, 46),
        ("group5", Some("7"), 66),
    ] {
        let mut args = vec![
            "plan",
            "--dome",
            "sim",
            "--pattern",
            pattern,
            "--frames",
            "2100",
        ];
        if let Some(k) = extra {
            args.extend(["--group-size", k]);
        }
        let s = &json_lines(&lightstage(&args))[0];
        assert_eq!(s["rank"], rank, "{pattern} {extra:?}");
    }
}

#[test]
fn preview_writes_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let png_path = dir.path().join("preview.png");
    let out = lightstage(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "group5",
        "--frames",
        "60",
        "--preview",
        png_path.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&png_path).unwrap(),
    ));
    let reader = decoder.read_info().unwrap();
    let info = reader.info();
    assert!(
        info.width > 1000 && info.height > 500,
        "{}x{}",
        info.width,
        info.height
    );
}

#[test]
fn an_unknown_pattern_is_refused_with_the_allowed_values() {
    let msg = refused(&["plan", "--dome", "sim", "--pattern", "stripes"]);
    assert!(
        msg.contains("--pattern") && msg.contains("olat, random5, group5, group10"),
        "{msg}"
    );
}

#[test]
fn group_size_zero_or_over_the_light_count_is_refused() {
    let msg = refused(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "group5",
        "--group-size",
        "0",
    ]);
    assert!(
        msg.contains("--group-size") && msg.contains(">= 1"),
        "{msg}"
    );
    let msg = refused(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "group5",
        "--group-size",
        "461",
    ]);
    assert!(
        msg.contains("--group-size") && msg.contains("1..=460"),
        "{msg}"
    );
}

#[test]
fn zero_frames_is_refused() {
    let msg = refused(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "olat",
        "--frames",
        "0",
    ]);
    assert!(msg.contains("--frames") && msg.contains(">= 1"), "{msg}");
}

#[test]
fn fps_of_zero_or_over_ten_thousand_is_refused() {
    for fps in ["0", "10001", "-3", "nan"] {
        let msg = refused(&["plan", "--dome", "sim", "--pattern", "olat", "--fps", fps]);
        assert!(msg.contains("--fps") && msg.contains("(0, 10000]"), "{msg}");
    }
    // The top of the range is allowed.
    let out = lightstage(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "olat",
        "--fps",
        "10000",
        "--frames",
        "20",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_malformed_dome_file_names_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad-dome.json");
    let dome = lightstage(&[
        "dome",
        "sim",
        "--lights",
        "12",
        "--cameras",
        "1",
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert!(dome.status.success());
    let mut value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&bad).unwrap()).unwrap();
    value["lights"][4]["position_mm"] = serde_json::json!([1.0, "two", 3.0]);
    std::fs::write(&bad, value.to_string()).unwrap();
    let msg = refused(&["plan", "--dome", bad.to_str().unwrap(), "--pattern", "olat"]);
    assert!(
        msg.contains("bad-dome.json") && msg.contains("lights[4].position_mm"),
        "{msg}"
    );

    // Valid JSON, invalid value.
    value["lights"][4]["position_mm"] = serde_json::json!([1.0, 2.0, 3.0]);
    value["lights"][2]["max_level"] = serde_json::json!(2.0);
    std::fs::write(&bad, value.to_string()).unwrap();
    let msg = refused(&["plan", "--dome", bad.to_str().unwrap(), "--pattern", "olat"]);
    assert!(
        msg.contains("bad-dome.json")
            && msg.contains("lights[2].max_level")
            && msg.contains("(0, 1]"),
        "{msg}"
    );

    let missing = dir.path().join("absent.json");
    let msg = refused(&[
        "plan",
        "--dome",
        missing.to_str().unwrap(),
        "--pattern",
        "olat",
    ]);
    assert!(msg.contains("absent.json"), "{msg}");
    assert!(Path::new(&bad).exists());
}

#[test]
fn light_ids_missing_from_the_dome_are_refused() {
    let msg = refused(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "olat",
        "--lights",
        "1,2,3,4,5,6,7,8,460",
    ]);
    assert!(
        msg.contains("--lights") && msg.contains("460") && msg.contains("0..=459"),
        "{msg}"
    );
}

#[test]
fn fewer_lights_than_strata_is_refused() {
    let msg = refused(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "olat",
        "--lights",
        "1,2,3",
    ]);
    assert!(
        msg.contains("--strata") && msg.contains("8 strata") && msg.contains("3"),
        "{msg}"
    );
    // ...and allowed once the strata fit.
    let out = lightstage(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "olat",
        "--lights",
        "1,2,3",
        "--strata",
        "3",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn refusing_to_acknowledge_flashes_fails_planning() {
    let msg = refused(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "olat",
        "--no-flash-ack",
    ]);
    assert!(
        msg.contains("30 Hz") && msg.contains("photosensitive"),
        "{msg}"
    );
}

/// Each planning error says what it is about once: the flag, not the flag
/// and then the config field it sets (issue 27).
#[test]
fn planning_errors_name_their_flag_once() {
    let cases: &[(&[&str], &str, &str)] = &[
        (
            &["--pattern", "olat", "--no-flash-ack"],
            "--no-flash-ack",
            "photosensitivity_acknowledged",
        ),
        (
            &["--pattern", "group5", "--group-size", "461"],
            "--group-size",
            "pattern.k",
        ),
        (&["--pattern", "olat", "--fps", "0"], "--fps", "`fps`"),
        (
            &["--pattern", "olat", "--lights", "9999"],
            "--lights",
            "`lights`",
        ),
    ];
    for (args, flag, field) in cases {
        let mut argv = vec!["plan", "--dome", "sim"];
        argv.extend_from_slice(args);
        let msg = refused(&argv);
        assert_eq!(msg.matches(flag).count(), 1, "{argv:?}: {msg}");
        assert!(
            !msg.contains(field),
            "{argv:?} names {field} beside {flag}: {msg}"
        );
    }
}

#[test]
fn devices_list_answers_for_every_bus_and_says_when_usb_is_unavailable() {
    let out = lightstage(&["devices", "list", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for bus in ["serial", "hid", "usb"] {
        let entry = &v[bus];
        assert!(
            entry.get("devices").is_some() || entry.get("unavailable").is_some(),
            "{bus}: {entry}"
        );
    }
    // This build machine has no usbfs: it must say so rather than list nothing.
    if let Some(reason) = v["usb"]["unavailable"].as_str() {
        assert!(reason.contains("USB unavailable"), "{reason}");
    }
    let text = lightstage(&["devices", "list"]);
    let text = String::from_utf8(text.stdout).unwrap();
    for bus in ["serial:", "hid:", "usb:"] {
        assert!(text.lines().any(|l| l.starts_with(bus)), "{text}");
    }
}

/// A running `lightstage sim serve`, killed when dropped.
struct Served(std::process::Child);

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `lightstage sim serve ARGS` and returns it with the lines it
/// printed before `ready`.
fn serve(args: &[&str]) -> (Served, Vec<String>) {
    use std::io::{BufRead, BufReader};
    let mut child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["sim", "serve"])
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let served = Served(child);
    let mut lines = Vec::new();
    for line in BufReader::new(stdout).lines().map(Result::unwrap) {
        if line == "ready" {
            return (served, lines);
        }
        lines.push(line);
    }
    panic!("sim serve {args:?} exited before `ready` (its stderr is above): {lines:?}");
}

/// The simulated GigE cameras bind fixed loopback addresses
/// (127.0.1.N:3956): one `sim serve --gige` at a time in this binary.
static GIGE: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_gige_dome() -> std::sync::MutexGuard<'static, ()> {
    GIGE.lock().unwrap_or_else(|p| p.into_inner())
}

#[test]
fn sim_serve_lists_its_devices_and_its_buses_answer_an_external_driver() {
    use lightstage_drivers::led::serial::SerialTransport;
    use lightstage_drivers::led::{BusConfig, LedBus};

    let (_served, lines) = serve(&["--dome", "sim"]);
    let fields: Vec<Vec<&str>> = lines.iter().map(|l| l.split(' ').collect()).collect();
    assert!(fields.iter().all(|f| f.len() == 4), "{lines:?}");
    let buses: Vec<&Vec<&str>> = fields.iter().filter(|f| f[0] == "led_bus").collect();
    assert_eq!(buses.len(), 8);
    assert_eq!(fields.iter().filter(|f| f[0] == "camera").count(), 140);
    assert_eq!(fields.iter().filter(|f| f[0] == "sync").count(), 1);

    // Another process's driver reaches bus 5 through its pty, byte for byte.
    let uri: lightstage_drivers::uri::DeviceUri = buses[5][2].parse().unwrap();
    assert_eq!(buses[5][3], "external");
    let transport = SerialTransport::open_uri(&uri).unwrap();
    let config = BusConfig {
        reply_timeout_ms: 500,
        retries: 3,
    };
    let mut bus = LedBus::new(5, transport, config);
    let found = bus.discover(1..=3).unwrap();
    assert_eq!(
        found.iter().map(|(a, _)| *a).collect::<Vec<_>>(),
        vec![1, 2, 3]
    );
}

#[test]
fn sim_serve_gige_cameras_stream_to_camera_grab() {
    let _gige = one_gige_dome();
    let dir = tempfile::tempdir().unwrap();
    let dome = dir.path().join("dome.json");
    let made = lightstage(&[
        "dome",
        "sim",
        "--lights",
        "16",
        "--cameras",
        "3",
        "--out",
        dome.to_str().unwrap(),
    ]);
    assert!(made.status.success());
    let (_served, lines) = serve(&[
        "--gige",
        "--trigger-fps",
        "100",
        "--dome",
        dome.to_str().unwrap(),
    ]);
    let cameras: Vec<&String> = lines.iter().filter(|l| l.starts_with("camera ")).collect();
    assert_eq!(
        cameras,
        [
            "camera 0 gige://127.0.1.1 external",
            "camera 1 gige://127.0.1.2 external",
            "camera 2 gige://127.0.1.3 external"
        ]
    );
    let frames = dir.path().join("frames");
    let out = lightstage(&[
        "camera",
        "grab",
        "gige://127.0.1.2",
        "--frames",
        "2",
        "--out",
        frames.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stats: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(stats["completed"], 2, "{stats}");
}

/// Two simulators on one host (two test binaries, two checkouts) each
/// take their own loopback range with `--gige-base` (issue 29).
#[test]
fn two_sim_serves_share_a_host_with_their_own_gige_base() {
    let _gige = one_gige_dome();
    let dir = tempfile::tempdir().unwrap();
    let dome = dir.path().join("dome.json");
    let made = lightstage(&[
        "dome",
        "sim",
        "--lights",
        "16",
        "--cameras",
        "2",
        "--out",
        dome.to_str().unwrap(),
    ]);
    assert!(made.status.success());
    let dome = dome.to_str().unwrap();
    let (_first, first) = serve(&["--gige", "--trigger-fps", "100", "--dome", dome]);
    let (_second, second) = serve(&[
        "--gige",
        "--gige-base",
        "127.0.7.100",
        "--trigger-fps",
        "100",
        "--dome",
        dome,
    ]);
    let cameras = |lines: &[String]| -> Vec<String> {
        lines
            .iter()
            .filter(|l| l.starts_with("camera "))
            .cloned()
            .collect()
    };
    assert_eq!(
        cameras(&first),
        [
            "camera 0 gige://127.0.1.1 external",
            "camera 1 gige://127.0.1.2 external"
        ]
    );
    assert_eq!(
        cameras(&second),
        [
            "camera 0 gige://127.0.7.101 external",
            "camera 1 gige://127.0.7.102 external"
        ]
    );
    // Both stream at once, each from its own address.
    for uri in ["gige://127.0.1.2", "gige://127.0.7.102"] {
        let frames = dir.path().join(uri.replace("gige://", ""));
        let out = lightstage(&[
            "camera",
            "grab",
            uri,
            "--frames",
            "1",
            "--out",
            frames.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{uri}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // Off loopback is refused before anything binds.
    let out = lightstage(&[
        "sim",
        "serve",
        "--dome",
        dome,
        "--gige",
        "--gige-base",
        "192.0.2.0",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("gige_base 192.0.2.0") && err.contains("loopback"),
        "{err}"
    );
}

#[test]
fn sim_serve_render_cameras_stream_rendered_frames_at_the_ci_scale() {
    let _gige = one_gige_dome();
    let dir = tempfile::tempdir().unwrap();
    let dome = dir.path().join("dome.json");
    let made = lightstage(&[
        "dome",
        "sim",
        "--lights",
        "16",
        "--cameras",
        "2",
        "--out",
        dome.to_str().unwrap(),
    ]);
    assert!(made.status.success());
    let (_served, _lines) = serve(&[
        "--gige",
        "--render",
        "--trigger-fps",
        "100",
        "--dome",
        dome.to_str().unwrap(),
    ]);
    let frames = dir.path().join("frames");
    let out = lightstage(&[
        "camera",
        "grab",
        "gige://127.0.1.2",
        "--frames",
        "1",
        "--out",
        frames.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(frames.join("frame-00000.json")).unwrap()).unwrap();
    // The rendered size (1/64 of 2668x4096), not the test-image default.
    assert_eq!(
        (meta["width"].as_u64(), meta["height"].as_u64()),
        (Some(42), Some(64)),
        "{meta}"
    );
}

#[test]
fn durations_whose_nanoseconds_overflow_are_refused_naming_the_argument_and_the_limit() {
    // `sim serve --seconds 1e20` used to start the dome, then panic turning
    // the seconds into a Duration.
    let cases: [&[&str]; 4] = [
        &["sim", "serve", "--seconds", "1e20"],
        &["sim", "serve", "--seconds", "1.1e10"],
        &[
            "plan",
            "--dome",
            "sim",
            "--pattern",
            "olat",
            "--seconds",
            "1e11",
        ],
        &[
            "capture",
            "--sim",
            "--pattern",
            "olat",
            "--seconds",
            "inf",
            "--out",
            "/nonexistent",
        ],
    ];
    for args in cases {
        let msg = refused(args);
        assert!(
            msg.contains("--seconds") && msg.contains("(0, 1e10]"),
            "{args:?}: {msg}"
        );
        assert!(!msg.contains("panicked"), "{msg}");
    }
}

/// Runs a command that must fail within `guard` (a hang guard, not a
/// performance bound), and returns its one-line message.
fn refused_within(args: &[&str], guard: std::time::Duration) -> String {
    let child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the binary runs");
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(child.wait_with_output()));
    let Ok(out) = rx.recv_timeout(guard) else {
        let _ = Command::new("kill").arg(pid.to_string()).status();
        panic!("{args:?} still running after {guard:?}");
    };
    let out = out.unwrap();
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = String::from_utf8(out.stderr).unwrap();
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one line, got {err:?}");
    lines[0].to_owned()
}

#[test]
fn takes_longer_than_the_maximum_are_refused_at_once_naming_duration_and_the_limit() {
    for (flag, value) in [("--frames", "1000000000000"), ("--seconds", "1e10")] {
        let msg = refused_within(
            &["plan", "--dome", "sim", "--pattern", "group5", flag, value],
            std::time::Duration::from_secs(5),
        );
        // The flag stands for the field: named once (issue 27).
        assert!(msg.contains(flag) && !msg.contains("`duration`"), "{msg}");
        assert!(
            msg.contains("max_take_ns") && msg.contains("86400000000000 ns (24 h"),
            "{msg}"
        );
    }
}

#[test]
fn a_black_level_outside_a_calibrations_range_is_refused() {
    for v in ["65536", "nan", "1e300", "inf"] {
        let msg = refused(&[
            "olat",
            "/nonexistent",
            "--camera",
            "0",
            "--black-level-dn",
            v,
            "--out",
            "/nonexistent",
        ]);
        assert!(
            msg.contains("--black-level-dn") && msg.contains("[0, 65535]"),
            "{v}: {msg}"
        );
    }
}

#[test]
fn a_group_size_with_olat_is_refused_not_ignored() {
    let msg = refused(&[
        "plan",
        "--dome",
        "sim",
        "--pattern",
        "olat",
        "--group-size",
        "5",
    ]);
    assert!(
        msg.contains("--group-size") && msg.contains("olat"),
        "{msg}"
    );
}

#[test]
fn scale_without_sim_is_refused_not_ignored() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().to_str().unwrap();
    let capture = refused(&[
        "capture",
        "--dome",
        "dome.json",
        "--pattern",
        "group5",
        "--seconds",
        "1",
        "--out",
        dir,
        "--scale",
        "1/8",
    ]);
    let serve = refused(&[
        "serve",
        "--dome",
        "dome.json",
        "--data",
        dir,
        "--scale",
        "1/8",
    ]);
    for msg in [capture, serve] {
        assert!(msg.contains("--sim") && msg.contains("--scale"), "{msg}");
    }
}
