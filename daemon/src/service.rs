//! [`CaptureService`] over a [`Rig`]: the daemon's sessions.
//!
//! Planned takes wait in memory (and on disk, state `planned`) until they
//! are started. One take runs at a time, on its own control thread, which
//! borrows the rig and gives it back when the take is final.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use lightstage_drivers::thread::{SpawnError, spawn_with};
use lightstage_schemas::{
    CameraCondition, CameraCounters, DeviceHealth, DomeCalibration, DomeHealth, DomeLayout,
    DomeStep, HealthCheck, MetricsSnapshot, ProgressEvent, SegmentMark, SessionConfig,
    SessionCreated, StorageStatus, TakeCameras, TakeState, TakeStatus,
};
use lightstage_simulator::latched::LatchedLog;
use tokio::sync::broadcast;

use lightstage_api::service::{CaptureService, PreviewFrame, ServiceError};
use lightstage_capture::health::HealthKeeper;
use lightstage_capture::rig::Rig;
use lightstage_capture::{CaptureError, PlannedTake, RunControl, RunOptions, plan_take, run_take};
use lightstage_take::TakeReader;

/// Events kept for a slow SSE subscriber before it lags.
pub const EVENT_BUFFER: usize = 1024;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Planned takes the daemon holds at once. Each keeps its frame files
/// open (two per camera) and a disk reserve until it starts or ends, so
/// without a bound a client could exhaust the daemon's file descriptors by
/// planning and never starting.
pub const MAX_PLANNED_TAKES: usize = 8;

/// What the API answers for a capture error (the orphan rule keeps this
/// a function: neither type is the daemon's).
pub fn service_error(e: CaptureError) -> ServiceError {
    match e {
        CaptureError::Invalid {
            field,
            limit,
            message,
        } => ServiceError::Invalid {
            field,
            limit: Some(limit),
            message,
        },
        CaptureError::Plan { field, message } => {
            // Refusals from elsewhere than the planner name their field, if
            // any, in backticks: `lights[3].bus`: ...
            let field = field.unwrap_or_else(|| {
                message
                    .split('`')
                    .nth(1)
                    .filter(|f| !f.contains(' '))
                    .unwrap_or("config")
                    .to_owned()
            });
            ServiceError::Invalid {
                field,
                limit: None,
                message,
            }
        }
        CaptureError::Device { device, message } => ServiceError::Device { device, message },
        CaptureError::Disk(m) => ServiceError::InsufficientStorage(m),
        CaptureError::Conflict(m) => ServiceError::Conflict(m),
    }
}

#[derive(Debug, Default)]
struct Totals {
    takes_started: u64,
    takes_complete: u64,
    takes_failed: u64,
    takes_aborted: u64,
    frames_captured: u64,
    frames_missing: u64,
    frames_mismatched: u64,
    bytes_written: u64,
}

struct Active {
    take_id: String,
    control: Arc<RunControl>,
    /// The cameras the take holds (its health is the take's counters).
    cameras: std::collections::BTreeSet<u32>,
}

struct Inner {
    label: String,
    calibration: DomeCalibration,
    takes_root: PathBuf,
    rig: Mutex<Option<Rig>>,
    planned: Mutex<BTreeMap<String, PlannedTake>>,
    active: Mutex<Option<Active>>,
    /// The control of the last take run, for previews after it ended.
    last_control: Mutex<Option<Arc<RunControl>>>,
    finished: Mutex<BTreeMap<String, TakeStatus>>,
    totals: Mutex<Totals>,
    events: broadcast::Sender<ProgressEvent>,
    run_options: RunOptions,
    after_take: Mutex<Option<AfterTake>>,
    /// Frees disk space before a session is refused for it (retention).
    make_room: Mutex<Option<MakeRoom>>,
    /// The simulated dome's latched log: what the controllers latched, for
    /// the dome view (`None` on hardware, which does not report it).
    latched: Option<Arc<LatchedLog>>,
    /// A client for each capture node, for their disks (the rig is lent
    /// to the take while it runs).
    nodes: Vec<(lightstage_capture::node_client::NodeClient, String)>,
    /// The devices' health as last probed; `health` answers from it.
    health: HealthKeeper,
    /// Wakes the supervision loop (a take ended: its devices are probed
    /// at once); dropping it ends the loop.
    refresher: Mutex<Option<std::sync::mpsc::Sender<Wake>>>,
}

/// Called on a take's control thread once its final state is on disk, with
/// the take's directory (e.g. to queue its offload).
pub type AfterTake = Arc<dyn Fn(&Path, &TakeStatus) + Send + Sync>;

/// Called when a session does not fit on the disk, with the bytes it needs
/// free, before it is refused (`507`); the session is planned again after.
pub type MakeRoom = Arc<dyn Fn(&DomeService, u64) + Send + Sync>;

/// The daemon's sessions over one rig.
#[derive(Clone)]
pub struct DomeService {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for DomeService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DomeService")
            .field("dome", &self.inner.label)
            .finish_non_exhaustive()
    }
}

impl DomeService {
    /// 409 when [`MAX_PLANNED_TAKES`] takes are planned and not started.
    fn room_to_plan(&self) -> Result<(), ServiceError> {
        let planned = lock(&self.inner.planned).len();
        if planned >= MAX_PLANNED_TAKES {
            return Err(ServiceError::Conflict(format!(
                "{planned} takes are planned and not started, the most the daemon holds \
                 ({MAX_PLANNED_TAKES}); start, stop or abort one first"
            )));
        }
        Ok(())
    }

