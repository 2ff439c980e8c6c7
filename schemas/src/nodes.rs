//! Capture across machines: which node owns which cameras, the node API's
//! wire types, and a multi-part take's `parts.json`.
//!
//! A dome whose calibration lists `devices.nodes` is captured by one
//! controller (the LED buses and the sync generator) and capture nodes
//! (`lightstage node serve`), each ingesting its own cameras into its own
//! disk in the take format under the controller's take id. The node API is
//! specified in `docs/protocols/node-api.md`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::dome::DomeCalibration;
use crate::session::SessionConfig;
use crate::take::{TakeOutcome, TakeState};

/// The name `parts.json` gives the controller's own part.
pub const CONTROLLER_PART: &str = "controller";
/// Most nodes a calibration may list.
pub const MAX_NODES: usize = 1024;
/// Longest node name, in bytes.
pub const MAX_NODE_NAME_LEN: usize = 64;

/// One capture node of `devices.nodes`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeAssignment {
    /// The node's API, e.g. `http://10.0.0.11:8470`.
    #[schemars(length(max = 2048))]
    pub url: String,
    /// The ids of the cameras the node ingests.
    pub cameras: Vec<u32>,
    /// The SHA-256 of the node's TLS certificate (DER), 64 hex digits with
    /// or without `:` between bytes (schema version 6). Required for an
    /// `https://` URL, refused for `http://`: the controller and the take
    /// readers accept exactly this certificate and send the token to no
    /// other (docs/security.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(length(min = 64, max = 95))]
    pub tls_sha256: Option<String>,
}

/// Bytes of a SHA-256 certificate fingerprint.
pub const TLS_SHA256_BYTES: usize = 32;
/// What a `tls_sha256` must be, for messages.
pub const TLS_SHA256_LIMIT: &str = "64 hex digits, optionally `:` between bytes (as `lightstage certs make` or `openssl x509 -fingerprint -sha256` print it)";

/// Parses a certificate fingerprint: 64 hex digits in either case, with
/// or without a `:` between every two (what `openssl x509 -fingerprint
/// -sha256` prints, after its `SHA256 Fingerprint=`).
pub fn parse_tls_sha256(text: &str) -> Result<[u8; TLS_SHA256_BYTES], String> {
    let text = text.trim();
    let hex: Vec<u8> = if text.contains(':') {
        let groups: Vec<&str> = text.split(':').collect();
        if groups.len() != TLS_SHA256_BYTES || groups.iter().any(|g| g.len() != 2) {
            return Err(format!("{text:?}: expected {TLS_SHA256_LIMIT}"));
        }
        groups.concat().into_bytes()
    } else {
        text.as_bytes().to_vec()
    };
    if hex.len() != 2 * TLS_SHA256_BYTES {
        return Err(format!("{text:?}: expected {TLS_SHA256_LIMIT}"));
    }
    let mut out = [0u8; TLS_SHA256_BYTES];
    for (i, pair) in hex.chunks(2).enumerate() {
        let digit = |b: u8| (b as char).to_digit(16);
        match (digit(pair[0]), digit(pair[1])) {
            (Some(h), Some(l)) => out[i] = (h * 16 + l) as u8,
            _ => return Err(format!("{text:?}: expected {TLS_SHA256_LIMIT}")),
        }
    }
    Ok(out)
}

/// The printed form of a fingerprint: 64 lowercase hex digits, no colons.
pub fn format_tls_sha256(sha256: &[u8; TLS_SHA256_BYTES]) -> String {
    sha256.iter().map(|b| format!("{b:02x}")).collect()
}

/// Whether `name` may name a node: a plain name, not the controller's.
pub fn valid_node_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_NODE_NAME_LEN
        && name != CONTROLLER_PART
        && name
            .bytes()
            .next()
            .is_some_and(|b| b.is_ascii_alphanumeric())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// How a part of a multi-part take ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PartState {
    /// The node ingested until the take ended and finalized its part.
    Complete,
    /// The node stopped answering during the take (`lost_at_frame` says when).
    Lost,
    /// The node's own part was found unfinished when the node restarted.
    Interrupted,
    /// The take was aborted or stopped early; the part was finalized.
    Aborted,
    /// The node reported a fault.
    Failed,
    /// Still ingesting: only in a running take's status, never in a
    /// finished take's `parts.json`.
    Capturing,
}

