//! A capture node's part of a take: its cameras armed for the external
//! trigger, ingested into its own disk in the take format, under the
//! controller's take id. The node derives the plan from the session and
//! seed it is given; the controller's heartbeats say how many triggers
//! fired, never which frame is which (the trigger counters say that).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lightstage_schemas::{NodeArmRequest, NodeArmed, TakeState, TakeStatus, TriggerTime};

use crate::cameras::CameraSettings;
use crate::ingest::{Ingest, IngestSetup};
use crate::rig::open_camera_by_uri;
use crate::run::{Run, arm_cameras, take_buffers};
use crate::walker::Walker;
use crate::{CaptureError, Fault, RunControl, RunOptions, TakeLayout, plan_take_as};

/// How long a node waits for the controller's heartbeat before it fails
/// its part: the controller is gone, and nothing else would end the take.
pub const CONTROLLER_SILENT_AFTER: Duration = Duration::from_secs(10);

/// What the HTTP side shares with a running part.
#[derive(Debug, Default)]
pub struct PartControl {
    pub run: RunControl,
    /// Triggers fired so far, from the controller's heartbeats.
    triggered: AtomicU64,
    last_heartbeat: Mutex<Option<Instant>>,
    /// Trigger times heard from the controller, not yet taken by the part.
    times: Mutex<Vec<TriggerTime>>,
    /// The whole take's trigger count once the controller ended it.
    final_triggered: Mutex<Option<u64>>,
    /// The newest frame each camera delivered, and the steps journaled,
    /// as of the last share (every [`SHARE_EVERY`]).
    last_frames: Mutex<BTreeMap<u32, u64>>,
    /// Each camera's journaled frames by status, as of the last share.
    tallies: Mutex<BTreeMap<u32, crate::journal::Tally>>,
    frames_journaled: AtomicU64,
}

/// How often the part thread copies its cameras' newest frames for the
/// API: as often as the controller's heartbeats ask, not every pass.
const SHARE_EVERY: Duration = Duration::from_millis(100);

/// Trigger times a part holds before it takes them (one beat carries at
/// most 1024).
const HEARD_TIMES: usize = 16_384;

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl PartControl {
    /// A heartbeat: the controller is alive and `triggered` pulses fired,
    /// with the times it measured for the newest of them.
    pub fn heartbeat(&self, triggered: u64, times: &[TriggerTime]) {
        {
            let mut heard = lock(&self.times);
            heard.extend_from_slice(times);
            // The part takes them every pass; this bounds a part that
            // stopped taking them.
            let excess = heard.len().saturating_sub(HEARD_TIMES);
            heard.drain(..excess);
        }
        self.triggered.fetch_max(triggered, Ordering::SeqCst);
        *lock(&self.last_heartbeat) = Some(Instant::now());
    }

    /// The controller ended the take after `triggered` pulses.
    pub fn end(&self, triggered: u64, aborted: bool, times: &[TriggerTime]) {
        self.heartbeat(triggered, times);
        *lock(&self.final_triggered) = Some(triggered);
        if aborted {
            self.run.request_abort_because(&format!(
                "the controller aborted the take after {triggered} triggers"
            ));
        }
    }

    pub fn last_frames(&self) -> BTreeMap<u32, u64> {
        lock(&self.last_frames).clone()
    }

    /// Each camera's journaled frames by status, as of the last share.
    pub fn tallies(&self) -> BTreeMap<u32, crate::journal::Tally> {
        lock(&self.tallies).clone()
    }

    /// Steps the part has journaled.
    pub fn frames_journaled(&self) -> u64 {
        self.frames_journaled.load(Ordering::SeqCst)
    }

    fn share(&self, journal: &crate::journal::Journal) {
        lock(&self.last_frames).clone_from(&journal.newest);
        *lock(&self.tallies) = journal
            .cameras
            .iter()
            .copied()
            .zip(journal.tally.iter().copied())
            .collect();
        self.frames_journaled.store(journal.next, Ordering::SeqCst);
    }
}