    /// Wraps an opened rig. Takes live under `<data_dir>/takes`; any found
    /// still armed or capturing are marked interrupted first (their ids
    /// are returned).
    pub fn new(rig: Rig, data_dir: &Path) -> Result<(Self, Vec<String>), CaptureError> {
        Self::with_options(rig, data_dir, RunOptions::default())
    }

    /// [`DomeService::new`] with the run options every take gets (e.g. the
    /// software-timed fallback).
    pub fn with_options(
        rig: Rig,
        data_dir: &Path,
        run_options: RunOptions,
    ) -> Result<(Self, Vec<String>), CaptureError> {
        let takes_root = lightstage_capture::takes_root(data_dir);
        std::fs::create_dir_all(&takes_root)
            .map_err(|e| CaptureError::Disk(format!("{}: {e}", takes_root.display())))?;
        let interrupted = lightstage_take::mark_interrupted(&takes_root)?;
        let (events, _) = broadcast::channel(EVENT_BUFFER);
        let latched = rig.sim().map(|sim| Arc::clone(&lock(&sim).leds.log));
        let nodes = lightstage_capture::remote::node_clients(&rig);
        let health = HealthKeeper::new(&rig);
        Ok((
            Self {
                inner: Arc::new(Inner {
                    nodes,
                    health,
                    refresher: Mutex::new(None),
                    label: rig.label.clone(),
                    calibration: rig.calibration.clone(),
                    takes_root,
                    rig: Mutex::new(Some(rig)),
                    planned: Mutex::new(BTreeMap::new()),
                    active: Mutex::new(None),
                    last_control: Mutex::new(None),
                    finished: Mutex::new(BTreeMap::new()),
                    totals: Mutex::new(Totals::default()),
                    events,
                    run_options,
                    after_take: Mutex::new(None),
                    make_room: Mutex::new(None),
                    latched,
                }),
            },
            interrupted,
        ))
    }

    /// Probes every device every `every` while no take runs, so that
    /// health answers from recent probes: the first round here, before
    /// this returns (so a daemon's first health answer is a probe's, not
    /// `pending`), the next ones on a thread of their own. `None` stops
    /// the refresher. Without a call, devices are probed only before each
    /// session.
    pub fn set_health_refresh(&self, every: Option<Duration>) {
        self.set_supervision(every.map(|probe_every| Supervision {
            probe_every,
            tick: None,
        }));
    }

    /// The service's supervision loop: [`Self::set_health_refresh`]'s
    /// probes, and a `tick` hook it calls itself at least every
    /// `tick.every`, while idle and during takes (the systemd watchdog's
    /// ping: if this loop wedges, the pings stop). `None` stops it.
    pub fn set_supervision(&self, supervision: Option<Supervision>) {
        let mut slot = lock(&self.inner.refresher);
        // Dropping the old sender ends the old thread at its next wake.
        *slot = None;
        let Some(supervision) = supervision else {
            return;
        };
        refresh_round(&self.inner);
        let (tx, rx) = std::sync::mpsc::channel::<Wake>();
        let weak = Arc::downgrade(&self.inner);
        let spawned = std::thread::Builder::new()
            .name("supervision".into())
            .spawn(move || supervision_loop(&weak, &rx, &supervision));
        match spawned {
            Ok(_) => *slot = Some(tx),
            Err(e) => eprintln!("lightstage: supervision loop not started: {e}"),
        }
    }

    /// One line on the devices and the take, for systemd's `STATUS=`.
    pub fn status_line(&self) -> String {
        status_line(&self.inner)
    }

    /// Calls `hook` after every take this service runs from now on.
    pub fn set_after_take(&self, hook: AfterTake) {
        *lock(&self.inner.after_take) = Some(hook);
    }

    /// Calls `hook` before a session is refused for disk space.
    pub fn set_make_room(&self, hook: MakeRoom) {
        *lock(&self.inner.make_room) = Some(hook);
    }

    /// The takes the service holds: the running one and the planned ones.
    pub fn takes_in_use(&self) -> std::collections::BTreeSet<String> {
        let mut ids: std::collections::BTreeSet<String> =
            lock(&self.inner.planned).keys().cloned().collect();
        ids.extend(lock(&self.inner.active).as_ref().map(|a| a.take_id.clone()));
        ids
    }

    /// Records that `take_id`'s local copy is gone and where it is now, for
    /// the status the service keeps of the takes it ran.
    pub fn set_take_location(&self, take_id: &str, location: &str) {
        if let Some(s) = lock(&self.inner.finished).get_mut(take_id) {
            s.location = Some(location.to_owned());
        }
    }

    pub fn takes_root(&self) -> &Path {
        &self.inner.takes_root
    }

    /// Blocks until no take is running (for an orderly shutdown).
    pub fn wait_idle(&self, timeout: Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        let mut rx = self.inner.events.subscribe();
        loop {
            if lock(&self.inner.active).is_none() {
                return true;
            }
            let now = std::time::Instant::now();
            if now >= deadline {
                return false;
            }
            // Any event may be the final one; re-check after each.
            match rx.blocking_recv() {
                Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => return true,
            }
        }
    }

