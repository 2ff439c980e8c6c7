//! Faults of the simulated dome named on the command line
//! (`--sim-fault SPEC`, repeatable; the grammar is in `docs/simulator.md`).
//!
//! Each spec becomes a setting of a device model: the sync generator's
//! clock rate or pulse plan, a camera's drop and ignore rates or its
//! silence, an LED board's reply corruption or its cable. Faults with `@T`
//! fire `T` seconds after the dome's first trigger edge, on the
//! [`FaultScheduler`]'s thread, which follows the trigger line as every
//! other device does.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use crate::sync_gen::SimSyncHandle;
use crate::trigger::TriggerEdge;

/// The largest clock rate error a spec may set, in ppm either way (ten
/// times what the sync driver's clock model accepts, so its refusal can be
/// rehearsed too).
pub const MAX_RATE_PPM: i64 = 10_000;
/// The latest `@T` a spec may name: a day.
pub const MAX_AFTER_S: f64 = 86_400.0;
/// The slowest and fastest link `camera-slow-link` may set, frames a second.
pub const SLOW_LINK_FPS: (f64, f64) = (0.1, 10_000.0);
/// The longest `camera-arm-delay` may set, seconds (twice the node's arm
/// timeout, so that timeout can be rehearsed too).
pub const MAX_ARM_DELAY_S: f64 = 120.0;
/// The widest and tallest sensor `camera-size` may set.
pub const MAX_CAMERA_SIDE: u32 = 65_535;

/// One fault of the simulated dome.
#[derive(Debug, Clone, PartialEq)]
pub enum SimFault {
    /// `sync-rate-ppm=N`: the generator's clock runs N ppm fast (negative: slow).
    SyncRatePpm(i64),
    /// `camera-silent=ID[@T]`: the camera stops answering, from T (or from the start).
    CameraSilent {
        camera: u32,
        after: Option<Duration>,
    },
    /// `camera-drop=ID:FRACTION`: that fraction of its frames is exposed but never sent.
    CameraDrop { camera: u32, fraction: f64 },
    /// `camera-ignore-trigger=ID:FRACTION`: that fraction of edges it does not act on.
    CameraIgnoreTrigger { camera: u32, fraction: f64 },
    /// `camera-slow-link=ID:FPS`: its link carries at most FPS frames a
    /// second; the frames it exposes queue in the camera and arrive late,
    /// so a take ends with a backlog still coming.
    CameraSlowLink { camera: u32, fps: f64 },
    /// `camera-arm-delay=ID:SECONDS`: the camera takes that long to accept
    /// its trigger mode when armed (PENDING acks meanwhile), as a camera
    /// busy with a firmware task does.
    CameraArmDelay { camera: u32, delay: Duration },
    /// `camera-size=ID:WxH`: the camera's sensor is W x H whatever the
    /// calibration says (another model at that address, or a changed ROI).
    CameraSize {
        camera: u32,
        width: u32,
        height: u32,
    },
    /// `led-bus-unplug=BUS@T`: the bus's cable is pulled at T.
    LedBusUnplug { bus: u16, after: Duration },
    /// `led-crc-rate=BUS:FRACTION`: that fraction of the bus's replies has a bad CRC.
    LedCrcRate { bus: u16, fraction: f64 },
    /// `sync-stall@T`: the generator reports running but fires nothing from T.
    SyncStall { after: Duration },
    /// `pulse-skip=FRAME`: the pulse of that frame never fires (its counter still advances).
    PulseSkip { frame: u64 },
    /// `sync-unplug@start+T`: the sync generator's USB cable is pulled T
    /// after the dome starts (not after the first trigger: a daemon may
    /// be idle then).
    SyncUnplug { at: Duration },
    /// `sync-replug@start+T`: the cable goes back in T after the dome
    /// starts; the device enumerates again, powered on and unconfigured.
    SyncReplug { at: Duration },
}

/// A spec that does not parse, naming the part and its limit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--sim-fault `{spec}`: {message}")]
pub struct SimFaultError {
    pub spec: String,
    pub message: String,
}

