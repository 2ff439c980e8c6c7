//! A take's run as named stages: arm, run, finalize. [`run_take`] is the
//! single-host composition (the controller with no remote nodes): its own
//! cameras ingested locally, its own LEDs and trigger. A capture node
//! composes the same arm and ingest stages with the controller's
//! heartbeats in place of a trigger (`crate::node`).

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use lightstage_patterns::Plan;
use lightstage_schemas::{
    EventKind, EventRecord, FpsSource, PartState, ProgressEvent, SessionConfig, TakeOutcome,
    TakePart, TakeState, TakeStatus, TimeSource, TriggerKind, TriggerTime,
};

use super::cameras::{CameraRunner, CameraSettings};
use super::fps::{FpsMeasured, FpsMeter};
use super::frames::Runners;
use super::ingest::{Ingest, IngestSetup};
use super::journal::Settle;
use super::lights::{Fired, Lights};
use super::live::{self, RateWindow};
use super::remote::{ArmRequest, NodeLossPolicy, RemoteCounts, RemoteParts, remote_cameras};
use super::rig::{self, Rig};
use super::walker::Walker;
use super::{
    CaptureError, Fault, GIVE_UP_AFTER_END, MISSING_AFTER, MISSING_AFTER_FRAMES, PlannedTake,
    RunControl, RunOptions,
};
use lightstage_take::{TakeError, TakeWriter};

/// Steps journaled per pass when a take's last steps go in at its end.
const REST_CHUNK_STEPS: u64 = 4096;

/// Arms each camera (`open` opens it): exposure, gain and trigger set, and
/// the geometry it reports checked against the calibration. On failure
/// the cameras already armed come back with the reason.
pub(crate) fn arm_cameras(
    calibration: &lightstage_schemas::DomeCalibration,
    cameras: &[u32],
    settings: &CameraSettings,
    open: impl Fn(u32) -> Result<Box<dyn CameraRunner>, CaptureError>,
) -> Result<Runners, (CaptureError, Runners)> {
    let mut runners: Runners = Vec::new();
    for &id in cameras {
        let armed = open(id).and_then(|mut runner| {
            let geometry = runner.arm(settings).map_err(|m| CaptureError::Device {
                device: format!("camera {id}"),
                message: m,
            })?;
            let cam = calibration.camera(id).ok_or_else(|| CaptureError::Plan {
                field: None,
                message: format!("camera {id}"),
            })?;
            if (geometry.width, geometry.height) != (cam.width, cam.height)
                || geometry.pixel_format.0 != cam.pixel_format.pfnc_code()
            {
                let _ = runner.stop();
                return Err(CaptureError::Device {
                    device: format!("camera {id}"),
                    message: format!(
                        "sends {}x{} {:?}, the calibration says {}x{} {:?}",
                        geometry.width,
                        geometry.height,
                        geometry.pixel_format.name(),
                        cam.width,
                        cam.height,
                        cam.pixel_format
                    ),
                });
            }
            Ok(runner)
        });
        match armed {
            Ok(runner) => runners.push((id, runner)),
            Err(e) => return Err((e, runners)),
        }
    }
    Ok(runners)
}

/// Pool buffers per camera for a take of `writer`'s cameras.
pub(crate) fn take_buffers(writer: &TakeWriter, cameras: &[u32]) -> usize {
    let largest_frame = cameras
        .iter()
        .filter_map(|id| lightstage_take::frame_bytes(writer.manifest(), *id))
        .max()
        .unwrap_or(1);
    rig::camera_buffers(cameras.len(), largest_frame)
}

