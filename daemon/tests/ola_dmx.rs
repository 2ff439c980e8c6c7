//! `lightstage leds play` received by OLA's olad over sACN (E1.31) and over
//! Art-Net, the independent implementation: every frame OLA recorded is the plan's,
//! with the default patch's 16-bit split and ordering, and the play ends
//! dark. olad runs only inside a network namespace of the test's own
//! (`tests/netns/run.sh`), bound to 192.0.2.2 on a veth pair.
//!
//! And with one universe's packets dropped (an nftables rule in that
//! namespace drops a range of its sequence numbers): the rule's counter and
//! `leds play --packet-log` agree on what was lost, and what OLA holds is
//! what our receiver rule predicts from the log.
//!
//! Needs root, `unshare`, Debian's `ola` (olad, ola_patch, ola_recorder)
//! and `nft`: without them it skips with a message, and fails when `CI` is
//! set.

mod peer_support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use lightstage_drivers::dmx::e131;
use lightstage_patterns::Plan;
use lightstage_schemas::{DomeCalibration, PatternKind, PatternSpec, SessionConfig, TakeLength};
use serde_json::Value;

fn missing_peer() -> Option<String> {
    peer_support::missing(&[
        "unshare",
        "olad",
        "ola_patch",
        "ola_recorder",
        "ola_dev_info",
        "setpriv",
        "nft",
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
    let (frames, fps, seed) = (60, 20.0, 3);
    let Some(work) = play_through_olad(protocol, frames, fps, seed, None) else {
        return;
    };
    let want = plan_universes(work.path(), frames, fps, seed);
    // OLA records a universe each time a packet arrives; repeats and
    // keep-alives carry the same slots, so compare the changes.
    let got = read_show(&work.path().join("show.txt"));
    assert_eq!(got.keys().collect::<Vec<_>>(), [&1, &2], "OLA universes");
    for (u, frames_got) in &got {
        let frames_want: Vec<Vec<u8>> = want
            .iter()
            .map(|f| f[usize::from(*u) - 1].clone())
            .collect();
        assert_eq!(
            frames_got[0].len(),
            frames_want[0].len(),
            "universe {u}'s slot count"
        );
        assert_eq!(
            dedup(frames_got.clone()),
            dedup(frames_want),
            "universe {u}: what OLA received is not the plan"
        );
    }
    if protocol == "sacn" {
        let log = std::fs::read_to_string(work.path().join("olad.log")).unwrap();
        assert!(log.contains("sent a termination for universe 1"), "{log}");
    }
}

/// Runs `leds play` of Group-5 (`frames` at `fps`, `seed`) into olad over
/// `protocol`, dropping `drop` = (universe, "A-B" sequence numbers) if
/// given; the work directory, or None when the test skips.
fn play_through_olad(
    protocol: &str,
    frames: u64,
    fps: f64,
    seed: u64,
    drop: Option<(u16, &str)>,
) -> Option<tempfile::TempDir> {
    if !peer_support::peer_present("OLA", missing_peer()) {
        return None;
    }
    let work = tempfile::tempdir().unwrap();
    // olad and its recorder run as nobody and write here.
    std::fs::set_permissions(
        work.path(),
        std::os::unix::fs::PermissionsExt::from_mode(0o777),
    )
    .unwrap();
    let mut command = Command::new(peer_support::repo().join("tests/netns/run.sh"));
    command
        .arg(peer_support::repo().join("tests/ola/leds-play-through-olad.sh"))
        .arg(env!("CARGO_BIN_EXE_lightstage"))
        .arg(work.path())
        .arg(protocol)
        .args(["--", "--pattern", "group5"])
        .args(["--frames", &frames.to_string()])
        .args(["--fps", &fps.to_string()])
        .args(["--seed", &seed.to_string()]);
    if let Some((universe, sequences)) = drop {
        command
            .env("LIGHTSTAGE_DROP_UNIVERSE", universe.to_string())
            .env("LIGHTSTAGE_DROP_SEQUENCES", sequences);
    }
    let out = command.output().unwrap();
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
    Some(work)
}

/// What the plan says universes 1 and 2 carry, frame by frame, then the
/// dark (one past the last frame), by the default patch as the issue
/// states it (not by our patch code): lights in id order, 256 a universe
/// from universe 1, two slots each, coarse then fine, round(level × 65535).
fn plan_universes(work: &Path, frames: u64, fps: f64, seed: u64) -> Vec<[Vec<u8>; 2]> {
    let dome = DomeCalibration::read(&work.join("dome.json")).unwrap();
    let mut ids: Vec<u32> = dome.lights.iter().map(|l| l.id).collect();
    ids.sort_unstable();
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(frames),
    );
    config.fps = fps;
    config.seed = seed;
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).unwrap();
    let universes = |lit: &[(u32, f32)]| {
        let mut universes = [vec![0u8; 512], vec![0u8; (ids.len() - 256) * 2]];
        for (light, level) in lit {
            let k = ids.binary_search(light).unwrap();
            let code = (f64::from(*level) * 65535.0).round() as u16;
            let at = (k % 256) * 2;
            universes[k / 256][at] = (code >> 8) as u8;
            universes[k / 256][at + 1] = (code & 0xff) as u8;
        }
        universes
    };
    let mut out = Vec::new();
    for (k, step) in plan.steps().enumerate() {
        assert_eq!(step.frame, k as u64, "plan frames count from 0");
        let lit: Vec<(u32, f32)> = step
            .lights
            .iter()
            .copied()
            .zip(step.levels.iter().copied())
            .collect();
        out.push(universes(&lit));
    }
    out.push(universes(&[]));
    out
}

