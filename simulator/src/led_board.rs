//! Emulated LED controller boards, one pseudo-terminal per RS-485 bus.
//!
//! The driver opens the pty's slave side (`/dev/pts/N`) through
//! `serialport` exactly as it would a USB RS-485 adapter. One thread per bus
//! plays every controller on it: it decodes frames, replies when addressed,
//! keeps each controller's ring and latches the next step on each
//! [`TriggerEdge`] into the [`LatchedLog`]. Ptys do not throttle, so the
//! board models wire time: a byte is not processed before it could have
//! arrived at the configured baud, and a reply is not delivered before it
//! could have been sent.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, TryRecvError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use lightstage_drivers::led::protocol::{
    self, BROADCAST, Decoded, Frame, FrameDecoder, Identity, Message, NackCode, StepLevels,
    Telemetry, flags,
};
use lightstage_schemas::DomeCalibration;

use crate::latched::{LatchedChannel, LatchedLog, Recorder};
use crate::trigger::{TriggerEdge, TriggerLine};

/// Faults of one controller.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ControllerFaults {
    /// Never replies (a dead or unpowered controller).
    pub silent: bool,
    /// Replies this late.
    pub reply_delay_ms: u64,
    /// Fraction of replies sent with a bad CRC, drawn from the board's seed.
    pub corrupt_crc_rate: f64,
    /// Fraction of LOAD frames this controller misses (as if noise had
    /// broken their CRC on the way in), drawn from the board's seed.
    pub lost_load_rate: f64,
    /// Fraction of replies cut off half way (a brown-out mid-frame), drawn
    /// from the board's seed.
    pub truncate_rate: f64,
}

/// How one bus's board behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardConfig {
    pub baud: u32,
    pub ring_capacity: u16,
    pub firmware: u16,
    /// Chance that 1-4 garbage bytes go on the wire before a reply.
    pub garbage_rate: f64,
    pub seed: u64,
    pub faults: BTreeMap<u8, ControllerFaults>,
}

impl Default for BoardConfig {
    fn default() -> Self {
        Self {
            baud: 3_000_000,
            ring_capacity: 256,
            firmware: 0x0100,
            garbage_rate: 0.0,
            seed: 1,
            faults: BTreeMap::new(),
        }
    }
}

/// What a board did, for comparing with the driver's statistics.
#[derive(Debug, Default)]
struct Counters {
    frames_received: AtomicU64,
    bad_frames_received: AtomicU64,
    replies_sent: AtomicU64,
    replies_corrupted: AtomicU64,
    replies_withheld: AtomicU64,
    replies_delayed: AtomicU64,
    garbage_bytes: AtomicU64,
    underruns: AtomicU64,
    triggers_latched: AtomicU64,
    loads_lost: AtomicU64,
    replies_truncated: AtomicU64,
    lit_outputs: AtomicU64,
    loaded_until: AtomicU64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BoardStats {
    pub frames_received: u64,
    pub bad_frames_received: u64,
    pub replies_sent: u64,
    pub replies_corrupted: u64,
    pub replies_withheld: u64,
    pub replies_delayed: u64,
    /// Non-delimiter garbage bytes put on the wire.
    pub garbage_bytes: u64,
    pub underruns: u64,
    pub triggers_latched: u64,
    /// LOAD frames a controller missed (summed over controllers).
    pub loads_lost: u64,
    pub replies_truncated: u64,
    /// Channels driven above zero right now (after the last frame or edge
    /// the board handled): what a light meter on the bus would see.
    pub lit_outputs: u64,
    /// Steps every armed controller of the board holds or has latched (the
    /// lowest `loaded_until`; 0 with none armed): a test stepping the sync
    /// generator fires no further than this, so no ring runs dry.
    pub loaded_until: u64,
}

/// One controller: its address and its channels (with the light wired to
/// each, if known).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerSpec {
    pub address: u8,
    pub channels: Vec<(u8, Option<u32>)>,
}

#[derive(Debug)]
struct Controller {
    spec: ControllerSpec,
    faults: ControllerFaults,
    limits: Vec<u16>,
    outputs: Vec<u16>,
    ring: VecDeque<Vec<u16>>,
    loaded_until: u32,
    steps_latched: u32,
    armed: bool,
    error_flags: u16,
    underruns: u16,
}