/// The state of one run, shared by its stages: the take on disk, the
/// status the API sees, how and why it ends, and the trigger record.
pub(crate) struct Run<'a> {
    pub(crate) writer: TakeWriter,
    pub(crate) status: TakeStatus,
    pub(crate) control: &'a RunControl,
    events: &'a dyn Fn(ProgressEvent),
    options: &'a RunOptions,
    started: Instant,
    pub(crate) frames: u64,
    pub(crate) period_ns: u64,
    pub(crate) fault: Option<Fault>,
    pub(crate) end: Option<(TakeState, String)>,
    pub(crate) ended_at: Option<Instant>,
    /// When the last planned frame was triggered: the cameras' backlog is
    /// waited for from then, within `GIVE_UP_AFTER_END`.
    triggers_done_at: Option<Instant>,
    pub(crate) triggered: u64,
    /// Trigger times by index, and where each came from, until their
    /// step is journaled.
    pub(crate) trigger_t_ns: BTreeMap<u64, (u64, TimeSource)>,
    first_trigger_device_ns: Option<u64>,
    pub(crate) last_trigger_seen: Instant,
    pub(crate) fps: FpsMeter,
    settled_below: u64,
    pub(crate) missing_after: Duration,
    last_progress: Instant,
    /// The capture nodes' counters, added to the local ones.
    pub(crate) remote: RemoteCounts,
    /// The nodes' cameras as they last reported them.
    pub(crate) remote_cameras: Vec<live::NodeCameras>,
    write_rate: RateWindow,
    /// The sync generator's clock queries that failed.
    pub(crate) clock_sample_errors: u64,
    /// Trigger times measured since the nodes were last handed them (kept
    /// only on a controller of capture nodes).
    pub(crate) fresh_triggers: Option<Vec<TriggerTime>>,
}

impl<'a> Run<'a> {
    pub(crate) fn new(
        writer: TakeWriter,
        plan: &Plan,
        control: &'a RunControl,
        options: &'a RunOptions,
        events: &'a dyn Fn(ProgressEvent),
    ) -> Self {
        let frames = plan.frame_count();
        let period_ns = plan.t_ns(1).max(1);
        let status = TakeStatus {
            take_id: writer.manifest().take_id.clone(),
            take: writer.dir().display().to_string(),
            state: TakeState::Planned,
            reason: None,
            frames_planned: frames,
            frames_triggered: 0,
            frames_captured: 0,
            frames_missing: 0,
            frames_mismatched: 0,
            cameras: writer.manifest().cameras.clone(),
            fps_achieved: 0.0,
            fps_source: FpsSource::None,
            fps_reason: None,
            trigger: Some(if options.software_trigger {
                TriggerKind::Software
            } else {
                TriggerKind::Hardware
            }),
            bus_bytes_per_step: 0.0,
            late_frames: 0,
            bytes_written: 0,
            ingest_cpu_ns: None,
            nodes: Vec::new(),
            write_bytes_per_s: 0.0,
            location: None,
        };
        let mut run = Self {
            writer,
            status,
            control,
            events,
            options,
            started: Instant::now(),
            frames,
            period_ns,
            fault: None,
            end: None,
            ended_at: None,
            triggers_done_at: None,
            triggered: 0,
            trigger_t_ns: BTreeMap::new(),
            first_trigger_device_ns: None,
            last_trigger_seen: Instant::now(),
            fps: FpsMeter::default(),
            settled_below: 0,
            missing_after: MISSING_AFTER
                .max(Duration::from_nanos(period_ns * MISSING_AFTER_FRAMES)),
            last_progress: Instant::now(),
            remote: RemoteCounts::default(),
            remote_cameras: Vec::new(),
            write_rate: RateWindow::default(),
            clock_sample_errors: 0,
            fresh_triggers: None,
        };
        control
            .live
            .fully_lit_every
            .store(u64::from(run.config().fully_lit_every), Ordering::Relaxed);
        run.writer.set_trigger(run.status.trigger);
        run
    }

    pub(crate) fn config(&self) -> SessionConfig {
        self.writer.manifest().config.clone()
    }

    pub(crate) fn t_ns(&self) -> u64 {
        self.started.elapsed().as_nanos() as u64
    }

    /// A state change: journaled, written to the manifest, published.
    pub(crate) fn set_state(
        &mut self,
        state: TakeState,
        reason: Option<String>,
    ) -> Result<(), TakeError> {
        self.writer.append_event(&EventRecord {
            t_ns: self.t_ns(),
            frame: None,
            kind: EventKind::State {
                state,
                reason: reason.clone(),
            },
        })?;
        self.writer.set_state(state, reason.clone())?;
        self.status.state = state;
        self.status.reason = reason.clone();
        self.control.publish(&self.status);
        (self.events)(ProgressEvent::State {
            take_id: self.status.take_id.clone(),
            state,
            reason,
        });
        Ok(())
    }

    /// Ends a take that failed while arming: no trigger has fired.
    pub(crate) fn fail_before_run(mut self, reason: &str, runners: Runners) -> TakeStatus {
        for (_, mut r) in runners {
            let _ = r.stop();
        }
        let _ = self.set_state(TakeState::Failed, Some(format!("arming: {reason}")));
        self.status
    }

