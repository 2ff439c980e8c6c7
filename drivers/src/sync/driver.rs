//! The sync generator driver: every piece of logic above the transport.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::clock::{ClockError, ClockModel, ClockModelOptions, ClockSample, HostClock};
use super::protocol::{
    AckCode, ConfigError, DeviceStatus, InputReport, OutputReport, REPORT_LEN, RunState,
    SyncConfig, config_field_name,
};
use super::transport::{HidTransport, TransportError};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SyncError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(
        "sync generator did not answer {request} after {attempts} attempts of {timeout_ms} ms each"
    )]
    Timeout {
        request: &'static str,
        attempts: u32,
        timeout_ms: u32,
    },
    #[error("sync generator rejected {request}: {code:?}{}", field.map(|f| format!(" (field {f})")).unwrap_or_default())]
    Rejected {
        request: &'static str,
        code: AckCode,
        field: Option<&'static str>,
    },
    #[error(
        "sync generator stalled: reports running but its pulse counter stayed at {pulse_counter} for {silent_ns} ns ({periods} periods of {period_ns} ns)"
    )]
    Stalled {
        pulse_counter: u64,
        silent_ns: u64,
        periods: u64,
        period_ns: u32,
    },
    #[error(transparent)]
    Clock(#[from] ClockError),
    #[error("HID is unavailable on this host: {reason}")]
    HidUnavailable { reason: String },
    #[error("no HID device matches {uri}")]
    DeviceNotFound { uri: String },
    #[error("`{uri}` is not a hid:// URI; the sync generator is opened as hid://VID:PID[/SERIAL]")]
    NotAHidUri { uri: String },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriverOptions {
    /// How long to wait for each reply.
    pub reply_timeout_ms: u32,
    /// Tries per command, the first included. Commands are retried with the
    /// same sequence number, so the device replays its ack instead of acting
    /// twice.
    pub attempts: u32,
    /// The watchdog calls a running generator stalled when its counter has
    /// not moved for this many periods.
    pub stall_after_periods: u64,
    /// Triggers kept for [`SyncGenerator::next_trigger`]; older ones are dropped
    /// (and counted) when the caller does not keep up.
    pub trigger_queue_len: usize,
}

impl Default for DriverOptions {
    fn default() -> Self {
        Self {
            reply_timeout_ms: 100,
            attempts: 3,
            stall_after_periods: 4,
            trigger_queue_len: 65_536,
        }
    }
}

/// Counters since the driver was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SyncStats {
    pub reports_sent: u64,
    pub reports_received: u64,
    pub timeouts: u64,
    pub retries: u64,
    pub decode_errors: u64,
    /// Replies whose sequence number matched no outstanding request.
    pub stale_replies: u64,
    pub triggers_received: u64,
    /// Jumps in the trigger index (one per run of missing pulses).
    pub trigger_gaps: u64,
    /// Pulse indexes never seen, summed over the gaps.
    pub missed_pulses: u64,
    /// Trigger reports whose index went backwards: the generator restarted
    /// without this host asking (a reset, another client). The driver
    /// resynchronises to the new index.
    pub trigger_index_resets: u64,
    pub trigger_queue_overflows: u64,
    pub clock_samples: u64,
    /// Times the device clock went backwards (a device reset) and the clock
    /// model was started afresh.
    pub clock_resets: u64,
    /// Samples whose RTT was over the model's threshold when they arrived.
    pub clock_samples_rejected: u64,
    pub stalls_detected: u64,
}

/// A pulse as the host saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TriggerEvent {
    pub index: u64,
    /// The camera edge, on the device clock.
    pub device_time_ns: u64,
    /// When the host read the report (late by the USB and scheduling latency;
    /// map `device_time_ns` through the clock model for the edge's host time).
    pub host_recv_ns: u64,
}

#[derive(Debug, Clone, Copy)]
enum Expect {
    Ack { seq: u16, command: u8 },
    Status { seq: u16 },
    Time { seq: u16 },
}

