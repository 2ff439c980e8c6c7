//! The controller's capture nodes during a take: armed together before
//! any light is loaded, kept alive by heartbeats (at most 10 Hz, which
//! also carry the trigger count and bring the node's progress back),
//! declared lost when they fall silent, finalized at the end, and written
//! down in `parts.json`.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lightstage_schemas::nodes::MAX_BEAT_TIMES;
use lightstage_schemas::{
    DeviceHealth, DomeCalibration, HealthCheck, NodeArmRequest, NodeProgress, NodeStop,
    NodeSummary, PartState, SessionConfig, TakePart, TakeParts, TakeState, TriggerTime,
};

use super::CaptureError;
use crate::node_client::{NodeClient, NodeError};

/// Heartbeats to each node this often.
pub const HEARTBEAT_INTERVAL: Duration = Duration::from_millis(100);
/// A heartbeat unanswered this long has failed.
pub const HEARTBEAT_TIMEOUT: Duration = Duration::from_millis(300);
/// A node silent this long is lost (declared within 2 s of its last answer).
pub const LOST_AFTER: Duration = Duration::from_millis(1500);
/// The longest a node may take to arm its cameras.
pub const ARM_TIMEOUT: Duration = Duration::from_secs(60);
/// The longest a node may take to finalize its part.
pub const FINALIZE_TIMEOUT: Duration = Duration::from_secs(45);
/// The longest the controller waits for a node before a session is created.
pub const PROBE_TIMEOUT: Duration = Duration::from_secs(2);

/// What a take does when a node is lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NodeLossPolicy {
    /// The take goes on; the node's cameras miss their frames from then.
    #[default]
    Continue,
    /// Lights off within a frame; the take ends `aborted`.
    Abort,
}

/// How the controller reaches its nodes.
#[derive(Debug, Clone)]
pub struct NodeLink {
    pub token: String,
    pub on_loss: NodeLossPolicy,
}

/// One node as the controller sees it during a take.
#[derive(Debug, Clone)]
struct NodeView {
    cameras: Vec<u32>,
    dir: String,
    last: Option<NodeProgress>,
    last_ok: Instant,
    lost: Option<(u64, u64)>,
    reported_lost: bool,
    best_clock: Option<(i64, u64)>,
}

/// Trigger times kept for the heartbeats to carry: a node more than this
/// many triggers behind gets planned times for the oldest.
const KEPT_TRIGGER_TIMES: usize = 16_384;

/// The nodes of one take.
pub(crate) struct RemoteParts {
    clients: Vec<NodeClient>,
    views: Arc<Mutex<Vec<NodeView>>>,
    triggered: Arc<AtomicU64>,
    /// The newest trigger times measured, oldest first.
    times: Arc<Mutex<std::collections::VecDeque<TriggerTime>>>,
    stop: Arc<AtomicBool>,
    beats: Mutex<Vec<std::thread::JoinHandle<()>>>,
    take_id: String,
    started: Instant,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Calls `f` on every client at once, one thread each, in order.
fn on_each<C: Sync, T: Send>(clients: &[C], f: impl Fn(usize, &C) -> T + Sync) -> Vec<T> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = clients
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let f = &f;
                scope.spawn(move || f(k, c))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a node call panicked"))
            .collect()
    })
}

fn node_device(e: &NodeError) -> CaptureError {
    CaptureError::Device {
        device: format!("node {}", e.node()),
        message: e.to_string(),
    }
}

/// A client for each node of `dome` that ingests any of `cameras`, with
/// the ones it ingests.
fn clients(
    dome: &DomeCalibration,
    cameras: &[u32],
    link: &NodeLink,
) -> Vec<(NodeClient, Vec<u32>)> {
    let Some(devices) = &dome.devices else {
        return Vec::new();
    };
    devices
        .nodes
        .iter()
        .filter_map(|(name, n)| {
            let mine: Vec<u32> = n
                .cameras
                .iter()
                .copied()
                .filter(|c| cameras.contains(c))
                .collect();
            (!mine.is_empty()).then(|| {
                (
                    NodeClient::new(name, &n.url, n.tls_sha256.as_deref(), &link.token),
                    mine,
                )
            })
        })
        .collect()
}

