//! The capture pipeline: plan, validate, arm, run, stop, finalize.
//!
//! ```text
//! control thread  ── sync: configure, start, trigger reports, watchdog
//!   │                LED: RigUpload (one thread per bus) fed lazily by the
//!   │                     plan walker through bounded channels
//!   ├─ camera threads (one per enabled camera): next_frame, check the
//!   │                 trigger counter, hand the frame to a writer
//!   ├─ writer threads: one pwrite per frame into cameras/<id>.raw (the
//!   │                 frame's pool buffer goes back to its camera)
//!   └─ journal: a step is journaled once every camera reported it, or
//!               once later triggers show it will not come
//! ```
//!
//! Only the control thread decides when the take ends, and every ending
//! (count reached, stop, abort, fault) goes through [`finish`], which turns
//! the lights off first and then writes the final state.

pub mod cameras;
pub mod fps;
pub mod ingest;
mod leds;
pub mod rig;
pub mod service;

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lightstage_drivers::camera::Frame;
use lightstage_drivers::led::protocol::StepLevels;
use lightstage_drivers::led::{BusSplitter, LedError, SourceJob, StepSource};
use lightstage_drivers::sync::SyncConfig;
use lightstage_drivers::thread::{SpawnError, spawn_with};
use lightstage_patterns::{Plan, PlanError};
use lightstage_schemas::{
    CameraFrameStatus, EventKind, EventRecord, PlanSummary, ProgressEvent, SessionConfig,
    StepRecord, TakeManifest, TakeOutcome, TakeState, TakeStatus, TriggerKind,
};

use crate::take::{self, FrameIndex, FrameSlot, TakeError, TakeWriter};
use cameras::{CameraRunner, CameraSettings, Geometry};
use rig::Rig;

/// Why a take could not be planned, armed or run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CaptureError {
    #[error("{field}: {message} (limit: {limit})")]
    Invalid {
        field: String,
        limit: String,
        message: String,
    },
    #[error("plan: {0}")]
    Plan(String),
    #[error("{device}: {message}")]
    Device { device: String, message: String },
    #[error("disk: {0}")]
    Disk(String),
    #[error("{0}")]
    Conflict(String),
}

impl From<PlanError> for CaptureError {
    fn from(e: PlanError) -> Self {
        match e {
            PlanError::TakeTooLong { max_ns, max_h, .. } => CaptureError::Invalid {
                field: "duration".into(),
                limit: format!("at most limits.max_take_ns = {max_ns} ns ({max_h} h), inclusive"),
                message: e.to_string(),
            },
            other => CaptureError::Plan(other.to_string()),
        }
    }
}

impl From<TakeError> for CaptureError {
    fn from(e: TakeError) -> Self {
        CaptureError::Disk(e.to_string())
    }
}

/// Bytes kept free on the data disk beyond the take itself, for the
/// journals and manifests.
pub const DISK_MARGIN_BYTES: u64 = 64 << 20;

/// Frames a silent camera may be late by before its frame counts as
/// missing (a camera that delivers later frames settles sooner).
const MISSING_AFTER_FRAMES: u64 = 90;
/// ... and never less than this.
const MISSING_AFTER: Duration = Duration::from_secs(2);

/// A take planned, validated and on disk in state `planned`.
#[derive(Debug)]
pub struct PlannedTake {
    pub plan: Plan,
    pub summary: PlanSummary,
    pub writer: TakeWriter,
    pub bytes_planned: u64,
    pub warnings: Vec<String>,
}

/// Free bytes on the file system holding `path`.
pub fn free_bytes(path: &Path) -> Result<u64, CaptureError> {
    let stat = nix::sys::statvfs::statvfs(path)
        .map_err(|e| CaptureError::Disk(format!("statvfs {}: {e}", path.display())))?;
    // Blocks free to unprivileged users, as `df` reports "available".
    Ok(stat.blocks_available() * stat.fragment_size())
}

/// The longest the journal waits for late frames once a take has ended.
const GIVE_UP_AFTER_END: Duration = Duration::from_secs(30);

/// A take id from the wall clock: sortable, unique per second and rig.
pub fn new_take_id() -> String {
    let ns = take::unix_now_ns();
    static SEQ: AtomicU64 = AtomicU64::new(0);
    let n = SEQ.fetch_add(1, Ordering::Relaxed);
    let secs = ns / 1_000_000_000;
    let (days, rem) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}-{n:03}",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

/// Days since 1970-01-01 to a proleptic Gregorian date (Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

/// Plan and validate a take, then write it in state `planned`. Nothing
/// reaches a device: limits are checked on the plan, disk space on the
/// data directory, and the cameras against the rig's calibration.
pub fn plan_take(
    dome: &lightstage_schemas::DomeCalibration,
    config: SessionConfig,
    takes_root: &Path,
) -> Result<PlannedTake, CaptureError> {
    let plan = Plan::new(dome, &config)?;
    let summary = plan.summarize()?;
    if config.exposure_us as f64 * 1000.0 >= 1e9 / config.fps {
        return Err(CaptureError::Invalid {
            field: "exposure_us".into(),
            limit: format!("below the frame period, {:.0} us", 1e6 / config.fps),
            message: format!("{} us does not fit a frame", config.exposure_us),
        });
    }
    let cameras: Vec<u32> = match &config.cameras {
        Some(ids) => ids.clone(),
        None => dome.cameras.iter().map(|c| c.id).collect(),
    };
    let frames = plan.frame_count();
    let mut bytes_per_frame = 0u64;
    for id in &cameras {
        let cam = dome.camera(*id).ok_or_else(|| CaptureError::Invalid {
            field: "cameras".into(),
            limit: "ids of the dome's cameras".into(),
            message: format!("camera {id} is not in the dome"),
        })?;
        bytes_per_frame += u64::from(cam.width)
            * u64::from(cam.height)
            * cam.pixel_format.bytes_per_pixel() as u64
            + take::INDEX_RECORD_BYTES;
    }
    let bytes_planned = bytes_per_frame.saturating_mul(frames);
    std::fs::create_dir_all(takes_root)
        .map_err(|e| CaptureError::Disk(format!("{}: {e}", takes_root.display())))?;
    let free = free_bytes(takes_root)?;
    let needed = bytes_planned.saturating_add(DISK_MARGIN_BYTES);
    if free < needed {
        return Err(CaptureError::Disk(format!(
            "the take needs {needed} bytes ({bytes_planned} of frames plus a {DISK_MARGIN_BYTES}-byte margin) but {} has {free} free",
            takes_root.display()
        )));
    }
    let mut warnings = Vec::new();
    if summary.flash_hz >= 3.0 && summary.flash_hz <= 60.0 {
        warnings.push(format!(
            "fully-lit frames flash at {:.1} Hz, inside the photosensitive band",
            summary.flash_hz
        ));
    }
    let now = take::unix_now_ns();
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: new_take_id(),
        state: TakeState::Planned,
        reason: Some("planned; nothing sent to a device".into()),
        created_unix_ns: now,
        updated_unix_ns: now,
        software_version: format!("lightstage {}", env!("CARGO_PKG_VERSION")),
        config,
        plan: summary.clone(),
        calibration: dome.clone(),
        cameras,
        frames_planned: frames,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
    };
    let writer = TakeWriter::create(takes_root, manifest)?;
    // Steps carry only a pattern index: the table says which lights it is.
    writer.write_pattern_table_entries(plan.pattern_table_iter())?;
    Ok(PlannedTake {
        plan,
        summary,
        writer,
        bytes_planned,
        warnings,
    })
}