fn parse_after(spec: &str, text: &str) -> Result<Duration, SimFaultError> {
    let err = |message: String| SimFaultError {
        spec: spec.into(),
        message,
    };
    let s: f64 = text
        .parse()
        .map_err(|_| err(format!("@T: `{text}` is not a number of seconds")))?;
    if !(s.is_finite() && (0.0..=MAX_AFTER_S).contains(&s)) {
        return Err(err(format!("@T: {text} s is outside 0..={MAX_AFTER_S} s")));
    }
    Ok(Duration::from_secs_f64(s))
}

fn parse_int<T: FromStr>(spec: &str, what: &str, text: &str) -> Result<T, SimFaultError> {
    text.parse().map_err(|_| SimFaultError {
        spec: spec.into(),
        message: format!("{what}: `{text}` is not a {what} (a non-negative integer in range)"),
    })
}

fn parse_fraction(spec: &str, text: &str) -> Result<f64, SimFaultError> {
    let f: f64 = text.parse().unwrap_or(f64::NAN);
    if !(0.0..=1.0).contains(&f) {
        return Err(SimFaultError {
            spec: spec.into(),
            message: format!("FRACTION: `{text}` is not a number in 0..=1"),
        });
    }
    Ok(f)
}

/// `ID:FRACTION`
fn id_fraction<T: FromStr>(spec: &str, what: &str, v: &str) -> Result<(T, f64), SimFaultError> {
    let (id, f) = v.split_once(':').ok_or_else(|| SimFaultError {
        spec: spec.into(),
        message: format!("expected {what}:FRACTION"),
    })?;
    Ok((parse_int(spec, what, id)?, parse_fraction(spec, f)?))
}

impl FromStr for SimFault {
    type Err = SimFaultError;

    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let err = |message: &str| SimFaultError {
            spec: spec.into(),
            message: message.into(),
        };
        if let Some(t) = spec.strip_prefix("sync-stall@") {
            return Ok(SimFault::SyncStall {
                after: parse_after(spec, t)?,
            });
        }
        for (prefix, unplug) in [("sync-unplug@", true), ("sync-replug@", false)] {
            if let Some(t) = spec.strip_prefix(prefix) {
                let t = t.strip_prefix("start+").ok_or_else(|| {
                    err(&format!(
                        "expected {prefix}start+T (T seconds after the dome starts)"
                    ))
                })?;
                let at = parse_after(spec, t)?;
                return Ok(if unplug {
                    SimFault::SyncUnplug { at }
                } else {
                    SimFault::SyncReplug { at }
                });
            }
        }
        let (name, value) = spec.split_once('=').ok_or_else(|| {
            err("expected NAME=VALUE, sync-stall@T, sync-unplug@start+T or sync-replug@start+T (names: sync-rate-ppm, camera-silent, camera-drop, camera-ignore-trigger, camera-slow-link, camera-arm-delay, camera-size, led-bus-unplug, led-crc-rate, sync-stall, pulse-skip)")
        })?;
        match name {
            "sync-rate-ppm" => {
                let ppm: i64 = value
                    .parse()
                    .map_err(|_| err("N: not an integer number of ppm"))?;
                if ppm.abs() > MAX_RATE_PPM {
                    return Err(err(&format!(
                        "N: {ppm} ppm is outside -{MAX_RATE_PPM}..={MAX_RATE_PPM}"
                    )));
                }
                Ok(SimFault::SyncRatePpm(ppm))
            }
            "camera-silent" => {
                let (id, after) = match value.split_once('@') {
                    Some((id, t)) => (id, Some(parse_after(spec, t)?)),
                    None => (value, None),
                };
                Ok(SimFault::CameraSilent {
                    camera: parse_int(spec, "ID", id)?,
                    after,
                })
            }
            "camera-drop" => {
                let (camera, fraction) = id_fraction(spec, "ID", value)?;
                Ok(SimFault::CameraDrop { camera, fraction })
            }
            "camera-ignore-trigger" => {
                let (camera, fraction) = id_fraction(spec, "ID", value)?;
                Ok(SimFault::CameraIgnoreTrigger { camera, fraction })
            }
            "camera-slow-link" => {
                let (id, fps) = value
                    .split_once(':')
                    .ok_or_else(|| err("expected camera-slow-link=ID:FPS"))?;
                let fps: f64 = fps
                    .parse()
                    .ok()
                    .filter(|v: &f64| v.is_finite())
                    .ok_or_else(|| err("FPS: not a number of frames a second"))?;
                let (min, max) = SLOW_LINK_FPS;
                if !(min..=max).contains(&fps) {
                    return Err(err(&format!("FPS: {fps} is outside {min}..={max}")));
                }
                Ok(SimFault::CameraSlowLink {
                    camera: parse_int(spec, "ID", id)?,
                    fps,
                })
            }
            "camera-arm-delay" => {
                let (id, t) = value
                    .split_once(':')
                    .ok_or_else(|| err("expected camera-arm-delay=ID:SECONDS"))?;
                let seconds: f64 = t.parse().unwrap_or(f64::NAN);
                if !(seconds.is_finite() && (0.0..=MAX_ARM_DELAY_S).contains(&seconds)) {
                    return Err(err(&format!(
                        "SECONDS: `{t}` is outside 0..={MAX_ARM_DELAY_S}"
                    )));
                }
                Ok(SimFault::CameraArmDelay {
                    camera: parse_int(spec, "ID", id)?,
                    delay: Duration::from_secs_f64(seconds),
                })
            }
            "camera-size" => {
                let (id, size) = value
                    .split_once(':')
                    .ok_or_else(|| err("expected camera-size=ID:WxH"))?;
                let (w, h) = size
                    .split_once('x')
                    .ok_or_else(|| err("expected camera-size=ID:WxH"))?;
                let side = |what: &str, text: &str| {
                    parse_int::<u32>(spec, what, text).and_then(|v| {
                        if (1..=MAX_CAMERA_SIDE).contains(&v) {
                            Ok(v)
                        } else {
                            Err(err(&format!(
                                "{what}: {v} is outside 1..={MAX_CAMERA_SIDE}"
                            )))
                        }
                    })
                };
                Ok(SimFault::CameraSize {
                    camera: parse_int(spec, "ID", id)?,
                    width: side("W", w)?,
                    height: side("H", h)?,
                })
            }
            "led-bus-unplug" => {
                let (bus, t) = value
                    .split_once('@')
                    .ok_or_else(|| err("expected led-bus-unplug=BUS@T"))?;
                Ok(SimFault::LedBusUnplug {
                    bus: parse_int(spec, "BUS", bus)?,
                    after: parse_after(spec, t)?,
                })
            }
            "led-crc-rate" => {
                let (bus, fraction) = id_fraction(spec, "BUS", value)?;
                Ok(SimFault::LedCrcRate { bus, fraction })
            }
            "pulse-skip" => Ok(SimFault::PulseSkip {
                frame: parse_int(spec, "FRAME", value)?,
            }),
            _ => Err(err(&format!("unknown fault `{name}`"))),
        }
    }
}

