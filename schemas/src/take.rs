//! A take on disk: its manifest and its append-only journals.
//!
//! `take.json` holds a [`TakeManifest`] and is replaced atomically.
//! `steps.jsonl` holds one [`StepRecord`] per line and `events.jsonl` one
//! [`EventRecord`] per line; both are append-only. The journal lines carry no
//! version of their own: they are read at the manifest's `schema_version`.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::dome::DomeCalibration;
use crate::plan::PlanSummary;
use crate::session::SessionConfig;

/// Where a take is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TakeState {
    Planned,
    Armed,
    Capturing,
    /// Every planned frame was triggered.
    Complete,
    /// Stopped early on request.
    Aborted,
    /// The daemon died while the take was armed or capturing; found so at
    /// the next start.
    Interrupted,
    /// Stopped by a fault; `reason` says which.
    Failed,
}

impl TakeState {
    /// True once nothing will change the take any more.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            Self::Complete | Self::Aborted | Self::Interrupted | Self::Failed
        )
    }
}

/// How a take's frames are triggered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TriggerKind {
    /// The sync generator's pulses expose the cameras and latch the LEDs.
    Hardware,
    /// The host's frame clock sets the levels and software-triggers the
    /// cameras (no sync generator).
    Software,
}

/// Which measured times `fps_achieved` comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FpsSource {
    /// Fewer than two triggers: nothing measured, `fps_achieved` is 0.
    #[default]
    None,
    /// The sync generator's trigger timestamps, mapped to host time by the
    /// clock model fitted to its time queries (its rate error corrected).
    SyncClockModel,
    /// The sync generator's trigger timestamps on its own clock. Written by
    /// takes before schema version 5 when the clock model had not fitted a
    /// rate (it read as the configured rate); never written now.
    SyncDeviceClock,
    /// The host's monotonic clock at each software-timed trigger.
    HostClock,
}

/// What a take's run measured, written with its final state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TakeOutcome {
    pub frames_triggered: u64,
    /// Camera frames journaled `ok`: on disk and in the take's steps, so
    /// that captured + missing + mismatched is the journaled steps times
    /// the cameras.
    pub frames_captured: u64,
    pub frames_missing: u64,
    pub frames_mismatched: u64,
    pub late_frames: u64,
    pub bytes_written: u64,
    /// Triggers per second, from the measured trigger times.
    pub fps_achieved: f64,
    pub fps_source: FpsSource,
    /// CPU time of the camera and writer threads (receive, check, write),
    /// summed over this take's hosts: what ingest cost, apart from the
    /// rest of the process.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ingest_cpu_ns: Option<u64>,
    /// Why nothing was measured, when `fps_source` is `none`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps_reason: Option<String>,
    /// The sync generator's clock queries that failed during the take (a
    /// timeout, a reply the clock model refused); version 5 on.
    #[serde(default)]
    pub clock_sample_errors: u64,
    /// Bytes written to the LED buses divided by the steps triggered;
    /// version 5 on (0 in older takes).
    #[serde(default)]
    pub bus_bytes_per_step: f64,
}

/// `takes/<take-id>/take.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TakeManifest {
    pub schema_version: u32,
    pub take_id: String,
    pub state: TakeState,
    /// Why the take is in its state, for every state but `complete`.
    pub reason: Option<String>,
    /// Wall-clock time the take was created, Unix nanoseconds.
    pub created_unix_ns: u64,
    pub updated_unix_ns: u64,
    /// `lightstage <version>` of the build that wrote the take.
    pub software_version: String,
    pub config: SessionConfig,
    pub plan: PlanSummary,
    /// The calibration as it was when the take was planned.
    pub calibration: DomeCalibration,
    /// Cameras recorded, in file order.
    pub cameras: Vec<u32>,
    pub frames_planned: u64,
    /// Frames whose step record has been journaled.
    pub frames_journaled: u64,
    /// How the frames are triggered; set when the take is armed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trigger: Option<TriggerKind>,
    /// What the run measured; set with the final state.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outcome: Option<TakeOutcome>,
    /// Version 7 on, only on a tombstone: the take's local copy was
    /// deleted by disk retention once verified in object storage; this
    /// manifest is all that is left on disk. The state stays as it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tombstone: Option<TakeTombstone>,
}

impl TakeManifest {
    /// Where the take's files are when its local copy was deleted.
    pub fn location(&self) -> Option<&str> {
        self.tombstone.as_ref().map(|t| t.location.as_str())
    }
}

/// What is left of a take whose local copy retention deleted
/// (`docs/take-format.md`, "Tombstones").
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct TakeTombstone {
    /// The take's address in object storage, `s3://BUCKET/PREFIX/<take-id>`,
    /// where it was verified before its local files were deleted.
    pub location: String,
    /// When the local files were deleted, Unix nanoseconds.
    pub deleted_unix_ns: u64,
    /// Which rule of the retention policy deleted it.
    pub reason: RetentionReason,
    /// The policy as it was written (`age=7d,floor=200G`).
    pub policy: String,
    /// Bytes the deleted files held on disk (allocated blocks).
    pub bytes_freed: u64,
    /// Objects of `objects.json` checked (size and SHA-256) in the bucket
    /// and against the local files before the deletion.
    pub objects_verified: u64,
}

