//! The simulated sync / trigger generator.
//!
//! It speaks the HID reports of `docs/protocols/sync-hid.md` through
//! [`SimSyncTransport`], which implements the drivers' [`HidTransport`], so
//! the production [`SyncGenerator`](lightstage_drivers::sync::SyncGenerator)
//! drives it byte for byte. When running it fires [`TriggerEdge`]s on the
//! camera [`TriggerLine`] (and, if given, the LED line `led_lead_ns` earlier)
//! and sends one trigger report per pulse.
//!
//! Two pacings: [`Pacing::RealTime`] runs a thread that sleeps until each
//! edge's deadline, computed from the start and the pulse index (never
//! accumulated); [`Pacing::Stepped`] fires only when a test calls
//! [`SimSyncHandle::step`], so tests need not wait on the wall clock.
//!
//! The device clock runs `drift_ppb` fast and `offset_ns` ahead of the host
//! clock it is given, so the driver's clock model has something to fit.
//! Faults: dropped pulses (the counter still advances, so the gap shows), a
//! stall (reports running, fires nothing), and a device that stops replying.

use std::collections::{BTreeSet, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, Weak};
use std::thread::JoinHandle;
use std::time::Duration;

use lightstage_drivers::sync::protocol::{
    AckCode, ConfigError, DecodeError, DeviceStatus, InputReport, OutputReport, REPORT_LEN,
    RunState, SyncConfig, config_field_code, error_flag,
};
use lightstage_drivers::sync::{HidTransport, HostClock, TransportError};

use crate::trigger::{TriggerEdge, TriggerLine};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// A generator thread paced on the host clock (which must be a real one).
    RealTime,
    /// Pulses fire only on [`SimSyncHandle::step`].
    Stepped,
}

#[derive(Debug, Clone)]
pub struct SimSyncOptions {
    pub pacing: Pacing,
    /// The host clock the device clock is derived from.
    pub host_clock: Arc<dyn HostClock>,
    /// Device clock rate error, parts per billion (50 ppm = 50_000).
    pub drift_ppb: i64,
    /// Device clock minus host clock at host time 0.
    pub offset_ns: i64,
    /// Input reports the device holds for the host before dropping new ones.
    pub input_queue_len: usize,
    /// A separate LED trigger output, fired `led_lead_ns` before the camera line.
    pub led_line: Option<Arc<TriggerLine>>,
}

impl SimSyncOptions {
    pub fn new(pacing: Pacing, host_clock: Arc<dyn HostClock>) -> Self {
        Self {
            pacing,
            host_clock,
            drift_ppb: 0,
            offset_ns: 0,
            input_queue_len: 4096,
            led_line: None,
        }
    }
}

#[derive(Debug, Default, Clone)]
struct Faults {
    dropped: BTreeSet<u64>,
    drop_one_in: Option<u64>,
    stalled: bool,
    unresponsive: bool,
    /// Replies (acks, time and status) still to be lost, as on a flaky link.
    lose_replies: u32,
}

impl Faults {
    fn drops(&self, index: u64) -> bool {
        self.dropped.contains(&index)
            || self
                .drop_one_in
                .is_some_and(|n| n > 0 && (index + 1).is_multiple_of(n))
    }
}

#[derive(Debug)]
struct Device {
    config: Option<SyncConfig>,
    state: RunState,
    error_flags: u8,
    start_device_ns: u64,
    /// The next pulse's index: pulses scheduled so far, fired or dropped.
    pulse_counter: u64,
    /// Whether pulse `pulse_counter`'s LED edge has fired (its camera edge not yet).
    led_fired: bool,
    missed_pulses: u32,
    late_pulses: u32,
    /// Bumped on every start and stop so a generator thread of an old run exits.
    generation: u64,
    /// The last command's (seq, report id) and reply, replayed on a retry.
    last_reply: Option<(u16, u8, [u8; REPORT_LEN])>,
    input: VecDeque<[u8; REPORT_LEN]>,
    reports_dropped: u64,
    faults: Faults,
    /// On the bus: unplugged, every transport reads and writes
    /// `Disconnected`, and nothing fires.
    plugged: bool,
    /// Bumped on every replug: a transport opened before is dead for good,
    /// as a HID handle of the last enumeration is.
    enumeration: u64,
    /// A transport of the current enumeration is open (one cable, one host).
    held: bool,
}

