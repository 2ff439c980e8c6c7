//! For the API's own contract tests: a small in-test [`CaptureService`]
//! that plans with the real planner but captures nothing, the API served
//! on a real 127.0.0.1 socket, and a minimal HTTP/1.1 client. The daemon's
//! tests use the same file (`daemon/tests/api_support`) for the client and
//! for the service its own commands serve.
//!
//! The pipeline's own behaviour is tested against the simulator elsewhere;
//! this service only has to keep the rules the API relies on (one capture
//! at a time, states, events).

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::{Arc, Mutex, Weak};
use std::time::Duration;

use lightstage_api::auth::{Auth, AuthLimits, TokenSet};
use lightstage_api::service::{CaptureService, PreviewFrame, ServiceError};
use lightstage_api::{ApiConfig, Token};
use lightstage_schemas::{
    CameraCondition, CameraCounters, DeviceHealth, DomeCalibration, DomeHealth, DomeLayout,
    DomeStep, MetricsSnapshot, PixelFormat, ProgressEvent, SegmentMark, SessionConfig,
    SessionCreated, SimDomeSpec, StorageStatus, TakeCameras, TakeState, TakeStatus,
};
use tokio::sync::broadcast;

/// The single token: an admin token named `default`.
pub const TOKEN: &str = "test-token-0123456789abcdef";
/// Named tokens of the tests' tokens file.
pub const VIEWER: (&str, &str) = ("watcher", "viewer-token-0123456789abcdef");
pub const OPERATOR: (&str, &str) = ("alice", "operator-token-0123456789abcdef");
pub const ADMIN: (&str, &str) = ("root", "admin-token-0123456789abcdef");
/// Cameras at or past this id answer 404; this one answers 503.
pub const CAMERAS: u32 = 4;
pub const SILENT_CAMERA: u32 = 3;
pub const PREVIEW_RGB: [f32; 3] = [180.0, 90.0, 30.0];

/// How the fake capture advances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// Only when the test calls [`FakeService::advance`].
    Manual,
    /// By itself, one frame per interval, like a real-time dome.
    RealTime { frame_interval: Duration },
}

#[derive(Debug)]
struct Inner {
    takes: Vec<TakeStatus>,
    active: Option<String>,
    marks: Vec<(String, SegmentMark)>,
    /// Every take ends `failed` instead of `complete`.
    fail_takes: bool,
}

pub struct FakeService {
    /// For the real-time frame thread, which outlives the `&self` call.
    me: Weak<FakeService>,
    dome: DomeCalibration,
    pace: Pace,
    inner: Mutex<Inner>,
    events: broadcast::Sender<ProgressEvent>,
}

impl std::fmt::Debug for FakeService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FakeService")
            .field("pace", &self.pace)
            .finish()
    }
}

impl FakeService {
    pub fn new(pace: Pace) -> Arc<Self> {
        Arc::new_cyclic(|me| Self {
            me: me.clone(),
            dome: DomeCalibration::simulated(&SimDomeSpec::default()),
            pace,
            inner: Mutex::new(Inner {
                takes: Vec::new(),
                active: None,
                marks: Vec::new(),
                fail_takes: false,
            }),
            events: broadcast::channel(256).0,
        })
    }

    pub fn fail_takes(&self) {
        self.inner.lock().unwrap().fail_takes = true;
    }

    pub fn marks(&self) -> Vec<(String, SegmentMark)> {
        self.inner.lock().unwrap().marks.clone()
    }

    pub fn take_count(&self) -> usize {
        self.inner.lock().unwrap().takes.len()
    }

    fn with_take<T>(
        &self,
        take_id: &str,
        f: impl FnOnce(&mut Inner, usize) -> Result<T, ServiceError>,
    ) -> Result<T, ServiceError> {
        let mut inner = self.inner.lock().unwrap();
        let index = inner
            .takes
            .iter()
            .position(|t| t.take_id == take_id)
            .ok_or_else(|| ServiceError::NotFound {
                what: "take",
                id: take_id.into(),
            })?;
        f(&mut inner, index)
    }

