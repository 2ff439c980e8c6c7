//! DMX output: bytes per frame and the frame rate one output sustains.
//!
//! Bytes per frame: the default simulated dome (460 lights, default patch:
//! universes 1 and 2, 16 bits) playing OLAT, Group-5 and Random-5 plans
//! (fully lit every third frame) through [`DmxSender`], in steady state,
//! against a dense frame (every light changes every frame), for sACN and
//! Art-Net. These come from the sending rules alone (no clock, no
//! network), so they are exact.
//!
//! Sustained rate: Group-5 frames sent as fast as the sender goes, over
//! UDP on loopback to a receiver thread that decodes and counts every
//! datagram; frames per second, and datagrams lost. Rounds alternate the
//! two protocols; medians and ranges.
//!
//! Run: `cargo bench -p lightstage-drivers --bench dmx_send [-- --quick]`.
//! The last line, `BENCH_JSON {...}`, is what `docs/regen-figures.sh`
//! collects.

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use lightstage_drivers::dmx::backend::UdpTransport;
use lightstage_drivers::dmx::transport::RecordingTransport;
use lightstage_drivers::dmx::{DmxSender, Patch, Protocol, artnet, e131};
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength,
};

const ROUNDS: usize = 5;
const FRAMES: u64 = 3000;
const RATE_FRAMES: u64 = 20_000;
/// 90 fps, as the period keep-alive is measured against.
const PERIOD_NS: u64 = 11_111_111;

fn sacn() -> Protocol {
    Protocol::Sacn {
        cid: [7; 16],
        source_name: "bench".into(),
        priority: 100,
        sync_universe: 1,
    }
}

/// Each frame's universes for `kind`, from the plan of the default dome.
fn frames(
    dome: &DomeCalibration,
    patch: &Patch,
    kind: PatternKind,
    k: u32,
) -> Vec<Vec<(u16, Vec<u8>)>> {
    let mut config = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Frames(FRAMES));
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(dome, &config).unwrap();
    plan.steps()
        .map(|s| {
            let lit: Vec<(u32, f32)> = s
                .lights
                .iter()
                .copied()
                .zip(s.levels.iter().copied())
                .collect();
            let f = patch.frame(&lit).unwrap();
            f.of_output(0).map(|(u, d)| (u, d.to_vec())).collect()
        })
        .collect()
}

/// Every light at a level that changes every frame.
fn dense(dome: &DomeCalibration, patch: &Patch) -> Vec<Vec<(u16, Vec<u8>)>> {
    (0..FRAMES)
        .map(|f| {
            let lit: Vec<(u32, f32)> = dome
                .lights
                .iter()
                .map(|l| {
                    (
                        l.id,
                        ((f + u64::from(l.id)) % 1000) as f32 / 1000.0 + 0.0005,
                    )
                })
                .collect();
            let fr = patch.frame(&lit).unwrap();
            fr.of_output(0).map(|(u, d)| (u, d.to_vec())).collect()
        })
        .collect()
}

/// Steady-state bytes per frame (the second half of the frames).
fn bytes_per_frame(protocol: Protocol, frames: &[Vec<(u16, Vec<u8>)>]) -> f64 {
    let mut out = DmxSender::new(RecordingTransport::default(), protocol);
    let half = frames.len() / 2;
    let mut bytes = 0;
    for (f, frame) in frames.iter().enumerate() {
        let sent = out
            .send_frame(
                frame.iter().map(|(u, d)| (*u, d.as_slice())),
                f as u64 * PERIOD_NS,
            )
            .unwrap();
        if f >= half {
            bytes += sent.bytes;
        }
    }
    bytes as f64 / (frames.len() - half) as f64
}

/// What one round over loopback measured.
struct Rate {
    /// Frames the sender sent per second.
    sent_fps: f64,
    /// Frames' worth of datagrams the receiver decoded per second, from
    /// the first send until it had drained what it would get.
    delivered_fps: f64,
    lost: u64,
}

