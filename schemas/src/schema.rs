//! JSON Schemas of every file type, as committed under `schemas/json/`.
//!
//! `LIGHTSTAGE_BLESS=1 cargo test -p lightstage-schemas` rewrites the
//! committed files; without it the test fails when one is stale.

use schemars::{JsonSchema, schema_for};

use crate::{
    ApiError, DomeCalibration, DomeHealth, EventRecord, PatternTableEntry, PlanStep, PlanSummary,
    ProgressEvent, SegmentMark, SessionConfig, SessionCreated, StepRecord, TakeManifest,
    TakeStatus,
};

fn pretty<T: JsonSchema>() -> String {
    let mut text = serde_json::to_string_pretty(&schema_for!(T)).expect("a schema serializes");
    text.push('\n');
    text
}

/// `(file name, schema text)` for every file and wire type.
pub fn all() -> Vec<(&'static str, String)> {
    vec![
        ("dome_calibration.schema.json", pretty::<DomeCalibration>()),
        ("session_config.schema.json", pretty::<SessionConfig>()),
        ("plan_step.schema.json", pretty::<PlanStep>()),
        ("plan_summary.schema.json", pretty::<PlanSummary>()),
        (
            "pattern_table_entry.schema.json",
            pretty::<PatternTableEntry>(),
        ),
        ("take_manifest.schema.json", pretty::<TakeManifest>()),
        ("step_record.schema.json", pretty::<StepRecord>()),
        ("event_record.schema.json", pretty::<EventRecord>()),
        ("session_created.schema.json", pretty::<SessionCreated>()),
        ("take_status.schema.json", pretty::<TakeStatus>()),
        ("progress_event.schema.json", pretty::<ProgressEvent>()),
        ("segment_mark.schema.json", pretty::<SegmentMark>()),
        ("dome_health.schema.json", pretty::<DomeHealth>()),
        ("api_error.schema.json", pretty::<ApiError>()),
    ]
}