    /// Checks what a session of `cameras` (all when `None`) needs and a
    /// running take does not hold: the buses and sync generator when idle
    /// (a take holds them and watches them), every capture node's answer,
    /// and the cameras, probed now. The first device that fails is the
    /// answer; cameras that cannot be checked become warnings.
    /// Checks the devices a session needs: its cameras, the buses and
    /// outputs its lights are on, the sync generator, and the capture
    /// nodes of its cameras. Devices it does not use never block it; every
    /// needed one that fails is named in one 503. What a running take
    /// holds is busy, and the rest is checked.
    fn check_devices(
        &self,
        cameras: Option<&[u32]>,
        lights: Option<&[u32]>,
    ) -> Result<Vec<String>, ServiceError> {
        let inner = &self.inner;
        let session_cameras: Vec<u32> = cameras.map_or_else(
            || inner.calibration.cameras.iter().map(|c| c.id).collect(),
            <[u32]>::to_vec,
        );
        let needs = Needs::of(&inner.calibration, lights, &session_cameras);
        let mut failed: Vec<DeviceHealth> = Vec::new();
        let buses = lock(&inner.rig).as_mut().map(Rig::bus_health);
        if let Some(buses) = buses {
            inner.health.store(&buses);
            failed.extend(buses.into_iter().filter(|d| !d.ok && needs.device(d)));
        }
        if !needs.nodes.is_empty() {
            // Every capture node of the session's cameras answers with the
            // token, or no take is written.
            let nodes = inner.health.probe_nodes();
            failed.extend(nodes.into_iter().filter(|d| !d.ok && needs.device(d)));
        }
        let found = inner.health.probe(cameras);
        // A camera of a node that failed is that node's failure, named once.
        let failed_nodes: Vec<String> = failed
            .iter()
            .filter(|d| d.kind == "node")
            .filter_map(|d| d.node.clone())
            .collect();
        failed.extend(
            found
                .iter()
                .filter(|d| !d.ok && d.check != HealthCheck::NotCheckable)
                .filter(|d| d.node.as_ref().is_none_or(|n| !failed_nodes.contains(n)))
                .cloned(),
        );
        if !failed.is_empty() {
            return Err(devices_error(&failed));
        }
        Ok(found
            .iter()
            .filter(|d| d.check == HealthCheck::NotCheckable)
            .map(|d| format!("{} was not checked: {}", d.name(), d.detail))
            .collect())
    }

    fn status_from_disk(&self, take_id: &str) -> Result<TakeStatus, ServiceError> {
        if take_id.is_empty()
            || !take_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(ServiceError::NotFound {
                what: "take",
                id: take_id.into(),
            });
        }
        let dir = self.inner.takes_root.join(take_id);
        // A tombstone is listed too, with its location.
        let manifest =
            lightstage_take::read_manifest(&dir).map_err(|_| ServiceError::NotFound {
                what: "take",
                id: take_id.into(),
            })?;
        Ok(status_of_manifest(&manifest, &dir))
    }

    /// [`plan_take`] once more after the make-room hook ran for what
    /// `config` needs; the refusal as it was without a hook.
    fn plan_after_making_room(
        &self,
        config: SessionConfig,
        refusal: String,
    ) -> Result<PlannedTake, ServiceError> {
        let Some(hook) = lock(&self.inner.make_room).clone() else {
            return Err(ServiceError::InsufficientStorage(refusal));
        };
        let need = lightstage_capture::disk_needed_bytes(&self.inner.calibration, &config)
            .map_err(service_error)?;
        hook(self, need);
        plan_take(&self.inner.calibration, config, &self.inner.takes_root).map_err(service_error)
    }
}

/// A take's status from its manifest: the run's measured outcome once it
/// has one, else only what the manifest knows (counters zero).
/// Index records a preview looks back through for a camera's newest good
/// frame in a finished take.
const PREVIEW_LOOKBACK_FRAMES: u64 = 1_000;

/// The newest good frame of `camera` in the take at `dir`, read from disk.
/// The newest good frame of `camera` in the take at `dir`, looking back
/// from `triggered` (a take still ending has journaled fewer frames on
/// disk than it has written) or the manifest's journaled count.
/// A take whose local copy retention deleted is a 404 naming where it is.
fn preview_from_take(
    dir: &Path,
    camera: u32,
    triggered: Option<u64>,
) -> Result<Option<PreviewFrame>, ServiceError> {
    match TakeReader::open(dir) {
        Ok(take) => Ok(newest_frame(&take, camera, triggered)),
        Err(e) => crate::retention::refuse_offloaded_preview(camera, &e).map(|()| None),
    }
}

fn newest_frame(take: &TakeReader, camera: u32, triggered: Option<u64>) -> Option<PreviewFrame> {
    let cam = take.manifest.calibration.camera(camera)?.clone();
    let file = take.camera(camera).ok()?;
    let end = take.manifest.frames_journaled.max(triggered.unwrap_or(0));
    let frame = (end.saturating_sub(PREVIEW_LOOKBACK_FRAMES)..end)
        .rev()
        .find(|f| {
            file.index(*f)
                .is_ok_and(|i| i.slot == lightstage_take::FrameSlot::Ok)
        })?;
    let mut pixels = vec![0u8; usize::try_from(file.frame_bytes()).ok()?];
    file.read_frame(frame, &mut pixels).ok()?;
    Some(PreviewFrame {
        camera,
        frame,
        width: cam.width,
        height: cam.height,
        pixel_format: lightstage_drivers::camera::PixelFormat(cam.pixel_format.pfnc_code())
            .name()
            .unwrap_or("Mono8")
            .to_owned(),
        pixels,
    })
}