/// Why retention deleted a take's local copy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RetentionReason {
    /// The take was older than the policy's `age`.
    Age,
    /// Free space was under the policy's `floor`.
    Floor,
    /// A session did not fit: free space was under what it needs (the
    /// floor raised to the session's bytes for that pass).
    Session,
}

/// Status of one camera's frame for one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CameraFrameStatus {
    /// The frame arrived and its trigger counter matches the step.
    Ok,
    /// No frame arrived for this step.
    Missing,
    /// A frame arrived whose trigger counter belongs to another step.
    Mismatch,
}

/// One line of `steps.jsonl`.
///
/// Schema version 4 on: `cameras` lists only the cameras whose status is
/// not `ok`, and `ok` counts the rest of the take's cameras, so a line
/// costs what happened, not the camera count. Before: every camera is
/// listed and `ok` is absent. [`StepRecord::expand`] turns either form into
/// the full map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StepRecord {
    pub frame: u64,
    pub t_ns: u64,
    pub pattern: u32,
    /// Where `t_ns` came from (version 5 on; older steps leave it out).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_source: Option<TimeSource>,
    /// Status per camera id (version 4 on: only those not `ok`, and the
    /// key left out when there are none).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub cameras: BTreeMap<u32, CameraFrameStatus>,
    /// Version 4 on: how many of the take's cameras were `ok` (not listed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ok: Option<u32>,
}

/// Where a step's `t_ns` came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TimeSource {
    /// The sync generator's timestamp of the trigger, on its own clock,
    /// from the take's first trigger.
    SyncDevice,
    /// The host's monotonic clock when the software-timed trigger fired.
    HostTrigger,
    /// The first camera timestamp of the frame (a capture node's part:
    /// the node hears the triggers' count, not their times), from the
    /// part's first frame, on that camera's clock.
    CameraTimestamp,
    /// Nothing measured it: the plan's time (a step that never fired, or
    /// whose time was not kept).
    Planned,
}

impl StepRecord {
    /// The compact record of `statuses` (every camera of the take).
    pub fn compact(
        frame: u64,
        t_ns: u64,
        pattern: u32,
        statuses: impl IntoIterator<Item = (u32, CameraFrameStatus)>,
    ) -> Self {
        let mut ok = 0u32;
        let cameras = statuses
            .into_iter()
            .filter(|(_, s)| {
                let is_ok = *s == CameraFrameStatus::Ok;
                ok += u32::from(is_ok);
                !is_ok
            })
            .collect();
        Self {
            frame,
            t_ns,
            pattern,
            t_source: None,
            cameras,
            ok: Some(ok),
        }
    }

    /// Camera `camera`'s status: listed, else `ok` in a compact record
    /// (the caller asks only about the take's cameras), else unknown.
    pub fn status(&self, camera: u32) -> Option<CameraFrameStatus> {
        self.cameras
            .get(&camera)
            .copied()
            .or(self.ok.map(|_| CameraFrameStatus::Ok))
    }

    /// Every camera of `cameras` (those the journal covers) listed, as the
    /// full form lists them: a compact record's unlisted cameras are `ok`,
    /// and their number must be its `ok` count. A full record is left as
    /// it is.
    pub fn expand(&mut self, cameras: &[u32]) -> Result<(), String> {
        let Some(ok) = self.ok.take() else {
            return Ok(());
        };
        let mut filled = 0u32;
        for c in cameras {
            if let std::collections::btree_map::Entry::Vacant(e) = self.cameras.entry(*c) {
                e.insert(CameraFrameStatus::Ok);
                filled += 1;
            }
        }
        if filled != ok {
            return Err(format!(
                "frame {}: `ok` counts {ok} cameras, but {filled} of the journal's cameras are unlisted",
                self.frame
            ));
        }
        Ok(())
    }
}

/// What an event line says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum EventKind {
    SegmentStart {
        name: String,
    },
    SegmentEnd {
        name: String,
    },
    /// A device or pipeline fault.
    Fault {
        device: String,
        code: String,
        message: String,
    },
    /// Every LED bus confirmed ABORT (all outputs off) this long after the
    /// pipeline decided to end the take early; `confirmed` is false when a
    /// bus did not confirm within its timeout (a dead bus).
    LightsOff {
        latency_us: u64,
        confirmed: bool,
    },
    /// The take changed state.
    State {
        state: TakeState,
        reason: Option<String>,
    },
}

/// One line of `events.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EventRecord {
    /// Take-relative time of the event, on the plan's clock.
    pub t_ns: u64,
    /// The frame the event falls in, when it has one.
    pub frame: Option<u64>,
    #[serde(flatten)]
    pub kind: EventKind,
}
