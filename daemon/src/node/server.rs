//! The node's HTTP API: arm, heartbeat (health and progress), stop,
//! finalize, and its camera files. Same conventions as the daemon's API
//! (`ApiError` bodies, 64 KiB JSON bodies parsed naming the field), except
//! that every route, reads included, needs the token: camera files are
//! never readable without it.

use std::path::{Path as FsPath, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use axum::Router;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::StatusCode;
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use lightstage_schemas::nodes::MAX_PROBE_CAMERAS;
use lightstage_schemas::{
    DeviceHealth, HealthCheck, NodeArmRequest, NodeArmed, NodeCameraProgress, NodeHeartbeat,
    NodeInfo, NodeProbeReply, NodeProbeRequest, NodeProgress, NodeStop, TakeManifest, TakeStatus,
};

use lightstage_api::error::{Failure, parse_json};
use lightstage_api::service::ServiceError;
use lightstage_api::token::Token;
use lightstage_api::{check_bearer, check_take_id};
use lightstage_capture::camera_access::{
    CameraGate, GateHold, probe_cameras as probe_cameras_with, probe_opened,
};
use lightstage_capture::health::{PROBE_THREADS, PROBE_WAIT};
use lightstage_capture::node_part::{AfterPart, PartControl, spawn_part};
use lightstage_capture::rig::open_camera_by_uri;
use lightstage_capture::{RunOptions, takes_root};
use lightstage_store::offload::{OffloadJob, Offloader};

/// Bodies larger than this are refused (an arm request carries the
/// calibration: 140 cameras and 460 lights are about 150 KB of JSON).
pub const NODE_BODY_LIMIT_BYTES: usize = 4 << 20;
/// The longest `finalize` waits for a part to journal its last frames
/// (the journal's own give-up after the end is 30 s).
pub const FINALIZE_TIMEOUT: Duration = Duration::from_secs(40);
/// The longest `POST /api/v1/takes` waits for the cameras to arm.
pub const ARM_TIMEOUT: Duration = Duration::from_secs(60);

/// The node's one part at a time.
struct Active {
    take_id: String,
    control: Arc<PartControl>,
    thread: Option<JoinHandle<Option<TakeStatus>>>,
    /// The part's final status, sent when its thread ends.
    done: Option<mpsc::Receiver<Option<TakeStatus>>>,
    last: Option<TakeStatus>,
    cameras: Vec<u32>,
}

/// What every handler shares.
#[derive(Clone)]
pub struct NodeState {
    token: Arc<Token>,
    takes_root: PathBuf,
    active: Arc<Mutex<Option<Active>>>,
    options: RunOptions,
    /// Pushes each finished part to object storage (`--offload`).
    offload: Option<Arc<Offloader>>,
    /// Keeps camera probes off the cameras a part holds.
    gate: Arc<CameraGate>,
}

impl std::fmt::Debug for NodeState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NodeState")
            .field("takes_root", &self.takes_root)
            .finish_non_exhaustive()
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl NodeState {
    /// A node storing its parts under `<data_dir>/takes`. Parts left
    /// unfinished by a previous run are marked `interrupted` first.
    pub fn open(
        data_dir: &FsPath,
        token: Token,
    ) -> Result<(Self, Vec<String>), lightstage_take::TakeError> {
        let root = takes_root(data_dir);
        std::fs::create_dir_all(&root).map_err(|e| lightstage_take::TakeError::Io {
            path: root.clone(),
            source: e,
        })?;
        let interrupted = lightstage_take::mark_interrupted(&root)?;
        let options = RunOptions {
            preview_interval: None,
            ..RunOptions::default()
        };
        let state = Self {
            token: Arc::new(token),
            takes_root: root,
            active: Arc::new(Mutex::new(None)),
            options,
            offload: None,
            gate: Arc::new(CameraGate::default()),
        };
        Ok((state, interrupted))
    }

    /// One line for systemd's `STATUS=`: the part running, if any. It
    /// takes the lock every handler takes, so a watchdog ping sent after
    /// it proves the node's state is not wedged.
    pub fn status_line(&self) -> String {
        match lock(&self.active).as_ref() {
            Some(a) if a.thread.is_some() => {
                format!("capturing part {} ({} cameras)", a.take_id, a.cameras.len())
            }
            _ => "idle".into(),
        }
    }

    /// Every part that ends is queued on `offload` (its own thread), so a
    /// part's upload runs while the next part captures.
    pub fn with_offload(mut self, offload: Arc<Offloader>) -> Self {
        self.offload = Some(offload);
        self
    }

    /// What runs when a part ends; `hold` (the part's cameras) is released
    /// then, or when the part ends without a status (the closure is dropped).
    fn after_part(&self, hold: GateHold) -> AfterPart {
        let offload = self.offload.clone();
        let root = self.takes_root.clone();
        Box::new(move |status: &TakeStatus, part: Option<String>| {
            drop(hold);
            let Some(offload) = offload else { return };
            let job = OffloadJob {
                take_id: status.take_id.clone(),
                dir: root.join(&status.take_id),
                part,
            };
            if let Err(e) = offload.enqueue(job) {
                eprintln!("lightstage node: {e}");
            }
        })
    }
}

/// Every route of the node, all behind the token.
pub fn router(state: NodeState) -> Router {
    let files = lightstage_api::node_files::files_router(state.takes_root.clone());
    Router::new()
        .route("/api/v1/node", get(node_info))
        .route("/api/v1/node/cameras/probe", post(probe_cameras))
        .route("/api/v1/takes", post(arm))
        .route("/api/v1/takes/{take_id}", get(progress))
        .route("/api/v1/takes/{take_id}/heartbeat", post(heartbeat))
        .route("/api/v1/takes/{take_id}/stop", post(stop))
        .route("/api/v1/takes/{take_id}/finalize", post(finalize))
        .with_state(state.clone())
        .merge(files)
        .fallback(no_route)
        .layer(DefaultBodyLimit::max(NODE_BODY_LIMIT_BYTES))
        .layer(middleware::from_fn_with_state(state, require_token))
}

async fn require_token(State(state): State<NodeState>, request: Request, next: Next) -> Response {
    match check_bearer(&state.token, request.headers()) {
        Err(failure) => failure.into_response(),
        Ok(()) => next.run(request).await,
    }
}

async fn no_route() -> Failure {
    Failure::new(
        StatusCode::NOT_FOUND,
        "not_found",
        "no such route on a capture node",
    )
}

fn json<T: serde::Serialize>(status: StatusCode, value: &T) -> Response {
    (status, axum::Json(value)).into_response()
}

/// Runs blocking work off the async threads.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, Failure> + Send + 'static,
) -> Result<T, Failure> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| Failure::internal(format!("the node's call failed: {e}")))?
}

