//! Rig level: plan steps to per-bus sparse steps, and credit-based streaming
//! of several buses in parallel (one thread per bus).

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use crate::thread::{SpawnError, spawn_with};
use std::time::{Duration, Instant};

use lightstage_schemas::{DomeCalibration, PlanStep};

use super::driver::{BusStats, LedBus, LedError};
use super::protocol::{
    CRC_LEN, Entry, HEADER_LEN, LOAD_HEADER_LEN, MAX_ADDRESS, MAX_RAW_FRAME_LEN, StepLevels, flags,
    level_code,
};
use super::transport::Transport;

/// Where a light is wired.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct LightAddress {
    pub bus: u16,
    pub address: u8,
    pub channel: u8,
}

/// One bus's share of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct BusPlan {
    pub bus: u16,
    /// Controller addresses on this bus, ascending.
    pub addresses: Vec<u8>,
    pub steps: Vec<StepLevels>,
}

/// Wiring of every light of the dome on an RS-485 bus (a light with `dmx`
/// is on a DMX output instead), checked to fit the protocol.
pub fn light_addresses(dome: &DomeCalibration) -> Result<BTreeMap<u32, LightAddress>, LedError> {
    let mut map = BTreeMap::new();
    for light in dome.lights.iter().filter(|l| l.dmx.is_none()) {
        let address = u8::try_from(light.address)
            .ok()
            .filter(|a| (1..=MAX_ADDRESS).contains(a))
            .ok_or(LedError::BadAddress {
                bus: light.bus,
                address: light.address,
            })?;
        let channel = u8::try_from(light.channel).map_err(|_| LedError::BadChannel {
            light: light.id,
            channel: light.channel,
        })?;
        map.insert(
            light.id,
            LightAddress {
                bus: light.bus,
                address,
                channel,
            },
        );
    }
    Ok(map)
}

/// Checks every level of every step (0..=1 and the light's `max_level`)
/// before anything is encoded.
pub fn validate_steps(dome: &DomeCalibration, steps: &[PlanStep]) -> Result<(), LedError> {
    for (index, step) in steps.iter().enumerate() {
        if step.lights.len() != step.levels.len() {
            return Err(LedError::MismatchedStep {
                index,
                lights: step.lights.len(),
                levels: step.levels.len(),
            });
        }
        for (&light, &level) in step.lights.iter().zip(&step.levels) {
            let l = dome.light(light).ok_or(LedError::UnknownLight { light })?;
            if !(level.is_finite() && (0.0..=1.0).contains(&level)) {
                return Err(LedError::LevelOutOfRange { light, level });
            }
            if level > l.max_level {
                return Err(LedError::AboveMaxLevel {
                    light,
                    level,
                    max_level: l.max_level,
                });
            }
        }
    }
    Ok(())
}

/// Splits plan steps into per-bus sparse steps. A step that lights every
/// light of a bus at one level uses the compact `All` form there.
pub fn plan_buses(dome: &DomeCalibration, steps: &[PlanStep]) -> Result<Vec<BusPlan>, LedError> {
    validate_steps(dome, steps)?;
    let splitter = BusSplitter::new(dome)?;
    let mut plans: Vec<BusPlan> = splitter
        .buses()
        .into_iter()
        .map(|bus| BusPlan {
            bus,
            addresses: splitter.addresses(bus).to_vec(),
            steps: Vec::with_capacity(steps.len()),
        })
        .collect();
    for (index, step) in steps.iter().enumerate() {
        for (plan, (_, levels)) in plans.iter_mut().zip(splitter.split(index, step)?) {
            plan.steps.push(levels);
        }
    }
    Ok(plans)
}

/// How the host streams steps ahead of the trigger.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamConfig {
    /// Most steps per LOAD frame.
    pub batch_steps: usize,
    /// Pause between polls while nothing changes (ring full, waiting for
    /// triggers), so an idle bus does not spin the host CPU.
    pub idle_poll_interval_us: u64,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            batch_steps: 64,
            idle_poll_interval_us: 200,
        }
    }
}

/// What a bus reported when its stream ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamReport {
    pub steps: u64,
    pub status_polls: u64,
    pub load_frames: u64,
    pub stats: BusStats,
}

/// One bus's steps, produced in order as the stream needs them, so a
/// take of any length streams in bounded memory.
pub trait StepSource {
    /// Steps in the whole stream.
    fn total(&self) -> u64;
    /// The next step. Called at most [`StepSource::total`] times.
    fn next_step(&mut self) -> Result<StepLevels, LedError>;
}

