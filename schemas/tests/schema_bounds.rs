//! The `SessionConfig` schema and `SessionConfig::validate` agree: every
//! static bound is read from the generated schema, and `validate` accepts
//! the bound itself and refuses the nearest value beyond it, naming the
//! field. A bound declared in one and not the other fails here.

use lightstage_schemas::schema::schema_of;
use lightstage_schemas::{DomeLimits, PatternKind, PatternSpec, SessionConfig, TakeLength};
use serde_json::Value;

fn base() -> SessionConfig {
    let mut c = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(10),
    );
    c.fully_lit_every = 0;
    // Short enough for the highest fps, so each field is tested alone.
    c.exposure_us = 50;
    c
}

/// The schema of `SessionConfig`, `$ref`s into `$defs` followed.
struct Doc(Value);

impl Doc {
    fn new() -> Self {
        Self(serde_json::to_value(schema_of::<SessionConfig>()).unwrap())
    }

    fn resolve<'a>(&'a self, mut v: &'a Value) -> &'a Value {
        while let Some(r) = v.get("$ref").and_then(Value::as_str) {
            let name = r.rsplit('/').next().unwrap();
            v = &self.0["$defs"][name];
        }
        // `Option<T>` is `anyOf [T, null]`.
        if let Some(first) = v.get("anyOf").and_then(|a| a.get(0)) {
            return self.resolve(first);
        }
        v
    }

    /// The schema of a dotted property path; `duration.frames` picks the
    /// `oneOf` branch that has the property.
    fn field(&self, path: &str) -> &Value {
        let mut v = &self.0;
        for name in path.split('.') {
            v = self.resolve(v);
            v = match v.get("oneOf") {
                Some(Value::Array(branches)) => branches
                    .iter()
                    .map(|b| self.resolve(b))
                    .find(|b| b["properties"].get(name).is_some())
                    .map(|b| &b["properties"][name])
                    .unwrap(),
                _ => &v["properties"][name],
            };
        }
        self.resolve(v)
    }
}

fn number(v: &Value, key: &str) -> Option<f64> {
    v.get(key).and_then(Value::as_f64)
}

/// Expects `validate` to refuse `config`, naming `field`.
fn refused(config: &SessionConfig, field: &str, what: &str) {
    let e = config.validate().expect_err(what);
    assert_eq!(e.field, field, "{what}: {e}");
}

type Set = fn(&mut SessionConfig, f64);

/// Numeric fields whose whole range is static, with a setter from f64.
const NUMERIC: &[(&str, Set)] = &[
    ("fps", |c, v| c.fps = v),
    ("fully_lit_level", |c, v| c.fully_lit_level = v as f32),
    ("pattern_level", |c, v| c.pattern_level = v as f32),
    ("gain_db", |c, v| c.gain_db = v as f32),
    ("pattern.k", |c, v| c.pattern.k = v as u32),
    ("pattern.strata", |c, v| c.pattern.strata = v as u32),
    ("pattern.history", |c, v| c.pattern.history = v as u32),
    ("duration.frames", |c, v| {
        c.duration = TakeLength::Frames(v as u64)
    }),
    ("exposure_us", |c, v| c.exposure_us = v as u32),
    ("limits.max_led_duty", |c, v| {
        c.limits
            .get_or_insert_with(DomeLimits::default)
            .max_led_duty = v
    }),
    ("limits.rolling_window_ns", |c, v| {
        c.limits
            .get_or_insert_with(DomeLimits::default)
            .rolling_window_ns = v as u64
    }),
];

/// The value just beyond `bound` on the side `below` says, for a field
/// whose schema `type` is `integer` or `number`.
fn beyond(schema: &Value, bound: f64, below: bool) -> f64 {
    let step = if schema["type"] == "integer" {
        1.0
    } else {
        // The nearest f32 beyond, which is also an f64 beyond.
        (bound.abs() * 1e-6).max(1e-6)
    };
    if below { bound - step } else { bound + step }
}