/// Every node of `dome` answers with the token: checked before a session
/// is created, so an unreachable node is refused before a take is written.
pub fn check_nodes(dome: &DomeCalibration, link: &NodeLink) -> Result<(), CaptureError> {
    let all: Vec<u32> = dome.cameras.iter().map(|c| c.id).collect();
    check_nodes_for(dome, &all, link)
}

/// [`check_nodes`] for the nodes that ingest any of `cameras` only: a
/// session that uses none of a node's cameras does not need it.
pub fn check_nodes_for(
    dome: &DomeCalibration,
    cameras: &[u32],
    link: &NodeLink,
) -> Result<(), CaptureError> {
    let only: Vec<NodeClient> = clients(dome, cameras, link)
        .into_iter()
        .map(|(c, _)| c)
        .collect();
    for answer in on_each(&only, |_, c| c.info(PROBE_TIMEOUT)) {
        if let Err(e) = answer {
            return Err(node_device(&e));
        }
    }
    Ok(())
}

/// Every node of `dome` asked for its info at once: one `node` entry each
/// (`id` its place in `devices.nodes`, `node` its name). One that does not
/// answer at all is `missing`; one that refuses or answers wrongly (a
/// wrong token, a pin that does not match) is `error`.
pub fn probe_nodes(dome: &DomeCalibration, link: &NodeLink) -> Vec<DeviceHealth> {
    let Some(devices) = &dome.devices else {
        return Vec::new();
    };
    let nodes: Vec<(u32, &String, &lightstage_schemas::NodeAssignment)> = devices
        .nodes
        .iter()
        .enumerate()
        .map(|(k, (name, n))| (k as u32, name, n))
        .collect();
    on_each(&nodes, |_, (id, name, n)| {
        let client = NodeClient::new(name, &n.url, n.tls_sha256.as_deref(), &link.token);
        let now = lightstage_take::unix_now_ns();
        let health = match client.info(PROBE_TIMEOUT) {
            Ok(info) => DeviceHealth::probed(
                "node",
                *id,
                &n.url,
                Ok(format!(
                    "answers{}",
                    info.active_take
                        .map_or_else(String::new, |t| format!(", capturing {t}"))
                )),
                now,
            ),
            Err(e @ NodeError::Unreachable { .. }) => {
                DeviceHealth::missing("node", *id, &n.url, node_error_detail(&e), now)
            }
            Err(e) => DeviceHealth::probed("node", *id, &n.url, Err(node_error_detail(&e)), now),
        };
        DeviceHealth {
            node: Some((*name).clone()),
            ..health
        }
    })
}

/// How long a node may take to probe the cameras it is asked about (each
/// within its driver's timeouts; the node probes several at once).
pub const CAMERA_PROBE_TIMEOUT: Duration = Duration::from_secs(30);

/// `cameras` (ids) that capture nodes ingest, each probed by its node
/// through `POST /api/v1/node/cameras/probe` with its entry of `dome`
/// (the calibration as the nodes reach the cameras): one entry per camera,
/// named by its node. A node that is unreachable or refuses makes each of
/// its cameras `ok: false` saying so; one too old to have the route
/// (`404`) makes them `not_checkable`, never healthy.
pub fn probe_node_cameras(
    dome: &DomeCalibration,
    cameras: &[u32],
    link: &NodeLink,
) -> Vec<DeviceHealth> {
    let pairs = clients(dome, cameras, link);
    let answers = on_each(&pairs, |_, (client, mine)| {
        let entries: Vec<lightstage_schemas::Camera> = mine
            .iter()
            .filter_map(|id| dome.camera(*id).cloned())
            .collect();
        let request = lightstage_schemas::NodeProbeRequest {
            cameras: entries.clone(),
        };
        let answer = client.probe_cameras(&request, CAMERA_PROBE_TIMEOUT);
        node_camera_health(&client.name, &entries, answer)
    });
    answers.into_iter().flatten().collect()
}