/// A source over steps already in memory.
#[derive(Debug)]
pub struct VecSteps {
    steps: std::vec::IntoIter<StepLevels>,
    total: u64,
}

impl VecSteps {
    pub fn new(steps: Vec<StepLevels>) -> Self {
        let total = steps.len() as u64;
        Self {
            steps: steps.into_iter(),
            total,
        }
    }
}

impl StepSource for VecSteps {
    fn total(&self) -> u64 {
        self.total
    }
    fn next_step(&mut self) -> Result<StepLevels, LedError> {
        // `stream_source` never asks for more than `total`.
        Ok(self.steps.next().unwrap_or(StepLevels::All(0)))
    }
}

impl<S: StepSource + ?Sized> StepSource for Box<S> {
    fn total(&self) -> u64 {
        (**self).total()
    }
    fn next_step(&mut self) -> Result<StepLevels, LedError> {
        (**self).next_step()
    }
}

/// Splits plan steps into one bus's sparse steps, step by step: the lazy
/// form of [`plan_buses`]. Levels are validated here, before encoding.
#[derive(Debug, Clone)]
pub struct BusSplitter {
    wiring: BTreeMap<u32, LightAddress>,
    max_level: BTreeMap<u32, f32>,
    lights_per_bus: BTreeMap<u16, usize>,
    addresses: BTreeMap<u16, Vec<u8>>,
}

impl BusSplitter {
    pub fn new(dome: &DomeCalibration) -> Result<Self, LedError> {
        let wiring = light_addresses(dome)?;
        let mut lights_per_bus: BTreeMap<u16, usize> = BTreeMap::new();
        let mut addresses: BTreeMap<u16, Vec<u8>> = BTreeMap::new();
        for w in wiring.values() {
            *lights_per_bus.entry(w.bus).or_default() += 1;
            addresses.entry(w.bus).or_default().push(w.address);
        }
        for a in addresses.values_mut() {
            a.sort_unstable();
            a.dedup();
        }
        Ok(Self {
            wiring,
            max_level: dome.lights.iter().map(|l| (l.id, l.max_level)).collect(),
            lights_per_bus,
            addresses,
        })
    }

    /// Every bus with at least one light, ascending.
    pub fn buses(&self) -> Vec<u16> {
        self.addresses.keys().copied().collect()
    }

    /// Controller addresses on `bus`, ascending.
    pub fn addresses(&self, bus: u16) -> &[u8] {
        self.addresses.get(&bus).map(Vec::as_slice).unwrap_or(&[])
    }

    /// `step` as every bus sees it, buses ascending. A step that lights
    /// every light of a bus at one level uses the compact `All` form there.
    pub fn split(&self, index: usize, step: &PlanStep) -> Result<Vec<(u16, StepLevels)>, LedError> {
        if step.lights.len() != step.levels.len() {
            return Err(LedError::MismatchedStep {
                index,
                lights: step.lights.len(),
                levels: step.levels.len(),
            });
        }
        let mut lit: BTreeMap<u16, Vec<Entry>> = BTreeMap::new();
        for (&light, &level) in step.lights.iter().zip(&step.levels) {
            let max_level = *self
                .max_level
                .get(&light)
                .ok_or(LedError::UnknownLight { light })?;
            if !(level.is_finite() && (0.0..=1.0).contains(&level)) {
                return Err(LedError::LevelOutOfRange { light, level });
            }
            if level > max_level {
                return Err(LedError::AboveMaxLevel {
                    light,
                    level,
                    max_level,
                });
            }
            let code = level_code(level);
            if code == 0 {
                continue;
            }
            // A known light with no bus wiring is on a DMX output.
            let Some(w) = self.wiring.get(&light) else {
                continue;
            };
            lit.entry(w.bus).or_default().push(Entry {
                address: w.address,
                channel: w.channel,
                level: code,
            });
        }
        Ok(self
            .addresses
            .keys()
            .map(|&bus| {
                let mut entries = lit.remove(&bus).unwrap_or_default();
                entries.sort_unstable_by_key(|e| (e.address, e.channel));
                let everyone = Some(&entries.len()) == self.lights_per_bus.get(&bus);
                let levels = match entries.first() {
                    Some(first) if everyone && entries.iter().all(|e| e.level == first.level) => {
                        StepLevels::All(first.level)
                    }
                    _ => StepLevels::Sparse(entries),
                };
                (bus, levels)
            })
            .collect())
    }
}

