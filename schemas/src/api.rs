//! The daemon's HTTP API bodies (`/api/v1`), shared with session scripts.
//!
//! Requests that people or scripts type reject unknown fields, as
//! [`crate::SessionConfig`] does; responses are read leniently.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::take::{FpsSource, TriggerKind};

use crate::plan::PlanSummary;
use crate::take::TakeState;

/// Whether a device answers, and what it last said.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DeviceHealth {
    /// `led_bus`, `led_output`, `sync`, `camera`.
    pub kind: String,
    /// Bus number or camera id; 0 for the sync generator.
    pub id: u32,
    /// The URI the daemon opened it by.
    pub uri: String,
    pub ok: bool,
    /// What is wrong when `ok` is false; a one-line status otherwise.
    pub detail: String,
    /// The capture node that reaches this device (its cameras); none for
    /// the controller's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node: Option<String>,
    /// Where `ok` and `detail` come from.
    #[serde(default)]
    pub check: HealthCheck,
    /// When the probe behind `ok` answered (Unix ns); none when `check`
    /// is not `probed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checked_unix_ns: Option<u64>,
    /// `present`, `missing` (never seen, or gone) or `error` (it answers
    /// wrongly; `last_error` says how). Kept by the service across probes.
    #[serde(default)]
    pub state: DeviceState,
    /// When the device entered `state`, Unix ns (the service's clock).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub since_unix_ns: Option<u64>,
    /// `since_unix_ns` as RFC 3339 UTC, for people and scripts that read
    /// the JSON by eye.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub since: Option<String>,
    /// The most recent failure, kept after the device is back.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_error: Option<String>,
}

/// A device's state as the service keeps it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum DeviceState {
    /// It answered its last probe (or a take holds it and watches it).
    Present,
    /// Never seen since the service started, or gone: the port, HID
    /// device, camera or node does not answer at all.
    #[default]
    Missing,
    /// It is there but answers wrongly (a size that is not the
    /// calibration's, a controller that does not answer on its bus).
    Error,
}

impl DeviceState {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Present => "present",
            Self::Missing => "missing",
            Self::Error => "error",
        }
    }
}

/// `GET /api/v1/devices`: every device of the calibration and its state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DeviceList {
    pub devices: Vec<DeviceHealth>,
    pub present: u32,
    pub missing: u32,
    pub error: u32,
}

impl DeviceList {
    pub fn of(devices: Vec<DeviceHealth>) -> Self {
        let count = |s: DeviceState| devices.iter().filter(|d| d.state == s).count() as u32;
        Self {
            present: count(DeviceState::Present),
            missing: count(DeviceState::Missing),
            error: count(DeviceState::Error),
            devices,
        }
    }
}

impl DeviceHealth {
    /// A device as a probe found it at `checked_unix_ns`.
    pub fn probed(
        kind: &str,
        id: u32,
        uri: &str,
        answer: Result<String, String>,
        checked_unix_ns: u64,
    ) -> Self {
        let ok = answer.is_ok();
        Self {
            kind: kind.into(),
            id,
            uri: uri.into(),
            ok,
            detail: answer.unwrap_or_else(|e| e),
            node: None,
            check: HealthCheck::Probed,
            checked_unix_ns: Some(checked_unix_ns),
            state: if ok {
                DeviceState::Present
            } else {
                DeviceState::Error
            },
            since_unix_ns: None,
            since: None,
            last_error: None,
        }
    }

    /// A device whose state is known without a probe (`check` says how).
    pub fn known(
        kind: &str,
        id: u32,
        uri: &str,
        check: HealthCheck,
        ok: bool,
        detail: String,
    ) -> Self {
        Self {
            kind: kind.into(),
            id,
            uri: uri.into(),
            ok,
            detail,
            node: None,
            check,
            checked_unix_ns: None,
            state: if ok {
                DeviceState::Present
            } else {
                DeviceState::Missing
            },
            since_unix_ns: None,
            since: None,
            last_error: None,
        }
    }

    /// A probe that found nothing there at all (no port, no HID device,
    /// no answer from the address): `missing`.
    pub fn missing(kind: &str, id: u32, uri: &str, detail: String, checked_unix_ns: u64) -> Self {
        Self {
            state: DeviceState::Missing,
            ..Self::probed(kind, id, uri, Err(detail), checked_unix_ns)
        }
    }

    /// `kind id (uri)`, or `camera id on node N (uri)`: how errors name it.
    pub fn name(&self) -> String {
        match &self.node {
            Some(node) if self.kind == "node" => format!("node {node} ({})", self.uri),
            Some(node) => format!("{} {} on node {node} ({})", self.kind, self.id, self.uri),
            None => format!("{} {} ({})", self.kind, self.id, self.uri),
        }
    }
}