/// Each of `entries` as the node's answer says, named by the node.
fn node_camera_health(
    node: &str,
    entries: &[lightstage_schemas::Camera],
    answer: Result<lightstage_schemas::NodeProbeReply, NodeError>,
) -> Vec<DeviceHealth> {
    let now = lightstage_take::unix_now_ns();
    let failed = |check: HealthCheck, detail: String| -> Vec<DeviceHealth> {
        entries
            .iter()
            .map(|c| DeviceHealth {
                node: Some(node.into()),
                ..DeviceHealth::known("camera", c.id, &c.uri, check, false, detail.clone())
            })
            .collect()
    };
    let reply = match answer {
        Ok(reply) => reply,
        Err(NodeError::Refused { status: 404, .. }) => {
            return failed(
                HealthCheck::NotCheckable,
                "the node has no camera probe (404): it is too old to be asked; not checkable"
                    .into(),
            );
        }
        Err(e @ NodeError::Unreachable { .. }) => {
            return entries
                .iter()
                .map(|c| DeviceHealth {
                    node: Some(node.into()),
                    ..DeviceHealth::missing("camera", c.id, &c.uri, node_error_detail(&e), now)
                })
                .collect();
        }
        Err(e) => return failed(HealthCheck::Probed, node_error_detail(&e)),
    };
    entries
        .iter()
        .map(|c| {
            let mut h = reply
                .cameras
                .iter()
                .find(|h| h.id == c.id)
                .cloned()
                .unwrap_or_else(|| {
                    DeviceHealth::probed(
                        "camera",
                        c.id,
                        &c.uri,
                        Err("the node's answer left this camera out".into()),
                        now,
                    )
                });
            h.node = Some(node.into());
            h
        })
        .collect()
}

/// What went wrong with a node, without its name (the health entry is
/// named by it already).
fn node_error_detail(e: &NodeError) -> String {
    match e {
        NodeError::Unreachable { url, message, .. } => {
            format!("the node is not reachable at {url}: {message}")
        }
        NodeError::Refused {
            status, message, ..
        } => format!("the node refused the probe ({status}): {message}"),
        NodeError::Protocol { message, .. } => format!("the node's answer: {message}"),
        NodeError::Tls { message, .. } => format!("TLS refused, nothing sent: {message}"),
    }
}

/// What the controller tells each node at arming.
pub(crate) struct ArmRequest<'a> {
    pub(crate) take_id: &'a str,
    pub(crate) calibration: &'a DomeCalibration,
    pub(crate) config: &'a SessionConfig,
    pub(crate) cameras: &'a [u32],
    pub(crate) hardware_trigger: bool,
}

/// Counters of the nodes' parts, summed.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct RemoteCounts {
    pub(crate) captured: u64,
    pub(crate) missing: u64,
    pub(crate) mismatched: u64,
    pub(crate) bytes: u64,
    /// The nodes' ingest CPU, from their final outcomes.
    pub(crate) ingest_cpu_ns: u64,
}

impl RemoteParts {
    /// Keeps measured trigger times for the heartbeats to carry.
    pub(crate) fn note_triggers(&self, fresh: impl IntoIterator<Item = TriggerTime>) {
        let mut times = lock(&self.times);
        times.extend(fresh);
        while times.len() > KEPT_TRIGGER_TIMES {
            times.pop_front();
        }
    }

