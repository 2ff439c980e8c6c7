//! The controller's side of a run: the LED buses (fed by the plan walker)
//! and the trigger, from the sync generator or the host's frame clock.

use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::time::{Duration, Instant};

use lightstage_drivers::led::protocol::StepLevels;
use lightstage_drivers::led::{BusSplitter, LedError, SourceJob};
use lightstage_drivers::sync::{HidTransport, SyncConfig, SyncGenerator};
use lightstage_patterns::Plan;
use lightstage_schemas::{PlanStep, SessionConfig};

use super::dmx::DmxOutputs;
use super::fps::{FpsMeasured, FpsMeter};
use super::leds::LedDriver;
use super::rig::Rig;
use super::walker::{BusFeed, ChannelSteps, Walker};
use super::{CaptureError, Fault};
use crate::frame_clock::{FrameClock, FrameClockConfig, MonotonicTime};

type Sync = SyncGenerator<Box<dyn HidTransport + Send>>;

/// A trigger that fired: its index and its time (device time for the sync
/// generator, host time since the run began for the frame clock).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Fired {
    pub(crate) index: u64,
    pub(crate) t_ns: u64,
    pub(crate) hardware: bool,
}

pub(crate) struct Lights {
    leds: LedDriver,
    /// The DMX outputs (software-timed), lent by the rig, and the plan's
    /// steps for them from the walker.
    dmx: Option<DmxOutputs>,
    dmx_steps: Option<Receiver<PlanStep>>,
    dmx_dark: bool,
    dmx_failure: Option<String>,
    /// Hardware-triggered: the sync generator, lent by the rig.
    sync: Option<Sync>,
    /// Software-timed: the generator the run leaves alone.
    idle_sync: Option<Sync>,
    sync_uri: String,
    clock: Option<FrameClock>,
    clock_done: bool,
    software: bool,
    plan: Arc<Plan>,
    frames: u64,
    first_window: u64,
    last_watchdog: Instant,
    /// Clock queries of the sync generator that failed during the run.
    clock_sample_errors: u64,
}

/// What a run's clock queries came to: the errors counted, and a skew the
/// clock model refused, which is a fault of the take (the rate is still
/// measured: [`FpsMeter::sync_fps`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct ClockReport {
    pub(crate) sample_errors: u64,
    pub(crate) skew_fault: Option<String>,
}

impl Lights {
    /// Starts the LED threads fed by a new plan walker. On failure every
    /// bus is back in the rig and the reason says what the host refused.
    pub(crate) fn start(
        rig: &mut Rig,
        plan: Arc<Plan>,
        software: bool,
        ring: Arc<super::live::StepRing>,
    ) -> Result<(Self, Walker), CaptureError> {
        let splitter = BusSplitter::new(&rig.calibration).map_err(|e| CaptureError::Device {
            device: "led".into(),
            message: e.to_string(),
        })?;
        let frames = plan.frame_count();
        let buses = std::mem::take(&mut rig.buses);
        let bus_ids: Vec<u16> = buses.iter().map(|b| b.bus()).collect();
        let window = usize::from(rig.ring_capacity).max(64) * 2;
        let mut senders: Vec<SyncSender<Result<StepLevels, LedError>>> = Vec::new();
        let mut jobs = Vec::new();
        for bus in buses {
            let (tx, rx) = mpsc::sync_channel(window);
            senders.push(tx);
            let id = bus.bus();
            jobs.push(SourceJob {
                addresses: rig.addresses.get(&id).cloned().unwrap_or_default(),
                bus,
                steps: Box::new(ChannelSteps {
                    total: frames,
                    rx,
                    bus: id,
                }),
                ring_capacity: rig.ring_capacity,
            });
        }
        let mut dmx = rig.dmx.take();
        let (dmx_tx, dmx_steps) = match dmx {
            Some(_) => {
                let (tx, rx) = mpsc::sync_channel(window);
                (Some(tx), Some(rx))
            }
            None => (None, None),
        };
        let feed = BusFeed {
            splitter,
            bus_ids,
            senders,
            dmx: dmx_tx,
        };
        let host = |message: String| CaptureError::Device {
            device: "host".into(),
            message,
        };
        let walker = match Walker::start(Arc::clone(&plan), Some(feed), window, ring) {
            Ok(w) => w,
            Err(e) => {
                rig.buses.extend(jobs.into_iter().map(|j| j.bus));
                rig.dmx = dmx.take();
                return Err(host(e));
            }
        };
        let leds = match LedDriver::start(jobs, software) {
            Ok(leds) => leds,
            Err((buses, message)) => {
                rig.buses.extend(buses);
                rig.dmx = dmx.take();
                drop(dmx_steps);
                walker.join();
                return Err(host(message));
            }
        };
        let mut idle_sync = rig.sync.take();
        let sync = if software { None } else { idle_sync.take() };
        let lights = Self {
            leds,
            dmx,
            dmx_steps,
            dmx_dark: false,
            dmx_failure: None,
            sync,
            idle_sync,
            sync_uri: rig.sync_uri.clone().unwrap_or_else(|| "sync".into()),
            clock: None,
            clock_done: false,
            software,
            plan,
            frames,
            first_window: (u64::from(rig.ring_capacity) - 1).min(frames.saturating_sub(1)),
            last_watchdog: Instant::now(),
            clock_sample_errors: 0,
        };
        Ok((lights, walker))
    }