/// How long a preview waits for the camera's next frame (a running take
/// copies one only when asked); then the newest copy there is.
const PREVIEW_WAIT: Duration = Duration::from_millis(500);

fn status_of_manifest(m: &lightstage_schemas::TakeManifest, dir: &Path) -> TakeStatus {
    let o = m
        .outcome
        .clone()
        .unwrap_or(lightstage_schemas::TakeOutcome {
            frames_triggered: m.frames_journaled,
            frames_captured: 0,
            frames_missing: 0,
            frames_mismatched: 0,
            late_frames: 0,
            bytes_written: 0,
            fps_achieved: 0.0,
            fps_source: lightstage_schemas::FpsSource::None,
            fps_reason: None,
            clock_sample_errors: 0,
            bus_bytes_per_step: 0.0,
            ingest_cpu_ns: None,
        });
    TakeStatus {
        take_id: m.take_id.clone(),
        take: dir.display().to_string(),
        state: m.state,
        reason: m.reason.clone(),
        frames_planned: m.frames_planned,
        frames_triggered: o.frames_triggered,
        frames_captured: o.frames_captured,
        frames_missing: o.frames_missing,
        frames_mismatched: o.frames_mismatched,
        cameras: m.cameras.clone(),
        fps_achieved: o.fps_achieved,
        fps_source: o.fps_source,
        fps_reason: o.fps_reason.clone(),
        trigger: m.trigger,
        bus_bytes_per_step: o.bus_bytes_per_step,
        late_frames: o.late_frames,
        bytes_written: o.bytes_written,
        ingest_cpu_ns: o.ingest_cpu_ns,
        nodes: Vec::new(),
        write_bytes_per_s: 0.0,
        location: m.location().map(str::to_owned),
    }
}

impl CaptureService for DomeService {
    fn health(&self) -> DomeHealth {
        let inner = &self.inner;
        let active = lock(&inner.active)
            .as_ref()
            .map(|a| (a.take_id.clone(), Arc::clone(&a.control), a.cameras.clone()));
        // From what the service keeps: no device is reached here.
        let devices = match &active {
            Some((take_id, control, cameras)) => {
                inner
                    .health
                    .with_take(take_id, cameras, &control.live().cameras())
            }
            None => inner.health.kept(),
        };
        DomeHealth {
            dome: inner.label.clone(),
            lights: inner.calibration.lights.len() as u32,
            cameras: inner.calibration.cameras.len() as u32,
            devices,
            active_take: active.map(|a| a.0),
            software_version: format!("lightstage {}", env!("CARGO_PKG_VERSION")),
        }
    }

    fn create_session(&self, config: SessionConfig) -> Result<SessionCreated, ServiceError> {
        config.validate().map_err(|e| ServiceError::Invalid {
            field: e.field.clone(),
            limit: Some(e.expected.clone()),
            message: e.to_string(),
        })?;
        // The devices must be there before a take is written; what a
        // running take holds is busy, and the rest is checked.
        let warnings = self.check_devices(config.cameras.as_deref(), config.lights.as_deref())?;
        self.room_to_plan()?;
        let first = plan_take(
            &self.inner.calibration,
            config.clone(),
            &self.inner.takes_root,
        );
        let mut planned = match first {
            Err(CaptureError::Disk(refusal)) => self.plan_after_making_room(config, refusal)?,
            other => other.map_err(service_error)?,
        };
        // Checked again: another request may have planned meanwhile.
        if let Err(e) = self.room_to_plan() {
            let _ = planned
                .writer
                .set_state(TakeState::Aborted, Some(e.to_string()));
            return Err(e);
        }
        let m = planned.writer.manifest();
        let created = SessionCreated {
            take_id: m.take_id.clone(),
            frames_planned: m.frames_planned,
            bytes_planned: planned.bytes_planned,
            cameras: m.cameras.clone(),
            peak_power_w: planned.summary.peak_power_w,
            mean_power_w: planned.summary.mean_power_w,
            plan: planned.summary.clone(),
            warnings: planned.warnings.iter().cloned().chain(warnings).collect(),
        };
        lock(&self.inner.planned).insert(created.take_id.clone(), planned);
        Ok(created)
    }