    /// Arms every node of the take; all must answer ready. On a failure
    /// the nodes already armed are told the take is aborted.
    pub(crate) fn arm(
        link: &NodeLink,
        request: &ArmRequest<'_>,
    ) -> Result<Option<Self>, CaptureError> {
        let pairs = clients(request.calibration, request.cameras, link);
        if pairs.is_empty() {
            return Ok(None);
        }
        let clients: Vec<NodeClient> = pairs.iter().map(|(c, _)| c.clone()).collect();
        let answers = on_each(&clients, |k, client| {
            let arm = NodeArmRequest {
                take_id: request.take_id.into(),
                calibration: request.calibration.clone(),
                config: request.config.clone(),
                cameras: pairs[k].1.clone(),
                hardware_trigger: request.hardware_trigger,
                part: Some(client.name.clone()),
            };
            client.arm(&arm, ARM_TIMEOUT)
        });
        let failure = answers.iter().find_map(|a| a.as_ref().err().cloned());
        if let Some(e) = failure {
            let abort = NodeStop {
                frames_triggered: 0,
                aborted: true,
                trigger_times: Vec::new(),
            };
            on_each(&clients, |k, c| {
                if answers[k].is_ok() {
                    let _ = c.finalize(request.take_id, abort.clone(), FINALIZE_TIMEOUT);
                }
            });
            return Err(node_device(&e));
        }
        let now = Instant::now();
        let views = pairs
            .iter()
            .zip(answers)
            .map(|((_, mine), a)| NodeView {
                cameras: mine.clone(),
                dir: a.map(|a| a.dir).unwrap_or_default(),
                last: None,
                last_ok: now,
                lost: None,
                reported_lost: false,
                best_clock: None,
            })
            .collect();
        Ok(Some(Self {
            clients,
            views: Arc::new(Mutex::new(views)),
            triggered: Arc::new(AtomicU64::new(0)),
            times: Arc::default(),
            stop: Arc::new(AtomicBool::new(false)),
            beats: Mutex::new(Vec::new()),
            take_id: request.take_id.into(),
            started: now,
        }))
    }

    /// Starts the heartbeats: a thread per node, so that a stalled node
    /// delays no other's.
    pub(crate) fn start(&self) -> Result<(), CaptureError> {
        let mut beats = lock(&self.beats);
        for (k, client) in self.clients.iter().enumerate() {
            let beat = Beat {
                client: client.clone(),
                k,
                views: Arc::clone(&self.views),
                triggered: Arc::clone(&self.triggered),
                times: Arc::clone(&self.times),
                stop: Arc::clone(&self.stop),
                take_id: self.take_id.clone(),
                started: self.started,
            };
            let thread = std::thread::Builder::new()
                .name(format!("beat-{}", client.name))
                .spawn(move || beat.run())
                .map_err(|e| CaptureError::Device {
                    device: "host".into(),
                    message: format!(
                        "cannot start the heartbeat thread of node {}: {e}",
                        client.name
                    ),
                })?;
            beats.push(thread);
        }
        Ok(())
    }

    /// The controller's trigger count, for the next heartbeats.
    pub(crate) fn set_triggered(&self, n: u64) {
        self.triggered.store(n, Ordering::SeqCst);
    }

    /// Nodes declared lost since the last call: (name, first frame after
    /// the node's last answer).
    pub(crate) fn newly_lost(&self) -> Vec<(String, u64)> {
        let mut views = lock(&self.views);
        let mut out = Vec::new();
        for (view, client) in views.iter_mut().zip(&self.clients) {
            if let (Some((frame, _)), false) = (view.lost, view.reported_lost) {
                view.reported_lost = true;
                out.push((client.name.clone(), frame));
            }
        }
        out
    }

    /// The nodes' counters as last reported. A lost node's cameras miss
    /// every triggered frame they did not deliver before it was lost.
    pub(crate) fn counts(&self, triggered: u64) -> (RemoteCounts, Vec<NodeSummary>) {
        let views = lock(&self.views);
        let mut total = RemoteCounts::default();
        let mut nodes = Vec::new();
        for (view, client) in views.iter().zip(&self.clients) {
            let (captured, mut missing, mismatched, bytes) =
                view.last.as_ref().map_or((0, 0, 0, 0), |p| {
                    (
                        p.frames_captured,
                        p.frames_missing,
                        p.frames_mismatched,
                        p.bytes_written,
                    )
                });
            let state = part_state(view);
            if state == PartState::Lost {
                let due = triggered * view.cameras.len() as u64;
                missing = due.saturating_sub(captured + mismatched);
            }
            total.ingest_cpu_ns += view
                .last
                .as_ref()
                .and_then(|p| p.outcome.as_ref())
                .and_then(|o| o.ingest_cpu_ns)
                .unwrap_or(0);
            total.captured += captured;
            total.missing += missing;
            total.mismatched += mismatched;
            total.bytes += bytes;
            nodes.push(NodeSummary {
                name: client.name.clone(),
                cameras: view.cameras.clone(),
                state,
                frames_captured: captured,
                frames_missing: missing,
            });
        }
        (total, nodes)
    }