/// The sync generator, over any [`HidTransport`].
///
/// Reply timeouts are measured on the real clock (they bound how long a call
/// blocks); timestamps (clock samples, trigger receipt, the watchdog) come
/// from the given [`HostClock`], so tests can run on synthetic time.
#[derive(Debug)]
pub struct SyncGenerator<T> {
    transport: T,
    clock: Arc<dyn HostClock>,
    options: DriverOptions,
    next_seq: u16,
    stats: SyncStats,
    model: ClockModel,
    triggers: VecDeque<TriggerEvent>,
    /// The index the next trigger should carry; `None` until a start (or the
    /// first trigger, when attaching to a generator already running).
    expected_index: Option<u64>,
    config: Option<SyncConfig>,
    /// (host time, counter) when the watchdog last saw the counter move.
    progress: Option<(u64, u64)>,
}

impl<T: HidTransport> SyncGenerator<T> {
    pub fn new(transport: T, clock: Arc<dyn HostClock>, options: DriverOptions) -> Self {
        Self::with_clock_model(transport, clock, options, ClockModelOptions::default())
    }

    pub fn with_clock_model(
        transport: T,
        clock: Arc<dyn HostClock>,
        options: DriverOptions,
        model: ClockModelOptions,
    ) -> Self {
        Self {
            transport,
            clock,
            options: DriverOptions {
                attempts: options.attempts.max(1),
                ..options
            },
            next_seq: 1,
            stats: SyncStats::default(),
            model: ClockModel::new(model),
            triggers: VecDeque::new(),
            expected_index: None,
            config: None,
            progress: None,
        }
    }

    pub fn stats(&self) -> SyncStats {
        SyncStats {
            clock_samples_rejected: self.model.rejected_on_arrival(),
            ..self.stats
        }
    }

    pub fn clock_model(&self) -> &ClockModel {
        &self.model
    }

    /// The configuration last accepted by the device.
    pub fn config(&self) -> Option<SyncConfig> {
        self.config
    }

    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    /// Validates `config`, then sends it and waits for the device's ack.
    pub fn configure(&mut self, config: SyncConfig) -> Result<(), SyncError> {
        config.validate()?;
        let seq = self.take_seq();
        self.command("configure", OutputReport::Configure { seq, config })?;
        self.config = Some(config);
        Ok(())
    }

    pub fn start(&mut self) -> Result<(), SyncError> {
        let seq = self.take_seq();
        self.command("start", OutputReport::Start { seq })?;
        // Triggers still queued belong to the previous run.
        self.triggers.clear();
        self.expected_index = Some(0);
        self.progress = None;
        Ok(())
    }

    pub fn stop(&mut self) -> Result<(), SyncError> {
        let seq = self.take_seq();
        self.command("stop", OutputReport::Stop { seq })
    }

    pub fn status(&mut self) -> Result<DeviceStatus, SyncError> {
        let seq = self.take_seq();
        let report = OutputReport::StatusQuery { seq };
        match self.transact("status query", report, Expect::Status { seq })? {
            (InputReport::Status(status), _) => Ok(status),
            _ => unreachable_reply(),
        }
    }

    /// One time query: its round trip becomes a clock-model sample. A lost
    /// reply is retried with a fresh sequence number and send time, since a
    /// late reply to the old one must not be paired with the new send time.
    pub fn sample_clock(&mut self) -> Result<ClockSample, SyncError> {
        for attempt in 0..self.options.attempts {
            if attempt > 0 {
                self.stats.retries += 1;
            }
            let seq = self.take_seq();
            let host_send_ns = self.clock.now_ns();
            self.send(&OutputReport::TimeQuery { seq })?;
            if let Some((InputReport::TimeReply { device_time_ns, .. }, host_recv_ns)) =
                self.await_reply(Expect::Time { seq })?
            {
                let sample = ClockSample {
                    host_send_ns,
                    device_ns: device_time_ns,
                    host_recv_ns,
                };
                match self.model.add_sample(sample) {
                    Err(ClockError::DeviceTimeWentBackwards { .. }) => {
                        // The device was reset: its old samples describe a
                        // clock that no longer exists.
                        self.model.clear();
                        self.stats.clock_resets += 1;
                        self.model.add_sample(sample)?;
                    }
                    other => other?,
                }
                self.stats.clock_samples += 1;
                return Ok(sample);
            }
            self.stats.timeouts += 1;
        }
        Err(self.timeout("time query"))
    }

