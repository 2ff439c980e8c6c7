//! The committed JSON Schemas are current, and bad documents name their field.

use std::path::PathBuf;

use lightstage_schemas::{
    DocumentError, DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec,
    TakeLength, from_json_str, schema,
};

fn json_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("json")
}

#[test]
fn committed_schemas_are_current() {
    let bless = std::env::var_os("LIGHTSTAGE_BLESS").is_some();
    let mut stale = Vec::new();
    for (name, text) in schema::all() {
        let path = json_dir().join(name);
        if bless {
            std::fs::create_dir_all(json_dir()).unwrap();
            std::fs::write(&path, &text).unwrap();
        } else if std::fs::read_to_string(&path).ok().as_deref() != Some(text.as_str()) {
            stale.push(name);
        }
    }
    assert!(
        stale.is_empty(),
        "stale JSON Schemas {stale:?}: rerun with LIGHTSTAGE_BLESS=1 and commit schemas/json/"
    );
    // Nothing committed that is no longer generated.
    let known: Vec<_> = schema::all().into_iter().map(|(n, _)| n).collect();
    for entry in std::fs::read_dir(json_dir()).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        assert!(
            known.contains(&name.as_str()),
            "schemas/json/{name} is not generated any more"
        );
    }
}

#[test]
fn dome_round_trips_with_the_fixed_field_names() {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let text = serde_json::to_string(&dome).unwrap();
    let value: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(value["lights"][0]["position_mm"].is_array());
    assert_eq!(value["lights"][7]["id"], 7);
    assert!(value["cameras"][0]["K"].is_array());
    assert_eq!(value["cameras"][0]["pixel_format"], "BayerRG8");
    let back: DomeCalibration = from_json_str("dome", &text).unwrap();
    assert_eq!(back, dome);
}

#[test]
fn a_wrong_type_names_the_nested_field() {
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 4,
        cameras: 1,
        ..Default::default()
    });
    let mut value = serde_json::to_value(&dome).unwrap();
    value["lights"][2]["position_mm"] = serde_json::json!("up there");
    let err = from_json_str::<DomeCalibration>("dome.json", &value.to_string()).unwrap_err();
    match &err {
        DocumentError::Parse {
            document, field, ..
        } => {
            assert_eq!(document, "dome.json");
            assert_eq!(field, "lights[2].position_mm");
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
    assert!(err.to_string().contains("lights[2].position_mm"));
}

#[test]
fn a_missing_field_is_named() {
    let err =
        from_json_str::<DomeCalibration>("d.json", r#"{"name": "x", "lights": [], "cameras": []}"#)
            .unwrap_err();
    assert!(err.to_string().contains("radius_mm"), "{err}");
}

#[test]
fn out_of_range_values_name_field_and_limit() {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 4,
        cameras: 2,
        ..Default::default()
    });
    dome.lights[1].max_level = 1.5;
    let err = dome.validate().unwrap_err();
    assert_eq!(err.field, "lights[1].max_level");
    assert!(err.to_string().contains("(0, 1]"), "{err}");

    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 4,
        cameras: 2,
        ..Default::default()
    });
    dome.lights[3].id = 0;
    assert_eq!(dome.validate().unwrap_err().field, "lights[3].id");

    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 4,
        cameras: 2,
        ..Default::default()
    });
    dome.cameras[1].camera_from_world[0][0] = 2.0;
    assert_eq!(
        dome.validate().unwrap_err().field,
        "cameras[1].camera_from_world"
    );

    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 4,
        cameras: 2,
        ..Default::default()
    });
    dome.cameras[0].distortion.pop();
    let err = dome.validate().unwrap_err();
    assert_eq!(err.field, "cameras[0].distortion");
    assert!(err.to_string().contains("5 coefficients"), "{err}");
}

#[test]
fn session_config_rejects_unknown_fields_and_bad_ranges() {
    let err = from_json_str::<SessionConfig>(
        "session",
        r#"{"pattern": {"kind": "olat"}, "duration": {"frames": 9}, "fully_lit_evry": 2}"#,
    )
    .unwrap_err();
    assert!(err.to_string().contains("fully_lit_evry"), "{err}");

    let cfg: SessionConfig = from_json_str(
        "session",
        r#"{"pattern": {"kind": "group", "k": 10}, "duration": {"seconds": 10}}"#,
    )
    .unwrap();
    assert_eq!(cfg.fully_lit_every, 3);
    assert_eq!(cfg.frame_count(), 900);
    cfg.validate().unwrap();

    let mut bad = SessionConfig::new(
        PatternSpec::new(PatternKind::Olat, 1),
        TakeLength::Frames(0),
    );
    assert_eq!(bad.validate().unwrap_err().field, "duration.frames");
    bad.duration = TakeLength::Frames(10);
    bad.fps = 0.0;
    assert_eq!(bad.validate().unwrap_err().field, "fps");
    bad.fps = 10_001.0;
    assert!(bad.validate().unwrap_err().to_string().contains("10000"));
    bad.fps = 90.0;
    bad.fully_lit_every = 1;
    assert_eq!(bad.validate().unwrap_err().field, "fully_lit_every");
    bad.fully_lit_every = 3;
    bad.exposure_us = 20_000;
    assert_eq!(bad.validate().unwrap_err().field, "exposure_us");
    bad.exposure_us = 2000;
    bad.lights = Some(vec![1, 2, 1]);
    assert_eq!(bad.validate().unwrap_err().field, "lights");
}

#[test]
fn newer_schema_version_is_refused_by_read() {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 3,
        cameras: 1,
        ..Default::default()
    });
    dome.schema_version = 99;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dome.json");
    std::fs::write(&path, serde_json::to_string(&dome).unwrap()).unwrap();
    match DomeCalibration::read(&path).unwrap_err() {
        DocumentError::UnsupportedVersion { found: 99, .. } => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn stored_records_ignore_unknown_fields() {
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 3,
        cameras: 1,
        ..Default::default()
    });
    let mut value = serde_json::to_value(&dome).unwrap();
    value["added_by_a_newer_writer"] = serde_json::json!({"x": 1});
    let back: DomeCalibration = from_json_str("d", &value.to_string()).unwrap();
    assert_eq!(back, dome);
}

#[test]
fn camera_sides_are_bounded_in_validate_and_in_the_schema() {
    for (side, value) in [("width", 16_385u32), ("height", u32::MAX), ("width", 0)] {
        let mut dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 4,
            cameras: 2,
            ..Default::default()
        });
        let cam = &mut dome.cameras[1];
        *(if side == "width" {
            &mut cam.width
        } else {
            &mut cam.height
        }) = value;
        let err = dome.validate().unwrap_err();
        assert_eq!(err.field, format!("cameras[1].{side}"));
        assert!(err.to_string().contains("1..=16384"), "{err}");
    }
    let schema: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(json_dir().join("dome_calibration.schema.json")).unwrap(),
    )
    .unwrap();
    let camera = &schema["$defs"]["Camera"]["properties"];
    for side in ["width", "height"] {
        assert_eq!(camera[side]["maximum"], 16384, "{side}: {}", camera[side]);
        assert_eq!(camera[side]["minimum"], 1, "{side}: {}", camera[side]);
    }
}