impl Controller {
    fn channel_index(&self, channel: u8) -> Option<usize> {
        self.spec.channels.iter().position(|(c, _)| *c == channel)
    }

    /// This controller's levels in `step`, with over-limit channels dark.
    fn own_levels(&mut self, step: &StepLevels) -> (Vec<u16>, bool) {
        let mut levels = vec![0u16; self.spec.channels.len()];
        match step {
            StepLevels::All(level) => levels.iter_mut().for_each(|l| *l = *level),
            StepLevels::Sparse(entries) => {
                for e in entries.iter().filter(|e| e.address == self.spec.address) {
                    if let Some(i) = self.channel_index(e.channel) {
                        levels[i] = e.level;
                    }
                }
            }
        }
        let mut over = false;
        for (l, limit) in levels.iter_mut().zip(&self.limits) {
            if *l > *limit {
                *l = 0;
                over = true;
            }
        }
        if over {
            self.error_flags |= flags::OVER_LIMIT;
        }
        (levels, over)
    }

    fn telemetry(&self, capacity: u16) -> Telemetry {
        Telemetry {
            steps_latched: self.steps_latched,
            loaded_until: self.loaded_until,
            ring_fill: self.ring.len() as u16,
            ring_capacity: capacity,
            temperature_centi_c: 3000,
            error_flags: self.error_flags,
            underruns: self.underruns,
        }
    }

    /// Applies a message; returns the reply it deserves if addressed.
    fn apply(&mut self, message: &Message, config: &BoardConfig) -> Option<Message> {
        let command = message.command();
        let ack = Some(Message::Ack { command });
        match message {
            Message::Identify => Some(Message::Identity(Identity {
                firmware: config.firmware,
                channels: self.spec.channels.len() as u8,
                ring_capacity: config.ring_capacity,
            })),
            Message::Status => Some(Message::Telemetry(self.telemetry(config.ring_capacity))),
            Message::SetLevels(step) => {
                let (levels, over) = self.own_levels(step);
                self.outputs = levels;
                if over {
                    Some(Message::Nack {
                        command,
                        code: NackCode::OverLimit,
                    })
                } else {
                    ack
                }
            }
            Message::Load { first_step, steps } => {
                if !self.armed {
                    return ack;
                }
                if *first_step > self.loaded_until {
                    self.error_flags |= flags::SEQUENCE_GAP;
                    return ack;
                }
                let skip = (self.loaded_until - first_step) as usize;
                for step in steps.iter().skip(skip) {
                    if self.ring.len() >= usize::from(config.ring_capacity) {
                        self.error_flags |= flags::OVERFLOW;
                        break;
                    }
                    let (levels, _) = self.own_levels(step);
                    self.ring.push_back(levels);
                    self.loaded_until += 1;
                }
                ack
            }
            Message::Arm => {
                self.ring.clear();
                self.loaded_until = 0;
                self.steps_latched = 0;
                self.error_flags = 0;
                self.underruns = 0;
                self.outputs.iter_mut().for_each(|l| *l = 0);
                self.armed = true;
                ack
            }
            Message::Abort => {
                self.ring.clear();
                self.outputs.iter_mut().for_each(|l| *l = 0);
                self.armed = false;
                ack
            }
            Message::SetLimits { channel, max_level } => match self.channel_index(*channel) {
                Some(i) => {
                    self.limits[i] = *max_level;
                    ack
                }
                None => Some(Message::Nack {
                    command,
                    code: NackCode::BadChannel,
                }),
            },
            // Replies from other controllers are not for us.
            _ => None,
        }
    }
}

#[derive(Debug)]
struct Control {
    stop: AtomicBool,
    unplug: Arc<AtomicBool>,
}

/// One bus's worth of emulated controllers, served on a pty.
#[derive(Debug)]
pub struct LedBoard {
    bus: u16,
    baud: u32,
    path: PathBuf,
    control: Arc<Control>,
    counters: Arc<Counters>,
    thread: Option<JoinHandle<()>>,
}