fn sustained(protocol: Protocol, frames: &[Vec<(u16, Vec<u8>)>], count: u64) -> Rate {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let addr = rx.local_addr().unwrap();
    let received = Arc::new(AtomicU64::new(0));
    let last_at = Arc::new(std::sync::Mutex::new(Instant::now()));
    let done = Arc::new(AtomicBool::new(false));
    let receiver = {
        let (received, done, last_at) = (
            Arc::clone(&received),
            Arc::clone(&done),
            Arc::clone(&last_at),
        );
        std::thread::spawn(move || {
            let mut buf = [0u8; 2048];
            loop {
                match rx.recv(&mut buf) {
                    Ok(n) => {
                        let ok =
                            e131::decode(&buf[..n]).is_ok() || artnet::decode(&buf[..n]).is_ok();
                        assert!(ok, "a datagram neither protocol decodes");
                        received.fetch_add(1, Ordering::Relaxed);
                        *last_at.lock().unwrap() = Instant::now();
                    }
                    Err(_) if done.load(Ordering::Relaxed) => return,
                    Err(_) => {}
                }
            }
        })
    };
    let transport = UdpTransport::connect("127.0.0.1", addr.port()).unwrap();
    let mut out = DmxSender::new(transport, protocol);
    let started = Instant::now();
    for f in 0..count {
        let frame = &frames[(f % frames.len() as u64) as usize];
        out.send_frame(frame.iter().map(|(u, d)| (*u, d.as_slice())), f * PERIOD_NS)
            .unwrap();
    }
    let seconds = started.elapsed().as_secs_f64();
    let stats = out.stats();
    let sent = stats.data_packets + stats.sync_packets;
    // Until the receiver has drained what it will get.
    let mut last = u64::MAX;
    while received.load(Ordering::Relaxed) != last {
        last = received.load(Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(250));
    }
    done.store(true, Ordering::Relaxed);
    receiver.join().unwrap();
    let got = received.load(Ordering::Relaxed);
    let per_frame = sent as f64 / count as f64;
    let receiving_s = last_at
        .lock()
        .unwrap()
        .duration_since(started)
        .as_secs_f64();
    Rate {
        sent_fps: count as f64 / seconds,
        delivered_fps: got as f64 / per_frame / receiving_s,
        lost: sent.saturating_sub(got),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let quick =
        !std::env::args().any(|a| a == "--bench") || std::env::args().any(|a| a == "--quick");
    let (rounds, rate_frames) = if quick {
        (1, 2000)
    } else {
        (ROUNDS, RATE_FRAMES)
    };
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let ids: Vec<u32> = dome.lights.iter().map(|l| l.id).collect();
    let patch = Patch::default_for(&ids, 0, 1);
    let olat = frames(&dome, &patch, PatternKind::Olat, 1);
    let group5 = frames(&dome, &patch, PatternKind::Group, 5);
    let random5 = frames(&dome, &patch, PatternKind::Random, 5);
    let dense = dense(&dome, &patch);

    let mut figures: Vec<(String, f64, &str)> = Vec::new();
    println!(
        "dmx_send: default dome, 460 lights on universes 1-2 (16 bits), steady state of {FRAMES} frames at 90 fps"
    );
    for (name, protocol) in [("sACN", sacn()), ("Art-Net", Protocol::ArtNet)] {
        let dense_b = bytes_per_frame(protocol.clone(), &dense);
        for (pattern, fr) in [
            ("OLAT", &olat),
            ("Group-5", &group5),
            ("Random-5", &random5),
        ] {
            let b = bytes_per_frame(protocol.clone(), fr);
            println!(
                "  {name:8} {pattern:9}: {b:7.1} bytes/frame, {:.3} of dense",
                b / dense_b
            );
            figures.push((format!("{name} {pattern} bytes per frame"), b, "bytes"));
            figures.push((format!("{name} {pattern} / dense"), b / dense_b, ""));
        }
        println!("  {name:8} dense    : {dense_b:7.1} bytes/frame");
        figures.push((
            format!("{name} dense 16-bit bytes per frame"),
            dense_b,
            "bytes",
        ));
    }
    let mut rates: [Vec<Rate>; 2] = [Vec::new(), Vec::new()];
    for _ in 0..rounds {
        for (k, protocol) in [sacn(), Protocol::ArtNet].into_iter().enumerate() {
            rates[k].push(sustained(protocol, &group5, rate_frames));
        }
    }
    for (k, name) in ["sACN", "Art-Net"].iter().enumerate() {
        let stat = |f: fn(&Rate) -> f64| {
            let v: Vec<f64> = rates[k].iter().map(f).collect();
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(0.0, f64::max);
            (median(v), lo, hi)
        };
        let (sent, sent_lo, sent_hi) = stat(|r| r.sent_fps);
        let (got, got_lo, got_hi) = stat(|r| r.delivered_fps);
        let lost: u64 = rates[k].iter().map(|r| r.lost).sum();
        println!(
            "  {name:8} Group-5 over loopback: sender {sent:7.0} frames/s ({sent_lo:.0}-{sent_hi:.0}), receiver decodes {got:7.0} frames/s ({got_lo:.0}-{got_hi:.0}), {:.0}x the 90 fps take; {lost} datagrams lost over {rounds} rounds of {rate_frames}",
            got / 90.0
        );
        figures.push((
            format!("{name} Group-5 frames/s sent (one sender thread)"),
            sent,
            "frames/s",
        ));
        figures.push((
            format!("{name} Group-5 frames/s received and decoded"),
            got,
            "frames/s",
        ));
        figures.push((format!("{name} received / 90 fps"), got / 90.0, ""));
        figures.push((
            format!("{name} datagrams lost (sender outruns receiver)"),
            lost as f64,
            "",
        ));
    }
    let refs: Vec<(&str, f64, &str)> = figures
        .iter()
        .map(|(n, v, u)| (n.as_str(), *v, *u))
        .collect();
    println!(
        "{}",
        lightstage_plot::bench::summary_line(
            "dmx_send",
            &format!("default dome, 460 lights, {rounds} rounds of {rate_frames} frames, medians"),
            &refs
        )
    );
}