impl fmt::Display for SimFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let at = |d: &Duration| d.as_secs_f64();
        match self {
            SimFault::SyncRatePpm(n) => write!(f, "sync-rate-ppm={n}"),
            SimFault::CameraSilent { camera, after } => match after {
                Some(t) => write!(f, "camera-silent={camera}@{}", at(t)),
                None => write!(f, "camera-silent={camera}"),
            },
            SimFault::CameraDrop { camera, fraction } => {
                write!(f, "camera-drop={camera}:{fraction}")
            }
            SimFault::CameraIgnoreTrigger { camera, fraction } => {
                write!(f, "camera-ignore-trigger={camera}:{fraction}")
            }
            SimFault::CameraSlowLink { camera, fps } => {
                write!(f, "camera-slow-link={camera}:{fps}")
            }
            SimFault::CameraArmDelay { camera, delay } => {
                write!(f, "camera-arm-delay={camera}:{}", at(delay))
            }
            SimFault::CameraSize {
                camera,
                width,
                height,
            } => write!(f, "camera-size={camera}:{width}x{height}"),
            SimFault::LedBusUnplug { bus, after } => {
                write!(f, "led-bus-unplug={bus}@{}", at(after))
            }
            SimFault::LedCrcRate { bus, fraction } => write!(f, "led-crc-rate={bus}:{fraction}"),
            SimFault::SyncStall { after } => write!(f, "sync-stall@{}", at(after)),
            SimFault::SyncUnplug { at: t } => write!(f, "sync-unplug@start+{}", at(t)),
            SimFault::SyncReplug { at: t } => write!(f, "sync-replug@start+{}", at(t)),
            SimFault::PulseSkip { frame } => write!(f, "pulse-skip={frame}"),
        }
    }
}

