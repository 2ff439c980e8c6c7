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
    /// `led_bus`, `sync`, `camera`.
    pub kind: String,
    /// Bus number or camera id; 0 for the sync generator.
    pub id: u32,
    /// The URI the daemon opened it by.
    pub uri: String,
    pub ok: bool,
    /// What is wrong when `ok` is false; a one-line status otherwise.
    pub detail: String,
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
    /// How the frames are triggered (`null` before the take is armed).
    pub trigger: Option<TriggerKind>,
    /// Mean LED bus bytes per step, summed over the buses.
    pub bus_bytes_per_step: f64,
    /// Software-timed frames that fired late (0 with a hardware trigger).
    pub late_frames: u64,
    /// Bytes of frames written.
    pub bytes_written: u64,
    /// CPU time of the camera and writer threads over the take's hosts,
    /// once the take has ended.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ingest_cpu_ns: Option<u64>,
    /// The capture nodes of a multi-part take (empty on one host).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub nodes: Vec<crate::nodes::NodeSummary>,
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
}
