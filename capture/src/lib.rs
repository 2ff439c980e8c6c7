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

pub mod camera_access;
mod camera_loop;
pub mod cameras;
pub mod dmx;
pub mod fps;
pub mod frame_clock;
pub mod frames;
pub mod health;
pub mod ingest;
pub mod journal;
mod leds;
mod lights;
pub mod live;
pub mod node_client;
pub mod node_part;
pub mod remote;
pub mod rig;
mod run;
pub mod view;
mod walker;

pub use run::run_take;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lightstage_patterns::{Plan, PlanError};
use lightstage_schemas::{PlanSummary, SessionConfig, TakeManifest, TakeState, TakeStatus};

use cameras::Geometry;
use lightstage_take::{TakeError, TakeWriter};

/// Why a take could not be planned, armed or run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CaptureError {
    #[error("{} (limit: {limit})", lightstage_schemas::name_once(field, message))]
    Invalid {
        field: String,
        limit: String,
        message: String,
    },
    /// A refused plan; `field` when the refusal names one (see
    /// `PlanError::field`).
    #[error("plan: {message}")]
    Plan {
        field: Option<String>,
        message: String,
    },
    #[error("{}", lightstage_schemas::name_once(device, message))]
    Device { device: String, message: String },
    #[error("disk: {0}")]
    Disk(String),
    #[error("{0}")]
    Conflict(String),
}