/// How many of `steps[first..]` fit one LOAD frame, at most `limit`.
fn batch_len(steps: &[StepLevels], limit: usize) -> usize {
    let mut raw = HEADER_LEN + LOAD_HEADER_LEN + CRC_LEN;
    let mut n = 0;
    for s in steps.iter().take(limit.min(255)) {
        raw += s.encoded_len();
        if raw > MAX_RAW_FRAME_LEN {
            break;
        }
        n += 1;
    }
    n
}

/// Error flags that end a stream. `SEQUENCE_GAP` does not: the host sees
/// the controller's `loaded_until` fall behind and resends from there.
pub const FATAL_FLAGS: u16 =
    flags::UNDERRUN | flags::OVERFLOW | flags::OVER_LIMIT | flags::OVER_TEMPERATURE;

/// Arms the bus and streams `steps` with credit-based flow control.
///
/// Every controller in `poll_addresses` is polled in turn. A step counts as
/// loaded once *every* controller has confirmed holding it (its
/// `loaded_until` is past it), so a controller that lost a LOAD cannot
/// underrun: it is found on its next poll and the host resends from its
/// `loaded_until` (the others skip steps they hold). A step is sent only
/// when every ring has room: credits are the capacity minus the steps sent
/// but not yet latched (the newest latched count seen; all controllers
/// share the trigger wire).
///
/// `progress(loaded, latched)` is called after every STATUS with the steps
/// every controller holds and the edges every controller has latched;
/// returning `false` stops the stream. It ends when every controller has
/// latched every step.
pub fn stream_steps<T: Transport>(
    bus: &mut LedBus<T>,
    steps: &[StepLevels],
    poll_addresses: &[u8],
    ring_capacity: u16,
    config: StreamConfig,
    progress: impl FnMut(u64, u64) -> bool,
) -> Result<StreamReport, LedError> {
    let mut source = VecSteps::new(steps.to_vec());
    stream_source(
        bus,
        &mut source,
        poll_addresses,
        ring_capacity,
        config,
        progress,
    )
}

/// [`stream_steps`] over a [`StepSource`]: the host holds only the steps
/// sent but not yet latched by every controller (at most a ring's worth
/// plus one batch), whatever the length of the take.
pub fn stream_source<T: Transport, S: StepSource + ?Sized>(
    bus: &mut LedBus<T>,
    source: &mut S,
    poll_addresses: &[u8],
    ring_capacity: u16,
    config: StreamConfig,
    mut progress: impl FnMut(u64, u64) -> bool,
) -> Result<StreamReport, LedError> {
    let controllers = poll_addresses.len();
    if controllers == 0 {
        return Err(LedError::NoControllers { bus: bus.bus() });
    }
    let total = source.total();
    // Steps `window_base..window_base + window.len()` of the stream.
    let mut window: std::collections::VecDeque<StepLevels> = std::collections::VecDeque::new();
    let mut window_base = 0u64;
    let capacity = u64::from(ring_capacity);
    bus.arm()?;
    let mut loaded_by = vec![0u64; controllers];
    let mut latched_by = vec![0u64; controllers];
    let (mut sent, mut polls, mut loads) = (0u64, 0u64, 0u64);
    let mut last_seen = (0u64, 0u64);
    let mut quiet_polls = 0usize;
    for turn in (0..controllers).cycle() {
        let address = poll_addresses[turn];
        let t = bus.status(address)?;
        polls += 1;
        if t.error_flags & FATAL_FLAGS != 0 {
            return Err(LedError::DeviceFault {
                bus: bus.bus(),
                address,
                flags: t.error_flags,
            });
        }
        loaded_by[turn] = u64::from(t.loaded_until);
        latched_by[turn] = u64::from(t.steps_latched);
        if loaded_by[turn] < sent {
            // That controller lost a LOAD: go back to what it has.
            bus.note_resent(sent - loaded_by[turn]);
            sent = loaded_by[turn];
        }
        let loaded = loaded_by.iter().copied().min().unwrap_or(0).min(total);
        let latched = latched_by.iter().copied().min().unwrap_or(0);
        if !progress(loaded, latched) || latched >= total {
            break;
        }
        let mut progressed = (loaded, latched) != last_seen;
        last_seen = (loaded, latched);
        // Every controller latches the same edges (one trigger wire), so the
        // newest count seen is every ring's: a ring holds at most
        // `sent - latched_newest` steps. A wrong guess would show as
        // OVERFLOW, which is fatal.
        let latched_newest = latched_by.iter().copied().max().unwrap_or(0);
        let credits = capacity.saturating_sub(sent.saturating_sub(latched_newest));
        if sent < total && credits > 0 {
            // Steps every controller latched are never resent: drop them.
            while window_base < latched && !window.is_empty() {
                window.pop_front();
                window_base += 1;
            }
            let limit = credits.min(config.batch_steps as u64) as usize;
            let want_end = (sent + limit as u64).min(total);
            while window_base + (window.len() as u64) < want_end {
                window.push_back(source.next_step()?);
            }
            let from = (sent - window_base) as usize;
            let n = batch_len(&window.make_contiguous()[from..], limit);
            if n > 0 {
                bus.load(sent as u32, &window.make_contiguous()[from..from + n])?;
                loads += 1;
                sent += n as u64;
                progressed = true;
            }
        }
        quiet_polls = if progressed { 0 } else { quiet_polls + 1 };
        if quiet_polls >= controllers {
            // A whole round with nothing new (rings full, waiting for
            // edges): pace the polls. The next STATUS observes the change.
            std::thread::sleep(Duration::from_micros(config.idle_poll_interval_us));
        }
    }
    Ok(StreamReport {
        steps: total,
        status_polls: polls,
        load_frames: loads,
        stats: bus.stats(),
    })
}