/// One line of `leds play --packet-log`.
#[derive(Debug, Clone, Copy)]
struct Sent {
    frame: u64,
    universe: u16,
    sequence: u8,
    keep_alive: bool,
    terminated: bool,
}

fn read_packet_log(path: &Path) -> Vec<Sent> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .map(|line| {
            let v: Value = serde_json::from_str(line).unwrap();
            let field = |name: &str| v[name].as_u64().unwrap_or_else(|| panic!("{name}: {line}"));
            let flag = |name: &str| {
                v[name]
                    .as_bool()
                    .unwrap_or_else(|| panic!("{name}: {line}"))
            };
            assert_eq!(field("output"), 0, "the dome has one output: {line}");
            Sent {
                frame: field("frame"),
                universe: u16::try_from(field("universe")).unwrap(),
                sequence: u8::try_from(field("sequence")).unwrap(),
                keep_alive: flag("keep_alive"),
                terminated: flag("terminated"),
            }
        })
        .collect()
}

#[test]
fn olad_and_our_sequence_rule_agree_on_what_was_lost_over_sacn() {
    olad_and_our_receiver_agree_on_what_was_lost("sacn");
}

#[test]
fn olad_and_our_receiver_agree_on_what_was_lost_over_art_net() {
    olad_and_our_receiver_agree_on_what_was_lost("artnet");
}