/// Arms the part on a thread of its own and runs it to its end. The arm
/// result comes back on `armed` before the first trigger is due.
pub fn spawn_part(
    request: NodeArmRequest,
    takes_root: PathBuf,
    control: Arc<PartControl>,
    options: RunOptions,
    armed: mpsc::Sender<Result<NodeArmed, CaptureError>>,
    done: mpsc::Sender<Option<TakeStatus>>,
    after: AfterPart,
) -> std::io::Result<std::thread::JoinHandle<Option<TakeStatus>>> {
    std::thread::Builder::new()
        .name(format!("part-{}", request.take_id))
        .spawn(move || {
            let part = request.part.clone();
            let status = run_part(request, &takes_root, &control, &options, &armed);
            // Before `done`: once finalize answers, the part is queued.
            if let Some(s) = &status {
                after(s, part);
            }
            let _ = done.send(status.clone());
            status
        })
}

/// Called on the part's thread once its final state is on disk and before
/// `finalize` answers, with the part's name from the arm request (e.g. to
/// queue the part's offload).
pub type AfterPart = Box<dyn FnOnce(&TakeStatus, Option<String>) + Send>;

fn run_part(
    request: NodeArmRequest,
    takes_root: &Path,
    control: &PartControl,
    options: &RunOptions,
    armed: &mpsc::Sender<Result<NodeArmed, CaptureError>>,
) -> Option<TakeStatus> {
    let layout = TakeLayout {
        take_id: Some(request.take_id.clone()),
        cameras: Some(request.cameras.clone()),
        local: Some(request.cameras.clone()),
        soak_discard_frames: false,
    };
    let planned = match plan_take_as(
        &request.calibration,
        request.config.clone(),
        takes_root,
        &layout,
    ) {
        Ok(p) => p,
        Err(e) => {
            let _ = armed.send(Err(e));
            return None;
        }
    };
    let plan = planned.plan;
    let noop = |_| {};
    let mut run = Run::new(planned.writer, &plan, &control.run, options, &noop);
    let settings = CameraSettings {
        exposure_us: f64::from(request.config.exposure_us),
        gain_db: f64::from(request.config.gain_db),
        hardware_trigger: request.hardware_trigger,
    };
    let cameras = request.cameras.clone();
    let buffers = take_buffers(&run.writer, &cameras);
    let calibration = &request.calibration;
    let open = |id: u32| {
        let cam = calibration
            .camera(id)
            .ok_or_else(|| CaptureError::Invalid {
                field: "cameras".into(),
                limit: "ids of the calibration's cameras".into(),
                message: format!("camera {id} is not in the calibration"),
            })?;
        open_camera_by_uri(cam, buffers)
    };
    let refuse = |run: Run<'_>, e: CaptureError, runners| {
        let reason = e.to_string();
        let _ = armed.send(Err(e));
        Some(run.fail_before_run(&reason, runners))
    };
    let runners = match arm_cameras(calibration, &cameras, &settings, open) {
        Ok(r) => r,
        Err((e, runners)) => return refuse(run, e, runners),
    };
    let ingest = Ingest::start(IngestSetup {
        runners,
        writer: &run.writer,
        buffers,
        frames: run.frames,
        period_ns: run.period_ns,
        options,
        previews: Arc::clone(&control.run.previews),
    });
    let mut ingest = match ingest {
        Ok(i) => i,
        Err((message, runners)) => {
            let e = CaptureError::Device {
                device: "host".into(),
                message,
            };
            return refuse(run, e, runners);
        }
    };
    let plan = Arc::new(plan);
    let mut walker = match Walker::start(Arc::clone(&plan), None, 256, Arc::default()) {
        Ok(w) => w,
        Err(message) => {
            ingest.finish();
            let e = CaptureError::Device {
                device: "host".into(),
                message,
            };
            return refuse(run, e, Vec::new());
        }
    };
    if let Some(f) = ingest.start_fault.take() {
        walker.join();
        ingest.finish();
        let e = CaptureError::Device {
            device: f.device(),
            message: f.message().to_string(),
        };
        return refuse(run, e, Vec::new());
    }
    let _ = run.set_state(
        TakeState::Armed,
        Some("cameras streaming; waiting for the controller's triggers".into()),
    );
    *lock(&control.last_heartbeat) = Some(Instant::now());
    let _ = armed.send(Ok(NodeArmed {
        take_id: request.take_id.clone(),
        dir: run.writer.dir().display().to_string(),
        cameras: cameras.clone(),
        frames_planned: run.frames,
    }));
    let mut shared_at = Instant::now();
    loop {
        part_pass(&mut run, &mut ingest, &mut walker, &plan, control);
        let finished = run.finished(&ingest);
        if finished || shared_at.elapsed() >= SHARE_EVERY {
            control.share(&ingest.journal);
            shared_at = Instant::now();
        }
        if finished {
            break;
        }
    }
    walker.join();
    ingest.finish();
    run.journal_rest(&mut ingest, &plan);
    Some(run.finalize(&ingest, part_fps()))
}