#[derive(Debug, Default)]
struct BusProgress {
    loaded: u64,
    latched: u64,
    failed: Option<String>,
    finished: bool,
}

#[derive(Debug, Default)]
struct Shared {
    buses: Mutex<Vec<BusProgress>>,
    changed: Condvar,
    stop: std::sync::atomic::AtomicBool,
    abort: std::sync::atomic::AtomicBool,
}

/// One bus to stream: its driver, its steps and controllers, the ring size.
#[derive(Debug)]
pub struct BusJob<T> {
    pub bus: LedBus<T>,
    pub plan: BusPlan,
    pub ring_capacity: u16,
}

type JobResult<T> = (LedBus<T>, Result<StreamReport, LedError>);

/// Several buses streaming in parallel, one thread each.
#[derive(Debug)]
pub struct RigUpload<T> {
    shared: Arc<Shared>,
    threads: Vec<BusThread<T>>,
    bus_ids: Vec<u16>,
}

/// A bus's thread, or the bus whose thread could not start.
#[derive(Debug)]
enum BusThread<T> {
    Running(JoinHandle<JobResult<T>>),
    NotStarted(LedBus<T>, String),
}

/// One bus to stream from a [`StepSource`].
pub struct SourceJob<T> {
    pub bus: LedBus<T>,
    /// Controller addresses to poll, ascending.
    pub addresses: Vec<u8>,
    pub steps: Box<dyn StepSource + Send>,
    pub ring_capacity: u16,
}

impl<T: Transport> std::fmt::Debug for SourceJob<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SourceJob")
            .field("bus", &self.bus.bus())
            .field("addresses", &self.addresses)
            .field("steps", &self.steps.total())
            .finish_non_exhaustive()
    }
}