    fn set_state(&self, inner: &mut Inner, index: usize, state: TakeState, reason: Option<&str>) {
        let take = &mut inner.takes[index];
        take.state = state;
        take.reason = reason.map(str::to_owned);
        if state.is_final() && inner.active.as_deref() == Some(take.take_id.as_str()) {
            inner.active = None;
        }
        let _ = self.events.send(ProgressEvent::State {
            take_id: inner.takes[index].take_id.clone(),
            state,
            reason: reason.map(str::to_owned),
        });
    }

    /// Triggers `frames` more frames of the active take, finishing it when
    /// all are done. Returns false when there is no active take.
    pub fn advance(&self, frames: u64) -> bool {
        let mut inner = self.inner.lock().unwrap();
        let Some(active) = inner.active.clone() else {
            return false;
        };
        let Some(index) = inner.takes.iter().position(|t| t.take_id == active) else {
            return false;
        };
        let take = &mut inner.takes[index];
        let n = frames.min(take.frames_planned - take.frames_triggered);
        take.frames_triggered += n;
        take.frames_captured += n * take.cameras.len() as u64;
        take.bytes_written += n * take.cameras.len() as u64 * 64 * 48;
        take.fps_achieved = 90.0;
        let done = take.frames_triggered == take.frames_planned;
        let _ = self.events.send(ProgressEvent::Progress(take.clone()));
        if done {
            if inner.fail_takes {
                self.set_state(
                    &mut inner,
                    index,
                    TakeState::Failed,
                    Some("led_bus 2: silent"),
                );
            } else {
                self.set_state(&mut inner, index, TakeState::Complete, None);
            }
        }
        true
    }
}

impl CaptureService for FakeService {
    fn health(&self) -> DomeHealth {
        let inner = self.inner.lock().unwrap();
        DomeHealth {
            dome: "fake".into(),
            lights: self.dome.lights.len() as u32,
            cameras: CAMERAS,
            devices: vec![DeviceHealth::probed(
                "sync",
                0,
                "sim://dome/sync",
                Ok("ok".into()),
                1,
            )],
            active_take: inner.active.clone(),
            software_version: "test".into(),
        }
    }

    fn create_session(&self, config: SessionConfig) -> Result<SessionCreated, ServiceError> {
        if let Some((i, id)) = config
            .cameras
            .iter()
            .flatten()
            .enumerate()
            .find(|(_, id)| **id >= CAMERAS)
        {
            return Err(ServiceError::Invalid {
                field: format!("cameras[{i}]"),
                limit: Some(format!("a camera id of the dome, 0..{CAMERAS}")),
                message: format!("no camera {id}"),
            });
        }
        // Plan errors reach the API with the field and limit the planner
        // names, as the pipeline's do.
        let plan = lightstage_patterns::Plan::new(&self.dome, &config).map_err(|e| {
            ServiceError::Invalid {
                field: e.field().unwrap_or("config").to_owned(),
                limit: e.limit(),
                message: e.to_string(),
            }
        })?;
        let summary = plan.summarize().map_err(|e| ServiceError::Invalid {
            field: "(session)".into(),
            limit: None,
            message: e.to_string(),
        })?;
        let cameras = config
            .cameras
            .clone()
            .unwrap_or_else(|| (0..CAMERAS).collect());
        let mut inner = self.inner.lock().unwrap();
        let take_id = format!("take-{:04}", inner.takes.len() + 1);
        let frames = config.frame_count();
        inner.takes.push(TakeStatus {
            take_id: take_id.clone(),
            take: format!("/tmp/fake/takes/{take_id}"),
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
            fps_reason: None,
            trigger: None,
            bus_bytes_per_step: 0.0,
            late_frames: 0,
            bytes_written: 0,
            ingest_cpu_ns: None,
            nodes: Vec::new(),
            write_bytes_per_s: 0.0,
            location: None,
        });
        Ok(SessionCreated {
            take_id,
            frames_planned: frames,
            bytes_planned: frames * cameras.len() as u64 * 64 * 48,
            cameras,
            peak_power_w: summary.peak_power_w,
            mean_power_w: summary.mean_power_w,
            plan: summary,
            warnings: Vec::new(),
        })
    }