/// Where a device's health comes from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum HealthCheck {
    /// A probe of the device answered at `checked_unix_ns` (or failed).
    #[default]
    Probed,
    /// A running take holds it: `ok` and `detail` are the take's own
    /// counters, and no probe reaches it until the take ends.
    Busy,
    /// Not probed yet since the service started.
    Pending,
    /// It cannot be probed: a capture node too old to answer the probe,
    /// or an output with no answer to wait for (DMX over UDP).
    NotCheckable,
}

/// `GET /api/v1/health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DomeHealth {
    /// `sim` or the calibration file the daemon was started with.
    pub dome: String,
    pub lights: u32,
    pub cameras: u32,
    pub devices: Vec<DeviceHealth>,
    /// The take being armed or captured, if any.
    pub active_take: Option<String>,
    pub software_version: String,
}

/// `POST /api/v1/sessions` answers with this once the take is planned and
/// validated (nothing has reached a device yet).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SessionCreated {
    /// The take the session records into; every other call names it.
    pub take_id: String,
    pub frames_planned: u64,
    /// Bytes the take's frames will occupy on disk.
    pub bytes_planned: u64,
    pub cameras: Vec<u32>,
    pub peak_power_w: f64,
    pub mean_power_w: f64,
    pub plan: PlanSummary,
    /// Things the operator should know that do not stop the take.
    pub warnings: Vec<String>,
}

/// `POST /api/v1/takes/{take_id}/segments`: a mark from a session script.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(example = SegmentMark::example())]
pub struct SegmentMark {
    /// `sentence-12`, `expressions`, ...: 1 to 64 characters of
    /// `[A-Za-z0-9._-]`.
    #[schemars(regex(pattern = r"^[A-Za-z0-9._-]{1,64}$"))]
    pub name: String,
    pub edge: SegmentEdge,
}

impl SegmentMark {
    /// The schema's example.
    pub fn example() -> Self {
        Self {
            name: "sentence-12".into(),
            edge: SegmentEdge::Start,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SegmentEdge {
    Start,
    End,
}

/// `GET /api/v1/takes/{take_id}` and the final summary of a capture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TakeStatus {
    pub take_id: String,
    /// The take's directory.
    pub take: String,
    pub state: TakeState,
    pub reason: Option<String>,
    pub frames_planned: u64,
    /// Frames triggered so far.
    pub frames_triggered: u64,
    /// Camera frames journaled `ok`: on disk and in the take's steps, so
    /// that captured + missing + mismatched is the journaled steps times
    /// the cameras.
    pub frames_captured: u64,
    pub frames_missing: u64,
    pub frames_mismatched: u64,
    pub cameras: Vec<u32>,
    /// Triggers per second over the capture so far, from the measured
    /// trigger times (`fps_source` says which).
    pub fps_achieved: f64,
    pub fps_source: FpsSource,
    /// Why nothing was measured, when `fps_source` is `none`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps_reason: Option<String>,
    /// How the frames are triggered (`null` before the take is armed).
    pub trigger: Option<TriggerKind>,
    /// Bytes written to the LED buses (all of them) divided by the steps
    /// triggered so far.
    pub bus_bytes_per_step: f64,
    /// Software-timed frames that fired late (0 with a hardware trigger).
    pub late_frames: u64,
    /// Bytes of frames written.
    pub bytes_written: u64,
    /// Frame bytes written per second over the last second (0 once ended).
    #[serde(default)]
    pub write_bytes_per_s: f64,
    /// CPU time of the camera and writer threads over the take's hosts,
    /// once the take has ended.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ingest_cpu_ns: Option<u64>,
    /// The capture nodes of a multi-part take (empty on one host).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub nodes: Vec<crate::nodes::NodeSummary>,
    /// Where the take is when disk retention deleted its local copy (its
    /// `s3://` address; the take's state is unchanged); absent while the
    /// take is on this host's disk.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub location: Option<String>,
}

/// One message of `GET /api/v1/events` (Server-Sent Events, one JSON per
/// `data:` line, the variant name as the SSE `event:`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum ProgressEvent {
    Progress(TakeStatus),
    State {
        take_id: String,
        state: TakeState,
        reason: Option<String>,
    },
    Segment {
        take_id: String,
        name: String,
        edge: SegmentEdge,
        frame: Option<u64>,
    },
    Fault {
        take_id: String,
        device: String,
        code: String,
        message: String,
    },
}

/// Every 4xx and 5xx body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ApiError {
    /// `unauthorized`, `conflict`, `invalid`, `not_found`, `too_large`,
    /// `insufficient_storage`, `device`, `method_not_allowed`, `internal`.
    pub error: String,
    /// The offending field's JSON path, when one is to blame.
    pub field: Option<String>,
    /// The limit it broke, when there is one.
    pub limit: Option<String>,
    pub message: String,
}