/// Whether the fault drawn for `index` at `fraction` hits: a fixed hash of
/// `(seed, index)`, so a test can name the frames a rate-based fault takes.
pub fn fault_hits(seed: u64, index: u64, fraction: f64) -> bool {
    if fraction <= 0.0 {
        return false;
    }
    if fraction >= 1.0 {
        return true;
    }
    // splitmix64 of the pair.
    let mut z = seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    ((z >> 11) as f64 / (1u64 << 53) as f64) < fraction
}

/// The seed of camera `id`'s rate-based faults.
pub fn camera_fault_seed(camera: u32) -> u64 {
    0x6361_6d65_7261_0000 ^ u64::from(camera)
}

/// Whether `camera-drop=CAMERA:FRACTION` drops the frame of trigger `index`.
pub fn camera_drops(camera: u32, index: u64, fraction: f64) -> bool {
    fault_hits(camera_fault_seed(camera), index, fraction)
}

/// Whether `camera-ignore-trigger=CAMERA:FRACTION` ignores edge `index`.
pub fn camera_ignores(camera: u32, index: u64, fraction: f64) -> bool {
    fault_hits(camera_fault_seed(camera) ^ 1, index, fraction)
}

/// One action at a time after the first trigger.
#[derive(Debug)]
pub enum TimedAction {
    /// Pull an LED bus's cable: the board closes its pty.
    Unplug { bus: u16, cable: Arc<AtomicBool> },
    /// A camera stops answering.
    Silence { camera: u32, flag: Arc<AtomicBool> },
    /// The generator stalls.
    Stall(SimSyncHandle),
    /// The generator's USB cable is pulled.
    SyncUnplug(SimSyncHandle),
    /// The generator's USB cable goes back in.
    SyncReplug(SimSyncHandle),
}

impl TimedAction {
    fn fire(&self) {
        match self {
            TimedAction::Unplug { cable, .. } => cable.store(true, Ordering::Relaxed),
            TimedAction::Silence { flag, .. } => flag.store(true, Ordering::Relaxed),
            TimedAction::Stall(sync) => sync.set_stalled(true),
            TimedAction::SyncUnplug(sync) => sync.unplug(),
            TimedAction::SyncReplug(sync) => sync.replug(),
        }
    }
}

/// Fires each action `after` the first trigger edge it sees. Its thread
/// ends with the trigger line (the dome) or once every action fired.
#[derive(Debug)]
pub struct FaultScheduler {
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FaultScheduler {
    /// Fires `actions` their time after the first edge on `edges`.
    pub fn start(
        edges: Receiver<TriggerEdge>,
        actions: Vec<(Duration, TimedAction)>,
    ) -> std::io::Result<Self> {
        Self::spawn(edges, actions, From::FirstEdge)
    }

    /// Fires `actions` their time after now (the dome's start).
    pub fn start_now(
        edges: Receiver<TriggerEdge>,
        actions: Vec<(Duration, TimedAction)>,
    ) -> std::io::Result<Self> {
        Self::spawn(edges, actions, From::Now(Instant::now()))
    }

    fn spawn(
        edges: Receiver<TriggerEdge>,
        mut actions: Vec<(Duration, TimedAction)>,
        from: From,
    ) -> std::io::Result<Self> {
        actions.sort_by_key(|(after, _)| *after);
        let thread = std::thread::Builder::new()
            .name("sim-faults".into())
            .spawn(move || run_scheduler(&edges, &actions, from))?;
        Ok(Self {
            thread: Some(thread),
        })
    }
}

/// What a scheduler's times count from.
#[derive(Debug, Clone, Copy)]
enum From {
    FirstEdge,
    Now(Instant),
}

impl Drop for FaultScheduler {
    fn drop(&mut self) {
        // The thread ends when the line's sender goes with the dome; it is
        // not joined here so that dropping the dome never waits on it.
        drop(self.thread.take());
    }
}

fn run_scheduler(edges: &Receiver<TriggerEdge>, actions: &[(Duration, TimedAction)], from: From) {
    if actions.is_empty() {
        return;
    }
    let first = match from {
        From::Now(t) => t,
        From::FirstEdge => {
            if edges.recv().is_err() {
                return;
            }
            Instant::now()
        }
    };
    for (after, action) in actions {
        let deadline = first + *after;
        // Waits on the line itself, so a dome that goes away ends the wait.
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            match edges.recv_timeout(left) {
                Ok(_) | Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return,
            }
        }
        action.fire();
    }
}