    fn start(&self, take_id: &str) -> Result<TakeStatus, ServiceError> {
        let status = self.with_take(take_id, |inner, index| {
            if let Some(active) = &inner.active {
                return Err(ServiceError::Conflict(format!(
                    "take {active} is capturing; one capture runs at a time"
                )));
            }
            if inner.takes[index].state != TakeState::Planned {
                return Err(ServiceError::Conflict(format!(
                    "take {take_id} is {:?}; only a planned take starts",
                    inner.takes[index].state
                )));
            }
            inner.active = Some(take_id.to_owned());
            self.set_state(inner, index, TakeState::Armed, None);
            // A real-time take answers `armed`, as the pipeline does, and
            // starts capturing at its first frame.
            if self.pace == Pace::Manual {
                self.set_state(inner, index, TakeState::Capturing, None);
            }
            Ok(inner.takes[index].clone())
        })?;
        if let Pace::RealTime { frame_interval } = self.pace {
            // The fake's frame clock (pacing, not synchronisation).
            let me = self.me.clone();
            let take_id = take_id.to_owned();
            std::thread::spawn(move || {
                std::thread::sleep(frame_interval);
                if let Some(service) = me.upgrade() {
                    let _ = service.with_take(&take_id, |inner, index| {
                        if inner.takes[index].state == TakeState::Armed {
                            service.set_state(inner, index, TakeState::Capturing, None);
                        }
                        Ok(())
                    });
                }
                loop {
                    std::thread::sleep(frame_interval);
                    match me.upgrade() {
                        Some(service) if service.advance(1) => {}
                        _ => break,
                    }
                }
            });
        }
        Ok(status)
    }

    fn stop(&self, take_id: &str) -> Result<TakeStatus, ServiceError> {
        self.end(take_id, "stopped")
    }

    fn abort(&self, take_id: &str) -> Result<TakeStatus, ServiceError> {
        self.end(take_id, "aborted")
    }

    fn mark_segment(&self, take_id: &str, mark: SegmentMark) -> Result<(), ServiceError> {
        self.with_take(take_id, |inner, index| {
            if inner.takes[index].state != TakeState::Capturing {
                return Err(ServiceError::Conflict(format!(
                    "take {take_id} is not capturing; segment marks need a running take"
                )));
            }
            let _ = self.events.send(ProgressEvent::Segment {
                take_id: take_id.into(),
                name: mark.name.clone(),
                edge: mark.edge,
                frame: Some(inner.takes[index].frames_triggered),
            });
            inner.marks.push((take_id.to_owned(), mark));
            Ok(())
        })
    }

    fn status(&self, take_id: &str) -> Result<TakeStatus, ServiceError> {
        self.with_take(take_id, |inner, index| Ok(inner.takes[index].clone()))
    }

    fn takes(&self) -> Vec<TakeStatus> {
        self.inner
            .lock()
            .unwrap()
            .takes
            .iter()
            .rev()
            .cloned()
            .collect()
    }

    fn subscribe(&self) -> broadcast::Receiver<ProgressEvent> {
        self.events.subscribe()
    }

    fn preview(&self, camera: u32) -> Result<PreviewFrame, ServiceError> {
        if camera >= CAMERAS {
            return Err(ServiceError::NotFound {
                what: "camera",
                id: camera.to_string(),
            });
        }
        if camera == SILENT_CAMERA {
            return Err(ServiceError::Device {
                device: format!("camera {camera}"),
                message: "no frame within 500 ms".into(),
            });
        }
        let (w, h) = (64, 48);
        let rgb = vec![PREVIEW_RGB; w * h];
        let raw = lightstage_dataset::demosaic::mosaic(&rgb, w, h, PixelFormat::BayerRG8)
            .map_err(|e| ServiceError::Internal(e.to_string()))?;
        Ok(PreviewFrame {
            camera,
            frame: 0,
            width: w as u32,
            height: h as u32,
            pixel_format: "BayerRG8".into(),
            pixels: raw.iter().map(|&v| v as u8).collect(),
        })
    }