#[test]
fn numeric_bounds_in_the_schema_are_the_bounds_validate_enforces() {
    let doc = Doc::new();
    for &(path, set) in NUMERIC {
        let schema = doc.field(path);
        let min = number(schema, "minimum");
        let exclusive_min = number(schema, "exclusiveMinimum");
        let max = number(schema, "maximum").filter(|m| *m < u32::MAX as f64);
        assert!(
            min.is_some() || exclusive_min.is_some(),
            "{path}: no lower bound in {schema}"
        );
        if let Some(min) = min {
            let mut c = base();
            set(&mut c, min);
            c.validate()
                .unwrap_or_else(|e| panic!("{path} = {min} (the minimum): {e}"));
            if schema["type"] != "integer" || min > 0.0 {
                set(&mut c, beyond(schema, min, true));
                refused(&c, path, &format!("{path} below its minimum {min}"));
            }
        }
        if let Some(bound) = exclusive_min {
            let mut c = base();
            set(&mut c, bound);
            refused(
                &c,
                path,
                &format!("{path} at its exclusive minimum {bound}"),
            );
        }
        if let Some(max) = max {
            let mut c = base();
            set(&mut c, max);
            c.validate()
                .unwrap_or_else(|e| panic!("{path} = {max} (the maximum): {e}"));
            set(&mut c, beyond(schema, max, false));
            refused(&c, path, &format!("{path} above its maximum {max}"));
        }
    }
}

#[test]
fn seconds_must_be_positive_in_both() {
    let doc = Doc::new();
    assert_eq!(
        number(doc.field("duration.seconds"), "exclusiveMinimum"),
        Some(0.0)
    );
    let mut c = base();
    c.duration = TakeLength::Seconds(0.0);
    refused(&c, "duration.seconds", "0 s");
}

#[test]
fn fully_lit_every_refuses_exactly_one_in_both() {
    let doc = Doc::new();
    assert_eq!(doc.field("fully_lit_every")["not"]["const"], 1);
    let mut c = base();
    for ok in [0, 2, 3, u32::MAX] {
        c.fully_lit_every = ok;
        c.validate().unwrap_or_else(|e| panic!("{ok}: {e}"));
    }
    c.fully_lit_every = 1;
    refused(&c, "fully_lit_every", "1");
}

#[test]
fn id_lists_are_non_empty_and_unique_in_both() {
    let doc = Doc::new();
    for (path, set) in [
        (
            "cameras",
            (|c, ids| c.cameras = Some(ids)) as fn(&mut SessionConfig, Vec<u32>),
        ),
        ("lights", |c, ids| c.lights = Some(ids)),
    ] {
        let schema = doc.field(path);
        assert_eq!(schema["minItems"], 1, "{path}");
        assert_eq!(schema["uniqueItems"], true, "{path}");
        let mut c = base();
        set(&mut c, vec![]);
        refused(&c, path, "an empty list");
        set(&mut c, vec![3, 3]);
        refused(&c, path, "a repeated id");
        set(&mut c, vec![3]);
        c.validate().unwrap();
    }
}

#[test]
fn segment_names_are_non_empty_in_both() {
    let doc = Doc::new();
    let segment = doc.resolve(&doc.field("segments")["items"]);
    assert_eq!(segment["properties"]["name"]["minLength"], 1);
    let mut c = base();
    c.segments = vec![lightstage_schemas::Segment {
        name: String::new(),
        start_frame: 0,
        end_frame: 1,
    }];
    refused(&c, "segments[0].name", "an empty name");
}

#[test]
fn every_integer_carries_its_type_bounds() {
    fn walk(v: &Value, path: &str) {
        match v {
            Value::Object(map) => {
                if map.get("type") == Some(&Value::from("integer")) {
                    assert!(
                        map.contains_key("minimum") && map.contains_key("maximum"),
                        "{path}: {v}"
                    );
                }
                for (k, child) in map {
                    walk(child, &format!("{path}/{k}"));
                }
            }
            Value::Array(items) => {
                for (i, child) in items.iter().enumerate() {
                    walk(child, &format!("{path}/{i}"));
                }
            }
            _ => {}
        }
    }
    for (name, text) in lightstage_schemas::schema::all() {
        walk(&serde_json::from_str(&text).unwrap(), name);
    }
}

/// The schema's example is a session `validate` accepts (clients and
/// schemathesis send it as is).
#[test]
fn the_example_session_is_valid() {
    let doc = Doc::new();
    let example = &doc.0["examples"][0];
    let config: SessionConfig = serde_json::from_value(example.clone()).unwrap();
    config.validate().unwrap();
    assert_eq!(config, SessionConfig::example());
}