    /// The first fault wins; later ones are consequences.
    pub(crate) fn note_fault(&mut self, fault: Option<Fault>) {
        if self.fault.is_none() {
            self.fault = fault;
        }
    }

    /// Whether the run must end now, and how: a fault fails it, an abort
    /// or a stop request ends it `aborted`. Returns the new ending once.
    pub(crate) fn decide_end(&mut self) -> Option<(TakeState, bool)> {
        if self.end.is_some() {
            return None;
        }
        let abort = self.control.abort.load(Ordering::SeqCst);
        if let Some(f) = &self.fault {
            self.end = Some((
                TakeState::Failed,
                format!("{}: {}", f.device(), f.message()),
            ));
        } else if abort {
            let why = self
                .control
                .abort_reason
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone();
            self.end = Some((
                TakeState::Aborted,
                why.unwrap_or_else(|| "aborted on request".into()),
            ));
        } else if self.control.stop.load(Ordering::SeqCst) {
            self.end = Some((TakeState::Aborted, "stopped on request".into()));
        }
        let (state, _) = self.end.as_ref()?;
        self.ended_at = Some(Instant::now());
        // Dark first on a fault or an abort; a stop stops the trigger first.
        Some((*state, *state == TakeState::Failed || abort))
    }

    /// Journals how long the lights stayed on after an early end, and the
    /// fault that ended it.
    pub(crate) fn record_early_end(&mut self, decided: Instant, dark: bool) {
        let _ = self.writer.append_event(&EventRecord {
            t_ns: self.t_ns(),
            frame: Some(self.triggered),
            kind: EventKind::LightsOff {
                latency_us: decided.elapsed().as_micros() as u64,
                confirmed: dark,
            },
        });
        self.record_fault();
    }

    /// A node the controller lost, as a fault event that does not end the
    /// take by itself.
    pub(crate) fn record_node_lost(&mut self, node: &str, message: &str) {
        self.record_standing_fault(&format!("node {node}"), "node_lost", message);
    }

    /// A fault of `device` journaled and announced, that does not end the
    /// take by itself.
    pub(crate) fn record_standing_fault(&mut self, device: &str, code: &str, message: &str) {
        let device = device.to_owned();
        let _ = self.writer.append_event(&EventRecord {
            t_ns: self.t_ns(),
            frame: Some(self.triggered),
            kind: EventKind::Fault {
                device: device.clone(),
                code: code.into(),
                message: message.into(),
            },
        });
        (self.events)(ProgressEvent::Fault {
            take_id: self.status.take_id.clone(),
            device,
            code: code.into(),
            message: message.into(),
        });
    }

    pub(crate) fn record_fault(&mut self) {
        let Some(f) = &self.fault else { return };
        let (device, code, message) = (f.device(), f.code().to_string(), f.message().to_string());
        let _ = self.writer.append_event(&EventRecord {
            t_ns: self.t_ns(),
            frame: Some(self.triggered),
            kind: EventKind::Fault {
                device: device.clone(),
                code: code.clone(),
                message: message.clone(),
            },
        });
        (self.events)(ProgressEvent::Fault {
            take_id: self.status.take_id.clone(),
            device,
            code,
            message,
        });
    }

    /// A trigger fired. Controllers latch one step per pulse they see: a
    /// pulse that never fired shifts every step after it, so a gap is a
    /// fault.
    pub(crate) fn fired(&mut self, t: Fired, journal_next: u64) {
        if t.hardware {
            if t.index > self.triggered && self.fault.is_none() && self.end.is_none() {
                self.fault = Some(Fault::Sync(format!(
                    "trigger pulses {}..{} never fired; the LED steps and the frames after them would no longer correspond",
                    self.triggered,
                    t.index - 1
                )));
            }
            self.fps.record(t.index, t.t_ns);
            let first = *self.first_trigger_device_ns.get_or_insert(t.t_ns);
            self.trigger_t_ns.insert(
                t.index,
                (t.t_ns.saturating_sub(first), TimeSource::SyncDevice),
            );
        } else {
            self.fps.record(t.index, t.t_ns);
            self.trigger_t_ns
                .insert(t.index, (t.t_ns, TimeSource::HostTrigger));
        }
        if let (Some(fresh), Some(&(t_ns, t_source))) = (
            self.fresh_triggers.as_mut(),
            self.trigger_t_ns.get(&t.index),
        ) {
            fresh.push(TriggerTime {
                frame: t.index,
                t_ns,
                t_source,
            });
        }
        self.triggered = self.triggered.max(t.index + 1);
        self.control
            .live
            .triggered
            .store(self.triggered, Ordering::Relaxed);
        self.last_trigger_seen = Instant::now();
        // Trigger times are needed only until the step is journaled.
        while self
            .trigger_t_ns
            .first_key_value()
            .is_some_and(|(k, _)| *k < journal_next)
        {
            self.trigger_t_ns.pop_first();
        }
    }