/// One part of `parts.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TakePart {
    /// The node's name, or `controller` for the controller's own cameras.
    pub name: String,
    /// The node's API; absent for the controller's part.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
    /// The part's take directory on its host (on the node for a node's part).
    pub dir: String,
    pub cameras: Vec<u32>,
    pub state: PartState,
    /// Why the part ended as it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Camera-frames the part holds with status ok.
    pub frames_captured: u64,
    /// Camera-frames of triggered steps the part does not hold.
    pub frames_missing: u64,
    pub frames_mismatched: u64,
    /// When the controller declared the node lost: the first frame after its
    /// last answer, and the controller's time since the take started.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lost_at_frame: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lost_at_ns: Option<u64>,
    /// The node's clock minus the controller's, estimated from the
    /// request with the shortest round trip, and that round trip.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_offset_ns: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_rtt_ns: Option<u64>,
}

/// `parts.json` in the controller's take directory: which node holds which
/// cameras, and their final counts. Written when the take is armed (every
/// part `interrupted` until the take ends) and replaced at the end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TakeParts {
    pub schema_version: u32,
    pub take_id: String,
    pub parts: Vec<TakePart>,
}

impl TakeParts {
    /// The part holding `camera`.
    pub fn part_of(&self, camera: u32) -> Option<&TakePart> {
        self.parts.iter().find(|p| p.cameras.contains(&camera))
    }
}

/// A node in the capture summary (`nodes` of [`crate::TakeStatus`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeSummary {
    pub name: String,
    /// The node's camera ids (the top-level `cameras` of a summary is a count).
    pub cameras: Vec<u32>,
    pub state: PartState,
    /// Camera-frames, as the top-level fields count them.
    pub frames_captured: u64,
    pub frames_missing: u64,
}

/// `POST /api/v1/takes` on a node: arm its cameras for a take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeArmRequest {
    /// The controller's take id; the node's part uses it.
    pub take_id: String,
    /// The calibration as the cameras deliver (each camera's `uri` is how
    /// the node reaches it).
    pub calibration: DomeCalibration,
    /// The session: with its seed, the node derives the plan itself.
    pub config: SessionConfig,
    /// The node's cameras for this take.
    pub cameras: Vec<u32>,
    /// Externally triggered (false: the controller software-triggers).
    pub hardware_trigger: bool,
    /// The part's name in `parts.json` (`node-1`): where a node's offload
    /// puts the part's own files in object storage
    /// (`<take-id>/parts/<part>/`). Absent from older controllers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub part: Option<String>,
}

/// The node's answer once its cameras are armed and streaming.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeArmed {
    pub take_id: String,
    /// The part's directory on the node.
    pub dir: String,
    pub cameras: Vec<u32>,
    pub frames_planned: u64,
}

/// `POST /api/v1/takes/{take_id}/heartbeat`: the controller's progress in,
/// the node's out. It is also how the controller tells a node is alive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeHeartbeat {
    /// Triggers fired so far: steps below this are due from every camera.
    pub frames_triggered: u64,
    /// The measured times of triggers the node has not been sent yet (at
    /// most [`MAX_BEAT_TIMES`] a beat; the rest follow in the next ones),
    /// so a node's part journals what the controller measured, not the
    /// plan. Schema version 5 on.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub trigger_times: Vec<TriggerTime>,
}

/// The most trigger times one heartbeat carries.
pub const MAX_BEAT_TIMES: usize = 1024;

/// One trigger's time as the controller measured it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TriggerTime {
    pub frame: u64,
    pub t_ns: u64,
    pub t_source: crate::take::TimeSource,
}

/// A camera's counters on a node.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeCameraProgress {
    pub camera: u32,
    /// The newest frame it delivered.
    pub last_frame: Option<u64>,
    /// Its journaled frames by status (0 from nodes older than these fields).
    #[serde(default)]
    pub frames_captured: u64,
    #[serde(default)]
    pub frames_missing: u64,
    #[serde(default)]
    pub frames_mismatched: u64,
}