#[derive(Debug)]
struct Inner {
    device: Mutex<Device>,
    /// Signalled when an input report is queued.
    input_ready: Condvar,
    /// Signalled on start, stop and fault changes, to wake the generator thread.
    wake: Condvar,
    options: SimSyncOptions,
    camera_line: Arc<TriggerLine>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

/// Builds a simulated generator wired to `camera_line`.
pub fn sim_sync_generator(
    camera_line: Arc<TriggerLine>,
    options: SimSyncOptions,
) -> (SimSyncHandle, SimSyncTransport) {
    let inner = Arc::new(Inner {
        device: Mutex::new(Device {
            config: None,
            state: RunState::Unconfigured,
            error_flags: 0,
            start_device_ns: 0,
            pulse_counter: 0,
            led_fired: false,
            missed_pulses: 0,
            late_pulses: 0,
            generation: 0,
            last_reply: None,
            input: VecDeque::new(),
            reports_dropped: 0,
            faults: Faults::default(),
            plugged: true,
            enumeration: 0,
            held: true,
        }),
        input_ready: Condvar::new(),
        wake: Condvar::new(),
        options,
        camera_line,
        thread: Mutex::new(None),
    });
    (
        SimSyncHandle {
            inner: Arc::clone(&inner),
        },
        SimSyncTransport {
            inner,
            enumeration: 0,
        },
    )
}

impl Inner {
    fn lock(&self) -> MutexGuard<'_, Device> {
        // A panic in another holder leaves plain data; keep serving it.
        self.device.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn device_now_ns(&self) -> u64 {
        device_from_host(&self.options, self.options.host_clock.now_ns())
    }

    fn push_input(&self, dev: &mut Device, report: [u8; REPORT_LEN]) {
        if dev.input.len() >= self.options.input_queue_len {
            dev.reports_dropped += 1;
            dev.error_flags |= error_flag::REPORT_OVERFLOW;
            return;
        }
        dev.input.push_back(report);
        self.input_ready.notify_all();
    }

    fn reply(&self, dev: &mut Device, report: InputReport) {
        self.reply_bytes(dev, report.encode());
    }

    fn reply_bytes(&self, dev: &mut Device, bytes: [u8; REPORT_LEN]) {
        if dev.faults.unresponsive {
            return;
        }
        if dev.faults.lose_replies > 0 {
            dev.faults.lose_replies -= 1;
            return;
        }
        self.push_input(dev, bytes);
    }

    fn status(&self, dev: &Device, seq: u16) -> DeviceStatus {
        DeviceStatus {
            seq,
            state: dev.state,
            error_flags: dev.error_flags,
            config: dev.config.unwrap_or(SyncConfig {
                period_ns: 0,
                pulse_width_ns: 0,
                pulse_count: 0,
                led_lead_ns: 0,
            }),
            pulse_counter: dev.pulse_counter,
            missed_pulses: dev.missed_pulses,
            late_pulses: dev.late_pulses,
            device_time_ns: self.device_now_ns(),
        }
    }

    /// Device time of pulse `index`'s LED edge; the camera edge is `lead` later.
    fn led_time_ns(dev: &Device, config: &SyncConfig, index: u64) -> u64 {
        let t = u128::from(dev.start_device_ns) + u128::from(index) * u128::from(config.period_ns);
        u64::try_from(t).unwrap_or(u64::MAX)
    }