    /// Segment marks asked for since the last pass, journaled at the
    /// newest trigger.
    pub(crate) fn apply_marks(&mut self) {
        self.take_marks(false);
    }

    /// Journals the queued marks; `last` closes the queue, so a mark comes
    /// either before it (and is journaled) or is refused.
    fn take_marks(&mut self, last: bool) {
        let marks: Vec<_> = {
            let mut q = self.control.marks.lock().unwrap_or_else(|p| p.into_inner());
            q.closed |= last;
            std::mem::take(&mut q.queued)
        };
        for (name, edge) in marks {
            let kind = match edge {
                lightstage_schemas::SegmentEdge::Start => {
                    EventKind::SegmentStart { name: name.clone() }
                }
                lightstage_schemas::SegmentEdge::End => {
                    EventKind::SegmentEnd { name: name.clone() }
                }
            };
            let _ = self.writer.append_event(&EventRecord {
                t_ns: self.trigger_t_ns.last_key_value().map_or(0, |(_, t)| t.0),
                frame: Some(self.triggered),
                kind,
            });
            (self.events)(ProgressEvent::Segment {
                take_id: self.status.take_id.clone(),
                name,
                edge,
                frame: Some(self.triggered),
            });
        }
    }

    /// Journals every settled triggered step. A step is settled once a
    /// trigger well after it was seen, or the run ended; after the end,
    /// what has not come once every camera fell quiet never will.
    pub(crate) fn journal(&mut self, ingest: &mut Ingest, walker: &mut Walker, plan: &Plan) {
        walker.refill();
        if self.last_trigger_seen.elapsed() >= self.missing_after || self.end.is_some() {
            self.settled_below = self.triggered;
        } else {
            let behind = (self.missing_after.as_nanos() as u64 / self.period_ns).max(1);
            self.settled_below = self
                .settled_below
                .max(self.triggered.saturating_sub(behind));
        }
        let drained = self
            .ended_at
            .is_some_and(|t| t.elapsed() >= self.missing_after)
            && ingest.journal.last_any.elapsed() >= self.missing_after;
        let settle = if drained {
            Settle {
                below: u64::MAX,
                silent_after: Duration::ZERO,
            }
        } else {
            Settle {
                below: self.settled_below,
                silent_after: self.missing_after,
            }
        };
        // Only triggered steps are journaled: a take that ends early has
        // records for the frames that fired and no others.
        let flushed = ingest.journal_steps(
            &mut self.writer,
            |f| plan.t_ns(f),
            &mut walker.patterns,
            &self.trigger_t_ns,
            settle,
            self.triggered,
        );
        if let Err(e) = flushed {
            self.note_fault(Some(Fault::Disk(e.to_string())));
        }
        if self.end.is_none() && self.triggered >= self.frames {
            let done_at = *self.triggers_done_at.get_or_insert_with(Instant::now);
            if ingest.journal.next >= self.frames {
                self.end = Some((
                    TakeState::Complete,
                    "every planned frame was triggered".into(),
                ));
                self.ended_at = Some(Instant::now());
            } else if done_at.elapsed() >= GIVE_UP_AFTER_END {
                // A camera still sending a backlog (a slow link) is not
                // waited for forever: what has not come is missing.
                self.end = Some((
                    TakeState::Complete,
                    format!(
                        "every planned frame was triggered; {} steps had not come in from every camera {} s after the last trigger and are journaled missing",
                        self.frames - ingest.journal.next,
                        GIVE_UP_AFTER_END.as_secs()
                    ),
                ));
                self.ended_at = Some(done_at);
            }
        }
    }