/// Drops universe 2's data packets with sequence numbers 96-127 on the way
/// to olad, through 600 Group-5 frames at 40 fps (universe 2's sequence
/// passes that range more than once), and checks: the rule's counter is
/// the log's count of those packets; what OLA recorded for universe 2 is
/// what a receiver holds from the packets that got through (sACN: our
/// E1.31 sequence rule; Art-Net: in order, as OLA's Art-Net input ignores
/// sequence numbers); universe 1 is the plan, every frame.
fn olad_and_our_receiver_agree_on_what_was_lost(protocol: &str) {
    // 40 fps: the default outputs refuse more than 44 Hz.
    let (frames, fps, seed) = (600, 40.0, 3);
    let dropped_range = 96u8..=127;
    let Some(work) = play_through_olad(protocol, frames, fps, seed, Some((2, "96-127"))) else {
        return;
    };
    let plan = plan_universes(work.path(), frames, fps, seed);
    let packets = read_packet_log(&work.path().join("packets.jsonl"));
    let u2: Vec<Sent> = packets
        .iter()
        .copied()
        .filter(|p| p.universe == 2)
        .collect();

    // The log itself: frames in order, and each universe's sequence
    // numbers counting by one (sACN wraps 255 to 0, Art-Net to 1).
    assert!(
        packets.windows(2).all(|w| w[0].frame <= w[1].frame),
        "frames out of order"
    );
    assert!(
        packets.iter().all(|p| p.frame <= frames),
        "a frame past the dark"
    );
    for w in u2.windows(2) {
        let next = match (protocol, w[0].sequence) {
            ("artnet", 255) => 1,
            (_, s) => s.wrapping_add(1),
        };
        assert_eq!(w[1].sequence, next, "universe 2's sequence: {w:?}");
    }
    // A keep-alive resends the universe's last change: the slots are the
    // previous packet's (which is why the prediction below may take each
    // packet's slots from its frame).
    for w in u2.windows(2).filter(|w| w[1].keep_alive) {
        assert_eq!(
            plan[w[1].frame as usize][1], plan[w[0].frame as usize][1],
            "keep-alive {:?} after {:?}",
            w[1], w[0]
        );
    }
    let lost = |p: &Sent| dropped_range.contains(&p.sequence);
    // The range is passed at least twice (the sequence wrapped past it).
    let passes = u2
        .windows(2)
        .filter(|w| !lost(&w[0]) && lost(&w[1]))
        .count();
    assert!(
        passes >= 2,
        "universe 2 entered the dropped range {passes} times"
    );

    // Both sides agree on what was lost.
    let ours = u2.iter().filter(|p| lost(p)).count();
    let nft: usize = std::fs::read_to_string(work.path().join("dropped.txt"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(ours > 0);
    assert_eq!(
        nft, ours,
        "packets the nft rule dropped vs the log's universe-2 packets in 96-127"
    );

    // What a receiver holds: the slots of every packet that got through and
    // that the sequence rule accepts; a stream-terminated packet ends the
    // source without applying its slots. Keep-alives and repeats carry the
    // frame's slots (the universe had not changed since its last change).
    let mut last: Option<u8> = None;
    let mut held = Vec::new();
    for p in u2.iter().filter(|p| !lost(p)) {
        if protocol == "sacn" {
            let previous = last.replace(p.sequence);
            if previous.is_some_and(|l| !e131::sequence_is_new(l, p.sequence)) {
                continue;
            }
        }
        if !p.terminated {
            held.push(plan[p.frame as usize][1].clone());
        }
    }
    let unlost: Vec<Vec<u8>> = u2
        .iter()
        .filter(|p| !p.terminated)
        .map(|p| plan[p.frame as usize][1].clone())
        .collect();
    // Frames whose universe-2 packets were all dropped: their change never
    // reached OLA.
    let mut by_frame: BTreeMap<u64, Vec<Sent>> = BTreeMap::new();
    for p in &u2 {
        by_frame.entry(p.frame).or_default().push(*p);
    }
    let lost_frames: Vec<u64> = by_frame
        .iter()
        .filter(|(_, ps)| ps.iter().all(lost))
        .map(|(f, _)| *f)
        .collect();
    assert!(
        !lost_frames.is_empty(),
        "no frame lost its universe-2 packets"
    );
    let (held, unlost) = (dedup(held), dedup(unlost));
    assert_ne!(held, unlost, "the loss changes nothing a receiver holds");

    let got = read_show(&work.path().join("show.txt"));
    assert_eq!(got.keys().collect::<Vec<_>>(), [&1, &2], "OLA universes");
    let got2 = dedup(got[&2].clone());
    assert_eq!(
        got2.len(),
        held.len(),
        "universe 2: OLA recorded {} changes, our receiver rule predicts {} (without the loss {}); lost frames {lost_frames:?}",
        got2.len(),
        held.len(),
        unlost.len()
    );
    assert!(
        got2 == held,
        "universe 2: what OLA holds is not what our receiver rule predicts"
    );
    eprintln!(
        "{protocol}: {nft} universe-2 packets dropped, {} frames lost ({lost_frames:?}); universe 2 changes: {} recorded, {} without the loss",
        lost_frames.len(),
        got2.len(),
        unlost.len()
    );

    // Universe 1 untouched: every frame as the plan says.
    let want1: Vec<Vec<u8>> = plan.iter().map(|f| f[0].clone()).collect();
    assert!(
        dedup(got[&1].clone()) == dedup(want1),
        "universe 1: what OLA received is not the plan"
    );
}