/// Requests from outside the control thread.
#[derive(Debug, Default)]
pub struct RunControl {
    stop: AtomicBool,
    abort: AtomicBool,
    abort_reason: Mutex<Option<String>>,
    marks: Mutex<Vec<(String, lightstage_schemas::SegmentEdge)>>,
    status: Mutex<Option<TakeStatus>>,
    previews: Arc<Previews>,
}

/// Camera frames copied for previews, only when one is asked for.
#[derive(Debug, Default)]
struct Previews {
    latest: Mutex<BTreeMap<u32, Arc<LatestFrame>>>,
    /// Cameras whose next frame a preview asked for.
    wanted: Mutex<BTreeSet<u32>>,
    /// Whether `wanted` may hold any camera: the camera threads' per-frame
    /// check, so that without a request no frame takes the lock.
    any_wanted: AtomicBool,
    /// Signalled when a camera left a requested frame in `latest`.
    ready: std::sync::Condvar,
    /// Frames copied: the only user-space copy of frame bytes in a take.
    copies: AtomicU64,
}

impl Previews {
    /// Whether a preview waits for `camera`'s next frame (taking the request).
    fn take_request(&self, camera: u32) -> bool {
        if !self.any_wanted.load(Ordering::Acquire) {
            return false;
        }
        let mut wanted = self.wanted.lock().unwrap_or_else(|p| p.into_inner());
        let taken = wanted.remove(&camera);
        self.any_wanted.store(!wanted.is_empty(), Ordering::Release);
        taken
    }

    fn leave(&self, camera: u32, frame: LatestFrame) {
        self.copies.fetch_add(1, Ordering::Relaxed);
        self.latest
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(camera, Arc::new(frame));
        self.ready.notify_all();
    }
}

/// The newest frame of a camera, for previews.
#[derive(Debug, Clone)]
pub struct LatestFrame {
    pub frame: u64,
    pub geometry: Geometry,
    pub pixels: Vec<u8>,
}

impl RunControl {
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }
    pub fn request_abort(&self) {
        self.abort.store(true, Ordering::SeqCst);
    }
    /// Aborts, saying why (a signal, an operator): the take's reason.
    pub fn request_abort_because(&self, why: &str) {
        *self.abort_reason.lock().unwrap_or_else(|p| p.into_inner()) = Some(why.to_owned());
        self.request_abort();
    }
    pub fn mark(&self, name: String, edge: lightstage_schemas::SegmentEdge) {
        self.marks
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((name, edge));
    }
    /// The latest status the control thread published.
    pub fn status(&self) -> Option<TakeStatus> {
        self.status
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
    pub fn latest_frame(&self, camera: u32) -> Option<Arc<LatestFrame>> {
        self.previews
            .latest
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&camera)
            .cloned()
    }

    /// Asks camera `camera` for a copy of its next good frame and waits up
    /// to `timeout` for it; then (or when no take runs) the newest copy
    /// there is. Frames are copied only for such requests.
    pub fn request_preview(&self, camera: u32, timeout: Duration) -> Option<Arc<LatestFrame>> {
        let p = &self.previews;
        let before = self.latest_frame(camera).map(|f| f.frame);
        if self.status().is_some_and(|s| s.state.is_final()) {
            return self.latest_frame(camera);
        }
        p.wanted
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(camera);
        p.any_wanted.store(true, Ordering::Release);
        let deadline = Instant::now() + timeout;
        let mut latest = p.latest.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            let fresh = latest.get(&camera).is_some_and(|f| Some(f.frame) != before);
            let now = Instant::now();
            if fresh || now >= deadline {
                return latest.get(&camera).cloned();
            }
            latest = p
                .ready
                .wait_timeout(latest, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Frames copied for previews so far.
    pub fn preview_copies(&self) -> u64 {
        self.previews.copies.load(Ordering::Relaxed)
    }

    fn publish(&self, status: &TakeStatus) {
        *self.status.lock().unwrap_or_else(|p| p.into_inner()) = Some(status.clone());
    }
}

/// Knobs of a run that are not part of the session config.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Progress events at most this often.
    pub progress_interval: Duration,
    /// Keep a copy of each camera's newest frame for previews, at most this
    /// often per camera (`None`: no previews, no copies).
    pub preview_interval: Option<Duration>,
    pub writer_threads: usize,
    /// The software-timed fallback: no sync generator; the host's frame
    /// clock (sleep, then spin) fires each frame, sets its LED levels and
    /// software-triggers the cameras. Late frames are counted.
    pub software_trigger: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            progress_interval: Duration::from_millis(250),
            preview_interval: Some(Duration::from_millis(200)),
            writer_threads: 2,
            software_trigger: false,
        }
    }
}

/// One bus's steps from the plan walker, through a bounded channel.
struct ChannelSteps {
    total: u64,
    rx: Receiver<Result<StepLevels, LedError>>,
    bus: u16,
}