impl From<PlanError> for CaptureError {
    fn from(e: PlanError) -> Self {
        match e.limit() {
            Some(limit) => CaptureError::Invalid {
                field: e.field().unwrap_or("config").into(),
                limit,
                message: e.to_string(),
            },
            None => CaptureError::Plan {
                field: e.field().map(str::to_owned),
                message: e.to_string(),
            },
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

/// The longest the journal waits for late frames once a take has ended.
const GIVE_UP_AFTER_END: Duration = Duration::from_secs(30);

/// A take id from the wall clock: sortable, unique per second and rig.
pub fn new_take_id() -> String {
    let ns = lightstage_take::unix_now_ns();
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

/// Where a planned take's cameras are recorded, when not all on this host.
#[derive(Debug, Clone, Default)]
pub struct TakeLayout {
    /// The take id to use (a capture node's part takes the controller's).
    pub take_id: Option<String>,
    /// The cameras the manifest records, instead of the session's.
    pub cameras: Option<Vec<u32>>,
    /// The cameras whose frames this host writes (default: those under no
    /// node of `devices.nodes`).
    pub local: Option<Vec<u32>>,
    /// Soak runs: pixels are dropped once written, so the disk check is
    /// for the journals only.
    pub soak_discard_frames: bool,
}

/// Plan and validate a take, then write it in state `planned`. Nothing
/// reaches a device: limits are checked on the plan, disk space on the
/// data directory, and the cameras against the rig's calibration.
pub fn plan_take(
    dome: &lightstage_schemas::DomeCalibration,
    config: SessionConfig,
    takes_root: &Path,
) -> Result<PlannedTake, CaptureError> {
    plan_take_as(dome, config, takes_root, &TakeLayout::default())
}

/// [`plan_take`] with the take's id and camera placement given.
pub fn plan_take_as(
    dome: &lightstage_schemas::DomeCalibration,
    config: SessionConfig,
    takes_root: &Path,
    layout: &TakeLayout,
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
    let (cameras, local) = take_cameras(dome, &config, layout);
    let frames = plan.frame_count();
    let bytes_planned = planned_bytes(dome, &cameras, &local, frames)?;
    if !layout.soak_discard_frames {
        check_disk(takes_root, bytes_planned)?;
    }
    // The plan's own warnings (the acknowledged flash among them), once.
    let warnings = summary.warnings.clone();
    let now = lightstage_take::unix_now_ns();
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: layout.take_id.clone().unwrap_or_else(new_take_id),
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
        tombstone: None,
    };
    let writer = TakeWriter::create_for(takes_root, manifest, &local)?;
    if layout.soak_discard_frames {
        writer.discard_frames();
    }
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

/// Bytes one frame of `cam` occupies in a take's frame file.
pub fn camera_frame_bytes(cam: &lightstage_schemas::Camera) -> u64 {
    u64::from(cam.width) * u64::from(cam.height) * cam.pixel_format.bytes_per_pixel() as u64
}

/// Bytes a take of `frames` frames of `cameras` writes on this host: the
/// frames and index records of the `local` ones (the others are the
/// nodes'). `lightstage doctor` checks the same figure.
pub fn planned_bytes(
    dome: &lightstage_schemas::DomeCalibration,
    cameras: &[u32],
    local: &[u32],
    frames: u64,
) -> Result<u64, CaptureError> {
    let mut bytes_per_frame = 0u64;
    for id in cameras {
        let cam = dome.camera(*id).ok_or_else(|| CaptureError::Invalid {
            field: "cameras".into(),
            limit: "ids of the dome's cameras".into(),
            message: format!("camera {id} is not in the dome"),
        })?;
        if local.contains(id) {
            bytes_per_frame += camera_frame_bytes(cam) + lightstage_take::INDEX_RECORD_BYTES;
        }
    }
    Ok(bytes_per_frame.saturating_mul(frames))
}

/// The take's cameras, and those of them whose files this host writes.
fn take_cameras(
    dome: &lightstage_schemas::DomeCalibration,
    config: &SessionConfig,
    layout: &TakeLayout,
) -> (Vec<u32>, Vec<u32>) {
    let cameras: Vec<u32> = match (&layout.cameras, &config.cameras) {
        (Some(ids), _) | (None, Some(ids)) => ids.clone(),
        (None, None) => dome.cameras.iter().map(|c| c.id).collect(),
    };
    let local: Vec<u32> = match &layout.local {
        Some(ids) => ids.clone(),
        None => {
            let remote = remote::remote_cameras(dome);
            cameras
                .iter()
                .copied()
                .filter(|c| !remote.contains_key(c))
                .collect()
        }
    };
    (cameras, local)
}

/// The free bytes [`plan_take`] requires on the data disk for `config`
/// (its frames plus [`DISK_MARGIN_BYTES`]), as its disk refusal counts
/// them: what disk retention makes room for before a session is refused.
pub fn disk_needed_bytes(
    dome: &lightstage_schemas::DomeCalibration,
    config: &SessionConfig,
) -> Result<u64, CaptureError> {
    let plan = Plan::new(dome, config)?;
    let (cameras, local) = take_cameras(dome, config, &TakeLayout::default());
    let bytes = planned_bytes(dome, &cameras, &local, plan.frame_count())?;
    Ok(bytes.saturating_add(DISK_MARGIN_BYTES))
}

/// Room on the data disk for `bytes_planned` plus the margin.
fn check_disk(takes_root: &Path, bytes_planned: u64) -> Result<(), CaptureError> {
    std::fs::create_dir_all(takes_root)
        .map_err(|e| CaptureError::Disk(format!("{}: {e}", takes_root.display())))?;
    let free = lightstage_take::free_bytes(takes_root)
        .map_err(|e| CaptureError::Disk(format!("statvfs {}: {e}", takes_root.display())))?;
    let needed = bytes_planned.saturating_add(DISK_MARGIN_BYTES);
    if free < needed {
        return Err(CaptureError::Disk(format!(
            "the take needs {needed} bytes ({bytes_planned} of frames plus a {DISK_MARGIN_BYTES}-byte margin) but {} has {free} free",
            takes_root.display()
        )));
    }
    Ok(())
}

/// Segment marks waiting for the control thread, and whether it still
/// takes them.
#[derive(Debug, Default)]
struct Marks {
    queued: Vec<(String, lightstage_schemas::SegmentEdge)>,
    closed: bool,
}

/// Requests from outside the control thread.
#[derive(Debug, Default)]
pub struct RunControl {
    stop: AtomicBool,
    abort: AtomicBool,
    abort_reason: Mutex<Option<String>>,
    marks: Mutex<Marks>,
    status: Mutex<Option<TakeStatus>>,
    pub(crate) previews: Arc<Previews>,
    /// What the console sees: per-camera counters and the current step.
    pub(crate) live: Arc<live::Live>,
}

/// Camera frames copied for previews, only when one is asked for.
#[derive(Debug, Default)]
pub(crate) struct Previews {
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
    /// Queues a segment mark for the control thread; false once the take
    /// has journaled its last mark (a mark accepted is never dropped).
    pub fn mark(&self, name: String, edge: lightstage_schemas::SegmentEdge) -> bool {
        let mut marks = self.marks.lock().unwrap_or_else(|p| p.into_inner());
        if marks.closed {
            return false;
        }
        marks.queued.push((name, edge));
        true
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

    /// The run's live view (per-camera counters, the step just triggered).
    pub fn live(&self) -> &live::Live {
        &self.live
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

#[derive(Debug)]
pub(crate) enum Fault {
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
    pub(crate) fn device(&self) -> String {
        match self {
            Fault::Led(_) => "led".into(),
            Fault::Sync(_) => "sync".into(),
            Fault::Camera { camera, .. } => format!("camera {camera}"),
            Fault::Disk(_) => "disk".into(),
            Fault::Host(_) => "host".into(),
        }
    }
    pub(crate) fn code(&self) -> &'static str {
        match self {
            Fault::Led(_) => "led_bus",
            Fault::Sync(_) => "sync_generator",
            Fault::Camera { .. } => "camera",
            Fault::Disk(_) => "disk",
            Fault::Host(_) => "host",
        }
    }
    pub(crate) fn message(&self) -> &str {
        match self {
            Fault::Led(m) | Fault::Sync(m) | Fault::Disk(m) | Fault::Host(m) => m,
            Fault::Camera { message, .. } => message,
        }
    }
}

/// Where takes live under a data directory.
pub fn takes_root(data_dir: &Path) -> PathBuf {
    data_dir.join("takes")
}