    /// Once the cameras have stopped and their last reports are in: every
    /// triggered step not yet journaled goes in, each camera that never
    /// reported it missing. However the take ended, each triggered
    /// camera-frame is then captured, missing or mismatched in the journal
    /// (a journal the full disk stopped is counted in `finalize`).
    pub(crate) fn journal_rest(&mut self, ingest: &mut Ingest, plan: &Plan) {
        ingest.receive(false);
        let first = ingest.journal.next;
        if first >= self.triggered {
            return;
        }
        // The patterns from the plan itself: the walker may have stopped
        // (a failed bus) before it handed them over.
        let mut steps = plan
            .steps()
            .skip_while(|s| s.frame < first)
            .map(|s| (s.frame, s.pattern));
        let everything = Settle {
            below: u64::MAX,
            silent_after: Duration::ZERO,
        };
        while ingest.journal.next < self.triggered && !ingest.is_dead() {
            let from = ingest.journal.next;
            let limit = (from + REST_CHUNK_STEPS).min(self.triggered);
            let mut patterns: VecDeque<(u64, u32)> =
                steps.by_ref().take((limit - from) as usize).collect();
            let flushed = ingest.journal_steps(
                &mut self.writer,
                |f| plan.t_ns(f),
                &mut patterns,
                &self.trigger_t_ns,
                everything,
                limit,
            );
            if let Err(e) = flushed {
                // The disk is full: the reserve, then no more.
                self.note_fault(Some(Fault::Disk(e.to_string())));
                ingest.disk_full(&mut self.writer);
            } else if ingest.journal.next == from {
                break;
            }
        }
    }

    /// The counters as they stand, published at most every
    /// `progress_interval`.
    pub(crate) fn progress(&mut self, ingest: &Ingest, fps: FpsMeasured) {
        self.count(ingest);
        self.set_fps(fps);
        if self.last_progress.elapsed() >= self.options.progress_interval {
            self.last_progress = Instant::now();
            self.status.write_bytes_per_s = self
                .write_rate
                .sample(self.last_progress, self.status.bytes_written);
            self.publish_cameras(ingest);
            self.control.publish(&self.status);
            (self.events)(ProgressEvent::Progress(self.status.clone()));
        }
    }

    /// Every camera's counters for the console, this host's and the nodes'.
    fn publish_cameras(&self, ingest: &Ingest) {
        let thresholds = self.thresholds();
        let mut cameras = live::local_counters(&ingest.journal, thresholds);
        for node in &self.remote_cameras {
            cameras.extend(live::node_counters(node, thresholds));
        }
        cameras.sort_unstable_by_key(|c| c.camera);
        self.control.live.publish_cameras(cameras);
    }

    fn thresholds(&self) -> live::Thresholds {
        live::Thresholds {
            triggered: self.triggered,
            behind_frames: (1_000_000_000 / self.period_ns).max(1),
            stalled_after: self.missing_after,
            ended: self.status.state.is_final(),
        }
    }

    fn count(&mut self, ingest: &Ingest) {
        let r = self.remote;
        self.status.frames_triggered = self.triggered;
        // What the journal holds: a frame written after its step was given
        // up on, or for a trigger the control thread never heard of, is on
        // disk but not in the take.
        self.status.frames_captured = ingest.journal.total.ok + r.captured;
        self.status.frames_missing = ingest.journal.total.missing + r.missing;
        self.status.frames_mismatched = ingest.journal.total.mismatched + r.mismatched;
        self.status.bytes_written = ingest.bytes_written() + r.bytes;
    }

    /// Whether the loop is done: ended, and every triggered step journaled
    /// (a camera still delivering its backlog is waited for, within reason).
    pub(crate) fn finished(&self, ingest: &Ingest) -> bool {
        self.ended_at.is_some_and(|t| {
            ingest.journal.next >= self.triggered
                || ingest.is_dead()
                || t.elapsed() >= GIVE_UP_AFTER_END
        })
    }

    /// The final state from the ending and any fault, the outcome in the
    /// manifest, and the last progress event.
    fn set_fps(&mut self, fps: FpsMeasured) {
        self.status.fps_achieved = fps.fps;
        self.status.fps_source = fps.source;
        self.status.fps_reason = fps.reason;
    }