struct Board {
    bus: u16,
    controllers: Vec<Controller>,
    by_address: HashMap<u8, usize>,
    config: BoardConfig,
    rng: u64,
    decoder: FrameDecoder,
    master: File,
    /// Keeps the slave side open so the master never sees a hang-up while
    /// no driver has the port open.
    _slave: File,
    byte_time: Duration,
    wire_clock: Instant,
    delayed: Vec<(Instant, Vec<u8>)>,
    counters: Arc<Counters>,
    /// Never waits for the log's lock: this loop answers the bus.
    recorder: Recorder,
    trigger: Receiver<TriggerEdge>,
    control: Arc<Control>,
}

fn wait_until(deadline: Instant) {
    let now = Instant::now();
    if deadline > now {
        // Models wire time; nothing waits on this to synchronise.
        std::thread::sleep(deadline - now);
    }
}

impl Board {
    fn random(&mut self) -> u64 {
        // splitmix64: a seeded, dependency-free stream.
        self.rng = self.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.rng;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn chance(&mut self, rate: f64) -> bool {
        rate > 0.0 && ((self.random() >> 11) as f64 / (1u64 << 53) as f64) < rate
    }

    fn run(mut self) {
        let mut buf = [0u8; 4096];
        loop {
            if self.control.stop.load(Ordering::Relaxed)
                || self.control.unplug.load(Ordering::Relaxed)
            {
                // Dropping `self` closes the master: the driver sees an unplug.
                return;
            }
            self.latch_triggers();
            self.recorder.flush();
            self.send_due_replies();
            let timeout_ms = self
                .delayed
                .iter()
                .map(|(due, _)| due.saturating_duration_since(Instant::now()).as_millis() as u16)
                .min()
                .unwrap_or(1)
                .clamp(0, 1);
            let mut fds = [nix::poll::PollFd::new(
                self.master.as_fd(),
                nix::poll::PollFlags::POLLIN,
            )];
            match nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(timeout_ms)) {
                Ok(0) => continue,
                Ok(_) => {}
                Err(nix::errno::Errno::EINTR) => continue,
                Err(_) => return,
            }
            let n = match self.master.read(&mut buf) {
                Ok(0) => continue,
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                // EIO: no slave open right now; keep serving.
                Err(_) => {
                    std::thread::yield_now();
                    continue;
                }
            };
            self.receive(&buf[..n]);
        }
    }

    /// Processes bytes no faster than they could have crossed the wire.
    fn receive(&mut self, bytes: &[u8]) {
        let start = self.wire_clock.max(Instant::now());
        let mut done = 0;
        for (i, &b) in bytes.iter().enumerate() {
            if b != 0 {
                continue;
            }
            wait_until(start + self.byte_time * (i as u32 + 1));
            self.feed(&bytes[done..=i]);
            done = i + 1;
            // Replies written meanwhile moved the wire clock on.
        }
        self.wire_clock = (start + self.byte_time * bytes.len() as u32).max(self.wire_clock);
        if done < bytes.len() {
            self.feed(&bytes[done..]);
        }
    }