async fn node_info(State(state): State<NodeState>) -> Response {
    let active = lock(&state.active)
        .as_ref()
        .filter(|a| a.thread.is_some())
        .map(|a| a.take_id.clone());
    let write_bytes_per_s = lock(&state.active)
        .as_ref()
        .filter(|a| a.thread.is_some())
        .and_then(|a| a.control.run.status())
        .map(|s| s.write_bytes_per_s);
    let disk = lightstage_take::disk_space(&state.takes_root).ok();
    json(
        StatusCode::OK,
        &NodeInfo {
            software_version: format!("lightstage {}", env!("CARGO_PKG_VERSION")),
            active_take: active,
            takes: state.takes_root.display().to_string(),
            node_unix_ns: lightstage_take::unix_now_ns(),
            offload: state.offload.as_ref().map(|o| o.status()),
            free_bytes: disk.map(|d| d.0),
            total_bytes: disk.map(|d| d.1),
            write_bytes_per_s,
        },
    )
}

async fn arm(State(state): State<NodeState>, body: Bytes) -> Result<Response, Failure> {
    let request: NodeArmRequest = parse_json(&body, "node arm request")?;
    check_take_id(&request.take_id)?;
    if request.cameras.is_empty() {
        return Err(Failure::unprocessable(
            "cameras",
            Some("at least one camera".into()),
            "a part without cameras has nothing to ingest",
        ));
    }
    request.calibration.validate().map_err(|e| {
        Failure::unprocessable(
            &format!("calibration.{}", e.field),
            Some(e.expected.clone()),
            e.to_string(),
        )
    })?;
    request.config.validate().map_err(|e| {
        Failure::unprocessable(
            &format!("config.{}", e.field),
            Some(e.expected.clone()),
            e.to_string(),
        )
    })?;
    let armed = blocking(move || start_part(&state, request)).await?;
    Ok(json(StatusCode::CREATED, &armed))
}

/// `POST /api/v1/node/cameras/probe`: each named camera's Width, Height
/// and PixelFormat, compared with the entry given; a camera the running
/// part holds is answered from the part's counters, not opened.
async fn probe_cameras(State(state): State<NodeState>, body: Bytes) -> Result<Response, Failure> {
    let request: NodeProbeRequest = parse_json(&body, "camera probe request")?;
    if request.cameras.len() > MAX_PROBE_CAMERAS {
        return Err(Failure::unprocessable(
            "cameras",
            Some(format!("at most {MAX_PROBE_CAMERAS}")),
            format!("{} cameras named", request.cameras.len()),
        ));
    }
    let reply = blocking(move || {
        let tallies = part_tallies(&state);
        let probe = |cam: &lightstage_schemas::Camera| {
            probe_opened(cam, &cam.uri, open_camera_by_uri(cam, 1))
        };
        let held = |cam: &lightstage_schemas::Camera| busy_camera(cam, tallies.get(&cam.id));
        let cameras =
            probe_cameras_with(&request.cameras, PROBE_THREADS, &state.gate, &probe, &held);
        Ok(NodeProbeReply { cameras })
    })
    .await?;
    Ok(json(StatusCode::OK, &reply))
}