    /// Fires the LED edge of the current pulse. False when it must not fire.
    fn fire_led(&self, dev: &mut Device) -> bool {
        let Some(config) = dev.config else {
            return false;
        };
        if dev.state != RunState::Running || dev.faults.stalled || dev.led_fired {
            return false;
        }
        let index = dev.pulse_counter;
        dev.led_fired = true;
        if !dev.faults.drops(index)
            && let Some(line) = &self.options.led_line
        {
            line.fire(TriggerEdge {
                index,
                device_time_ns: Self::led_time_ns(dev, &config, index),
            });
        }
        true
    }

    /// Fires the camera edge of the current pulse (LED first if not yet),
    /// sends its trigger report and advances the counter.
    fn fire_camera(&self, dev: &mut Device) -> bool {
        if !dev.led_fired && !self.fire_led(dev) {
            return false;
        }
        let Some(config) = dev.config else {
            return false;
        };
        let index = dev.pulse_counter;
        dev.led_fired = false;
        dev.pulse_counter += 1;
        if dev.faults.drops(index) {
            dev.missed_pulses = dev.missed_pulses.saturating_add(1);
            dev.error_flags |= error_flag::MISSED_PULSE;
        } else {
            let device_time_ns =
                Self::led_time_ns(dev, &config, index).saturating_add(config.led_lead_ns.into());
            self.camera_line.fire(TriggerEdge {
                index,
                device_time_ns,
            });
            self.push_input(
                dev,
                InputReport::Trigger {
                    index,
                    device_time_ns,
                }
                .encode(),
            );
        }
        if config.pulse_count != 0 && dev.pulse_counter >= u64::from(config.pulse_count) {
            dev.state = RunState::Finished;
            dev.generation += 1;
        }
        true
    }

    /// Handles one output report, as the firmware would.
    fn handle(self: &Arc<Self>, bytes: &[u8]) {
        let mut dev = self.lock();
        if dev.faults.unresponsive {
            return;
        }
        let report = match OutputReport::decode(bytes) {
            Ok(r) => r,
            Err(DecodeError::UnknownId(id)) => {
                let seq = bytes
                    .get(1..3)
                    .and_then(|b| b.try_into().ok())
                    .map_or(0, u16::from_le_bytes);
                self.reply(
                    &mut dev,
                    InputReport::Ack {
                        seq,
                        command: id,
                        code: AckCode::UnknownReport,
                        detail: 0,
                    },
                );
                return;
            }
            // Too short to carry a sequence number: nothing to answer.
            Err(_) => return,
        };
        let (seq, id) = (report.seq(), report.id());
        let is_command = matches!(
            report,
            OutputReport::Configure { .. } | OutputReport::Start { .. } | OutputReport::Stop { .. }
        );
        if is_command
            && let Some((s, i, reply)) = dev.last_reply
            && (s, i) == (seq, id)
        {
            // A retry of the command just acked: answer again, act once.
            self.reply_bytes(&mut dev, reply);
            return;
        }
        let code = match report {
            OutputReport::TimeQuery { seq } => {
                let device_time_ns = self.device_now_ns();
                self.reply(
                    &mut dev,
                    InputReport::TimeReply {
                        seq,
                        device_time_ns,
                    },
                );
                return;
            }
            OutputReport::StatusQuery { seq } => {
                let status = self.status(&dev, seq);
                self.reply(&mut dev, InputReport::Status(status));
                return;
            }
            OutputReport::Configure { config, .. } => self.configure(&mut dev, config),
            OutputReport::Start { .. } => self.start(&mut dev),
            OutputReport::Stop { .. } => self.stop(&mut dev),
        };
        let (code, detail) = code;
        let ack = InputReport::Ack {
            seq,
            command: id,
            code,
            detail,
        }
        .encode();
        dev.last_reply = Some((seq, id, ack));
        self.reply_bytes(&mut dev, ack);
        let spawn = code == AckCode::Ok
            && matches!(report, OutputReport::Start { .. })
            && self.options.pacing == Pacing::RealTime;
        let generation = dev.generation;
        drop(dev);
        if spawn {
            self.spawn_generator(generation);
        }
    }