    fn metrics(&self) -> MetricsSnapshot {
        let inner = self.inner.lock().unwrap();
        let captured: u64 = inner.takes.iter().map(|t| t.frames_captured).sum();
        MetricsSnapshot {
            counters: BTreeMap::from([
                ("frames_captured_total".into(), captured),
                ("takes_total".into(), inner.takes.len() as u64),
            ]),
            gauges: BTreeMap::from([
                (
                    "capturing".into(),
                    f64::from(u8::from(inner.active.is_some())),
                ),
                ("fps_achieved".into(), 89.75),
            ]),
            labeled_gauges: Vec::new(),
        }
    }

    fn layout(&self) -> DomeLayout {
        lightstage_capture::view::layout("fake", &self.dome)
    }

    fn dome_step(&self) -> DomeStep {
        lightstage_capture::view::idle_step()
    }

    fn take_cameras(&self, take_id: &str) -> Result<TakeCameras, ServiceError> {
        self.with_take(take_id, |inner, index| {
            let t = &inner.takes[index];
            let cameras = t
                .cameras
                .iter()
                .map(|c| CameraCounters {
                    camera: *c,
                    node: None,
                    frames_captured: t.frames_triggered,
                    frames_missing: 0,
                    frames_mismatched: 0,
                    last_frame: t.frames_triggered.checked_sub(1),
                    last_frame_age_ms: None,
                    condition: CameraCondition::Ok,
                })
                .collect();
            Ok(TakeCameras {
                take_id: t.take_id.clone(),
                state: t.state,
                frames_triggered: t.frames_triggered,
                cameras,
            })
        })
    }

    fn storage(&self) -> Result<StorageStatus, ServiceError> {
        Ok(StorageStatus {
            data_dir: "/tmp/fake/takes".into(),
            free_bytes: 1 << 40,
            total_bytes: 2 << 40,
            write_bytes_per_s: 0.0,
            take_id: self.inner.lock().unwrap().active.clone(),
            nodes: Vec::new(),
        })
    }
}

impl FakeService {
    /// Stop or abort, as the daemon does: a running take ends "<verb> on
    /// request", a planned one "<verb> before it started", an ended one is
    /// a conflict.
    fn end(&self, take_id: &str, verb: &str) -> Result<TakeStatus, ServiceError> {
        self.with_take(take_id, |inner, index| {
            let reason = match inner.takes[index].state {
                TakeState::Armed | TakeState::Capturing => format!("{verb} on request"),
                TakeState::Planned => format!("{verb} before it started"),
                state => {
                    return Err(ServiceError::Conflict(format!(
                        "take {take_id} is already {state:?}"
                    )));
                }
            };
            self.set_state(inner, index, TakeState::Aborted, Some(&reason));
            Ok(inner.takes[index].clone())
        })
    }
}

/// The API over a service, on 127.0.0.1:<free port>, until dropped.
pub struct Server {
    pub addr: SocketAddr,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    pub fn start(service: Arc<FakeService>) -> Self {
        Self::start_with(service, |_| {})
    }

    pub fn start_with(service: Arc<FakeService>, configure: impl FnOnce(&mut ApiConfig)) -> Self {
        let mut config = ApiConfig::with_auth(Arc::new(test_auth(AuthLimits::default())));
        configure(&mut config);
        let router = lightstage_api::router(service, config);
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        let (shutdown_tx, shutdown_rx) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async move {
                let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
                addr_tx.send(listener.local_addr().unwrap()).unwrap();
                lightstage_api::serve(listener, router, async {
                    let _ = shutdown_rx.await;
                })
                .await
                .unwrap();
            });
        });
        let addr = addr_rx.recv().unwrap();
        Self {
            addr,
            shutdown: Some(shutdown_tx),
            thread: Some(thread),
        }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// A GET with the single (admin) token.
    pub fn get(&self, path: &str) -> Response {
        self.get_as(path, TOKEN)
    }

    /// A GET with bearer `token`.
    pub fn get_as(&self, path: &str, token: &str) -> Response {
        let auth = format!("Bearer {token}");
        request(self.addr, "GET", path, &[("Authorization", &auth)], None)
    }

    /// A GET with no credential at all.
    pub fn get_anon(&self, path: &str) -> Response {
        request(self.addr, "GET", path, &[], None)
    }

    /// A POST with the right token.
    pub fn post(&self, path: &str, body: &str) -> Response {
        let auth = format!("Bearer {TOKEN}");
        request(
            self.addr,
            "POST",
            path,
            &[
                ("Authorization", &auth),
                ("Content-Type", "application/json"),
            ],
            Some(body.as_bytes()),
        )
    }
}