/// The running part's per-camera counters (empty when none runs).
fn part_tallies(
    state: &NodeState,
) -> std::collections::BTreeMap<u32, lightstage_capture::journal::Tally> {
    lock(&state.active)
        .as_ref()
        .filter(|a| a.thread.as_ref().is_some_and(|t| !t.is_finished()))
        .map(|a| a.control.tallies())
        .unwrap_or_default()
}

/// A camera the part holds, as its counters show it.
fn busy_camera(
    cam: &lightstage_schemas::Camera,
    tally: Option<&lightstage_capture::journal::Tally>,
) -> DeviceHealth {
    let t = tally.copied().unwrap_or_default();
    DeviceHealth::known(
        "camera",
        cam.id,
        &cam.uri,
        HealthCheck::Busy,
        true,
        format!(
            "capturing a part: {} frames captured, {} missing, {} mismatched",
            t.ok, t.missing, t.mismatched
        ),
    )
}

fn start_part(state: &NodeState, request: NodeArmRequest) -> Result<NodeArmed, Failure> {
    if let Some(running) = running_part(state) {
        return Err(running);
    }
    // Held before the part opens them; waited for without any lock held.
    let hold = CameraGate::hold(&state.gate, &request.cameras, PROBE_WAIT);
    let control = Arc::new(PartControl::default());
    let (tx, rx) = mpsc::channel();
    let (done_tx, done) = mpsc::channel();
    let take_id = request.take_id.clone();
    let cameras = request.cameras.clone();
    {
        let mut active = lock(&state.active);
        // Checked again under the lock: another arm may have come meanwhile.
        if let Some(a) = active.as_ref()
            && a.thread.as_ref().is_some_and(|t| !t.is_finished())
        {
            return Err(conflict(&a.take_id));
        }
        let thread = spawn_part(
            request,
            state.takes_root.clone(),
            Arc::clone(&control),
            state.options.clone(),
            tx,
            done_tx,
            state.after_part(hold),
        )
        .map_err(|e| {
            Failure::from(ServiceError::Device {
                device: "host".into(),
                message: format!("cannot start the part's thread: {e}"),
            })
        })?;
        *active = Some(Active {
            take_id,
            control,
            thread: Some(thread),
            done: Some(done),
            last: None,
            cameras,
        });
    }
    // The arm's wait holds no lock: the node answers everything else
    // meanwhile, and a second arm is refused as running.
    match rx.recv_timeout(ARM_TIMEOUT) {
        Ok(Ok(armed)) => Ok(armed),
        Ok(Err(e)) => Err(Failure::from(crate::service::service_error(e))),
        Err(_) => Err(Failure::from(ServiceError::Device {
            device: "cameras".into(),
            message: format!("not armed within {} s", ARM_TIMEOUT.as_secs()),
        })),
    }
}

fn conflict(take_id: &str) -> Failure {
    Failure::from(ServiceError::Conflict(format!(
        "take {take_id} is still running on this node"
    )))
}

/// A refusal when a part is running.
fn running_part(state: &NodeState) -> Option<Failure> {
    let active = lock(&state.active);
    active
        .as_ref()
        .filter(|a| a.thread.as_ref().is_some_and(|t| !t.is_finished()))
        .map(|a| conflict(&a.take_id))
}

/// The part's progress as the node sees it now.
fn node_progress(a: &Active) -> Option<NodeProgress> {
    let status = a.last.clone().or_else(|| a.control.run.status())?;
    let last = a.control.last_frames();
    let tallies = a.control.tallies();
    Some(progress_of(
        &status,
        &a.cameras,
        (&last, &tallies),
        a.control.frames_journaled(),
    ))
}

fn progress_of(
    status: &TakeStatus,
    cameras: &[u32],
    (last, tallies): (
        &std::collections::BTreeMap<u32, u64>,
        &std::collections::BTreeMap<u32, lightstage_capture::journal::Tally>,
    ),
    frames_journaled: u64,
) -> NodeProgress {
    NodeProgress {
        take_id: status.take_id.clone(),
        state: status.state,
        reason: status.reason.clone(),
        frames_planned: status.frames_planned,
        frames_journaled,
        frames_captured: status.frames_captured,
        frames_missing: status.frames_missing,
        frames_mismatched: status.frames_mismatched,
        bytes_written: status.bytes_written,
        cameras: cameras
            .iter()
            .map(|c| {
                let tally = tallies.get(c).copied().unwrap_or_default();
                NodeCameraProgress {
                    camera: *c,
                    last_frame: last.get(c).copied(),
                    frames_captured: tally.ok,
                    frames_missing: tally.missing,
                    frames_mismatched: tally.mismatched,
                }
            })
            .collect(),
        node_unix_ns: lightstage_take::unix_now_ns(),
        outcome: None,
    }
}