    fn start(&self, take_id: &str) -> Result<TakeStatus, ServiceError> {
        let inner = Arc::clone(&self.inner);
        // The devices are checked again, as at create: one may have gone
        // since. Not under the `active` lock: probes take a while.
        let needs = lock(&inner.planned).get(take_id).map(|p| {
            let m = p.writer.manifest();
            (m.cameras.clone(), m.config.lights.clone())
        });
        if let Some((cameras, lights)) = needs
            && lock(&inner.active).is_none()
        {
            self.check_devices(Some(&cameras), lights.as_deref())?;
        }
        let mut active = lock(&inner.active);
        if let Some(a) = active.as_ref() {
            return Err(ServiceError::Conflict(format!(
                "take {} is running; one capture at a time",
                a.take_id
            )));
        }
        let planned = lock(&inner.planned).remove(take_id).ok_or_else(|| {
            match self.status_from_disk(take_id) {
                Ok(s) => ServiceError::Conflict(format!(
                    "take {take_id} is {:?}, only a planned take can start",
                    s.state
                )),
                Err(e) => e,
            }
        })?;
        let cameras: std::collections::BTreeSet<u32> =
            planned.writer.manifest().cameras.iter().copied().collect();
        // No probe opens them from now; one under way is waited for.
        let hold = inner
            .health
            .hold(&cameras.iter().copied().collect::<Vec<_>>());
        let Some(rig) = lock(&inner.rig).take() else {
            lock(&inner.planned).insert(take_id.into(), planned);
            return Err(ServiceError::Conflict("the rig is busy".into()));
        };
        let control = Arc::new(RunControl::default());
        *active = Some(Active {
            take_id: take_id.into(),
            control: Arc::clone(&control),
            cameras,
        });
        *lock(&inner.last_control) = Some(Arc::clone(&control));
        lock(&inner.totals).takes_started += 1;
        drop(active);
        let mut rx = inner.events.subscribe();
        let thread_inner = Arc::clone(&inner);
        let thread_control = Arc::clone(&control);
        let started = spawn_with(
            format!("take-{take_id}"),
            (rig, planned, hold),
            move |(mut rig, planned, hold)| {
                let inner = thread_inner;
                let events = inner.events.clone();
                let status = run_take(
                    &mut rig,
                    planned,
                    &thread_control,
                    &inner.run_options,
                    &|e| {
                        let _ = events.send(e);
                    },
                );
                *lock(&inner.rig) = Some(rig);
                drop(hold);
                {
                    let mut t = lock(&inner.totals);
                    match status.state {
                        TakeState::Complete => t.takes_complete += 1,
                        TakeState::Aborted => t.takes_aborted += 1,
                        _ => t.takes_failed += 1,
                    }
                    t.frames_captured += status.frames_captured;
                    t.frames_missing += status.frames_missing;
                    t.frames_mismatched += status.frames_mismatched;
                    t.bytes_written += status.bytes_written;
                }
                lock(&inner.finished).insert(status.take_id.clone(), status.clone());
                let hook = lock(&inner.after_take).clone();
                if let Some(hook) = hook {
                    hook(&inner.takes_root.join(&status.take_id), &status);
                }
                *lock(&inner.active) = None;
                // The devices are probed now, so health says at once
                // what the take left behind.
                if let Some(tx) = lock(&inner.refresher).as_ref() {
                    let _ = tx.send(Wake::Refresh);
                }
                // Wakes anyone waiting for the take to end.
                let _ = events.send(ProgressEvent::State {
                    take_id: status.take_id.clone(),
                    state: status.state,
                    reason: status.reason.clone(),
                });
            },
        );
        if let Err(SpawnError { value, error }) = started {
            // Nothing was lost: the rig and the planned take stay as they
            // were, and the next start may try again.
            let (rig, planned, _hold) = value;
            *lock(&inner.rig) = Some(rig);
            lock(&inner.planned).insert(take_id.into(), planned);
            *lock(&inner.active) = None;
            return Err(ServiceError::Internal(format!(
                "host: cannot start the take thread: {error}"
            )));
        }
        // Answer once the take is armed (or failed arming).
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(s) = control.status()
                && s.state != TakeState::Planned
            {
                return Ok(s);
            }
            if std::time::Instant::now() >= deadline {
                return Err(ServiceError::Device {
                    device: "rig".into(),
                    message: "arming took longer than 30 s".into(),
                });
            }
            match rx.blocking_recv() {
                Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => {
                    return Err(ServiceError::Internal("the event channel closed".into()));
                }
            }
        }
    }

    fn stop(&self, take_id: &str) -> Result<TakeStatus, ServiceError> {
        self.end(take_id, false)
    }

    fn abort(&self, take_id: &str) -> Result<TakeStatus, ServiceError> {
        self.end(take_id, true)
    }

    fn mark_segment(&self, take_id: &str, mark: SegmentMark) -> Result<(), ServiceError> {
        let name_ok = !mark.name.is_empty()
            && mark.name.len() <= 64
            && mark
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
        if !name_ok {
            return Err(ServiceError::Invalid {
                field: "name".into(),
                limit: Some("1 to 64 characters of [A-Za-z0-9._-]".into()),
                message: format!("segment name `{}` is not allowed", mark.name),
            });
        }
        let active = lock(&self.inner.active);
        match active.as_ref() {
            Some(a) if a.take_id == take_id => {
                if a.control.mark(mark.name, mark.edge) {
                    Ok(())
                } else {
                    Err(ServiceError::Conflict(format!(
                        "take {take_id} has ended; segments are marked while it captures"
                    )))
                }
            }
            _ => {
                drop(active);
                let s = self.status(take_id)?;
                Err(ServiceError::Conflict(format!(
                    "take {take_id} is {:?}; segments are marked while it captures",
                    s.state
                )))
            }
        }
    }

    fn status(&self, take_id: &str) -> Result<TakeStatus, ServiceError> {
        if let Some(a) = lock(&self.inner.active).as_ref()
            && a.take_id == take_id
            && let Some(s) = a.control.status()
        {
            return Ok(s);
        }
        if let Some(s) = lock(&self.inner.finished).get(take_id) {
            return Ok(s.clone());
        }
        if let Some(p) = lock(&self.inner.planned).get(take_id) {
            return Ok(status_of_manifest(p.writer.manifest(), p.writer.dir()));
        }
        self.status_from_disk(take_id)
    }

    fn takes(&self) -> Vec<TakeStatus> {
        let mut ids: Vec<String> = std::fs::read_dir(&self.inner.takes_root)
            .map(|rd| {
                rd.filter_map(Result::ok)
                    .filter(|e| e.path().join("take.json").exists())
                    .filter_map(|e| e.file_name().into_string().ok())
                    .collect()
            })
            .unwrap_or_default();
        ids.sort_unstable_by(|a, b| b.cmp(a));
        ids.iter().filter_map(|id| self.status(id).ok()).collect()
    }

    fn subscribe(&self) -> broadcast::Receiver<ProgressEvent> {
        self.inner.events.subscribe()
    }

    fn preview(&self, camera: u32) -> Result<PreviewFrame, ServiceError> {
        if self.inner.calibration.camera(camera).is_none() {
            return Err(ServiceError::NotFound {
                what: "camera",
                id: camera.to_string(),
            });
        }
        let control = lock(&self.inner.last_control).clone();
        let running = lock(&self.inner.active).is_some();
        // While a take runs its camera copies the next frame for us; after
        // it, the take's own files hold the newest frame.
        if running
            && let Some(latest) = control
                .as_ref()
                .and_then(|c| c.request_preview(camera, PREVIEW_WAIT))
        {
            return Ok(PreviewFrame {
                camera,
                frame: latest.frame,
                width: latest.geometry.width,
                height: latest.geometry.height,
                pixel_format: latest
                    .geometry
                    .pixel_format
                    .name()
                    .unwrap_or("Mono8")
                    .to_owned(),
                pixels: latest.pixels.clone(),
            });
        }
        let found = match control.and_then(|c| c.status()) {
            Some(s) => preview_from_take(Path::new(&s.take), camera, Some(s.frames_triggered))?,
            None => None,
        };
        found.ok_or_else(|| ServiceError::NotFound {
            what: "preview frame (no take has captured one yet) of camera",
            id: camera.to_string(),
        })
    }

    fn layout(&self) -> DomeLayout {
        lightstage_capture::view::layout(&self.inner.label, &self.inner.calibration)
    }

    fn dome_step(&self) -> DomeStep {
        let active = lock(&self.inner.active)
            .as_ref()
            .map(|a| (a.take_id.clone(), Arc::clone(&a.control)));
        match active {
            Some((take_id, control)) => lightstage_capture::view::current_step(
                &take_id,
                control.live(),
                self.inner.latched.as_deref(),
            ),
            None => lightstage_capture::view::idle_step(),
        }
    }

    fn take_cameras(&self, take_id: &str) -> Result<TakeCameras, ServiceError> {
        if let Some(control) = self.run_control_of(take_id)
            && let Some(s) = control.status()
        {
            return Ok(TakeCameras {
                take_id: s.take_id,
                state: s.state,
                frames_triggered: s.frames_triggered,
                cameras: control.live().cameras(),
            });
        }
        if let Some(p) = lock(&self.inner.planned).get(take_id) {
            let nodes = lightstage_capture::remote::remote_cameras(&self.inner.calibration);
            let m = p.writer.manifest();
            return Ok(TakeCameras {
                take_id: m.take_id.clone(),
                state: m.state,
                frames_triggered: 0,
                cameras: m
                    .cameras
                    .iter()
                    .map(|c| waiting_camera(*c, nodes.get(c).cloned()))
                    .collect(),
            });
        }
        // 404 for an unknown take; a known one has no counters kept.
        self.status(take_id)?;
        Err(ServiceError::NotFound {
            what: "per-camera counters (kept for the running take and the last one run) of take",
            id: take_id.into(),
        })
    }

    fn storage(&self) -> Result<StorageStatus, ServiceError> {
        let root = &self.inner.takes_root;
        let (free_bytes, total_bytes) = lightstage_take::disk_space(root)
            .map_err(|e| ServiceError::Internal(format!("statvfs {}: {e}", root.display())))?;
        let active = lock(&self.inner.active)
            .as_ref()
            .map(|a| (a.take_id.clone(), a.control.status()));
        let (take_id, write_bytes_per_s) = match active {
            Some((id, status)) => (Some(id), status.map_or(0.0, |s| s.write_bytes_per_s)),
            None => (None, 0.0),
        };
        Ok(StorageStatus {
            data_dir: root.display().to_string(),
            free_bytes,
            total_bytes,
            write_bytes_per_s,
            take_id,
            nodes: lightstage_capture::remote::node_storage(&self.inner.nodes),
        })
    }

    fn metrics(&self) -> MetricsSnapshot {
        let t = lock(&self.inner.totals);
        let mut m = MetricsSnapshot::default();
        for (k, v) in [
            ("takes_started_total", t.takes_started),
            ("takes_complete_total", t.takes_complete),
            ("takes_failed_total", t.takes_failed),
            ("takes_aborted_total", t.takes_aborted),
            ("frames_captured_total", t.frames_captured),
            ("frames_missing_total", t.frames_missing),
            ("frames_mismatched_total", t.frames_mismatched),
            ("bytes_written_total", t.bytes_written),
        ] {
            m.counters.insert(k.into(), v);
        }
        drop(t);
        let active = lock(&self.inner.active)
            .as_ref()
            .and_then(|a| a.control.status());
        m.gauges.insert(
            "capture_active".into(),
            f64::from(u8::from(active.is_some())),
        );
        if let Some(s) = active {
            m.gauges
                .insert("capture_frames_triggered".into(), s.frames_triggered as f64);
            m.gauges
                .insert("capture_frames_captured".into(), s.frames_captured as f64);
            m.gauges
                .insert("capture_frames_missing".into(), s.frames_missing as f64);
            m.gauges.insert("capture_fps".into(), s.fps_achieved);
        }
        if let Some(c) = lock(&self.inner.last_control).as_ref() {
            m.gauges
                .insert("capture_preview_copies".into(), c.preview_copies() as f64);
        }
        device_metrics(&mut m, &self.health().devices);
        m
    }
}