    fn configure(&self, dev: &mut Device, config: SyncConfig) -> (AckCode, u8) {
        if dev.state == RunState::Running {
            return (AckCode::Busy, 0);
        }
        if let Err(ConfigError::OutOfRange { field, .. }) = config.validate() {
            return (AckCode::InvalidConfig, config_field_code(field));
        }
        dev.config = Some(config);
        dev.state = RunState::Stopped;
        (AckCode::Ok, 0)
    }

    fn start(&self, dev: &mut Device) -> (AckCode, u8) {
        match dev.state {
            RunState::Unconfigured => return (AckCode::NotConfigured, 0),
            RunState::Running => return (AckCode::AlreadyRunning, 0),
            RunState::Stopped | RunState::Finished => {}
        }
        dev.state = RunState::Running;
        dev.pulse_counter = 0;
        dev.led_fired = false;
        dev.missed_pulses = 0;
        dev.late_pulses = 0;
        dev.error_flags = 0;
        dev.start_device_ns = self.device_now_ns();
        dev.generation += 1;
        self.wake.notify_all();
        (AckCode::Ok, 0)
    }

    fn stop(&self, dev: &mut Device) -> (AckCode, u8) {
        if dev.state == RunState::Running {
            dev.state = RunState::Stopped;
            dev.generation += 1;
            self.wake.notify_all();
        }
        (AckCode::Ok, 0)
    }

    fn spawn_generator(self: &Arc<Self>, generation: u64) {
        let weak = Arc::downgrade(self);
        let handle = std::thread::Builder::new()
            .name("sim-sync-gen".into())
            .spawn(move || run_generator(weak, generation));
        if let Ok(handle) = handle {
            let old = self
                .thread
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .replace(handle);
            // The old run's generation is stale, so it exits promptly.
            if let Some(old) = old {
                let _ = old.join();
            }
        }
    }
}

/// Device clock at host time `host_ns`: `offset + host * (1 + drift)`.
fn device_from_host(options: &SimSyncOptions, host_ns: u64) -> u64 {
    let host = i128::from(host_ns);
    let device =
        i128::from(options.offset_ns) + host + host * i128::from(options.drift_ppb) / 1_000_000_000;
    u64::try_from(device.max(0)).unwrap_or(u64::MAX)
}

/// Host time at which the device clock reads `device_ns` (inverse of the above).
fn host_from_device(options: &SimSyncOptions, device_ns: u64) -> u64 {
    let d = i128::from(device_ns) - i128::from(options.offset_ns);
    let host = d * 1_000_000_000 / (1_000_000_000 + i128::from(options.drift_ppb));
    u64::try_from(host.max(0)).unwrap_or(u64::MAX)
}

/// Longest single wait, so a thread whose device was dropped notices soon.
const MAX_WAIT: Duration = Duration::from_millis(50);

fn run_generator(weak: Weak<Inner>, generation: u64) {
    loop {
        let Some(inner) = weak.upgrade() else { return };
        let mut dev = inner.lock();
        if dev.generation != generation {
            return;
        }
        let Some(config) = dev.config else { return };
        let index = dev.pulse_counter;
        let led_ns = Inner::led_time_ns(&dev, &config, index);
        let edge_ns = if dev.led_fired {
            led_ns.saturating_add(config.led_lead_ns.into())
        } else {
            led_ns
        };
        let deadline_ns = host_from_device(&inner.options, edge_ns);
        let now_ns = inner.options.host_clock.now_ns();
        if dev.faults.stalled || now_ns < deadline_ns {
            let wait = if dev.faults.stalled {
                MAX_WAIT
            } else {
                Duration::from_nanos(deadline_ns - now_ns).min(MAX_WAIT)
            };
            // Woken early by stop/faults, or times out at the deadline.
            drop(inner.wake.wait_timeout(dev, wait));
            continue;
        }
        if now_ns - deadline_ns > u64::from(config.pulse_width_ns) {
            dev.late_pulses = dev.late_pulses.saturating_add(1);
            dev.error_flags |= error_flag::LATE_PULSE;
        }
        if dev.led_fired {
            inner.fire_camera(&mut dev);
        } else {
            inner.fire_led(&mut dev);
            if config.led_lead_ns == 0 {
                inner.fire_camera(&mut dev);
            }
        }
    }
}

/// The test's (or the dome's) hold on the device: stepping and faults.
#[derive(Debug, Clone)]
pub struct SimSyncHandle {
    inner: Arc<Inner>,
}

impl SimSyncHandle {
    /// In [`Pacing::Stepped`], fires the next `n` pulses at once (device time
    /// advances `n` periods on the pulse schedule). Returns how many pulse
    /// indexes advanced: fewer than `n` when the run finishes, none when
    /// stopped, stalled, or paced in real time.
    pub fn step(&self, n: u64) -> u64 {
        if self.inner.options.pacing != Pacing::Stepped {
            return 0;
        }
        let mut dev = self.inner.lock();
        let mut fired = 0;
        while fired < n && self.inner.fire_camera(&mut dev) {
            fired += 1;
        }
        fired
    }