impl StepSource for ChannelSteps {
    fn total(&self) -> u64 {
        self.total
    }
    fn next_step(&mut self) -> Result<StepLevels, LedError> {
        self.rx.recv().unwrap_or_else(|_| {
            Err(LedError::Stopped {
                bus: self.bus,
                message: "the plan walker stopped".into(),
            })
        })
    }
}

use ingest::{FrameReport, WriteJob};

#[derive(Debug)]
enum Fault {
    Led(String),
    Sync(String),
    Camera {
        camera: u32,
        message: String,
    },
    Disk(String),
    /// The host could not give the take what it needs (a thread).
    Host(String),
}

impl Fault {
    fn device(&self) -> String {
        match self {
            Fault::Led(_) => "led".into(),
            Fault::Sync(_) => "sync".into(),
            Fault::Camera { camera, .. } => format!("camera {camera}"),
            Fault::Disk(_) => "disk".into(),
            Fault::Host(_) => "host".into(),
        }
    }
    fn code(&self) -> &'static str {
        match self {
            Fault::Led(_) => "led_bus",
            Fault::Sync(_) => "sync_generator",
            Fault::Camera { .. } => "camera",
            Fault::Disk(_) => "disk",
            Fault::Host(_) => "host",
        }
    }
    fn message(&self) -> &str {
        match self {
            Fault::Led(m) | Fault::Sync(m) | Fault::Disk(m) | Fault::Host(m) => m,
            Fault::Camera { message, .. } => message,
        }
    }
}

/// Counters shared by the threads of one run.
#[derive(Debug, Default)]
struct RunCounters {
    frames_captured: Arc<AtomicU64>,
    bytes_written: Arc<AtomicU64>,
}

/// Step statuses collected until a step can be journaled.
struct PendingStep {
    cameras: BTreeMap<u32, CameraFrameStatus>,
}

/// Which unreported frames the journal may give up on: those of steps
/// below `below` whose camera has been silent for `silent_after`.
#[derive(Debug, Clone, Copy)]
struct Settle {
    below: u64,
    silent_after: Duration,
}

struct Journal {
    cameras: Vec<u32>,
    /// The newest frame each camera reported: a camera's frames arrive in
    /// trigger order, so any older frame it has not reported never will.
    newest: BTreeMap<u32, u64>,
    /// When each camera last reported a frame, and any camera did: a
    /// camera that lags but still delivers is never given up on.
    heard: BTreeMap<u32, Instant>,
    started: Instant,
    last_any: Instant,
    pending: BTreeMap<u64, PendingStep>,
    next: u64,
    missing: u64,
    mismatched: u64,
}

impl Journal {
    fn new(cameras: Vec<u32>) -> Self {
        Self {
            cameras,
            newest: BTreeMap::new(),
            heard: BTreeMap::new(),
            started: Instant::now(),
            last_any: Instant::now(),
            pending: BTreeMap::new(),
            next: 0,
            missing: 0,
            mismatched: 0,
        }
    }

    fn report(&mut self, r: FrameReport) {
        let newest = self.newest.entry(r.camera).or_insert(r.frame);
        *newest = (*newest).max(r.frame);
        let now = Instant::now();
        self.heard.insert(r.camera, now);
        self.last_any = now;
        if r.frame < self.next {
            return; // already journaled as missing: the frame came too late
        }
        self.pending
            .entry(r.frame)
            .or_insert_with(|| PendingStep {
                cameras: BTreeMap::new(),
            })
            .cameras
            .insert(r.camera, r.status);
    }

    /// Journals every step in order whose cameras have all reported it or
    /// moved past it, or that is older than `settled_below` for the cameras
    /// silent for `silent_after` (they are not coming back for it).
    fn flush(
        &mut self,
        writer: &mut TakeWriter,
        plan_t_ns: impl Fn(u64) -> u64,
        patterns: &mut VecDeque<(u64, u32)>,
        trigger_t_ns: &BTreeMap<u64, u64>,
        settle: Settle,
        limit: u64,
    ) -> Result<(), TakeError> {
        let Settle {
            below: settled_below,
            silent_after,
        } = settle;
        while self.next < limit {
            let f = self.next;
            let reported = self.pending.get(&f).map(|p| &p.cameras);
            let settled = self.cameras.iter().all(|c| {
                reported.is_some_and(|r| r.contains_key(c))
                    || self.newest.get(c).is_some_and(|n| *n > f)
                    || (f < settled_below
                        && self.heard.get(c).unwrap_or(&self.started).elapsed() >= silent_after)
            });
            if !settled {
                break;
            }
            let got = self.pending.get(&f).map(|p| &p.cameras);
            let cameras: BTreeMap<u32, CameraFrameStatus> = self
                .cameras
                .iter()
                .map(|c| {
                    let status = got.and_then(|g| g.get(c)).copied();
                    (*c, status.unwrap_or(CameraFrameStatus::Missing))
                })
                .collect();
            let count = |want| cameras.values().filter(|s| **s == want).count() as u64;
            let (missing, mismatched) = (
                count(CameraFrameStatus::Missing),
                count(CameraFrameStatus::Mismatch),
            );
            while patterns.front().is_some_and(|(pf, _)| *pf < f) {
                patterns.pop_front();
            }
            let pattern = patterns
                .front()
                .filter(|(pf, _)| *pf == f)
                .map_or(0, |(_, p)| *p);
            writer.append_step(&StepRecord {
                frame: f,
                t_ns: trigger_t_ns
                    .get(&f)
                    .copied()
                    .unwrap_or_else(|| plan_t_ns(f)),
                pattern,
                cameras,
            })?;
            // Counted once the record is in the journal: a step whose line
            // could not be written is tried again, not counted again.
            self.missing += missing;
            self.mismatched += mismatched;
            self.pending.remove(&f);
            self.next += 1;
        }
        Ok(())
    }
}