/// `devices_present`, `devices_missing`, `devices_error`, and one
/// `device_present{kind, id[, node]}` (1 or 0) per device.
fn device_metrics(m: &mut MetricsSnapshot, devices: &[DeviceHealth]) {
    use lightstage_schemas::DeviceState;
    for state in [
        DeviceState::Present,
        DeviceState::Missing,
        DeviceState::Error,
    ] {
        let n = devices.iter().filter(|d| d.state == state).count();
        m.gauges
            .insert(format!("devices_{}", state.as_str()), n as f64);
    }
    m.labeled_gauges.extend(devices.iter().map(|d| {
        let mut labels: BTreeMap<String, String> = [
            ("kind".to_string(), d.kind.clone()),
            ("id".to_string(), d.id.to_string()),
        ]
        .into_iter()
        .collect();
        if let Some(node) = &d.node {
            labels.insert("node".into(), node.clone());
        }
        lightstage_schemas::LabeledGauge {
            name: "device_present".into(),
            labels,
            value: f64::from(u8::from(d.state == DeviceState::Present)),
        }
    }));
}

/// A camera of a take that has not started.
fn waiting_camera(camera: u32, node: Option<String>) -> CameraCounters {
    CameraCounters {
        camera,
        node,
        frames_captured: 0,
        frames_missing: 0,
        frames_mismatched: 0,
        last_frame: None,
        last_frame_age_ms: None,
        condition: CameraCondition::Waiting,
    }
}