/// The faults of a dome sorted by the device they set up.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimFaults {
    pub specs: Vec<SimFault>,
}

impl SimFaults {
    pub fn new(specs: Vec<SimFault>) -> Self {
        Self { specs }
    }

    /// The generator's clock error in ppb (the last `sync-rate-ppm` wins).
    pub fn drift_ppb(&self) -> i64 {
        self.specs
            .iter()
            .rev()
            .find_map(|f| match f {
                SimFault::SyncRatePpm(ppm) => Some(ppm * 1_000),
                _ => None,
            })
            .unwrap_or(0)
    }

    /// Reply CRC corruption rate per bus.
    pub fn crc_rates(&self) -> BTreeMap<u16, f64> {
        self.specs
            .iter()
            .filter_map(|f| match f {
                SimFault::LedCrcRate { bus, fraction } => Some((*bus, *fraction)),
                _ => None,
            })
            .collect()
    }

    /// (drop rate, ignore-trigger rate) per camera.
    pub fn camera_rates(&self) -> BTreeMap<u32, (f64, f64)> {
        let mut out: BTreeMap<u32, (f64, f64)> = BTreeMap::new();
        for f in &self.specs {
            match f {
                SimFault::CameraDrop { camera, fraction } => {
                    out.entry(*camera).or_default().0 = *fraction;
                }
                SimFault::CameraIgnoreTrigger { camera, fraction } => {
                    out.entry(*camera).or_default().1 = *fraction;
                }
                _ => {}
            }
        }
        out
    }

    /// Each slow-linked camera's frames a second.
    pub fn camera_link_fps(&self) -> BTreeMap<u32, f64> {
        self.specs
            .iter()
            .filter_map(|f| match f {
                SimFault::CameraSlowLink { camera, fps } => Some((*camera, *fps)),
                _ => None,
            })
            .collect()
    }

    /// Each arm-delayed camera's delay.
    pub fn camera_arm_delays(&self) -> BTreeMap<u32, Duration> {
        self.specs
            .iter()
            .filter_map(|f| match f {
                SimFault::CameraArmDelay { camera, delay } => Some((*camera, *delay)),
                _ => None,
            })
            .collect()
    }

    /// Each resized camera's sensor (width, height).
    pub fn camera_sizes(&self) -> BTreeMap<u32, (u32, u32)> {
        self.specs
            .iter()
            .filter_map(|f| match f {
                SimFault::CameraSize {
                    camera,
                    width,
                    height,
                } => Some((*camera, (*width, *height))),
                _ => None,
            })
            .collect()
    }

    pub fn skipped_pulses(&self) -> Vec<u64> {
        self.specs
            .iter()
            .filter_map(|f| match f {
                SimFault::PulseSkip { frame } => Some(*frame),
                _ => None,
            })
            .collect()
    }