/// One pass of a node's loop: faults, the controller's word, frame
/// reports, the journal, progress.
fn part_pass(
    run: &mut Run<'_>,
    ingest: &mut Ingest,
    walker: &mut Walker,
    plan: &lightstage_patterns::Plan,
    control: &PartControl,
) {
    run.note_fault(ingest.fault());
    if matches!(run.fault, Some(Fault::Disk(_))) {
        ingest.disk_full(&mut run.writer);
    }
    // The count first: a beat stores its times before its count, so every
    // step below the count read here has its time among those taken next.
    let heard = control.triggered.load(Ordering::SeqCst);
    // The controller's measured times, for the steps not journaled yet.
    let times = std::mem::take(&mut *lock(&control.times));
    let next = ingest.journal.next;
    for t in times.into_iter().filter(|t| t.frame >= next) {
        run.trigger_t_ns.insert(t.frame, (t.t_ns, t.t_source));
    }
    // Kept only until their step is journaled.
    while run
        .trigger_t_ns
        .first_key_value()
        .is_some_and(|(f, _)| *f < next)
    {
        run.trigger_t_ns.pop_first();
    }
    if heard > run.triggered {
        if run.status.state == TakeState::Armed {
            let _ = run.set_state(TakeState::Capturing, Some("triggers running".into()));
        }
        run.triggered = heard.min(run.frames);
        run.last_trigger_seen = Instant::now();
    }
    let last = *lock(&control.last_heartbeat);
    let ended_by_controller = lock(&control.final_triggered).is_some();
    if run.end.is_none()
        && !ended_by_controller
        && last.is_some_and(|t| t.elapsed() >= CONTROLLER_SILENT_AFTER)
    {
        run.note_fault(Some(Fault::Host(format!(
            "controller: no heartbeat for {} s",
            CONTROLLER_SILENT_AFTER.as_secs()
        ))));
    }
    if run.decide_end().is_some() {
        ingest.stop_exposing();
        run.record_fault();
    }
    ingest.receive(true);
    run.journal(ingest, walker, plan);
    if ended_by_controller && run.end.is_none() && run.triggered < run.frames {
        // Stopped early without an abort: the steps that fired are the take.
        run.end = Some((
            TakeState::Aborted,
            format!(
                "the controller stopped the take after {} triggers",
                run.triggered
            ),
        ));
        run.ended_at = Some(Instant::now());
    }
    run.progress(ingest, part_fps());
}

/// A node hears the triggers' count, not their times: the controller
/// measures the rate.
fn part_fps() -> crate::fps::FpsMeasured {
    crate::fps::FpsMeasured::none("a capture node's part: the controller's take measures the rate")
}