impl DomeService {
    /// The run control of `take_id` when it is the running take or the
    /// last one run.
    fn run_control_of(&self, take_id: &str) -> Option<Arc<RunControl>> {
        if let Some(a) = lock(&self.inner.active).as_ref()
            && a.take_id == take_id
        {
            return Some(Arc::clone(&a.control));
        }
        lock(&self.inner.last_control)
            .clone()
            .filter(|c| c.status().is_some_and(|s| s.take_id == take_id))
    }

    fn end(&self, take_id: &str, abort: bool) -> Result<TakeStatus, ServiceError> {
        let active = lock(&self.inner.active);
        if let Some(a) = active.as_ref()
            && a.take_id == take_id
        {
            if abort {
                a.control.request_abort();
            } else {
                a.control.request_stop();
            }
            let control = Arc::clone(&a.control);
            drop(active);
            return control.status().ok_or_else(|| {
                ServiceError::Internal("the take has not published a status".into())
            });
        }
        drop(active);
        // A planned take that never started simply ends.
        if let Some(mut p) = lock(&self.inner.planned).remove(take_id) {
            let reason = if abort {
                "aborted before it started"
            } else {
                "stopped before it started"
            };
            p.writer
                .set_state(TakeState::Aborted, Some(reason.into()))
                .map_err(|e| ServiceError::Internal(e.to_string()))?;
            let s = status_of_manifest(p.writer.manifest(), p.writer.dir());
            lock(&self.inner.finished).insert(take_id.into(), s.clone());
            return Ok(s);
        }
        let s = self.status(take_id)?;
        Err(ServiceError::Conflict(format!(
            "take {take_id} is already {:?}",
            s.state
        )))
    }
}

/// The 503 for the devices that failed their check: every one named.
fn devices_error(failed: &[DeviceHealth]) -> ServiceError {
    let names: Vec<String> = failed.iter().map(DeviceHealth::name).collect();
    let details: Vec<String> = failed
        .iter()
        .map(|d| format!("{}: {}", d.name(), d.detail))
        .collect();
    ServiceError::Device {
        device: names.join(", "),
        message: details.join("; "),
    }
}

/// The devices a session's lights need: the RS-485 buses and DMX outputs
/// they are wired to (every light when the session names none).
struct Needs {
    buses: std::collections::BTreeSet<u32>,
    outputs: std::collections::BTreeSet<u32>,
    /// The capture nodes that ingest any of the session's cameras.
    nodes: std::collections::BTreeSet<String>,
}

impl Needs {
    fn of(
        dome: &lightstage_schemas::DomeCalibration,
        lights: Option<&[u32]>,
        cameras: &[u32],
    ) -> Self {
        let chosen = |id: u32| lights.is_none_or(|l| l.contains(&id));
        let remote = lightstage_capture::remote::remote_cameras(dome);
        let mut needs = Needs {
            buses: Default::default(),
            outputs: Default::default(),
            nodes: cameras
                .iter()
                .filter_map(|c| remote.get(c).cloned())
                .collect(),
        };
        for light in dome.lights.iter().filter(|l| chosen(l.id)) {
            match &light.dmx {
                Some(dmx) => needs.outputs.insert(dmx.output),
                None => needs.buses.insert(u32::from(light.bus)),
            };
        }
        needs
    }

    /// Whether a device other than a camera (LED bus, DMX output, sync
    /// generator, capture node) is needed; the sync generator always is.
    fn device(&self, d: &DeviceHealth) -> bool {
        match d.kind.as_str() {
            "led_bus" => self.buses.contains(&d.id),
            "led_output" => self.outputs.contains(&d.id),
            "node" => d.node.as_ref().is_some_and(|n| self.nodes.contains(n)),
            _ => true,
        }
    }
}