    pub(crate) fn finalize(mut self, ingest: &Ingest, fps: FpsMeasured) -> TakeStatus {
        self.take_marks(true);
        self.count(ingest);
        // Triggered steps a dead journal could not take: their frames are
        // missing from the take, and counted so.
        let unjournaled = self.triggered.saturating_sub(ingest.journal.next);
        self.status.frames_missing += unjournaled * ingest.journal.cameras.len() as u64;
        self.status.ingest_cpu_ns = Some(ingest.cpu_ns() + self.remote.ingest_cpu_ns);
        self.set_fps(fps);
        let (state, reason) = self
            .end
            .take()
            .unwrap_or((TakeState::Failed, "the run ended without a reason".into()));
        let (state, reason) = match (&self.fault, state) {
            (Some(f), TakeState::Complete) => (
                TakeState::Failed,
                format!("{}: {}", f.device(), f.message()),
            ),
            _ => (state, reason),
        };
        let s = &self.status;
        self.writer.set_outcome(TakeOutcome {
            frames_triggered: self.triggered,
            frames_captured: s.frames_captured,
            frames_missing: s.frames_missing,
            frames_mismatched: s.frames_mismatched,
            late_frames: s.late_frames,
            bytes_written: s.bytes_written,
            fps_achieved: s.fps_achieved,
            fps_source: s.fps_source,
            ingest_cpu_ns: s.ingest_cpu_ns,
            fps_reason: s.fps_reason.clone(),
            clock_sample_errors: self.clock_sample_errors,
            bus_bytes_per_step: s.bus_bytes_per_step,
        });
        if let Err(e) = self.set_state(state, Some(reason.clone())) {
            // The disk is full: give back the reserve and try once more.
            self.writer.release_reserve();
            let reason = format!("{reason}; then: {e}");
            let _ = self.set_state(state, Some(reason));
        }
        self.status.write_bytes_per_s = 0.0;
        self.publish_cameras(ingest);
        self.control.publish(&self.status);
        (self.events)(ProgressEvent::Progress(self.status.clone()));
        self.status
    }
}