/// The tests' tokens: [`TOKEN`] as the single token, and the named
/// [`VIEWER`], [`OPERATOR`] and [`ADMIN`] of a tokens file.
pub fn tokens_file() -> lightstage_schemas::TokensFile {
    use lightstage_api::auth::{hex, sha256};
    let entry = |(name, secret): (&str, &str), scope| lightstage_schemas::TokenEntry {
        name: name.into(),
        scope,
        sha256: hex(&sha256(secret.as_bytes())),
        created_unix_ns: 0,
    };
    lightstage_schemas::TokensFile {
        version: 1,
        tokens: vec![
            entry(VIEWER, lightstage_schemas::Scope::Viewer),
            entry(OPERATOR, lightstage_schemas::Scope::Operator),
            entry(ADMIN, lightstage_schemas::Scope::Admin),
        ],
    }
}

pub fn test_auth(limits: AuthLimits) -> Auth {
    let single = Token::new(TOKEN).unwrap();
    Auth::new(TokenSet::new(Some(&single), &tokens_file()), limits)
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[derive(Debug, Clone)]
pub struct Response {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Response {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }

    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "{}: not JSON ({e}): {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

/// Deadline for any one read: a hung server fails the test instead of
/// hanging it.
const READ_DEADLINE: Duration = Duration::from_secs(30);

fn connect(addr: SocketAddr) -> TcpStream {
    let stream = TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(READ_DEADLINE)).unwrap();
    stream
}

/// A connection to `addr` from the loopback address `from` (the kernel
/// routes all of 127.0.0.0/8 to lo), so that tests can be two clients.
fn connect_from(from: std::net::IpAddr, addr: SocketAddr) -> TcpStream {
    let socket = socket2::Socket::new(
        socket2::Domain::for_address(addr),
        socket2::Type::STREAM,
        None,
    )
    .unwrap();
    socket
        .bind(&SocketAddr::new(from, 0).into())
        .unwrap_or_else(|e| panic!("binding {from}: {e}"));
    socket.connect(&addr.into()).unwrap();
    let stream: TcpStream = socket.into();
    stream.set_read_timeout(Some(READ_DEADLINE)).unwrap();
    stream
}

fn write_request(
    stream: &mut TcpStream,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: Option<&[u8]>,
) {
    let mut head = format!("{method} {path} HTTP/1.1\r\nHost: test\r\nConnection: close\r\n");
    for (name, value) in headers {
        head.push_str(&format!("{name}: {value}\r\n"));
    }
    if let Some(body) = body {
        head.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    head.push_str("\r\n");
    stream.write_all(head.as_bytes()).unwrap();
    if let Some(body) = body {
        // The server may answer (413) and close before reading it all.
        let _ = stream.write_all(body);
    }
}

fn read_head(reader: &mut impl BufRead) -> (u16, Vec<(String, String)>) {
    let mut line = String::new();
    reader.read_line(&mut line).unwrap();
    let status = line
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("bad status line {line:?}"));
    let mut headers = Vec::new();
    loop {
        line.clear();
        reader.read_line(&mut line).unwrap();
        let trimmed = line.trim_end();
        if trimmed.is_empty() {
            break;
        }
        let (name, value) = trimmed.split_once(':').unwrap();
        headers.push((name.trim().to_owned(), value.trim().to_owned()));
    }
    (status, headers)
}

/// One chunk of a chunked body; `None` at the last (empty) chunk.
fn read_chunk(reader: &mut impl BufRead) -> Option<Vec<u8>> {
    let mut line = String::new();
    reader.read_line(&mut line).unwrap();
    let size = usize::from_str_radix(line.trim_end().split(';').next().unwrap(), 16)
        .unwrap_or_else(|_| panic!("bad chunk size line {line:?}"));
    let mut data = vec![0; size + 2];
    reader.read_exact(&mut data).unwrap();
    data.truncate(size);
    (size > 0).then_some(data)
}

pub fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: Option<&[u8]>,
) -> Response {
    exchange(connect(addr), method, path, headers, body)
}