    /// Every camera and bus a spec names, for checking against the dome.
    pub fn named_devices(&self) -> (Vec<u32>, Vec<u16>) {
        let mut cameras = Vec::new();
        let mut buses = Vec::new();
        for f in &self.specs {
            match f {
                SimFault::CameraSilent { camera, .. }
                | SimFault::CameraDrop { camera, .. }
                | SimFault::CameraIgnoreTrigger { camera, .. }
                | SimFault::CameraSlowLink { camera, .. }
                | SimFault::CameraArmDelay { camera, .. }
                | SimFault::CameraSize { camera, .. } => cameras.push(*camera),
                SimFault::LedBusUnplug { bus, .. } | SimFault::LedCrcRate { bus, .. } => {
                    buses.push(*bus)
                }
                _ => {}
            }
        }
        (cameras, buses)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(spec: &str, expected: SimFault) {
        let parsed: SimFault = spec.parse().unwrap();
        assert_eq!(parsed, expected, "{spec}");
        assert_eq!(parsed.to_string().parse::<SimFault>().unwrap(), expected);
    }

    #[test]
    fn every_spec_of_the_grammar_parses() {
        let s = Duration::from_secs_f64;
        check("sync-rate-ppm=-500", SimFault::SyncRatePpm(-500));
        check(
            "camera-silent=5",
            SimFault::CameraSilent {
                camera: 5,
                after: None,
            },
        );
        check(
            "camera-silent=5@1.5",
            SimFault::CameraSilent {
                camera: 5,
                after: Some(s(1.5)),
            },
        );
        check(
            "camera-drop=3:0.25",
            SimFault::CameraDrop {
                camera: 3,
                fraction: 0.25,
            },
        );
        check(
            "camera-ignore-trigger=2:0.1",
            SimFault::CameraIgnoreTrigger {
                camera: 2,
                fraction: 0.1,
            },
        );
        check(
            "led-bus-unplug=4@2",
            SimFault::LedBusUnplug {
                bus: 4,
                after: s(2.0),
            },
        );
        check(
            "led-crc-rate=1:0.5",
            SimFault::LedCrcRate {
                bus: 1,
                fraction: 0.5,
            },
        );
        check(
            "camera-slow-link=1:2.5",
            SimFault::CameraSlowLink {
                camera: 1,
                fps: 2.5,
            },
        );
        check(
            "camera-arm-delay=2:5",
            SimFault::CameraArmDelay {
                camera: 2,
                delay: s(5.0),
            },
        );
        check(
            "camera-size=4:256x128",
            SimFault::CameraSize {
                camera: 4,
                width: 256,
                height: 128,
            },
        );
        check("sync-stall@0.5", SimFault::SyncStall { after: s(0.5) });
        check("sync-unplug@start+1.5", SimFault::SyncUnplug { at: s(1.5) });
        check("sync-replug@start+3", SimFault::SyncReplug { at: s(3.0) });
        check("pulse-skip=45", SimFault::PulseSkip { frame: 45 });
    }

    #[test]
    fn bad_specs_name_the_part_and_its_limit() {
        for (spec, needle) in [
            ("sync-rate-ppm=20000", "-10000..=10000"),
            ("sync-rate-ppm=fast", "N:"),
            ("camera-drop=3:1.5", "0..=1"),
            ("camera-drop=3:NaN", "0..=1"),
            ("camera-drop=3", "ID:FRACTION"),
            ("camera-silent=-1", "ID:"),
            ("led-bus-unplug=4", "BUS@T"),
            ("led-bus-unplug=4@1e20", "0..=86400"),
            ("sync-stall@-1", "0..=86400"),
            ("sync-unplug@2", "sync-unplug@start+T"),
            ("sync-replug@start+1e9", "0..=86400"),
            ("sync-stall@inf", "0..=86400"),
            ("pulse-skip=x", "FRAME:"),
            ("camera-slow-link=1", "ID:FPS"),
            ("camera-slow-link=1:0", "0.1..=10000"),
            ("camera-slow-link=1:inf", "FPS:"),
            ("camera-arm-delay=1", "ID:SECONDS"),
            ("camera-arm-delay=1:500", "0..=120"),
            ("camera-size=1:0x4", "1..=65535"),
            ("camera-size=1:64", "ID:WxH"),
            ("smoke=1", "unknown fault"),
            ("nothing", "NAME=VALUE"),
        ] {
            let e = spec.parse::<SimFault>().unwrap_err();
            assert!(e.to_string().contains(needle), "{spec}: {e}");
            assert!(e.to_string().contains(spec), "{spec}: {e}");
        }
    }

    #[test]
    fn rate_faults_hit_about_their_fraction_and_always_the_same_frames() {
        let hits = |f| (0..10_000).filter(|i| fault_hits(7, *i, f)).count();
        assert_eq!(hits(0.0), 0);
        assert_eq!(hits(1.0), 10_000);
        let quarter = hits(0.25);
        assert!((2_300..2_700).contains(&quarter), "{quarter}");
        let a: Vec<u64> = (0..100).filter(|i| fault_hits(7, *i, 0.3)).collect();
        let b: Vec<u64> = (0..100).filter(|i| fault_hits(7, *i, 0.3)).collect();
        let c: Vec<u64> = (0..100).filter(|i| fault_hits(8, *i, 0.3)).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