    /// Waits until every controller holds the first ring of steps, then
    /// configures the sync generator for the take (hardware-triggered).
    pub(crate) fn load(&mut self, config: &SessionConfig) -> Result<(), CaptureError> {
        self.leds
            .wait_ready(self.first_window, Duration::from_secs(10))
            .map_err(|message| CaptureError::Device {
                device: "led".into(),
                message,
            })?;
        if self.software {
            return Ok(());
        }
        let frames = self.frames;
        let sync_uri = self.sync_uri.clone();
        let sync = self.sync.as_mut().ok_or_else(|| CaptureError::Device {
            device: sync_uri.clone(),
            message: "the sync generator is not open".into(),
        })?;
        let period_ns = (1e9 / config.fps).round() as u32;
        let sync_config = SyncConfig {
            period_ns,
            pulse_width_ns: (period_ns / 10).clamp(1_000, 100_000),
            pulse_count: u32::try_from(frames).map_err(|_| CaptureError::Invalid {
                field: "duration".into(),
                limit: format!("{} frames", u32::MAX),
                message: format!("{frames} frames is more than the sync generator counts"),
            })?,
            led_lead_ns: (period_ns / 20).clamp(1_000, 200_000),
        };
        let device = |e: lightstage_drivers::sync::SyncError| CaptureError::Device {
            device: sync_uri.clone(),
            message: e.to_string(),
        };
        sync.configure(sync_config).map_err(device)?;
        for _ in 0..4 {
            sync.sample_clock().map_err(device)?;
        }
        Ok(())
    }

    /// Fires the first trigger: the sync generator starts its pulse train,
    /// or the frame clock starts ticking.
    pub(crate) fn start_trigger(&mut self, config: &SessionConfig) -> Result<(), Fault> {
        if let Some(sync) = self.sync.as_mut() {
            return sync.start().map_err(|e| Fault::Sync(e.to_string()));
        }
        let fps_mhz = (config.fps * 1000.0).round() as u64;
        let clock = FrameClock::start(
            MonotonicTime::new(),
            self.frames,
            move |f| (u128::from(f) * 1_000_000_000_000 / u128::from(fps_mhz.max(1))) as u64,
            2_000_000,
            FrameClockConfig::default(),
            4,
        )
        .map_err(Fault::Host)?;
        self.clock = Some(clock);
        Ok(())
    }