    /// Every node's cameras as it last reported them.
    pub(crate) fn cameras(&self) -> Vec<super::live::NodeCameras> {
        let views = lock(&self.views);
        views
            .iter()
            .zip(&self.clients)
            .map(|(view, client)| super::live::NodeCameras {
                node: client.name.clone(),
                cameras: view.cameras.clone(),
                progress: view.last.as_ref().map(|p| p.cameras.clone()),
                lost: view.lost.is_some(),
            })
            .collect()
    }

    /// Ends every node's part after `triggered` triggers and waits for
    /// each to finalize (a lost node is told too, in case it is back).
    pub(crate) fn finish(&self, triggered: u64, aborted: bool) {
        self.stop.store(true, Ordering::SeqCst);
        for t in lock(&self.beats).drain(..) {
            let _ = t.join();
        }
        let newest: Vec<TriggerTime> = {
            let times = lock(&self.times);
            let skip = times.len().saturating_sub(MAX_BEAT_TIMES);
            times.iter().skip(skip).copied().collect()
        };
        let stop = NodeStop {
            frames_triggered: triggered,
            aborted,
            trigger_times: newest,
        };
        let lost: Vec<bool> = lock(&self.views).iter().map(|v| v.lost.is_some()).collect();
        let answers = on_each(&self.clients, |k, c| {
            let timeout = if lost[k] {
                PROBE_TIMEOUT
            } else {
                FINALIZE_TIMEOUT
            };
            c.finalize(&self.take_id, stop.clone(), timeout)
        });
        let mut views = lock(&self.views);
        for (view, answer) in views.iter_mut().zip(answers) {
            if view.lost.is_some() {
                continue;
            }
            match answer {
                Ok(p) => view.last = Some(p),
                Err(_) => view.lost = Some((triggered, self.started.elapsed().as_nanos() as u64)),
            }
        }
    }

    /// `parts.json`: the controller's own part, then every node's.
    pub(crate) fn parts(&self, controller: TakePart, triggered: u64) -> TakeParts {
        let (_, summaries) = self.counts(triggered);
        let views = lock(&self.views);
        let mut parts = vec![controller];
        for ((view, client), summary) in views.iter().zip(&self.clients).zip(summaries) {
            parts.push(TakePart {
                name: client.name.clone(),
                url: Some(client.url().into()),
                dir: view.dir.clone(),
                cameras: view.cameras.clone(),
                state: summary.state,
                reason: view.last.as_ref().and_then(|p| p.reason.clone()),
                frames_captured: summary.frames_captured,
                frames_missing: summary.frames_missing,
                frames_mismatched: view.last.as_ref().map_or(0, |p| p.frames_mismatched),
                lost_at_frame: view.lost.map(|(f, _)| f),
                lost_at_ns: view.lost.map(|(_, t)| t),
                clock_offset_ns: view.best_clock.map(|(o, _)| o),
                clock_rtt_ns: view.best_clock.map(|(_, r)| r),
            });
        }
        TakeParts {
            schema_version: lightstage_schemas::SCHEMA_VERSION,
            take_id: self.take_id.clone(),
            parts,
        }
    }
}

/// A node part's state from what the controller knows of it.
fn part_state(view: &NodeView) -> PartState {
    if view.lost.is_some() {
        return PartState::Lost;
    }
    match view.last.as_ref().map(|p| p.state) {
        Some(TakeState::Complete) => PartState::Complete,
        Some(TakeState::Aborted) => PartState::Aborted,
        Some(TakeState::Failed) => PartState::Failed,
        Some(TakeState::Interrupted) => PartState::Interrupted,
        // Planned, armed or capturing: the finalize answer says how it ended.
        _ => PartState::Capturing,
    }
}