    /// Pulse indexes that will not fire; the counter still advances past them.
    pub fn drop_pulses(&self, indexes: impl IntoIterator<Item = u64>) {
        self.update_faults(|f| f.dropped.extend(indexes));
    }

    /// Drops every `n`th pulse (indexes n-1, 2n-1, ...); `None` stops.
    pub fn drop_one_in(&self, n: Option<u64>) {
        self.update_faults(|f| f.drop_one_in = n);
    }

    /// A stalled generator keeps reporting running but fires nothing and its
    /// counter stops.
    pub fn set_stalled(&self, stalled: bool) {
        self.update_faults(|f| f.stalled = stalled);
    }

    /// An unresponsive device ignores every output report and answers none.
    pub fn set_unresponsive(&self, unresponsive: bool) {
        self.update_faults(|f| f.unresponsive = unresponsive);
    }

    /// Loses the next `n` replies (acks, time and status replies).
    pub fn lose_replies(&self, n: u32) {
        self.update_faults(|f| f.lose_replies = n);
    }

    /// Pulls the USB cable: the device loses power (its run, configuration
    /// and counters are gone), fires nothing, and every open transport
    /// reads and writes `Disconnected` from now on.
    pub fn unplug(&self) {
        let mut dev = self.inner.lock();
        dev.plugged = false;
        dev.held = false;
        dev.generation += 1;
        dev.state = RunState::Unconfigured;
        dev.config = None;
        dev.error_flags = 0;
        dev.pulse_counter = 0;
        dev.led_fired = false;
        dev.missed_pulses = 0;
        dev.late_pulses = 0;
        dev.last_reply = None;
        dev.input.clear();
        self.inner.wake.notify_all();
        self.inner.input_ready.notify_all();
    }

    /// Plugs the cable back: the device enumerates again, powered on and
    /// unconfigured; [`SimSyncHandle::open`] gives the new handle.
    pub fn replug(&self) {
        let mut dev = self.inner.lock();
        if !dev.plugged {
            dev.plugged = true;
            dev.enumeration += 1;
        }
    }

    pub fn is_plugged(&self) -> bool {
        self.inner.lock().plugged
    }

    /// Opens the device as a host would after it enumerated: `None` while
    /// it is unplugged or another transport of this enumeration is open.
    pub fn open(&self) -> Option<SimSyncTransport> {
        let mut dev = self.inner.lock();
        if !dev.plugged || dev.held {
            return None;
        }
        dev.held = true;
        Some(SimSyncTransport {
            inner: Arc::clone(&self.inner),
            enumeration: dev.enumeration,
        })
    }