    /// The host time of a device timestamp, by the clock model.
    pub fn device_to_host_ns(&self, device_ns: u64) -> Result<i64, SyncError> {
        Ok(self.model.device_to_host_ns(device_ns)?)
    }

    /// The next trigger, waiting at most `timeout_ms` for one.
    pub fn next_trigger(&mut self, timeout_ms: u32) -> Result<Option<TriggerEvent>, SyncError> {
        if let Some(t) = self.triggers.pop_front() {
            return Ok(Some(t));
        }
        let deadline = Instant::now() + Duration::from_millis(timeout_ms.into());
        loop {
            let Some((report, host_recv_ns)) = self.read_one(remaining_ms(deadline))? else {
                return Ok(None);
            };
            self.dispatch_unsolicited(report, host_recv_ns);
            if let Some(t) = self.triggers.pop_front() {
                return Ok(Some(t));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// Every trigger that has arrived, without waiting.
    pub fn drain_triggers(&mut self) -> Result<Vec<TriggerEvent>, SyncError> {
        while let Some((report, host_recv_ns)) = self.read_one(0)? {
            self.dispatch_unsolicited(report, host_recv_ns);
        }
        Ok(self.triggers.drain(..).collect())
    }

    /// Queries the status and checks that a running generator is making
    /// progress: a counter that has not moved for `stall_after_periods`
    /// periods of host time is a stall. Call it periodically.
    pub fn watchdog(&mut self) -> Result<DeviceStatus, SyncError> {
        let status = self.status()?;
        let now_ns = self.clock.now_ns();
        if status.state != RunState::Running {
            self.progress = None;
            return Ok(status);
        }
        match self.progress {
            Some((since_ns, counter)) if counter == status.pulse_counter => {
                let period_ns = status.config.period_ns.max(1);
                let silent_ns = now_ns.saturating_sub(since_ns);
                let periods = silent_ns / u64::from(period_ns);
                if periods >= self.options.stall_after_periods {
                    self.stats.stalls_detected += 1;
                    return Err(SyncError::Stalled {
                        pulse_counter: counter,
                        silent_ns,
                        periods,
                        period_ns,
                    });
                }
            }
            _ => self.progress = Some((now_ns, status.pulse_counter)),
        }
        Ok(status)
    }

    fn take_seq(&mut self) -> u16 {
        let seq = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1);
        seq
    }

    fn timeout(&self, request: &'static str) -> SyncError {
        SyncError::Timeout {
            request,
            attempts: self.options.attempts,
            timeout_ms: self.options.reply_timeout_ms,
        }
    }

    fn send(&mut self, report: &OutputReport) -> Result<(), SyncError> {
        self.transport.write_report(&report.encode())?;
        self.stats.reports_sent += 1;
        Ok(())
    }

    fn command(&mut self, request: &'static str, report: OutputReport) -> Result<(), SyncError> {
        let expect = Expect::Ack {
            seq: report.seq(),
            command: report.id(),
        };
        match self.transact(request, report, expect)? {
            (
                InputReport::Ack {
                    code: AckCode::Ok, ..
                },
                _,
            ) => Ok(()),
            (InputReport::Ack { code, detail, .. }, _) => Err(SyncError::Rejected {
                request,
                code,
                field: (code == AckCode::InvalidConfig).then(|| config_field_name(detail)),
            }),
            _ => unreachable_reply(),
        }
    }

    /// Sends `report` and waits for the matching reply, retrying the same
    /// bytes on timeout.
    fn transact(
        &mut self,
        request: &'static str,
        report: OutputReport,
        expect: Expect,
    ) -> Result<(InputReport, u64), SyncError> {
        for attempt in 0..self.options.attempts {
            if attempt > 0 {
                self.stats.retries += 1;
            }
            self.send(&report)?;
            if let Some(reply) = self.await_reply(expect)? {
                return Ok(reply);
            }
            self.stats.timeouts += 1;
        }
        Err(self.timeout(request))
    }

    /// Reads until the expected reply or the reply timeout. Triggers read on
    /// the way are queued; other replies are stale and counted.
    fn await_reply(&mut self, expect: Expect) -> Result<Option<(InputReport, u64)>, SyncError> {
        let deadline = Instant::now() + Duration::from_millis(self.options.reply_timeout_ms.into());
        loop {
            let Some((report, host_recv_ns)) = self.read_one(remaining_ms(deadline))? else {
                return Ok(None);
            };
            let wanted = match (expect, &report) {
                (
                    Expect::Ack { seq, command },
                    InputReport::Ack {
                        seq: s, command: c, ..
                    },
                ) => *s == seq && *c == command,
                (Expect::Status { seq }, InputReport::Status(st)) => st.seq == seq,
                (Expect::Time { seq }, InputReport::TimeReply { seq: s, .. }) => *s == seq,
                _ => false,
            };
            if wanted {
                return Ok(Some((report, host_recv_ns)));
            }
            self.dispatch_unsolicited(report, host_recv_ns);
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// One decoded report, or `None` when nothing arrived in `timeout_ms`.
    /// Undecodable reports are counted and skipped.
    fn read_one(&mut self, timeout_ms: u32) -> Result<Option<(InputReport, u64)>, SyncError> {
        let deadline = Instant::now() + Duration::from_millis(timeout_ms.into());
        let mut buf = [0u8; REPORT_LEN];
        loop {
            let Some(n) = self
                .transport
                .read_report(&mut buf, remaining_ms(deadline))?
            else {
                return Ok(None);
            };
            let host_recv_ns = self.clock.now_ns();
            self.stats.reports_received += 1;
            match InputReport::decode(&buf[..n.min(REPORT_LEN)]) {
                Ok(report) => return Ok(Some((report, host_recv_ns))),
                Err(_) => self.stats.decode_errors += 1,
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    fn dispatch_unsolicited(&mut self, report: InputReport, host_recv_ns: u64) {
        match report {
            InputReport::Trigger {
                index,
                device_time_ns,
            } => self.on_trigger(TriggerEvent {
                index,
                device_time_ns,
                host_recv_ns,
            }),
            _ => self.stats.stale_replies += 1,
        }
    }

    fn on_trigger(&mut self, event: TriggerEvent) {
        self.stats.triggers_received += 1;
        // An interrupt pipe does not reorder reports, so an index going
        // backwards is a restart, not a late duplicate.
        match self.expected_index {
            Some(expected) if event.index < expected => {
                self.stats.trigger_index_resets += 1;
            }
            Some(expected) if event.index > expected => {
                self.stats.trigger_gaps += 1;
                self.stats.missed_pulses += event.index - expected;
            }
            _ => {}
        }
        self.expected_index = Some(event.index + 1);
        if self.triggers.len() >= self.options.trigger_queue_len {
            self.triggers.pop_front();
            self.stats.trigger_queue_overflows += 1;
        }
        self.triggers.push_back(event);
    }
}

fn remaining_ms(deadline: Instant) -> u32 {
    let left = deadline.saturating_duration_since(Instant::now());
    // Round up so a sub-millisecond remainder still waits once.
    u32::try_from(left.as_micros().div_ceil(1000)).unwrap_or(u32::MAX)
}

// `transact` returns only the reply kind `Expect` asked for.
fn unreachable_reply<R>() -> Result<R, SyncError> {
    Err(SyncError::Transport(TransportError::Io(
        "internal: reply of an unexpected kind".into(),
    )))
}
