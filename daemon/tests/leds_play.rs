//! `lightstage leds play` on DMX outputs, received by the simulator's DMX
//! fixture over UDP on loopback: every latched frame is the plan's step,
//! the lights end dark, and a plan an output cannot take sends nothing.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;

use lightstage_drivers::dmx::Patch;
use lightstage_patterns::Plan;
use lightstage_schemas::{DomeCalibration, PatternKind, PatternSpec, SessionConfig, TakeLength};
use lightstage_simulator::dmx_fixture::DmxFixture;
use lightstage_simulator::latched::LatchedLog;
use serde_json::Value;

fn lightstage(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .output()
        .expect("lightstage runs")
}

/// The default dome patched onto `url`, written to `dir`.
fn dmx_dome(dir: &Path, url: &str) -> (std::path::PathBuf, DomeCalibration) {
    let path = dir.join("dome.json");
    let out = lightstage(&[
        "dome",
        "sim",
        "--led-output",
        url,
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dome = DomeCalibration::read(&path).unwrap();
    (path, dome)
}

fn play(dome: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["leds", "play", "--dome", dome.to_str().unwrap()];
    args.extend(extra);
    lightstage(&args)
}

/// Plays `pattern` for `frames` at 30 fps through a fixture speaking
/// `scheme`, and checks every latched edge against the plan.
/// The packet log lists the play's data packets as the report counts them,
/// then the dark (frame `frames`): each universe dark, and sACN's three
/// terminations.
fn check_packet_log(path: &Path, report: &Value, frames: u64, scheme: &str) {
    let lines: Vec<Value> = std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let (play, dark): (Vec<&Value>, Vec<&Value>) = lines
        .iter()
        .partition(|l| l["frame"].as_u64().unwrap() < frames);
    assert_eq!(
        play.len() as u64,
        report["outputs"][0]["data_packets"],
        "{report}"
    );
    let keep_alive = play.iter().filter(|l| l["keep_alive"] == true).count() as u64;
    assert_eq!(keep_alive, report["outputs"][0]["keep_alive_packets"]);
    assert!(
        play.windows(2)
            .all(|w| w[0]["frame"].as_u64() <= w[1]["frame"].as_u64())
    );
    assert!(
        lines
            .iter()
            .all(|l| l["output"] == 0 && l["sequence"].is_u64())
    );
    let ended = dark.iter().filter(|l| l["terminated"] == true).count();
    assert!(dark.iter().all(|l| l["frame"] == frames), "{dark:?}");
    let per_universe = if scheme == "sacn" { 1 + 3 } else { 1 };
    assert_eq!(dark.len(), 2 * per_universe, "{dark:?}");
    assert_eq!(ended, dark.len() - 2, "{dark:?}");
}

fn plays_the_plan(scheme: &str, pattern: &str, kind: PatternKind, k: u32) {
    let dir = tempfile::tempdir().unwrap();
    // The patch does not depend on the address: patch, bind, then name
    // the fixture's port in the dome.
    let log = LatchedLog::new();
    let (path, mut dome) = dmx_dome(dir.path(), &format!("{scheme}://127.0.0.1"));
    let patch = Patch::from_calibration(&dome).unwrap();
    let fixture = DmxFixture::bind("127.0.0.1:0", patch, 0, Arc::clone(&log)).unwrap();
    dome.devices.as_mut().unwrap().led_outputs[0].url =
        format!("{scheme}://{}", fixture.local_addr());
    std::fs::write(&path, serde_json::to_string(&dome).unwrap()).unwrap();

    let frames = 45u64;
    let packet_log = dir.path().join("packets.jsonl");
    let out = play(
        &path,
        &[
            "--pattern",
            pattern,
            "--frames",
            "45",
            "--fps",
            "30",
            "--seed",
            "7",
            "--packet-log",
            packet_log.to_str().unwrap(),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["frames_played"], frames);
    assert_eq!(report["outputs"][0]["sync_packets"], frames + 1, "{report}");
    check_packet_log(&packet_log, &report, frames, scheme);

    // The same plan `lightstage plan` makes for these arguments.
    let mut config = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Frames(frames));
    config.fps = 30.0;
    config.seed = 7;
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).unwrap();
    // Each edge is whole once every universe latched it. The datagrams may
    // still be in the fixture's socket when the process has ended: wait
    // (bounded) for the dark frame's edge, the last one sent.
    assert!(
        log.wait_for(frames, 2, std::time::Duration::from_secs(10)),
        "{:?}",
        fixture.stats()
    );
    let edges = fixture.stats().edges;
    assert_eq!(edges, frames + 1, "{:?}", fixture.stats());
    for step in plan.steps() {
        let want: std::collections::BTreeMap<u32, u16> = step
            .lights
            .iter()
            .zip(&step.levels)
            .map(|(l, v)| (*l, (f64::from(*v) * 65535.0).round() as u16))
            .filter(|(_, c)| *c > 0)
            .collect();
        assert_eq!(log.lit_at(step.frame), want, "frame {}", step.frame);
    }
    assert!(log.lit_at(frames).is_empty(), "the play ends dark");
    assert_eq!(fixture.stats().rejected, 0);
    if scheme == "sacn" {
        assert_eq!(fixture.stats().terminated, 2 * 3, "three per universe");
    }
}

#[test]
fn sacn_plays_every_frame_of_a_group5_plan() {
    plays_the_plan("sacn", "group5", PatternKind::Group, 5);
}

#[test]
fn art_net_plays_every_frame_of_an_olat_plan() {
    plays_the_plan("artnet", "olat", PatternKind::Olat, 1);
}

#[test]
fn a_plan_faster_than_an_output_takes_is_refused_before_anything_is_sent() {
    let dir = tempfile::tempdir().unwrap();
    let log = LatchedLog::new();
    let fixture =
        DmxFixture::bind("127.0.0.1:0", Patch::new([]).unwrap(), 0, Arc::clone(&log)).unwrap();
    let url = format!("sacn://{}", fixture.local_addr());
    let (path, _) = dmx_dome(dir.path(), &url);
    let out = play(
        &path,
        &["--pattern", "group5", "--frames", "10", "--fps", "90"],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("devices.led_outputs[0]") && err.contains("max_refresh_hz is 44"),
        "{err}"
    );
    // Slower than the output's keep-alive allows: refused too.
    let out = play(
        &path,
        &["--pattern", "group5", "--frames", "3", "--fps", "0.5"],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("devices.led_outputs[0]") && err.contains("at least 1,"),
        "{err}"
    );
    // A packet log that cannot be created: refused, naming the argument.
    let unwritable = dir.path().join("no-such-dir/packets.jsonl");
    let out = play(
        &path,
        &[
            "--pattern",
            "group5",
            "--frames",
            "10",
            "--fps",
            "30",
            "--packet-log",
            unwritable.to_str().unwrap(),
        ],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--packet-log"), "{err}");
    // Over the dome's frame power limit (a fully-lit frame is 345 W): refused too.
    let mut dome = DomeCalibration::read(&path).unwrap();
    dome.limits.max_frame_power_w = 100.0;
    std::fs::write(&path, serde_json::to_string(&dome).unwrap()).unwrap();
    let out = play(
        &path,
        &["--pattern", "group5", "--frames", "10", "--fps", "30"],
    );
    assert!(
        !out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("max_frame_power_w"), "{err}");
    assert_eq!(fixture.stats().datagrams, 0, "nothing reached the output");
}

#[test]
fn a_dome_on_rs485_buses_is_refused_by_leds_play_naming_the_light() {
    let out = lightstage(&[
        "leds",
        "play",
        "--dome",
        "sim",
        "--pattern",
        "olat",
        "--frames",
        "3",
        "--fps",
        "30",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("light 0 is on no DMX output"), "{err}");
}