    /// The next trigger, waiting up to 10 ms while the run goes on. A
    /// software-timed frame gets its levels first, then `expose` tells the
    /// cameras. Runs the sync generator's watchdog every 250 ms.
    pub(crate) fn poll(
        &mut self,
        ended: bool,
        expose: &dyn Fn(u64),
    ) -> Result<Option<Fired>, Fault> {
        if let Some(sync) = self.sync.as_mut() {
            if !ended && self.last_watchdog.elapsed() >= Duration::from_millis(250) {
                self.last_watchdog = Instant::now();
                sync.watchdog().map_err(|e| Fault::Sync(e.to_string()))?;
                // Time queries all through the run, so the clock model
                // spans the take and can tell the generator's rate error.
                // One that fails is counted; the next one tries again.
                if sync.sample_clock().is_err() {
                    self.clock_sample_errors += 1;
                }
            }
            let wait_ms = if ended { 0 } else { 10 };
            let fired = sync
                .next_trigger(wait_ms)
                .map_err(|e| Fault::Sync(e.to_string()))?
                .map(|t| Fired {
                    index: t.index,
                    t_ns: t.device_time_ns,
                    hardware: true,
                });
            return Ok(fired);
        }
        let Some(clock) = self.clock.as_ref().filter(|_| !ended && !self.clock_done) else {
            if !ended {
                std::thread::sleep(Duration::from_millis(5));
            }
            return Ok(None);
        };
        match clock.ticks().recv_timeout(Duration::from_millis(10)) {
            Ok(tick) => {
                // Levels first, then the exposure: the step must be lit
                // when the cameras open their shutters.
                let period_ns = self.plan.t_ns(1).max(1);
                let budget = Duration::from_nanos(period_ns / 2).max(Duration::from_millis(2));
                self.leds
                    .apply(tick.frame, budget * 50)
                    .map_err(Fault::Led)?;
                self.show_dmx(tick.frame, budget * 50)?;
                expose(tick.frame);
                Ok(Some(Fired {
                    index: tick.frame,
                    t_ns: self.plan.t_ns(tick.frame) + tick.lateness_ns,
                    hardware: false,
                }))
            }
            Err(mpsc::RecvTimeoutError::Timeout) => Ok(None),
            // Every frame has fired: stop asking a clock that is gone.
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                self.clock_done = true;
                Ok(None)
            }
        }
    }

    /// Frame `frame`'s step on every DMX output: its changed universes,
    /// keep-alives, then the sync packet that switches them together.
    fn show_dmx(&mut self, frame: u64, timeout: Duration) -> Result<(), Fault> {
        let (Some(dmx), Some(steps)) = (self.dmx.as_mut(), self.dmx_steps.as_ref()) else {
            return Ok(());
        };
        let step = steps.recv_timeout(timeout).map_err(|_| {
            Fault::Led(format!(
                "frame {frame}: the plan walker gave no step within {} ms",
                timeout.as_millis()
            ))
        })?;
        if step.frame != frame {
            return Err(Fault::Led(format!(
                "frame {frame}: the DMX outputs were handed frame {}",
                step.frame
            )));
        }
        dmx.show(&step, self.plan.t_ns(frame))
            .map(|_| ())
            .map_err(|e| Fault::Led(e.to_string()))
    }

    /// Lights off and no further trigger. A fault or an abort darkens the
    /// buses first; a stop or the end of the plan stops the trigger first.
    pub(crate) fn off(&mut self, dark_first: bool) {
        if dark_first {
            self.leds.abort();
            self.dark_dmx();
            self.stop_sync();
        } else {
            self.stop_sync();
            self.leds.abort();
            self.dark_dmx();
        }
    }

    /// The DMX outputs dark and their streams ended (once: a second call
    /// finds them already handed back or dark).
    fn dark_dmx(&mut self) {
        // No more steps: the walker must not wait on them.
        self.dmx_steps = None;
        if let Some(dmx) = self.dmx.as_mut()
            && !self.dmx_dark
        {
            self.dmx_dark = true;
            if let Err(e) = dmx.dark() {
                self.dmx_failure.get_or_insert(e.to_string());
            }
        }
    }

    /// The walker is about to be joined: nothing takes its steps any more.
    pub(crate) fn release_walker(&mut self) {
        self.dmx_steps = None;
    }

    fn stop_sync(&mut self) {
        if let Some(sync) = self.sync.as_mut() {
            let _ = sync.stop();
        }
    }

    /// Whether every bus confirmed ABORT within `timeout`.
    pub(crate) fn wait_dark(&self, timeout: Duration) -> bool {
        self.leds.wait_dark(timeout)
    }

    /// A bus (or DMX output) failure, if one happened.
    pub(crate) fn failure(&self) -> Option<String> {
        self.leds.failure().or_else(|| self.dmx_failure.clone())
    }

    /// The achieved rate from the measured trigger times.
    pub(crate) fn fps(&self, meter: &FpsMeter) -> FpsMeasured {
        fps_of(self.sync.as_ref(), meter)
    }

    /// Software-timed frames that fired late.
    pub(crate) fn late_frames(&self) -> Option<u64> {
        self.clock.as_ref().map(|c| c.counts().1)
    }

    /// Hands the buses and the sync generator back to the rig; a bus
    /// failure found on the way is the answer.
    pub(crate) fn finish(
        mut self,
        rig: &mut Rig,
        meter: &FpsMeter,
    ) -> (Option<String>, FpsMeasured, ClockReport) {
        // A take that ran to its end darkens the DMX outputs here.
        self.dark_dmx();
        let (buses, failure) = self.leds.join();
        let failure = failure.or_else(|| self.dmx_failure.take());
        rig.buses.extend(buses);
        rig.buses.sort_by_key(|b| b.bus());
        rig.dmx = self.dmx.take();
        if let Some(sync) = self.sync.as_mut() {
            let _ = sync.stop();
        }
        let fps = fps_of(self.sync.as_ref(), meter);
        let clock = clock_report(self.sync.as_ref(), self.clock_sample_errors);
        rig.sync = self.sync.or(self.idle_sync);
        (failure, fps, clock)
    }
}

fn clock_report(sync: Option<&Sync>, sample_errors: u64) -> ClockReport {
    let skew_fault = sync.and_then(|sync| match sync.clock_model().fit() {
        Err(e @ lightstage_drivers::sync::clock::ClockError::ImplausibleSkew { .. }) => {
            Some(e.to_string())
        }
        _ => None,
    });
    ClockReport {
        sample_errors,
        skew_fault,
    }
}

/// Hardware-triggered: the sync generator's times through its clock
/// model; software-timed: the host's.
fn fps_of(sync: Option<&Sync>, meter: &FpsMeter) -> FpsMeasured {
    match sync {
        Some(sync) => meter.sync_fps(sync.clock_model()),
        None => meter.host_fps(),
    }
}