/// The outcome of [`run_take`]: the final status, and the buses handed
/// back to the rig.
pub fn run_take(
    rig: &mut Rig,
    planned: PlannedTake,
    control: &RunControl,
    options: &RunOptions,
    events: &dyn Fn(ProgressEvent),
) -> TakeStatus {
    let PlannedTake {
        plan,
        summary: _,
        mut writer,
        ..
    } = planned;
    let take_id = writer.manifest().take_id.clone();
    let take_dir = writer.dir().display().to_string();
    let cameras = writer.manifest().cameras.clone();
    let frames = plan.frame_count();
    let config = writer.manifest().config.clone();
    let started = Instant::now();
    let mut status = TakeStatus {
        take_id: take_id.clone(),
        take: take_dir,
        state: TakeState::Planned,
        reason: None,
        frames_planned: frames,
        frames_triggered: 0,
        frames_captured: 0,
        frames_missing: 0,
        frames_mismatched: 0,
        cameras: cameras.clone(),
        fps_achieved: 0.0,
        fps_source: lightstage_schemas::FpsSource::None,
        trigger: Some(if options.software_trigger {
            TriggerKind::Software
        } else {
            TriggerKind::Hardware
        }),
        bus_bytes_per_step: 0.0,
        late_frames: 0,
        bytes_written: 0,
        nodes: Vec::new(),
    };
    writer.set_trigger(status.trigger);
    let set_state = |writer: &mut TakeWriter,
                     status: &mut TakeStatus,
                     state: TakeState,
                     reason: Option<String>|
     -> Result<(), TakeError> {
        writer.append_event(&EventRecord {
            t_ns: started.elapsed().as_nanos() as u64,
            frame: None,
            kind: EventKind::State {
                state,
                reason: reason.clone(),
            },
        })?;
        writer.set_state(state, reason.clone())?;
        status.state = state;
        status.reason = reason.clone();
        control.publish(status);
        events(ProgressEvent::State {
            take_id: status.take_id.clone(),
            state,
            reason,
        });
        Ok(())
    };

    // ---- Arm: a rendered simulated dome warms its cache first ----
    rig.warm_render_cache(&plan, &cameras);

    // ---- Arm: cameras ----
    let settings = CameraSettings {
        exposure_us: f64::from(config.exposure_us),
        gain_db: f64::from(config.gain_db),
        hardware_trigger: !options.software_trigger,
    };
    let mut runners: Vec<(u32, Box<dyn CameraRunner>)> = Vec::new();
    let largest_frame = cameras
        .iter()
        .filter_map(|id| take::frame_bytes(writer.manifest(), *id))
        .max()
        .unwrap_or(1);
    let buffers = rig::camera_buffers(cameras.len(), largest_frame);
    let arm_result = (|| -> Result<(), CaptureError> {
        for &id in &cameras {
            let mut runner = rig.open_camera(id, buffers)?;
            let geometry = runner.arm(&settings).map_err(|m| CaptureError::Device {
                device: format!("camera {id}"),
                message: m,
            })?;
            let cam = rig
                .calibration
                .camera(id)
                .ok_or_else(|| CaptureError::Plan(format!("camera {id}")))?;
            if (geometry.width, geometry.height) != (cam.width, cam.height)
                || geometry.pixel_format.0 != cam.pixel_format.pfnc_code()
            {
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
            runners.push((id, runner));
        }
        Ok(())
    })();
    if let Err(e) = arm_result {
        return fail_before_run(&mut writer, status, &e.to_string(), set_state, runners);
    }

    // ---- Arm: the ingest threads ----
    let counters = Arc::new(RunCounters::default());
    let (report_tx, report_rx) = mpsc::channel::<FrameReport>();
    let (fault_tx, fault_rx) = mpsc::channel::<Fault>();
    let camera_stop = Arc::new(AtomicBool::new(false));
    let writers_n = options.writer_threads.max(1);
    let files: Vec<Arc<take::CameraFile>> = cameras
        .iter()
        .filter_map(|id| writer.camera_handle(*id).ok())
        .collect();
    let (return_txs, return_rxs): (Vec<_>, Vec<_>) =
        (0..cameras.len()).map(|_| mpsc::channel::<Frame>()).unzip();
    let (disk_tx, disk_rx) = mpsc::channel::<String>();
    let writers = ingest::Writers::start(ingest::WriterSetup {
        files,
        threads: writers_n,
        queue_len: buffers * cameras.len(),
        reports: report_tx.clone(),
        returns: return_txs,
        disk_errors: disk_tx,
        bytes_written: Arc::clone(&counters.bytes_written),
        frames_ok: Arc::clone(&counters.frames_captured),
    });
    let writers = match writers {
        Ok(w) => w,
        Err(e) => {
            return fail_before_run(
                &mut writer,
                status,
                &format!("host: {e}"),
                set_state,
                runners,
            );
        }
    };
    // ---- Arm: LED buses, fed lazily by the plan walker ----
    let splitter = match BusSplitter::new(&rig.calibration) {
        Ok(s) => s,
        Err(e) => {
            return fail_before_run(&mut writer, status, &e.to_string(), set_state, runners);
        }
    };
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
    // Pattern ids per frame, for the journal, also from the walker.
    let (pattern_tx, pattern_rx) = mpsc::sync_channel::<(u64, u32)>(window * 4);
    let bus_bytes = Arc::new(AtomicU64::new(0));
    let walker_stop = Arc::new(AtomicBool::new(false));
    let plan = Arc::new(plan);
    let walker = {
        let plan = Arc::clone(&plan);
        let bus_bytes = Arc::clone(&bus_bytes);
        let walker_stop = Arc::clone(&walker_stop);
        let bus_ids = bus_ids.clone();
        std::thread::Builder::new()
            .name("plan-walker".into())
            .spawn(move || {
                for (i, step) in plan.steps().enumerate() {
                    if walker_stop.load(Ordering::Relaxed) {
                        return;
                    }
                    if pattern_tx.send((step.frame, step.pattern)).is_err() {
                        return;
                    }
                    match splitter.split(i, &step) {
                        Ok(per_bus) => {
                            for (bus, levels) in per_bus {
                                let Some(k) = bus_ids.iter().position(|b| *b == bus) else {
                                    continue;
                                };
                                bus_bytes.fetch_add(levels.encoded_len() as u64, Ordering::Relaxed);
                                if senders[k].send(Ok(levels)).is_err() {
                                    return;
                                }
                            }
                        }
                        Err(e) => {
                            let message = e.to_string();
                            for (s, bus) in senders.iter().zip(&bus_ids) {
                                let _ = s.send(Err(LedError::Stopped {
                                    bus: *bus,
                                    message: message.clone(),
                                }));
                            }
                            return;
                        }
                    }
                }
            })
    };
    let walker = match walker {
        Ok(w) => w,
        Err(e) => {
            rig.buses.extend(jobs.into_iter().map(|j| j.bus));
            writers.join();
            let reason = format!("host: cannot start the plan walker thread: {e}");
            return fail_before_run(&mut writer, status, &reason, set_state, runners);
        }
    };
    let software = options.software_trigger;
    let leds = match leds::LedDriver::start(jobs, software) {
        Ok(leds) => leds,
        Err((buses, message)) => {
            rig.buses.extend(buses);
            walker_stop.store(true, Ordering::Relaxed);
            drop(pattern_rx);
            let _ = walker.join();
            writers.join();
            let reason = format!("host: {message}");
            return fail_before_run(&mut writer, status, &reason, set_state, runners);
        }
    };
    let first_window = (u64::from(rig.ring_capacity) - 1).min(frames.saturating_sub(1));
    // The software-timed fallback leaves the sync generator alone.
    let mut idle_sync = rig.sync.take();
    let mut sync = if software { None } else { idle_sync.take() };
    let armed = (|| -> Result<(), CaptureError> {
        leds.wait_ready(first_window, Duration::from_secs(10))
            .map_err(|message| CaptureError::Device {
                device: "led".into(),
                message,
            })?;
        if software {
            return Ok(());
        }
        let sync = sync.as_mut().ok_or_else(|| CaptureError::Device {
            device: rig.sync_uri.clone(),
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
            device: rig.sync_uri.clone(),
            message: e.to_string(),
        };
        sync.configure(sync_config).map_err(device)?;
        for _ in 0..4 {
            sync.sample_clock().map_err(device)?;
        }
        Ok(())
    })();

    let mut camera_threads = Vec::new();
    let period_ns = plan.t_ns(1).max(1);
    // Software-timed: each camera thread gets the frame clock's ticks.
    let mut camera_ticks: Vec<mpsc::Sender<u64>> = Vec::new();
    let mut start_errors = Vec::new();
    let mut host_error: Option<String> = None;
    let mut runners = runners.into_iter();
    for (k, ((id, mut runner), returns)) in runners.by_ref().zip(return_rxs).enumerate() {
        if let Err(e) = runner.start() {
            start_errors.push(format!("camera {id}: {e}"));
        }
        let write_tx = writers.sender(k);
        let report_tx = report_tx.clone();
        let fault_tx = fault_tx.clone();
        let stop = Arc::clone(&camera_stop);
        let preview = options.preview_interval;
        let previews = Arc::clone(&control.previews);
        let ticks = software.then(|| {
            let (tx, rx) = mpsc::channel::<u64>();
            camera_ticks.push(tx);
            rx
        });
        let job = CameraLoop {
            id,
            camera_index: k,
            runner,
            returns,
            write_tx,
            report_tx,
            fault_tx,
            stop,
            frames,
            period_ns,
            preview,
            previews,
            ticks,
        };
        match spawn_with(format!("camera-{id}"), job, camera_loop) {
            Ok(t) => camera_threads.push(t),
            Err(SpawnError { mut value, error }) => {
                // The take cannot record this camera: it fails before the
                // first trigger, and no further camera is started.
                let _ = value.runner.stop();
                host_error = Some(format!("cannot start a thread for camera {id}: {error}"));
                break;
            }
        }
    }
    // Cameras left unstarted by a failed thread stop streaming.
    for (_, mut runner) in runners {
        let _ = runner.stop();
    }
    drop(report_tx);

    let mut fault: Option<Fault> = None;
    if let Some(e) = host_error {
        fault = Some(Fault::Host(e));
    } else if let Err(e) = &armed {
        fault = Some(Fault::Led(e.to_string()));
    } else if let Some(e) = start_errors.first() {
        fault = Some(Fault::Camera {
            camera: 0,
            message: e.clone(),
        });
    }
    let _ = set_state(
        &mut writer,
        &mut status,
        TakeState::Armed,
        Some("devices loaded".into()),
    );

    // ---- Run ----
    let mut trigger_t_ns: BTreeMap<u64, u64> = BTreeMap::new();
    let mut first_trigger_device_ns: Option<u64> = None;
    let mut patterns: VecDeque<(u64, u32)> = VecDeque::new();
    let mut journal = Journal::new(cameras.clone());
    let mut fps_meter = fps::FpsMeter::default();
    let mut triggered = 0u64;
    let mut last_trigger_seen = Instant::now();
    let mut last_progress = Instant::now();
    let mut last_watchdog = Instant::now();
    let mut end: Option<(TakeState, String)> = None;
    if fault.is_none()
        && let Some(sync) = sync.as_mut()
    {
        let _ = set_state(
            &mut writer,
            &mut status,
            TakeState::Capturing,
            Some("triggers running".into()),
        );
        if let Err(e) = sync.start() {
            fault = Some(Fault::Sync(e.to_string()));
        }
    }
    let clock = (software && fault.is_none()).then(|| {
        let _ = set_state(
            &mut writer,
            &mut status,
            TakeState::Capturing,
            Some("software-timed frames running".into()),
        );
        let fps_mhz = (config.fps * 1000.0).round() as u64;
        crate::frame_clock::FrameClock::start(
            crate::frame_clock::MonotonicTime::new(),
            frames,
            move |f| (u128::from(f) * 1_000_000_000_000 / u128::from(fps_mhz.max(1))) as u64,
            2_000_000,
            crate::frame_clock::FrameClockConfig::default(),
            4,
        )
    });
    let clock = match clock {
        Some(Err(e)) => {
            fault = Some(Fault::Host(e));
            None
        }
        Some(Ok(clock)) => Some(clock),
        None => None,
    };
    let missing_after = MISSING_AFTER.max(Duration::from_nanos(period_ns * MISSING_AFTER_FRAMES));
    let mut settled_below = 0u64;
    let mut ended_at: Option<Instant> = None;
    let mut journal_reserve_released = false;
    let mut journal_dead = false;
    let mut clock_done = false;
    loop {
        if fault.is_none()
            && let Ok(f) = fault_rx.try_recv()
        {
            fault = Some(f);
        }
        if fault.is_none()
            && let Ok(e) = disk_rx.try_recv()
        {
            fault = Some(Fault::Disk(e));
        }
        if fault.is_none()
            && let Some(message) = leds.failure()
        {
            fault = Some(Fault::Led(message));
        }
        if matches!(fault, Some(Fault::Disk(_))) && !journal_reserve_released {
            // The disk is full: the journal lines of the frames already
            // written, and how the take ended, go into the space set aside.
            writer.release_journal_reserve();
            journal_reserve_released = true;
        }
        if end.is_none() {
            if let Some(f) = &fault {
                end = Some((
                    TakeState::Failed,
                    format!("{}: {}", f.device(), f.message()),
                ));
            } else if control.abort.load(Ordering::SeqCst) {
                let why = control
                    .abort_reason
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .clone();
                end = Some((
                    TakeState::Aborted,
                    why.unwrap_or_else(|| "aborted on request".into()),
                ));
            } else if control.stop.load(Ordering::SeqCst) {
                end = Some((TakeState::Aborted, "stopped on request".into()));
            }
            if let Some((state, _)) = &end {
                // Lights off first: every bus broadcasts ABORT after its
                // current poll, and no further trigger fires.
                if *state == TakeState::Failed || control.abort.load(Ordering::SeqCst) {
                    leds.abort();
                    if let Some(sync) = sync.as_mut() {
                        let _ = sync.stop();
                    }
                } else {
                    if let Some(sync) = sync.as_mut() {
                        let _ = sync.stop();
                    }
                    leds.abort();
                }
                // No further software-timed frame fires.
                camera_ticks.clear();
                ended_at = Some(Instant::now());
                if *state != TakeState::Complete {
                    // How long the lights stayed on after the decision: the
                    // bus threads end once they have broadcast ABORT.
                    let decided = Instant::now();
                    let dark = leds.wait_dark(Duration::from_secs(2));
                    let _ = writer.append_event(&EventRecord {
                        t_ns: started.elapsed().as_nanos() as u64,
                        frame: Some(triggered),
                        kind: EventKind::LightsOff {
                            latency_us: decided.elapsed().as_micros() as u64,
                            confirmed: dark,
                        },
                    });
                }
                if let Some(f) = &fault {
                    let _ = writer.append_event(&EventRecord {
                        t_ns: started.elapsed().as_nanos() as u64,
                        frame: Some(triggered),
                        kind: EventKind::Fault {
                            device: f.device(),
                            code: f.code().into(),
                            message: f.message().into(),
                        },
                    });
                    events(ProgressEvent::Fault {
                        take_id: take_id.clone(),
                        device: f.device(),
                        code: f.code().into(),
                        message: f.message().into(),
                    });
                }
            }
        }
        // Triggers.
        if let Some(sync) = sync.as_mut() {
            let wait_ms = if end.is_some() { 0 } else { 10 };
            match sync.next_trigger(wait_ms) {
                Ok(Some(t)) => {
                    if t.index > triggered && fault.is_none() && end.is_none() {
                        // Controllers latch one step per pulse they see: a
                        // pulse that never fired shifts every step after it.
                        fault = Some(Fault::Sync(format!(
                            "trigger pulses {}..{} never fired; the LED steps and the frames after them would no longer correspond",
                            triggered,
                            t.index - 1
                        )));
                    }
                    fps_meter.record(t.index, t.device_time_ns);
                    let first = *first_trigger_device_ns.get_or_insert(t.device_time_ns);
                    trigger_t_ns.insert(t.index, t.device_time_ns.saturating_sub(first));
                    triggered = triggered.max(t.index + 1);
                    last_trigger_seen = Instant::now();
                    // Trigger times are needed only until the step is journaled.
                    while trigger_t_ns
                        .first_key_value()
                        .is_some_and(|(k, _)| *k < journal.next)
                    {
                        trigger_t_ns.pop_first();
                    }
                }
                Ok(None) => {}
                Err(e) => {
                    if fault.is_none() && end.is_none() {
                        fault = Some(Fault::Sync(e.to_string()));
                    }
                }
            }
            if end.is_none() && last_watchdog.elapsed() >= Duration::from_millis(250) {
                last_watchdog = Instant::now();
                match sync.watchdog() {
                    Ok(_) => {}
                    Err(e) => fault = Some(Fault::Sync(e.to_string())),
                }
                // Time queries all through the run, so the clock model
                // spans the take and can tell the generator's rate error.
                let _ = sync.sample_clock();
            }
        } else if let Some(clock) = clock.as_ref().filter(|_| end.is_none() && !clock_done) {
            match clock.ticks().recv_timeout(Duration::from_millis(10)) {
                Ok(tick) => {
                    // Levels first, then the exposure: the step must be lit
                    // when the cameras open their shutters.
                    let budget = Duration::from_nanos(period_ns / 2).max(Duration::from_millis(2));
                    match leds.apply(tick.frame, budget * 50) {
                        Ok(()) => {
                            for t in &camera_ticks {
                                let _ = t.send(tick.frame);
                            }
                            let host_ns = plan.t_ns(tick.frame) + tick.lateness_ns;
                            fps_meter.record(tick.frame, host_ns);
                            trigger_t_ns.insert(tick.frame, host_ns);
                            triggered = triggered.max(tick.frame + 1);
                            last_trigger_seen = Instant::now();
                        }
                        Err(e) => fault = Some(Fault::Led(e)),
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                // Every frame has fired: stop asking a clock that is gone.
                Err(mpsc::RecvTimeoutError::Disconnected) => clock_done = true,
            }
            status.late_frames = clock.counts().1;
        } else if end.is_none() {
            std::thread::sleep(Duration::from_millis(5));
        }
        // Frames. Once the run has ended nothing else paces this loop: it
        // waits on the reports, so waiting for a backlog costs no CPU.
        if end.is_some() {
            match report_rx.recv_timeout(Duration::from_millis(5)) {
                Ok(r) => journal.report(r),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => std::thread::sleep(Duration::from_millis(5)),
            }
        }
        while let Ok(r) = report_rx.try_recv() {
            journal.report(r);
        }
        while patterns.len() < window * 2 {
            match pattern_rx.try_recv() {
                Ok(p) => patterns.push_back(p),
                Err(_) => break,
            }
        }
        // Segment marks.
        let marks: Vec<_> =
            std::mem::take(&mut *control.marks.lock().unwrap_or_else(|p| p.into_inner()));
        for (name, edge) in marks {
            let kind = match edge {
                lightstage_schemas::SegmentEdge::Start => {
                    EventKind::SegmentStart { name: name.clone() }
                }
                lightstage_schemas::SegmentEdge::End => {
                    EventKind::SegmentEnd { name: name.clone() }
                }
            };
            let _ = writer.append_event(&EventRecord {
                t_ns: trigger_t_ns.last_key_value().map_or(0, |(_, t)| *t),
                frame: Some(triggered),
                kind,
            });
            events(ProgressEvent::Segment {
                take_id: take_id.clone(),
                name,
                edge,
                frame: Some(triggered),
            });
        }
        // A step is settled once a trigger well after it was seen, or the run ended.
        if last_trigger_seen.elapsed() >= missing_after || end.is_some() {
            settled_below = triggered;
        } else {
            let behind = (missing_after.as_nanos() as u64 / period_ns).max(1);
            settled_below = settled_below.max(triggered.saturating_sub(behind));
        }
        let all_triggered = triggered >= frames;
        // After the end, what has not come once every camera fell quiet
        // never will.
        let drained = ended_at.is_some_and(|t| t.elapsed() >= missing_after)
            && journal.last_any.elapsed() >= missing_after;
        // Only triggered steps are journaled: a take that ends early has
        // records for the frames that fired and no others.
        let flushed = if journal_dead {
            Ok(())
        } else {
            journal.flush(
                &mut writer,
                |f| plan.t_ns(f),
                &mut patterns,
                &trigger_t_ns,
                if drained {
                    Settle {
                        below: u64::MAX,
                        silent_after: Duration::ZERO,
                    }
                } else {
                    Settle {
                        below: settled_below,
                        silent_after: missing_after,
                    }
                },
                triggered,
            )
        };
        if let Err(e) = flushed {
            // Once even the reserve is gone the journal takes no more: the
            // take ends with what reached the disk rather than waiting.
            journal_dead = journal_reserve_released;
            if fault.is_none() {
                fault = Some(Fault::Disk(e.to_string()));
            }
        }
        if end.is_none() && all_triggered && journal.next >= frames {
            end = Some((
                TakeState::Complete,
                "every planned frame was triggered".into(),
            ));
            ended_at = Some(Instant::now());
        }
        // Progress.
        status.frames_triggered = triggered;
        status.frames_captured = counters.frames_captured.load(Ordering::Relaxed);
        status.frames_missing = journal.missing;
        status.frames_mismatched = journal.mismatched;
        status.bytes_written = counters.bytes_written.load(Ordering::Relaxed);
        (status.fps_achieved, status.fps_source) = match sync.as_ref() {
            Some(sync) => fps_meter.sync_fps(sync.clock_model().fit().ok()),
            None => fps_meter.host_fps(),
        };
        if last_progress.elapsed() >= options.progress_interval {
            last_progress = Instant::now();
            control.publish(&status);
            events(ProgressEvent::Progress(status.clone()));
        }
        if let Some(t) = ended_at {
            let journal_done = journal.next >= triggered;
            // A camera still delivering its backlog is waited for, within
            // reason.
            if journal_done || journal_dead || t.elapsed() >= GIVE_UP_AFTER_END {
                break;
            }
        }
    }

    // ---- Finalize ----
    walker_stop.store(true, Ordering::Relaxed);
    drop(pattern_rx);
    camera_stop.store(true, Ordering::SeqCst);
    drop(camera_ticks);
    for t in camera_threads {
        let _ = t.join();
    }
    writers.join();
    let _ = walker.join();
    let (buses, led_failure) = leds.join();
    rig.buses.extend(buses);
    if let (Some(e), None) = (led_failure, &fault) {
        fault = Some(Fault::Led(e));
    }
    rig.buses.sort_by_key(|b| b.bus());
    if let Some(sync) = sync.as_mut() {
        let _ = sync.stop();
    }
    (status.fps_achieved, status.fps_source) = match sync.as_ref() {
        Some(sync) => fps_meter.sync_fps(sync.clock_model().fit().ok()),
        None => fps_meter.host_fps(),
    };
    rig.sync = sync.or(idle_sync);
    if let Some(clock) = &clock {
        status.late_frames = clock.counts().1;
    }
    status.frames_captured = counters.frames_captured.load(Ordering::Relaxed);
    status.frames_missing = journal.missing;
    status.frames_mismatched = journal.mismatched;
    status.bytes_written = counters.bytes_written.load(Ordering::Relaxed);
    status.bus_bytes_per_step = bus_bytes.load(Ordering::Relaxed) as f64 / frames.max(1) as f64;
    let (state, reason) =
        end.unwrap_or((TakeState::Failed, "the run ended without a reason".into()));
    let (state, reason) = match (&fault, state) {
        (Some(f), TakeState::Complete) => (
            TakeState::Failed,
            format!("{}: {}", f.device(), f.message()),
        ),
        _ => (state, reason),
    };
    writer.set_outcome(TakeOutcome {
        frames_triggered: triggered,
        frames_captured: status.frames_captured,
        frames_missing: status.frames_missing,
        frames_mismatched: status.frames_mismatched,
        late_frames: status.late_frames,
        bytes_written: status.bytes_written,
        fps_achieved: status.fps_achieved,
        fps_source: status.fps_source,
    });
    if let Err(e) = set_state(&mut writer, &mut status, state, Some(reason.clone())) {
        // The disk is full: give back the reserve and try once more.
        writer.release_reserve();
        let reason = format!("{reason}; then: {e}");
        let _ = set_state(&mut writer, &mut status, state, Some(reason));
    }
    control.publish(&status);
    events(ProgressEvent::Progress(status.clone()));
    status
}

/// Ends a take that failed while arming: no trigger has fired.
fn fail_before_run(
    writer: &mut TakeWriter,
    mut status: TakeStatus,
    reason: &str,
    set_state: impl Fn(
        &mut TakeWriter,
        &mut TakeStatus,
        TakeState,
        Option<String>,
    ) -> Result<(), TakeError>,
    runners: Vec<(u32, Box<dyn CameraRunner>)>,
) -> TakeStatus {
    for (_, mut r) in runners {
        let _ = r.stop();
    }
    let _ = set_state(
        writer,
        &mut status,
        TakeState::Failed,
        Some(format!("arming: {reason}")),
    );
    status
}

struct CameraLoop {
    id: u32,
    camera_index: usize,
    runner: Box<dyn CameraRunner>,
    returns: Receiver<Frame>,
    write_tx: SyncSender<WriteJob>,
    report_tx: mpsc::Sender<FrameReport>,
    fault_tx: mpsc::Sender<Fault>,
    stop: Arc<AtomicBool>,
    frames: u64,
    period_ns: u64,
    preview: Option<Duration>,
    previews: Arc<Previews>,
    /// Software-timed: the frames to trigger, in order.
    ticks: Option<Receiver<u64>>,
}

fn camera_loop(mut c: CameraLoop) {
    let mut last_counter: Option<u64> = None;
    // Device time of trigger 0 on this camera's clock, from its first frame.
    let mut epoch: Option<(u64, u64)> = None;
    let mut last_preview: Option<Instant> = None;
    let mut in_flight = 0usize;
    loop {
        while let Ok(f) = c.returns.try_recv() {
            c.runner.requeue(f);
            in_flight -= 1;
        }
        if c.stop.load(Ordering::SeqCst) {
            break;
        }
        let mut wait_ms = 50;
        if let Some(ticks) = &c.ticks {
            match ticks.recv_timeout(Duration::from_millis(50)) {
                Ok(_) => {
                    if let Err(e) = c.runner.trigger_software() {
                        let _ = c.fault_tx.send(Fault::Camera {
                            camera: c.id,
                            message: format!("software trigger: {e}"),
                        });
                        break;
                    }
                    // The frame of this trigger, or it is missing.
                    wait_ms = ((c.period_ns * 20) / 1_000_000).clamp(100, 2_000) as u32;
                }
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        let frame = match c.runner.next_frame(wait_ms) {
            Ok(Some(f)) => f,
            Ok(None) => continue,
            Err(e) => {
                let _ = c.fault_tx.send(Fault::Camera {
                    camera: c.id,
                    message: e,
                });
                break;
            }
        };
        let Some(counter) = frame.trigger_counter else {
            // No counter (its chunk was lost): place it by its timestamp. A
            // spoiled frame is a missing one; a whole frame that cannot say
            // which trigger it answers is a mismatch.
            let by_time = epoch.map(|(c0, t0): (u64, u64)| {
                let dt = frame.device_timestamp as i128 - t0 as i128;
                let steps = (dt + (c.period_ns / 2) as i128).div_euclid(c.period_ns as i128);
                (c0 as i128 + steps).max(0) as u64
            });
            let expected = by_time.unwrap_or_else(|| last_counter.map_or(0, |l| l + 1));
            let status = if frame.status.is_complete() {
                CameraFrameStatus::Mismatch
            } else {
                CameraFrameStatus::Missing
            };
            if expected < c.frames && last_counter.is_none_or(|l| expected > l) {
                last_counter = Some(expected);
                let _ = c.report_tx.send(FrameReport {
                    camera: c.id,
                    frame: expected,
                    status,
                });
            }
            c.runner.requeue(frame);
            continue;
        };
        if counter >= c.frames || last_counter.is_some_and(|l| counter <= l) {
            // Beyond the plan or going backwards: not a step of this take.
            c.runner.requeue(frame);
            continue;
        }
        last_counter = Some(counter);
        // The timestamp must agree with the counter: a camera that missed an
        // edge without counting it would otherwise shift every frame after.
        let (c0, t0) = *epoch.get_or_insert((counter, frame.device_timestamp));
        let expected_ns = t0 as i128 + (counter as i128 - c0 as i128) * c.period_ns as i128;
        let off = (frame.device_timestamp as i128 - expected_ns).abs();
        // Software-timed frames carry no hardware time base to check.
        let status = if c.ticks.is_none() && off > (c.period_ns / 2) as i128 {
            CameraFrameStatus::Mismatch
        } else if frame.status.is_complete() {
            CameraFrameStatus::Ok
        } else {
            CameraFrameStatus::Missing
        };
        let slot = match status {
            CameraFrameStatus::Ok => FrameSlot::Ok,
            CameraFrameStatus::Mismatch => FrameSlot::Mismatch,
            CameraFrameStatus::Missing => FrameSlot::Incomplete,
        };
        // A preview copy only when one was asked for, at most once per
        // interval: the only copy of frame bytes a take makes.
        if let (Some(every), true) = (c.preview, status == CameraFrameStatus::Ok)
            && last_preview.is_none_or(|t| t.elapsed() >= every)
            && c.previews.take_request(c.id)
        {
            last_preview = Some(Instant::now());
            let latest = LatestFrame {
                frame: counter,
                geometry: Geometry {
                    width: frame.width,
                    height: frame.height,
                    pixel_format: frame.pixel_format,
                },
                pixels: frame.image().to_vec(),
            };
            c.previews.leave(c.id, latest);
        }
        let index = FrameIndex {
            frame: counter,
            block_id: frame.block_id,
            device_timestamp_ns: frame.device_timestamp,
            trigger_counter: u32::try_from(counter).ok(),
            slot,
        };
        in_flight += 1;
        if c.write_tx
            .send(WriteJob {
                camera_index: c.camera_index,
                camera: c.id,
                status,
                slot: counter,
                index,
                frame,
            })
            .is_err()
        {
            break;
        }
    }
    let _ = c.runner.stop();
    let st = c.runner.stats();
    if std::env::var_os("LIGHTSTAGE_DEBUG").is_some() {
        eprintln!("camera {}: {st:?}", c.id);
    }
    // Frames still with the writers come back before the runner goes.
    while in_flight > 0 {
        match c.returns.recv_timeout(Duration::from_secs(5)) {
            Ok(f) => {
                c.runner.requeue(f);
                in_flight -= 1;
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
        }
    }
}

/// Where takes live under a data directory.
pub fn takes_root(data_dir: &Path) -> PathBuf {
    data_dir.join("takes")
}