impl<T: Transport + Send + 'static> RigUpload<T> {
    pub fn start(jobs: Vec<BusJob<T>>, config: StreamConfig) -> Self {
        let jobs = jobs
            .into_iter()
            .map(|j| SourceJob {
                bus: j.bus,
                addresses: j.plan.addresses,
                steps: Box::new(VecSteps::new(j.plan.steps)),
                ring_capacity: j.ring_capacity,
            })
            .collect();
        Self::start_sources(jobs, config)
    }

    /// Streams every bus from its own source, one thread each.
    pub fn start_sources(jobs: Vec<SourceJob<T>>, config: StreamConfig) -> Self {
        let shared = Arc::new(Shared {
            buses: Mutex::new(jobs.iter().map(|_| BusProgress::default()).collect()),
            ..Shared::default()
        });
        let bus_ids = jobs.iter().map(|j| j.bus.bus()).collect();
        let threads = jobs
            .into_iter()
            .enumerate()
            .map(|(i, job)| {
                let name = format!("led-bus-{}", job.bus.bus());
                let thread_shared = Arc::clone(&shared);
                let started = spawn_with(name, job, move |mut job| {
                    let shared = thread_shared;
                    let result = stream_source(
                        &mut job.bus,
                        &mut job.steps,
                        &job.addresses,
                        job.ring_capacity,
                        config,
                        |loaded, latched| {
                            let mut b = shared.buses.lock().unwrap_or_else(|p| p.into_inner());
                            b[i].loaded = loaded;
                            b[i].latched = latched;
                            shared.changed.notify_all();
                            !(shared.stop.load(Ordering::Relaxed)
                                || shared.abort.load(Ordering::Relaxed))
                        },
                    );
                    if let Err(e) = &result {
                        // One bus failing spoils the take: every bus goes
                        // dark. The failure is public before the (slow, maybe
                        // hopeless) ABORT attempt on this bus.
                        shared.abort.store(true, Ordering::Relaxed);
                        let mut b = shared.buses.lock().unwrap_or_else(|p| p.into_inner());
                        b[i].failed = Some(e.to_string());
                        shared.changed.notify_all();
                    }
                    let result = if shared.abort.load(Ordering::Relaxed) {
                        // Best effort on a failed bus: its port may be gone.
                        let aborted = job.bus.abort();
                        result.and_then(|r| aborted.map(|()| r))
                    } else {
                        result
                    };
                    let mut b = shared.buses.lock().unwrap_or_else(|p| p.into_inner());
                    b[i].finished = true;
                    if let Err(e) = &result {
                        b[i].failed = Some(e.to_string());
                    }
                    shared.changed.notify_all();
                    drop(b);
                    (job.bus, result)
                });
                match started {
                    Ok(handle) => BusThread::Running(handle),
                    Err(SpawnError { value, error }) => {
                        // Fails the take as a failing bus does: every other
                        // bus aborts, and nothing waits for this one.
                        let message = format!("its thread could not start: {error}");
                        shared.abort.store(true, Ordering::Relaxed);
                        let mut b = shared.buses.lock().unwrap_or_else(|p| p.into_inner());
                        b[i].failed = Some(message.clone());
                        b[i].finished = true;
                        shared.changed.notify_all();
                        BusThread::NotStarted(value.bus, message)
                    }
                }
            })
            .collect();
        Self {
            shared,
            threads,
            bus_ids,
        }
    }

    /// Blocks until every bus holds step `step` (0-based), so its trigger
    /// edge may fire. Fails if a bus stopped with an error.
    pub fn wait_ready(&self, step: u64, timeout: Duration) -> Result<(), LedError> {
        let deadline = Instant::now() + timeout;
        let mut b = self.shared.buses.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if let Some((i, p)) = b.iter().enumerate().find(|(_, p)| p.failed.is_some()) {
                return Err(LedError::Stopped {
                    bus: self.bus_ids[i],
                    message: p.failed.clone().unwrap_or_default(),
                });
            }
            if b.iter().all(|p| p.loaded > step) {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(LedError::NotReady {
                    step,
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            b = self
                .shared
                .changed
                .wait_timeout(b, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// Blocks until every bus thread that can still reach its bus has ended
    /// (after [`RigUpload::abort`]: once each has broadcast ABORT). A bus
    /// that failed is not waited for: its port is what failed. False if
    /// `timeout` passed first.
    pub fn wait_finished(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut b = self.shared.buses.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if b.iter().all(|p| p.finished || p.failed.is_some()) {
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            b = self
                .shared
                .changed
                .wait_timeout(b, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// Steps every bus has latched, as last reported.
    pub fn latched(&self) -> u64 {
        let b = self.shared.buses.lock().unwrap_or_else(|p| p.into_inner());
        b.iter().map(|p| p.latched).min().unwrap_or(0)
    }

    /// Asks every bus to stop streaming after its current poll; outputs
    /// keep whatever the controllers latch.
    pub fn stop(&self) {
        self.shared.stop.store(true, Ordering::Relaxed);
    }

    /// Every bus stops after its current poll and broadcasts ABORT: all
    /// outputs off, rings cleared, controllers disarmed. A bus failing does
    /// the same to every bus.
    pub fn abort(&self) {
        self.shared.abort.store(true, Ordering::Relaxed);
    }

    /// Waits for every bus thread; each bus comes back with its result.
    pub fn join(self) -> Result<Vec<JobResult<T>>, LedError> {
        self.threads
            .into_iter()
            .zip(self.bus_ids)
            .map(|(t, bus)| match t {
                BusThread::Running(t) => t.join().map_err(|_| LedError::Stopped {
                    bus,
                    message: "the bus thread panicked".into(),
                }),
                BusThread::NotStarted(led, message) => {
                    Ok((led, Err(LedError::Stopped { bus, message })))
                }
            })
            .collect()
    }
}
