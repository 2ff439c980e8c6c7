//! `lightstage leds play` received by OLA's olad over sACN (E1.31) and over
//! Art-Net, the independent implementation: every frame OLA recorded is the plan's,
//! with the default patch's 16-bit split and ordering, and the play ends
//! dark. olad runs only inside a network namespace of the test's own
//! (`tests/netns/run.sh`), bound to 192.0.2.2 on a veth pair.
//!
//! Needs root, `unshare`, and Debian's `ola` (olad, ola_patch,
//! ola_recorder): without them it skips with a message, and fails when
//! `CI` is set.

mod peer_support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use lightstage_patterns::Plan;
use lightstage_schemas::{DomeCalibration, PatternKind, PatternSpec, SessionConfig, TakeLength};

fn missing_peer() -> Option<String> {
    peer_support::missing(&[
        "unshare",
        "olad",
        "ola_patch",
        "ola_recorder",
        "ola_dev_info",
        "setpriv",
    ])
}

/// The OLA show file: each record is `UNIVERSE v,v,...` then a delay line.
fn read_show(path: &Path) -> BTreeMap<u16, Vec<Vec<u8>>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("OLA Show"), "{}", path.display());
    let mut out: BTreeMap<u16, Vec<Vec<u8>>> = BTreeMap::new();
    while let Some(record) = lines.next() {
        let (universe, values) = record
            .split_once(' ')
            .unwrap_or_else(|| panic!("{record:?}"));
        let slots = values
            .split(',')
            .map(|v| v.parse::<u8>().unwrap())
            .collect();
        out.entry(universe.parse().unwrap())
            .or_default()
            .push(slots);
        lines.next(); // the delay to the next record, in ms
    }
    out
}

fn dedup(mut v: Vec<Vec<u8>>) -> Vec<Vec<u8>> {
    v.dedup();
    v
}

#[test]
fn olad_receives_every_frame_of_the_plan_over_sacn() {
    olad_receives_every_frame_of_the_plan("sacn");
}

#[test]
fn olad_receives_every_frame_of_the_plan_over_art_net() {
    olad_receives_every_frame_of_the_plan("artnet");
}

/// Plays 60 frames of Group-5 over `protocol` into olad (only that
/// protocol's plugin enabled) and compares what it recorded with the plan.
fn olad_receives_every_frame_of_the_plan(protocol: &str) {
    if !peer_support::peer_present("OLA", missing_peer()) {
        return;
    }
    let work = tempfile::tempdir().unwrap();
    // olad and its recorder run as nobody and write here.
    std::fs::set_permissions(
        work.path(),
        std::os::unix::fs::PermissionsExt::from_mode(0o777),
    )
    .unwrap();
    let frames = 60u64;
    let out = Command::new(peer_support::repo().join("tests/netns/run.sh"))
        .arg(peer_support::repo().join("tests/ola/leds-play-through-olad.sh"))
        .arg(env!("CARGO_BIN_EXE_lightstage"))
        .arg(work.path())
        .arg(protocol)
        .args([
            "--",
            "--pattern",
            "group5",
            "--frames",
            "60",
            "--fps",
            "20",
            "--seed",
            "3",
        ])
        .output()
        .unwrap();
    let log = std::fs::read_to_string(work.path().join("olad.log")).unwrap_or_default();
    assert!(
        out.status.success(),
        "{}\n{}\nolad:\n{log}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(work.path().join("play.json")).unwrap()).unwrap();
    assert_eq!(report["frames_played"], frames, "{report}");

    // What the plan says each universe carries, frame by frame, then dark,
    // by the default patch as the issue states it (not by our patch code):
    // lights in id order, 256 a universe from universe 1, two slots each,
    // coarse then fine, round(level × 65535).
    let dome = DomeCalibration::read(&work.path().join("dome.json")).unwrap();
    let mut ids: Vec<u32> = dome.lights.iter().map(|l| l.id).collect();
    ids.sort_unstable();
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(frames),
    );
    config.fps = 20.0;
    config.seed = 3;
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).unwrap();
    let mut want: BTreeMap<u16, Vec<Vec<u8>>> = BTreeMap::new();
    let mut push = |lit: &[(u32, f32)]| {
        let mut universes = [vec![0u8; 512], vec![0u8; (ids.len() - 256) * 2]];
        for (light, level) in lit {
            let k = ids.binary_search(light).unwrap();
            let code = (f64::from(*level) * 65535.0).round() as u16;
            let at = (k % 256) * 2;
            universes[k / 256][at] = (code >> 8) as u8;
            universes[k / 256][at + 1] = (code & 0xff) as u8;
        }
        for (u, slots) in universes.into_iter().enumerate() {
            want.entry(u as u16 + 1).or_default().push(slots);
        }
    };
    for step in plan.steps() {
        let lit: Vec<(u32, f32)> = step
            .lights
            .iter()
            .copied()
            .zip(step.levels.iter().copied())
            .collect();
        push(&lit);
    }
    push(&[]);

    // OLA records a universe each time a packet arrives; repeats and
    // keep-alives carry the same slots, so compare the changes.
    let got = read_show(&work.path().join("show.txt"));
    assert_eq!(got.keys().collect::<Vec<_>>(), [&1, &2], "OLA universes");
    for (u, frames_want) in want {
        let frames_got = got[&u].clone();
        assert_eq!(
            frames_got[0].len(),
            frames_want[0].len(),
            "universe {u}'s slot count"
        );
        assert_eq!(
            dedup(frames_got),
            dedup(frames_want),
            "universe {u}: what OLA received is not the plan"
        );
    }
    if protocol == "sacn" {
        assert!(log.contains("sent a termination for universe 1"), "{log}");
    }
}