/// Runs a planned take on `rig` to its end and returns the final status;
/// the buses and the sync generator are back in the rig afterwards. On a
/// rig with capture nodes this is the controller: its own cameras (those
/// under no node) are ingested here, the nodes ingest theirs.
pub fn run_take(
    rig: &mut Rig,
    planned: PlannedTake,
    control: &RunControl,
    options: &RunOptions,
    events: &dyn Fn(ProgressEvent),
) -> TakeStatus {
    let PlannedTake { plan, writer, .. } = planned;
    // A rig without a sync generator, or with DMX lights, is software-timed
    // whatever the options ask.
    let because = rig
        .software_timed_because()
        .filter(|_| !options.software_trigger);
    let forced = because.map(|_| RunOptions {
        software_trigger: true,
        ..options.clone()
    });
    let options = forced.as_ref().unwrap_or(options);
    let mut run = Run::new(writer, &plan, control, options, events);
    let cameras = run.status.cameras.clone();
    let remote_ids = remote_cameras(&rig.calibration);
    let local: Vec<u32> = cameras
        .iter()
        .copied()
        .filter(|c| !remote_ids.contains_key(c))
        .collect();
    let config = run.config();

    // ---- Arm: a rendered simulated dome warms its cache first ----
    rig.warm_render_cache(&plan, &local);
    // ---- Arm: cameras, then their ingest ----
    let settings = CameraSettings {
        exposure_us: f64::from(config.exposure_us),
        gain_db: f64::from(config.gain_db),
        hardware_trigger: !options.software_trigger,
    };
    let buffers = take_buffers(&run.writer, &local);
    let runners = match arm_cameras(&rig.calibration, &local, &settings, |id| {
        rig.open_camera(id, buffers)
    }) {
        Ok(r) => r,
        Err((e, runners)) => return run.fail_before_run(&e.to_string(), runners),
    };
    let ingest = Ingest::start(IngestSetup {
        runners,
        writer: &run.writer,
        buffers,
        frames: run.frames,
        period_ns: run.period_ns,
        options,
        previews: Arc::clone(&control.previews),
    });
    let mut ingest = match ingest {
        Ok(i) => i,
        Err((e, runners)) => return run.fail_before_run(&format!("host: {e}"), runners),
    };
    if let Some(f) = ingest.start_fault.take() {
        // A camera that cannot stream fails the take before any light.
        run.note_fault(Some(f));
        ingest.finish();
        run.decide_end();
        run.record_fault();
        return run.finalize(
            &ingest,
            FpsMeasured::none("the take ended before it started"),
        );
    }
    // ---- Arm: every capture node answers ready before a light is loaded ----
    let remote = match arm_nodes(rig, &run, &config, options) {
        Ok(r) => r,
        Err(e) => {
            ingest.finish();
            return run.fail_before_run(&e.to_string(), Vec::new());
        }
    };
    if let Some(r) = &remote {
        run.fresh_triggers = Some(Vec::new());
        if let Err(e) = r.start() {
            run.note_fault(Some(Fault::Host(e.to_string())));
        }
        write_parts(&run, r, &local, &ingest);
    }
    // ---- Arm: LED buses, fed lazily by the plan walker, and the trigger ----
    let plan = Arc::new(plan);
    let bus_bytes_before = bus_bytes_sent(rig);
    let (mut lights, mut walker) = match Lights::start(
        rig,
        Arc::clone(&plan),
        options.software_trigger,
        Arc::clone(&control.live.steps),
    ) {
        Ok(l) => l,
        Err(e) => {
            ingest.finish();
            if let Some(r) = &remote {
                r.finish(0, true);
            }
            let reason = match e {
                CaptureError::Device { device, message } if device == "host" => {
                    format!("host: {message}")
                }
                e => e.to_string(),
            };
            return run.fail_before_run(&reason, Vec::new());
        }
    };
    let loaded = lights.load(&config);
    if let Err(e) = loaded {
        run.note_fault(Some(Fault::Led(e.to_string())));
    }
    let _ = run.set_state(TakeState::Armed, Some("devices loaded".into()));

    // ---- Run ----
    if run.fault.is_none() {
        let why = match (options.software_trigger, because) {
            (true, Some(because)) => format!("software-timed frames running: {because}"),
            (true, None) => "software-timed frames running".to_string(),
            (false, _) => "triggers running".to_string(),
        };
        let _ = run.set_state(TakeState::Capturing, Some(why));
        let started = lights.start_trigger(&config);
        run.note_fault(started.err());
    }
    loop {
        if let Some(r) = &remote {
            nodes_pass(&mut run, r, rig.nodes.as_ref().map(|l| l.on_loss));
        }
        control_pass(&mut run, &mut ingest, &mut lights, &mut walker, &plan);
        if run.finished(&ingest) {
            break;
        }
    }

    // ---- Finalize ----
    lights.release_walker();
    walker.join();
    ingest.finish();
    run.journal_rest(&mut ingest, &plan);
    if let Some(late) = lights.late_frames() {
        run.status.late_frames = late;
    }
    let meter = run.fps;
    let (led_failure, fps, clock) = lights.finish(rig, &meter);
    if let Some(e) = led_failure {
        run.note_fault(Some(Fault::Led(e)));
    }
    // What the buses were sent, over the steps that fired: right for a
    // take that ended early, and 0 for one that fired none.
    let written = bus_bytes_sent(rig).saturating_sub(bus_bytes_before);
    run.status.bus_bytes_per_step = if run.triggered == 0 {
        0.0
    } else {
        written as f64 / run.triggered as f64
    };
    run.clock_sample_errors = clock.sample_errors;
    if let Some(skew) = &clock.skew_fault {
        // A fault detector, not a reason to report the plan: the rate is
        // measured all the same.
        let sync = rig.sync_uri.clone().unwrap_or_else(|| "sync".into());
        run.record_standing_fault(&sync, "clock_skew", skew);
    }
    if let Some(r) = &remote {
        // The last triggers' times, which no heartbeat carried yet.
        if let Some(fresh) = run.fresh_triggers.as_mut() {
            r.note_triggers(fresh.drain(..));
        }
        let complete = matches!(run.end, Some((TakeState::Complete, _))) && run.fault.is_none();
        r.finish(run.triggered, !complete);
        (run.remote, run.status.nodes) = r.counts(run.triggered);
        run.remote_cameras = r.cameras();
    }
    let status = run.finalize(&ingest, fps);
    if let Some(r) = &remote {
        write_final_parts(&status, r, &local, &ingest);
    }
    status
}

/// Bytes the rig's LED buses have sent since they were opened.
fn bus_bytes_sent(rig: &Rig) -> u64 {
    rig.buses.iter().map(|b| b.stats().bytes_sent).sum()
}

/// Arms the rig's capture nodes for the take, if it has any.
fn arm_nodes(
    rig: &Rig,
    run: &Run<'_>,
    config: &SessionConfig,
    options: &RunOptions,
) -> Result<Option<RemoteParts>, CaptureError> {
    let Some(link) = &rig.nodes else {
        return Ok(None);
    };
    RemoteParts::arm(
        link,
        &ArmRequest {
            take_id: &run.status.take_id,
            calibration: &rig.node_calibration(),
            config,
            cameras: &run.status.cameras,
            hardware_trigger: !options.software_trigger,
        },
    )
}