/// One node's heartbeats, every [`HEARTBEAT_INTERVAL`] until the take ends
/// or the node is lost.
struct Beat {
    client: NodeClient,
    k: usize,
    views: Arc<Mutex<Vec<NodeView>>>,
    triggered: Arc<AtomicU64>,
    times: Arc<Mutex<std::collections::VecDeque<TriggerTime>>>,
    stop: Arc<AtomicBool>,
    take_id: String,
    started: Instant,
}

impl Beat {
    fn run(self) {
        let mut next = Instant::now();
        // Times from this frame on are not yet known to have reached the node.
        let mut unsent = 0u64;
        while !self.stop.load(Ordering::SeqCst) {
            let triggered = self.triggered.load(Ordering::SeqCst);
            let times: Vec<TriggerTime> = lock(&self.times)
                .iter()
                .filter(|t| t.frame >= unsent)
                .take(MAX_BEAT_TIMES)
                .copied()
                .collect();
            let newest = times.last().map(|t| t.frame + 1);
            let sent = lightstage_take::unix_now_ns();
            let answer = self
                .client
                .heartbeat(&self.take_id, triggered, times, HEARTBEAT_TIMEOUT);
            let received = lightstage_take::unix_now_ns();
            if answer.is_ok()
                && let Some(n) = newest
            {
                unsent = n;
            }
            if self.record(triggered, sent, received, answer) {
                return;
            }
            next += HEARTBEAT_INTERVAL;
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            } else {
                next = now;
            }
        }
    }

    /// Records one answer; true once the node is lost.
    fn record(
        &self,
        triggered: u64,
        sent: u64,
        received: u64,
        answer: Result<NodeProgress, NodeError>,
    ) -> bool {
        let now = Instant::now();
        let mut views = lock(&self.views);
        let view = &mut views[self.k];
        match answer {
            Ok(p) => {
                view.last_ok = now;
                let rtt = received.saturating_sub(sent);
                let offset = p.node_unix_ns as i128 - (sent as i128 + received as i128) / 2;
                if view.best_clock.is_none_or(|(_, best)| rtt < best) {
                    view.best_clock = Some((offset as i64, rtt));
                }
                view.last = Some(p);
            }
            Err(_) if now.duration_since(view.last_ok) >= LOST_AFTER => {
                view.lost = Some((triggered, self.started.elapsed().as_nanos() as u64));
            }
            Err(_) => {}
        }
        view.lost.is_some()
    }
}

/// The ids the nodes of `dome` hold, for the controller's local set.
pub fn remote_cameras(dome: &DomeCalibration) -> BTreeMap<u32, String> {
    dome.devices
        .iter()
        .flat_map(|d| d.nodes.iter())
        .flat_map(|(name, n)| n.cameras.iter().map(move |c| (*c, name.clone())))
        .collect()
}

/// A client for every node of the rig's calibration, with its URL.
pub fn node_clients(rig: &super::rig::Rig) -> Vec<(NodeClient, String)> {
    let (Some(link), Some(devices)) = (&rig.nodes, &rig.calibration.devices) else {
        return Vec::new();
    };
    devices
        .nodes
        .iter()
        .map(|(name, n)| {
            (
                NodeClient::new(name, &n.url, n.tls_sha256.as_deref(), &link.token),
                n.url.clone(),
            )
        })
        .collect()
}

/// How long the console's storage view waits for a node.
const STORAGE_TIMEOUT: Duration = Duration::from_millis(500);

/// Every node's disk, asked of all at once.
pub fn node_storage(nodes: &[(NodeClient, String)]) -> Vec<lightstage_schemas::NodeStorage> {
    on_each(nodes, |_, (c, url)| {
        let answer = c.info(STORAGE_TIMEOUT);
        let info = answer.as_ref().ok();
        lightstage_schemas::NodeStorage {
            name: c.name.clone(),
            url: url.clone(),
            free_bytes: info.and_then(|i| i.free_bytes),
            total_bytes: info.and_then(|i| i.total_bytes),
            write_bytes_per_s: info.and_then(|i| i.write_bytes_per_s),
            active_take: info.and_then(|i| i.active_take.clone()),
            error: answer.err().map(|e| e.to_string()),
        }
    })
}