/// A part the node is not running now, from its manifest on disk.
fn progress_from_disk(state: &NodeState, take_id: &str) -> Result<NodeProgress, Failure> {
    let path = state.takes_root.join(take_id).join("take.json");
    let m: TakeManifest = lightstage_schemas::read_json_file(&path).map_err(|_| {
        Failure::from(ServiceError::NotFound {
            what: "take",
            id: take_id.into(),
        })
    })?;
    let o = m.outcome.clone();
    Ok(NodeProgress {
        take_id: m.take_id.clone(),
        state: m.state,
        reason: m.reason.clone(),
        frames_planned: m.frames_planned,
        frames_journaled: m.frames_journaled,
        frames_captured: o.as_ref().map_or(0, |o| o.frames_captured),
        frames_missing: o.as_ref().map_or(0, |o| o.frames_missing),
        frames_mismatched: o.as_ref().map_or(0, |o| o.frames_mismatched),
        bytes_written: o.as_ref().map_or(0, |o| o.bytes_written),
        cameras: m
            .cameras
            .iter()
            .map(|c| NodeCameraProgress {
                camera: *c,
                last_frame: None,
                frames_captured: 0,
                frames_missing: 0,
                frames_mismatched: 0,
            })
            .collect(),
        node_unix_ns: lightstage_take::unix_now_ns(),
        outcome: o,
    })
}

/// Runs `f` on the active part `take_id`, or answers from disk.
fn with_part(
    state: &NodeState,
    take_id: &str,
    f: impl FnOnce(&mut Active),
) -> Result<NodeProgress, Failure> {
    check_take_id(take_id)?;
    let mut active = lock(&state.active);
    match active
        .as_mut()
        .filter(|a| a.take_id == take_id && a.last.is_none())
    {
        Some(a) => {
            f(a);
            node_progress(a).ok_or_else(|| Failure::internal("the part has not reported yet"))
        }
        None => {
            drop(active);
            progress_from_disk(state, take_id)
        }
    }
}

async fn progress(
    State(state): State<NodeState>,
    Path(take_id): Path<String>,
) -> Result<Response, Failure> {
    let p = with_part(&state, &take_id, |_| {})?;
    Ok(json(StatusCode::OK, &p))
}

async fn heartbeat(
    State(state): State<NodeState>,
    Path(take_id): Path<String>,
    body: Bytes,
) -> Result<Response, Failure> {
    let beat: NodeHeartbeat = parse_json(&body, "heartbeat")?;
    let p = with_part(&state, &take_id, |a| {
        a.control
            .heartbeat(beat.frames_triggered, &beat.trigger_times)
    })?;
    Ok(json(StatusCode::OK, &p))
}

async fn stop(
    State(state): State<NodeState>,
    Path(take_id): Path<String>,
    body: Bytes,
) -> Result<Response, Failure> {
    let s: NodeStop = parse_json(&body, "stop")?;
    let p = with_part(&state, &take_id, |a| {
        a.control
            .end(s.frames_triggered, s.aborted, &s.trigger_times)
    })?;
    Ok(json(StatusCode::OK, &p))
}

/// Ends the part (as `stop`) and waits until it is finalized on disk.
async fn finalize(
    State(state): State<NodeState>,
    Path(take_id): Path<String>,
    body: Bytes,
) -> Result<Response, Failure> {
    let s: NodeStop = parse_json(&body, "finalize")?;
    check_take_id(&take_id)?;
    let p = blocking(move || {
        let done = {
            let mut active = lock(&state.active);
            match active.as_mut().filter(|a| a.take_id == take_id) {
                Some(a) => {
                    a.control
                        .end(s.frames_triggered, s.aborted, &s.trigger_times);
                    a.done.take()
                }
                None => None,
            }
        };
        if let Some(done) = done {
            let last = done.recv_timeout(FINALIZE_TIMEOUT).ok().flatten();
            if let Some(a) = lock(&state.active).as_mut() {
                a.last = last;
            }
        }
        let mut p = progress_from_disk(&state, &take_id)?;
        // The manifest holds no per-camera counters: the part's last share
        // (taken once its journal was complete) does.
        let live = lock(&state.active)
            .as_ref()
            .filter(|a| a.take_id == take_id)
            .and_then(node_progress);
        if let Some(live) = live {
            p.cameras = live.cameras;
        }
        Ok(p)
    })
    .await?;
    Ok(json(StatusCode::OK, &p))
}