    /// Queues raw bytes as if the device had sent them (garbage on the link).
    pub fn inject_input(&self, bytes: [u8; REPORT_LEN]) {
        let mut dev = self.inner.lock();
        self.inner.push_input(&mut dev, bytes);
    }

    fn update_faults(&self, change: impl FnOnce(&mut Faults)) {
        let mut dev = self.inner.lock();
        change(&mut dev.faults);
        self.inner.wake.notify_all();
    }

    pub fn state(&self) -> RunState {
        self.inner.lock().state
    }

    pub fn pulse_counter(&self) -> u64 {
        self.inner.lock().pulse_counter
    }

    /// Input reports lost because the host did not read them.
    pub fn reports_dropped(&self) -> u64 {
        self.inner.lock().reports_dropped
    }

    pub fn device_now_ns(&self) -> u64 {
        self.inner.device_now_ns()
    }

    /// Waits until the generator thread of a finished or stopped run exits.
    pub fn join_generator(&self) {
        let handle = self
            .inner
            .thread
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take();
        if let Some(handle) = handle {
            let _ = handle.join();
        }
    }
}

/// The host side of the simulated USB link: what the driver opens.
#[derive(Debug)]
pub struct SimSyncTransport {
    inner: Arc<Inner>,
    /// The enumeration it was opened in.
    enumeration: u64,
}

impl SimSyncTransport {
    /// Whether the device this handle opened is still there.
    fn live(&self, dev: &Device) -> bool {
        dev.plugged && dev.enumeration == self.enumeration
    }

    /// Whether this handle still reaches the device (not unplugged since).
    pub fn is_connected(&self) -> bool {
        self.live(&self.inner.lock())
    }
}

impl HidTransport for SimSyncTransport {
    fn write_report(&mut self, report: &[u8]) -> Result<(), TransportError> {
        if !self.live(&self.inner.lock()) {
            return Err(TransportError::Disconnected);
        }
        self.inner.handle(report);
        Ok(())
    }

    fn read_report(
        &mut self,
        buf: &mut [u8],
        timeout_ms: u32,
    ) -> Result<Option<usize>, TransportError> {
        let timeout = Duration::from_millis(timeout_ms.into());
        let dev = self.inner.lock();
        let (mut dev, _) = self
            .inner
            .input_ready
            .wait_timeout_while(dev, timeout, |d| d.input.is_empty() && self.live(d))
            .unwrap_or_else(|e| e.into_inner());
        if !self.live(&dev) {
            return Err(TransportError::Disconnected);
        }
        let Some(report) = dev.input.pop_front() else {
            return Ok(None);
        };
        let n = buf.len().min(REPORT_LEN);
        buf[..n].copy_from_slice(&report[..n]);
        Ok(Some(n))
    }
}

impl Drop for SimSyncTransport {
    fn drop(&mut self) {
        let mut dev = self.inner.lock();
        if !self.live(&dev) {
            // A handle of a device that is gone: nothing of it to stop.
            return;
        }
        // Closing the handle stops the generator thread.
        dev.held = false;
        dev.generation += 1;
        self.inner.wake.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_drivers::sync::ManualClock;

    #[test]
    fn device_clock_runs_fast_by_its_drift_and_inverts() {
        let mut options = SimSyncOptions::new(Pacing::Stepped, ManualClock::new(0));
        options.drift_ppb = 50_000;
        options.offset_ns = 1_000;
        // One hour of host time: 50 ppm is 180 ms.
        let host = 3_600_000_000_000;
        let device = device_from_host(&options, host);
        assert_eq!(device, 1_000 + host + 180_000_000);
        assert_eq!(host_from_device(&options, device), host);
    }
}