/// The controller's own part of `parts.json`.
fn controller_part(dir: &str, state: PartState, local: &[u32], ingest: &Ingest) -> TakePart {
    TakePart {
        name: lightstage_schemas::nodes::CONTROLLER_PART.into(),
        url: None,
        dir: dir.into(),
        cameras: local.to_vec(),
        state,
        reason: None,
        frames_captured: ingest.journal.total.ok,
        frames_missing: ingest.journal.total.missing,
        frames_mismatched: ingest.journal.total.mismatched,
        lost_at_frame: None,
        lost_at_ns: None,
        clock_offset_ns: Some(0),
        clock_rtt_ns: Some(0),
    }
}

/// `parts.json` as the take starts: every part `interrupted` until the
/// take ends, so a controller that dies leaves a true record.
fn write_parts(run: &Run<'_>, remote: &RemoteParts, local: &[u32], ingest: &Ingest) {
    let controller = controller_part(&run.status.take, PartState::Interrupted, local, ingest);
    let mut parts = remote.parts(controller, 0);
    for p in &mut parts.parts {
        p.state = PartState::Interrupted;
    }
    let _ = store_parts(&run.status.take, &parts);
}

fn write_final_parts(status: &TakeStatus, remote: &RemoteParts, local: &[u32], ingest: &Ingest) {
    let state = match status.state {
        TakeState::Complete => PartState::Complete,
        TakeState::Failed => PartState::Failed,
        _ => PartState::Aborted,
    };
    let controller = controller_part(&status.take, state, local, ingest);
    let parts = remote.parts(controller, status.frames_triggered);
    let _ = store_parts(&status.take, &parts);
}

fn store_parts(dir: &str, parts: &lightstage_schemas::TakeParts) -> Result<(), TakeError> {
    let path = std::path::Path::new(dir).join("parts.json");
    let text = serde_json::to_vec_pretty(parts).map_err(|e| TakeError::Corrupt {
        path: path.clone(),
        message: e.to_string(),
    })?;
    lightstage_take::write_atomic(&path, &text)
}

/// The nodes' side of a pass: the trigger count out, losses and counters
/// in. A lost node is journaled; under `abort` it ends the take.
fn nodes_pass(run: &mut Run<'_>, remote: &RemoteParts, policy: Option<NodeLossPolicy>) {
    if let Some(fresh) = run.fresh_triggers.as_mut() {
        remote.note_triggers(fresh.drain(..));
    }
    remote.set_triggered(run.triggered);
    for (name, frame) in remote.newly_lost() {
        let message = format!(
            "no answer for {} ms; its cameras miss their frames from frame {frame}",
            super::remote::LOST_AFTER.as_millis()
        );
        run.record_node_lost(&name, &message);
        if policy == Some(NodeLossPolicy::Abort) && run.end.is_none() {
            run.control
                .request_abort_because(&format!("node {name} lost at frame {frame}"));
        }
    }
    (run.remote, run.status.nodes) = remote.counts(run.triggered);
    run.remote_cameras = remote.cameras();
}

/// One pass of the control loop: faults, the ending (lights off first),
/// triggers, frame reports, marks, the journal, progress.
fn control_pass(
    run: &mut Run<'_>,
    ingest: &mut Ingest,
    lights: &mut Lights,
    walker: &mut Walker,
    plan: &Plan,
) {
    run.note_fault(ingest.fault());
    run.note_fault(lights.failure().map(Fault::Led));
    if matches!(run.fault, Some(Fault::Disk(_))) {
        ingest.disk_full(&mut run.writer);
    }
    if let Some((_, dark_first)) = run.decide_end() {
        // Lights off first: every bus broadcasts ABORT after its current
        // poll, and no further trigger fires.
        let decided = Instant::now();
        lights.off(dark_first);
        ingest.stop_exposing();
        // How long the lights stayed on after the decision: the bus
        // threads end once they have broadcast ABORT.
        let dark = lights.wait_dark(Duration::from_secs(2));
        run.record_early_end(decided, dark);
    }
    let ended = run.end.is_some();
    match lights.poll(ended, &|frame| ingest.expose(frame)) {
        Ok(Some(t)) => run.fired(t, ingest.journal.next),
        Ok(None) => {}
        Err(f) if !ended => run.note_fault(Some(f)),
        Err(_) => {}
    }
    if let Some(late) = lights.late_frames() {
        run.status.late_frames = late;
    }
    ingest.receive(run.end.is_some());
    run.apply_marks();
    run.journal(ingest, walker, plan);
    run.progress(ingest, lights.fps(&run.fps));
}
