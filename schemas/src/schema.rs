//! JSON Schemas of every file type, as committed under `schemas/json/`.
//!
//! `LIGHTSTAGE_BLESS=1 cargo test -p lightstage-schemas` rewrites the
//! committed files; without it the test fails when one is stale.

use schemars::generate::{SchemaGenerator, SchemaSettings};
use schemars::transform::RecursiveTransform;
use schemars::{JsonSchema, Schema};

use crate::{
    ApiError, DomeCalibration, DomeHealth, EventRecord, PatternTableEntry, PlanStep, PlanSummary,
    ProgressEvent, SegmentMark, SessionConfig, SessionCreated, StepRecord, TakeManifest,
    TakeStatus,
};

/// Gives every integer the bounds of its Rust type. schemars names the
/// type only in `format` (`uint32`), which generators such as schemathesis
/// ignore, so without them a schema-valid `2^40` would be refused.
pub fn integer_bounds(schema: &mut Schema) {
    let (min, max): (i64, u64) = match schema.get("format").and_then(|f| f.as_str()) {
        Some("uint8") => (0, u8::MAX.into()),
        Some("uint16") => (0, u16::MAX.into()),
        Some("uint32") => (0, u32::MAX.into()),
        Some("uint64" | "uint") => (0, u64::MAX),
        Some("int8") => (i8::MIN.into(), i8::MAX as u64),
        Some("int16") => (i16::MIN.into(), i16::MAX as u64),
        Some("int32") => (i32::MIN.into(), i32::MAX as u64),
        Some("int64" | "int") => (i64::MIN, i64::MAX as u64),
        _ => return,
    };
    if schema.get("minimum").is_none() {
        schema.insert("minimum".into(), min.into());
    }
    if schema.get("maximum").is_none() {
        schema.insert("maximum".into(), max.into());
    }
}

/// The settings every committed schema is generated with: draft 2020-12,
/// integers bounded by their type.
pub fn settings() -> SchemaSettings {
    SchemaSettings::draft2020_12().with_transform(RecursiveTransform(integer_bounds))
}

/// The schema of `T` with [`settings`].
pub fn schema_of<T: JsonSchema>() -> Schema {
    SchemaGenerator::new(settings()).into_root_schema_for::<T>()
}

fn pretty<T: JsonSchema>() -> String {
    let mut text = serde_json::to_string_pretty(&schema_of::<T>()).expect("a schema serializes");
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
        ("take_parts.schema.json", pretty::<crate::TakeParts>()),
        (
            "node_arm_request.schema.json",
            pretty::<crate::NodeArmRequest>(),
        ),
        ("node_progress.schema.json", pretty::<crate::NodeProgress>()),
        ("take_objects.schema.json", pretty::<crate::TakeObjects>()),
        ("dome_layout.schema.json", pretty::<crate::DomeLayout>()),
        ("dome_step.schema.json", pretty::<crate::DomeStep>()),
        ("take_cameras.schema.json", pretty::<crate::TakeCameras>()),
        (
            "storage_status.schema.json",
            pretty::<crate::StorageStatus>(),
        ),
        ("tokens_file.schema.json", pretty::<crate::TokensFile>()),
        ("audit_record.schema.json", pretty::<crate::AuditRecord>()),
        ("audit_page.schema.json", pretty::<crate::AuditPage>()),
        ("auth_session.schema.json", pretty::<crate::AuthSession>()),
        ("liveness.schema.json", pretty::<crate::Liveness>()),
    ]
}