/// Counters for `/metrics`, by name; each becomes `lightstage_<name>`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MetricsSnapshot {
    pub counters: BTreeMap<String, u64>,
    pub gauges: BTreeMap<String, f64>,
    /// Gauges with labels (e.g. `device_present{kind="camera",id="3"}`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub labeled_gauges: Vec<LabeledGauge>,
}

/// One sample of a labelled gauge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LabeledGauge {
    pub name: String,
    pub labels: BTreeMap<String, String>,
    pub value: f64,
}

/// `GET /api/v1/dome`: where the lights and cameras are, for the console's
/// dome view. `x`, `y` are the equirectangular map of `lightstage plan
/// --preview`: `x = (lon + 180°) / 360°`, `y = (90° - lat) / 180°`, both in
/// `[0, 1]`, from the direction out of the dome's centre.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DomeLayout {
    pub dome: String,
    pub lights: Vec<LayoutPoint>,
    pub cameras: Vec<LayoutCamera>,
}

/// A light on the dome map.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LayoutPoint {
    pub id: u32,
    pub lon_deg: f64,
    pub lat_deg: f64,
    pub x: f64,
    pub y: f64,
}

/// A camera on the dome map, and the capture node that ingests it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LayoutCamera {
    pub id: u32,
    /// The node ingesting it (`devices.nodes`); `null` for this host.
    pub node: Option<String>,
    pub lon_deg: f64,
    pub lat_deg: f64,
    pub x: f64,
    pub y: f64,
}

/// A lit light and its level, a fraction of full drive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LitLight {
    pub light: u32,
    pub level: f64,
}

/// `GET /api/v1/dome/step`: the step the dome shows now. Only lit lights
/// are listed; while no take runs, `take_id` is `null` and the dome is dark.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DomeStep {
    pub take_id: Option<String>,
    /// The newest frame triggered.
    pub frame: Option<u64>,
    pub kind: Option<crate::StepKind>,
    /// Index into the take's pattern table (0 is fully lit).
    pub pattern: Option<u32>,
    /// Every how many frames a fully-lit frame comes (0: never).
    pub fully_lit_every: Option<u32>,
    /// What the plan sets at `frame`.
    pub planned: Vec<LitLight>,
    /// What the LED controllers latched at `frame` (level codes / 65535),
    /// once every bus has latched it, where the dome reports it (the
    /// simulator does); `null` otherwise.
    pub latched: Option<Vec<LitLight>>,
}

/// How a camera is keeping up, in `GET /api/v1/takes/{take_id}/cameras`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CameraCondition {
    /// Capturing, and no frame from it yet.
    Waiting,
    /// Keeping up (or, once ended, every frame captured).
    Ok,
    /// Delivering, but more than a second of frames behind the trigger.
    Behind,
    /// Capturing, and silent for longer than the journal waits for a frame.
    Stalled,
    /// Ended with frames missing or mismatched.
    Incomplete,
    /// On a capture node that has not reported it.
    Unknown,
}

/// One camera's counters in a take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraCounters {
    pub camera: u32,
    /// The capture node ingesting it; `null` for this host.
    pub node: Option<String>,
    /// Journaled frames by status, as `TakeStatus` counts them.
    pub frames_captured: u64,
    pub frames_missing: u64,
    pub frames_mismatched: u64,
    /// The newest frame it delivered.
    pub last_frame: Option<u64>,
    /// Milliseconds since it delivered that frame (this host's cameras).
    pub last_frame_age_ms: Option<u64>,
    pub condition: CameraCondition,
}

/// `GET /api/v1/takes/{take_id}/cameras`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TakeCameras {
    pub take_id: String,
    pub state: TakeState,
    pub frames_triggered: u64,
    pub cameras: Vec<CameraCounters>,
}

/// `GET /api/v1/storage`: the disk the takes are written to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StorageStatus {
    /// The takes directory.
    pub data_dir: String,
    pub free_bytes: u64,
    pub total_bytes: u64,
    /// Frame bytes written per second over the last second of the running
    /// take, summed over its hosts; 0 while none runs.
    pub write_bytes_per_s: f64,
    pub take_id: Option<String>,
    /// Each capture node's disk, as it answered just now.
    #[serde(default)]
    pub nodes: Vec<NodeStorage>,
}

/// A capture node's disk in [`StorageStatus`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeStorage {
    pub name: String,
    pub url: String,
    /// `null` when the node did not answer (`error` says why).
    pub free_bytes: Option<u64>,
    pub total_bytes: Option<u64>,
    pub write_bytes_per_s: Option<f64>,
    pub active_take: Option<String>,
    pub error: Option<String>,
}