/// A node's part as it stands (`heartbeat`, `GET .../takes/{id}`, `stop`,
/// `finalize`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeProgress {
    pub take_id: String,
    pub state: TakeState,
    pub reason: Option<String>,
    pub frames_planned: u64,
    /// Steps journaled in the part's `steps.jsonl`.
    pub frames_journaled: u64,
    pub frames_captured: u64,
    pub frames_missing: u64,
    pub frames_mismatched: u64,
    pub bytes_written: u64,
    pub cameras: Vec<NodeCameraProgress>,
    /// The node's wall clock when it answered (Unix ns), for the
    /// controller's clock-offset estimate.
    pub node_unix_ns: u64,
    /// The final counters once the part is finalized.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outcome: Option<TakeOutcome>,
}

/// `POST /api/v1/takes/{take_id}/stop` and `.../finalize`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeStop {
    /// Triggers that fired in the whole take: the node journals exactly
    /// these steps.
    pub frames_triggered: u64,
    /// The take ended early on an abort (the part ends `aborted`).
    #[serde(default)]
    pub aborted: bool,
    /// The newest triggers' measured times (at most [`MAX_BEAT_TIMES`]),
    /// for the steps the last heartbeat did not reach. Version 5 on.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub trigger_times: Vec<TriggerTime>,
}

/// `POST /api/v1/node/cameras/probe`: the cameras the controller wants
/// checked, as its calibration lists them (a node learns its cameras only
/// at arm otherwise).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeProbeRequest {
    pub cameras: Vec<crate::dome::Camera>,
}

/// The most cameras one probe request may name.
pub const MAX_PROBE_CAMERAS: usize = 1024;

/// The answer to a [`NodeProbeRequest`]: one entry per camera, in order.
/// A camera the node's running part holds is `busy`, from the part's
/// counters, and is not opened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeProbeReply {
    pub cameras: Vec<crate::api::DeviceHealth>,
}

/// `GET /api/v1/node`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeInfo {
    pub software_version: String,
    /// The take the node is ingesting, if any.
    pub active_take: Option<String>,
    /// The node's takes directory.
    pub takes: String,
    pub node_unix_ns: u64,
    /// Where finished parts are pushed (`--offload`), and how far it got.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offload: Option<OffloadStatus>,
    /// Free and total bytes of the takes directory's file system.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub free_bytes: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub total_bytes: Option<u64>,
    /// Frame bytes written per second over the last second of the part
    /// it is ingesting (absent while none runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub write_bytes_per_s: Option<f64>,
}

/// A host's offload of finished takes (or parts) to object storage: one
/// upload at a time, in the order the takes ended.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OffloadStatus {
    /// `s3://BUCKET/PREFIX`: each take lands at `<target>/<take-id>/`.
    pub target: String,
    /// The bandwidth cap, bytes per second; absent when uncapped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_limit_bytes_per_s: Option<u64>,
    /// Takes waiting, oldest first.
    pub queued: Vec<String>,
    /// The upload under way.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub active: Option<OffloadProgress>,
    /// The most recent finished uploads (at most `OFFLOAD_HISTORY`), oldest
    /// first.
    pub finished: Vec<OffloadOutcome>,
}

/// How many finished uploads an [`OffloadStatus`] keeps.
pub const OFFLOAD_HISTORY: usize = 64;

/// An upload under way.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OffloadProgress {
    pub take_id: String,
    pub bytes_sent: u64,
    pub bytes_total: u64,
}

/// A finished upload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OffloadOutcome {
    pub take_id: String,
    /// True when every object is in the bucket with its checksum.
    pub ok: bool,
    /// Bytes sent in this upload (objects already complete are not re-sent).
    pub bytes_sent: u64,
    pub objects: u64,
    pub duration_ns: u64,
    /// Why it failed; a later push of the same take resumes it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Whether this upload wrote the take's `objects.json` (every part and
    /// the controller had pushed).
    #[serde(default)]
    pub finalized: bool,
}