/// What the supervision loop calls on each tick.
pub type Tick = Arc<dyn Fn(&DomeService) + Send + Sync>;

/// What the supervision loop does besides probing.
#[derive(Clone)]
pub struct Supervision {
    /// Probe every device this often while idle.
    pub probe_every: Duration,
    /// Called at least this often, idle or not, from the loop's thread.
    pub tick: Option<(Duration, Tick)>,
}

impl std::fmt::Debug for Supervision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Supervision")
            .field("probe_every", &self.probe_every)
            .field("tick_every", &self.tick.as_ref().map(|(every, _)| *every))
            .finish()
    }
}

/// What wakes the supervision loop early.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wake {
    /// A take ended: probe every device now, not at the next round.
    Refresh,
}

/// The shortest the loop sleeps, so a retry that is due now and fails at
/// once cannot spin it.
const MIN_WAKE: Duration = Duration::from_millis(50);

/// Probes every device each `probe_every` while idle, retries those that
/// are not present when their back-off is due, and ticks each `tick.0`,
/// until `stop`'s sender is dropped or the service is.
fn supervision_loop(
    inner: &std::sync::Weak<Inner>,
    stop: &std::sync::mpsc::Receiver<Wake>,
    supervision: &Supervision,
) {
    let tick_every = supervision.tick.as_ref().map(|(every, _)| *every);
    let mut next_probe = std::time::Instant::now() + supervision.probe_every;
    let mut next_tick = std::time::Instant::now();
    loop {
        let now = std::time::Instant::now();
        if let Some((every, tick)) = &supervision.tick
            && now >= next_tick
        {
            let Some(inner) = inner.upgrade() else { return };
            tick(&DomeService { inner });
            next_tick = now + *every;
        }
        let next_retry = match inner.upgrade() {
            Some(inner) => inner.health.next_retry(),
            None => return,
        };
        let wake_at = [Some(next_probe), next_retry, tick_every.map(|_| next_tick)]
            .into_iter()
            .flatten()
            .min()
            .unwrap_or(next_probe);
        // Never longer than the first retry's wait: a retry another caller
        // scheduled meanwhile (a session's check found a device gone) is
        // then tried on time.
        let sleep = wake_at
            .saturating_duration_since(std::time::Instant::now())
            .clamp(MIN_WAKE, lightstage_capture::health::RETRY_FIRST);
        let refresh = match stop.recv_timeout(sleep) {
            Ok(Wake::Refresh) => true,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => false,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return,
        };
        let Some(inner) = inner.upgrade() else { return };
        if refresh || std::time::Instant::now() >= next_probe {
            refresh_round(&inner);
            next_probe = std::time::Instant::now() + supervision.probe_every;
        } else {
            retry_round(&inner);
        }
    }
}

/// Tries again the devices whose back-off is due: the rig's buses and
/// sync generator while the rig is here (a running take has it, and
/// nothing it holds is touched), the cameras no take holds, the nodes.
fn retry_round(inner: &Inner) {
    let due = inner.health.due(std::time::Instant::now());
    if due.is_empty() {
        return;
    }
    if !due.rig.is_empty() {
        let fresh = lock(&inner.rig).as_mut().map(|rig| rig.reconnect(&due.rig));
        let fresh = fresh.unwrap_or_default();
        inner.health.store(&fresh);
        // Those not tried (the rig is lent to a take, or it holds them
        // open already) wait their next turn.
        let untried: Vec<_> = due
            .rig
            .iter()
            .filter(|(kind, id)| !fresh.iter().any(|d| &d.kind == kind && d.id == *id))
            .cloned()
            .collect();
        inner.health.postpone(&untried);
    }
    if !due.cameras.is_empty() {
        inner.health.probe(Some(&due.cameras));
    }
    if due.nodes {
        inner.health.probe_nodes();
    }
}

fn status_line(inner: &Inner) -> String {
    use lightstage_schemas::DeviceState;
    let devices = inner.health.kept();
    let present = devices
        .iter()
        .filter(|d| d.state == DeviceState::Present)
        .count();
    let take = lock(&inner.active).as_ref().map_or_else(
        || "idle".to_string(),
        |a| format!("capturing {}", a.take_id),
    );
    let mut line = format!("{take}; {present} of {} devices present", devices.len());
    for state in [DeviceState::Missing, DeviceState::Error] {
        let named: Vec<&DeviceHealth> = devices.iter().filter(|d| d.state == state).collect();
        if named.is_empty() {
            continue;
        }
        let first: Vec<String> = named.iter().take(3).map(|d| d.name()).collect();
        line.push_str(&format!("; {}: {}", state.as_str(), first.join(", ")));
        if named.len() > first.len() {
            line.push_str(&format!(" and {} more", named.len() - first.len()));
        }
    }
    line
}

/// One probe of every device, unless a take runs (it holds them).
fn refresh_round(inner: &Inner) {
    if lock(&inner.active).is_some() {
        return;
    }
    let buses = lock(&inner.rig).as_mut().map(Rig::bus_health);
    if let Some(buses) = buses {
        inner.health.store(&buses);
    }
    // A take started meanwhile holds its cameras: they are skipped.
    inner.health.probe(None);
    inner.health.probe_nodes();
}