    fn feed(&mut self, bytes: &[u8]) {
        let mut decoded = Vec::new();
        self.decoder.push(bytes, |d| decoded.push(d));
        for d in decoded {
            match d {
                Decoded::Frame(frame) => {
                    // Edges fired before this frame arrived come first, as on
                    // a wire where the edge would have been seen already.
                    self.latch_triggers();
                    self.counters
                        .frames_received
                        .fetch_add(1, Ordering::Relaxed);
                    self.handle(frame);
                    self.update_lit();
                    self.update_loaded();
                }
                Decoded::Error { .. } => {
                    self.counters
                        .bad_frames_received
                        .fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    fn handle(&mut self, frame: Frame) {
        if frame.message.is_reply() {
            return;
        }
        if frame.address == BROADCAST {
            let is_load = matches!(frame.message, Message::Load { .. });
            for i in 0..self.controllers.len() {
                let rate = self.controllers[i].faults.lost_load_rate;
                if is_load && self.chance(rate) {
                    self.counters.loads_lost.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                self.controllers[i].apply(&frame.message, &self.config);
            }
            return;
        }
        let Some(&i) = self.by_address.get(&frame.address) else {
            return;
        };
        let reply = self.controllers[i].apply(&frame.message, &self.config);
        if let Some(message) = reply {
            let faults = self.controllers[i].faults.clone();
            self.reply(frame.address, frame.seq, message, &faults);
        }
    }

    fn reply(&mut self, address: u8, seq: u8, message: Message, faults: &ControllerFaults) {
        if faults.silent {
            self.counters
                .replies_withheld
                .fetch_add(1, Ordering::Relaxed);
            return;
        }
        let frame = Frame {
            address,
            seq,
            message,
        };
        let Ok(mut raw) = protocol::encode_raw(&frame) else {
            return;
        };
        if self.chance(faults.corrupt_crc_rate) {
            if let Some(last) = raw.last_mut() {
                *last ^= 0x5A;
            }
            self.counters
                .replies_corrupted
                .fetch_add(1, Ordering::Relaxed);
        }
        let mut wire = Vec::with_capacity(raw.len() + 12);
        if self.chance(self.config.garbage_rate) {
            let len = 1 + (self.random() % 4) as usize;
            for _ in 0..len {
                let b = self.random() as u8;
                if b != 0 {
                    self.counters.garbage_bytes.fetch_add(1, Ordering::Relaxed);
                }
                wire.push(b);
            }
        }
        wire.push(0);
        protocol::cobs_encode(&raw, &mut wire);
        wire.push(0);
        if self.chance(faults.truncate_rate) {
            // No trailing delimiter: the partial frame sits in the driver's
            // decoder until the next frame's leading delimiter ends it.
            wire.truncate(wire.len() / 2);
            self.counters
                .replies_truncated
                .fetch_add(1, Ordering::Relaxed);
        }
        if faults.reply_delay_ms > 0 {
            self.counters
                .replies_delayed
                .fetch_add(1, Ordering::Relaxed);
            let due = Instant::now() + Duration::from_millis(faults.reply_delay_ms);
            self.delayed.push((due, wire));
        } else {
            self.transmit(&wire);
        }
    }

    fn transmit(&mut self, wire: &[u8]) {
        let end = self.wire_clock.max(Instant::now()) + self.byte_time * wire.len() as u32;
        wait_until(end);
        self.wire_clock = end;
        if self.master.write_all(wire).is_ok() {
            self.counters.replies_sent.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn send_due_replies(&mut self) {
        let now = Instant::now();
        let (due, later): (Vec<_>, Vec<_>) = std::mem::take(&mut self.delayed)
            .into_iter()
            .partition(|(t, _)| *t <= now);
        self.delayed = later;
        for (_, wire) in due {
            self.transmit(&wire);
        }
    }

    fn latch_triggers(&mut self) {
        loop {
            match self.trigger.try_recv() {
                Ok(edge) => self.latch(edge),
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return,
            }
        }
    }

    fn update_loaded(&self) {
        let loaded = self
            .controllers
            .iter()
            .filter(|c| c.armed)
            .map(|c| u64::from(c.loaded_until))
            .min()
            .unwrap_or(0);
        self.counters.loaded_until.store(loaded, Ordering::Relaxed);
    }

    fn update_lit(&self) {
        let lit = self
            .controllers
            .iter()
            .flat_map(|c| &c.outputs)
            .filter(|l| **l > 0)
            .count();
        self.counters
            .lit_outputs
            .store(lit as u64, Ordering::Relaxed);
    }

    /// Every edge the bus sees is recorded, armed or not: a disarmed bus is
    /// dark at that edge, and a rendered camera triggered then (the last
    /// frames of an aborted take) must see it dark at once rather than
    /// wait out its latch timeout and arrive too late for the host.
    fn latch(&mut self, edge: TriggerEdge) {
        let armed = self.controllers.iter().any(|c| c.armed);
        let mut channels = Vec::new();
        let mut underruns = Vec::new();
        for c in &mut self.controllers {
            if c.armed {
                match c.ring.pop_front() {
                    Some(levels) => c.outputs = levels,
                    None => {
                        // Dark rather than stale: a missing step must not
                        // leave the last one lit.
                        c.outputs.iter_mut().for_each(|l| *l = 0);
                        c.error_flags |= flags::UNDERRUN;
                        c.underruns = c.underruns.saturating_add(1);
                        underruns.push(c.spec.address);
                        self.counters.underruns.fetch_add(1, Ordering::Relaxed);
                    }
                }
                c.steps_latched += 1;
            }
            for ((channel, light), level) in c.spec.channels.iter().zip(&c.outputs) {
                channels.push(LatchedChannel {
                    light: *light,
                    bus: self.bus,
                    address: c.spec.address,
                    channel: *channel,
                    level: *level,
                });
            }
        }
        if armed {
            self.counters
                .triggers_latched
                .fetch_add(1, Ordering::Relaxed);
        }
        self.update_lit();
        self.recorder.record(edge.index, channels, underruns);
    }
}

fn open_pty() -> std::io::Result<(File, File, PathBuf)> {
    let pty = nix::pty::openpty(None, None).map_err(std::io::Error::from)?;
    // Raw mode now: until the driver opens the port, the line discipline
    // would otherwise echo and translate bytes.
    let mut t = nix::sys::termios::tcgetattr(&pty.slave).map_err(std::io::Error::from)?;
    nix::sys::termios::cfmakeraw(&mut t);
    nix::sys::termios::tcsetattr(&pty.slave, nix::sys::termios::SetArg::TCSANOW, &t)
        .map_err(std::io::Error::from)?;
    let path = nix::unistd::ttyname(&pty.slave).map_err(std::io::Error::from)?;
    Ok((File::from(pty.master), File::from(pty.slave), path))
}

impl LedBoard {
    /// Serves `controllers` on a new pty; the board latches on `trigger`.
    pub fn spawn(
        bus: u16,
        controllers: Vec<ControllerSpec>,
        config: BoardConfig,
        trigger: Receiver<TriggerEdge>,
        log: Arc<LatchedLog>,
    ) -> std::io::Result<Self> {
        let (master, slave, path) = open_pty()?;
        let control = Arc::new(Control {
            stop: AtomicBool::new(false),
            unplug: Arc::new(AtomicBool::new(false)),
        });
        let counters = Arc::new(Counters::default());
        let baud = config.baud;
        let controllers: Vec<Controller> = controllers
            .into_iter()
            .map(|spec| Controller {
                faults: config
                    .faults
                    .get(&spec.address)
                    .cloned()
                    .unwrap_or_default(),
                limits: vec![protocol::LEVEL_FULL; spec.channels.len()],
                outputs: vec![0; spec.channels.len()],
                ring: VecDeque::with_capacity(usize::from(config.ring_capacity)),
                loaded_until: 0,
                steps_latched: 0,
                armed: false,
                error_flags: 0,
                underruns: 0,
                spec,
            })
            .collect();
        let board = Board {
            bus,
            by_address: controllers
                .iter()
                .enumerate()
                .map(|(i, c)| (c.spec.address, i))
                .collect(),
            controllers,
            rng: config.seed ^ (u64::from(bus) << 32),
            byte_time: Duration::from_nanos(protocol::byte_time_ns(config.baud)),
            config,
            decoder: FrameDecoder::new(),
            master,
            _slave: slave,
            wire_clock: Instant::now(),
            delayed: Vec::new(),
            counters: Arc::clone(&counters),
            recorder: Recorder::new(log, bus),
            trigger,
            control: Arc::clone(&control),
        };
        let thread = std::thread::Builder::new()
            .name(format!("led-board-{bus}"))
            .spawn(move || board.run())?;
        Ok(Self {
            bus,
            baud,
            path,
            control,
            counters,
            thread: Some(thread),
        })
    }

    pub fn bus(&self) -> u16 {
        self.bus
    }

    /// The pty slave the driver opens, e.g. `/dev/pts/7`.
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn uri(&self) -> String {
        format!("serial://{}?baud={}", self.path.display(), self.baud)
    }

    pub fn stats(&self) -> BoardStats {
        let c = &self.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        BoardStats {
            frames_received: get(&c.frames_received),
            bad_frames_received: get(&c.bad_frames_received),
            replies_sent: get(&c.replies_sent),
            replies_corrupted: get(&c.replies_corrupted),
            replies_withheld: get(&c.replies_withheld),
            replies_delayed: get(&c.replies_delayed),
            garbage_bytes: get(&c.garbage_bytes),
            underruns: get(&c.underruns),
            triggers_latched: get(&c.triggers_latched),
            loads_lost: get(&c.loads_lost),
            replies_truncated: get(&c.replies_truncated),
            lit_outputs: get(&c.lit_outputs),
            loaded_until: get(&c.loaded_until),
        }
    }

    /// The board's cable: storing `true` pulls it (the board closes its pty
    /// and stops), from any thread.
    pub fn cable(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.control.unplug)
    }

    /// Pulls the cable: closes the pty and stops the board. Returns once the
    /// pty is closed.
    pub fn unplug(&mut self) {
        self.control.unplug.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for LedBoard {
    fn drop(&mut self) {
        self.control.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// `(channel, light)` pairs of one controller.
type Channels = Vec<(u8, Option<u32>)>;

/// Controllers of every bus of `dome`, by bus.
pub fn controllers_by_bus(dome: &DomeCalibration) -> BTreeMap<u16, Vec<ControllerSpec>> {
    let mut by_bus: BTreeMap<u16, BTreeMap<u8, Channels>> = BTreeMap::new();
    // A light with `dmx` hangs on a DMX output, not on a bus.
    for light in dome.lights.iter().filter(|l| l.dmx.is_none()) {
        // Lights the protocol cannot address are left out; the driver
        // refuses such a calibration with a typed error.
        let (Ok(address), Ok(channel)) = (u8::try_from(light.address), u8::try_from(light.channel))
        else {
            continue;
        };
        by_bus
            .entry(light.bus)
            .or_default()
            .entry(address)
            .or_default()
            .push((channel, Some(light.id)));
    }
    by_bus
        .into_iter()
        .map(|(bus, ctrls)| {
            let specs = ctrls
                .into_iter()
                .map(|(address, mut channels)| {
                    channels.sort_unstable();
                    ControllerSpec { address, channels }
                })
                .collect();
            (bus, specs)
        })
        .collect()
}

/// Every bus of a dome, each on its own pty, sharing one latched log.
#[derive(Debug)]
pub struct SimLedDome {
    pub boards: Vec<LedBoard>,
    pub log: Arc<LatchedLog>,
    /// How each bus's board was made, to make it again on a replug.
    made: BTreeMap<u16, (Vec<ControllerSpec>, BoardConfig)>,
    trigger: Arc<TriggerLine>,
}

impl SimLedDome {
    /// Starts one board per bus of `dome`; `config(bus)` sets each up.
    pub fn start(
        dome: &DomeCalibration,
        trigger: &Arc<TriggerLine>,
        config: impl Fn(u16) -> BoardConfig,
    ) -> std::io::Result<Self> {
        let log = LatchedLog::new();
        let by_bus = controllers_by_bus(dome);
        log.set_expected_buses(by_bus.len());
        let made: BTreeMap<u16, (Vec<ControllerSpec>, BoardConfig)> = by_bus
            .into_iter()
            .map(|(bus, specs)| (bus, (specs, config(bus))))
            .collect();
        let boards = made
            .iter()
            .map(|(bus, (specs, config))| {
                LedBoard::spawn(
                    *bus,
                    specs.clone(),
                    config.clone(),
                    trigger.subscribe(),
                    Arc::clone(&log),
                )
            })
            .collect::<std::io::Result<Vec<_>>>()?;
        Ok(Self {
            boards,
            log,
            made,
            trigger: Arc::clone(trigger),
        })
    }

    /// Plugs bus `bus`'s cable back in: its board, unplugged or not, is
    /// replaced by a new one on a new pty (a new `/dev/pts/N`, as a USB
    /// adapter plugged in again gets a new `/dev/ttyUSBN`). Returns the new
    /// board's path.
    pub fn replug(&mut self, bus: u16) -> std::io::Result<std::path::PathBuf> {
        let (specs, config) = self.made.get(&bus).cloned().ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("the dome has no bus {bus}"),
            )
        })?;
        let board = LedBoard::spawn(
            bus,
            specs,
            config,
            self.trigger.subscribe(),
            Arc::clone(&self.log),
        )?;
        let path = board.path().to_path_buf();
        match self.boards.iter_mut().find(|b| b.bus == bus) {
            // Dropping the old board ends its thread and closes its pty.
            Some(old) => *old = board,
            None => self.boards.push(board),
        }
        Ok(path)
    }

    pub fn board(&self, bus: u16) -> Option<&LedBoard> {
        self.boards.iter().find(|b| b.bus == bus)
    }
}