/// [`request`] from the local address `from`.
pub fn request_from(
    from: std::net::IpAddr,
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
) -> Response {
    exchange(connect_from(from, addr), method, path, headers, None)
}

/// Only the status and headers of an answer (for a stream that does not
/// end, such as the events).
pub fn request_head(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
) -> (u16, Vec<(String, String)>) {
    let mut stream = connect(addr);
    write_request(&mut stream, method, path, headers, None);
    read_head(&mut BufReader::new(stream))
}

fn exchange(
    mut stream: TcpStream,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: Option<&[u8]>,
) -> Response {
    write_request(&mut stream, method, path, headers, body);
    let mut reader = BufReader::new(stream);
    let (status, headers) = read_head(&mut reader);
    let find = |name: &str| {
        headers
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.clone())
    };
    let mut body = Vec::new();
    if find("transfer-encoding").is_some_and(|v| v.eq_ignore_ascii_case("chunked")) {
        while let Some(chunk) = read_chunk(&mut reader) {
            body.extend(chunk);
        }
    } else if let Some(length) = find("content-length") {
        body.resize(length.parse().unwrap(), 0);
        reader.read_exact(&mut body).unwrap();
    } else {
        reader.read_to_end(&mut body).unwrap();
    }
    Response {
        status,
        headers,
        body,
    }
}

/// An open `GET /api/v1/events`, read message by message.
pub struct EventStream {
    reader: BufReader<TcpStream>,
    pub headers: Vec<(String, String)>,
    pending: String,
}

/// One SSE message: its lines, without the blank line that ends it.
#[derive(Debug, Clone, PartialEq)]
pub struct SseMessage {
    pub lines: Vec<String>,
}

impl SseMessage {
    pub fn field(&self, name: &str) -> Option<&str> {
        self.lines
            .iter()
            .find_map(|l| l.strip_prefix(name)?.strip_prefix(": "))
    }

    pub fn is_comment(&self) -> bool {
        self.lines.iter().all(|l| l.starts_with(':'))
    }
}

impl EventStream {
    /// Connects with the single token and reads the response head; once
    /// this returns the server has subscribed, so no later event is missed.
    pub fn open(addr: SocketAddr) -> Self {
        Self::open_token(addr, TOKEN)
    }

    /// [`EventStream::open`] with bearer `token`.
    pub fn open_token(addr: SocketAddr, token: &str) -> Self {
        let auth = format!("Bearer {token}");
        Self::open_with(addr, &[("Authorization", &auth)])
    }

    /// [`EventStream::open`] with these headers (a session cookie).
    pub fn open_with(addr: SocketAddr, headers: &[(&str, &str)]) -> Self {
        let mut stream = connect(addr);
        write_request(&mut stream, "GET", "/api/v1/events", headers, None);
        let mut reader = BufReader::new(stream);
        let (status, headers) = read_head(&mut reader);
        assert_eq!(status, 200);
        Self {
            reader,
            headers,
            pending: String::new(),
        }
    }

    /// The next message (blocking up to the read deadline).
    pub fn next(&mut self) -> SseMessage {
        loop {
            if let Some(end) = self.pending.find("\n\n") {
                let block: String = self.pending.drain(..end + 2).collect();
                return SseMessage {
                    lines: block.trim_end().lines().map(str::to_owned).collect(),
                };
            }
            let chunk = read_chunk(&mut self.reader).expect("the event stream ended");
            self.pending.push_str(std::str::from_utf8(&chunk).unwrap());
        }
    }

    /// The next message that is not a keep-alive comment.
    pub fn next_event(&mut self) -> SseMessage {
        loop {
            let message = self.next();
            if !message.is_comment() {
                return message;
            }
        }
    }
}

/// Asserts an ApiError body and returns it.
pub fn api_error(r: &Response, status: u16, code: &str) -> serde_json::Value {
    assert_eq!(r.status, status, "{}", r.text());
    assert_eq!(r.header("content-type"), Some("application/json"));
    let body = r.json();
    assert_eq!(body["error"], code, "{body}");
    assert!(
        body["message"].as_str().is_some_and(|m| !m.is_empty()),
        "{body}"
    );
    body
}
