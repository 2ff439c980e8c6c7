//! `/metrics`: a [`MetricsSnapshot`] in the Prometheus text exposition
//! format, version 0.0.4.

use std::fmt::Write;

use lightstage_schemas::MetricsSnapshot;

pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";
pub const PREFIX: &str = "lightstage_";

/// True for what may follow [`PREFIX`] in a metric name: the rest of
/// `[a-zA-Z_:][a-zA-Z0-9_:]*`. Colons are for recording rules, so they are
/// refused here too.
pub fn valid_suffix(name: &str) -> bool {
    !name.is_empty() && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
}

/// Renders every counter and gauge as `lightstage_<name>`. A name that
/// would not be a valid metric name, or a gauge with a counter's name, is
/// left out and counted in `lightstage_api_metrics_dropped`, so a bad name
/// from the pipeline cannot make the whole page unparseable.
pub fn render(snapshot: &MetricsSnapshot) -> String {
    let mut out = String::new();
    let mut dropped = 0u64;
    for (name, value) in &snapshot.counters {
        if !valid_suffix(name) {
            dropped += 1;
            continue;
        }
        write_metric(&mut out, name, "counter", &value.to_string());
    }
    for (name, value) in &snapshot.gauges {
        if !valid_suffix(name) || snapshot.counters.contains_key(name) {
            dropped += 1;
            continue;
        }
        write_metric(&mut out, name, "gauge", &float(*value));
    }
    dropped += write_labeled(&mut out, snapshot);
    write_metric(
        &mut out,
        "api_metrics_dropped",
        "gauge",
        &dropped.to_string(),
    );
    out
}

/// The labelled gauges, each name's HELP and TYPE once; returns how many
/// samples were left out for a bad metric or label name.
fn write_labeled(out: &mut String, snapshot: &MetricsSnapshot) -> u64 {
    let mut dropped = 0;
    let mut by_name: std::collections::BTreeMap<&str, Vec<&lightstage_schemas::LabeledGauge>> =
        std::collections::BTreeMap::new();
    for g in &snapshot.labeled_gauges {
        let taken =
            snapshot.counters.contains_key(&g.name) || snapshot.gauges.contains_key(&g.name);
        if !valid_suffix(&g.name) || taken || !g.labels.keys().all(|k| valid_label(k)) {
            dropped += 1;
            continue;
        }
        by_name.entry(&g.name).or_default().push(g);
    }
    for (name, samples) in by_name {
        let _ = writeln!(out, "# HELP {PREFIX}{name} lightstage gauge {name}.");
        let _ = writeln!(out, "# TYPE {PREFIX}{name} gauge");
        for g in samples {
            let labels: Vec<String> = g
                .labels
                .iter()
                .map(|(k, v)| format!("{k}=\"{}\"", escape_label(v)))
                .collect();
            let _ = writeln!(
                out,
                "{PREFIX}{name}{{{}}} {}",
                labels.join(","),
                float(g.value)
            );
        }
    }
    dropped
}

/// A label name: `[a-zA-Z_][a-zA-Z0-9_]*`, not starting with `__`.
fn valid_label(name: &str) -> bool {
    !name.is_empty()
        && !name.starts_with("__")
        && !name.starts_with(|c: char| c.is_ascii_digit())
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
}

/// A label value as the exposition format quotes it.
fn escape_label(value: &str) -> String {
    value
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn write_metric(out: &mut String, name: &str, kind: &str, value: &str) {
    // Writing to a String cannot fail.
    let _ = writeln!(out, "# HELP {PREFIX}{name} lightstage {kind} {name}.");
    let _ = writeln!(out, "# TYPE {PREFIX}{name} {kind}");
    let _ = writeln!(out, "{PREFIX}{name} {value}");
}

/// Go's float syntax as Prometheus parses it: Rust prints `inf` and `NaN`
/// differently, and never an exponent for finite values.
fn float(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v == f64::INFINITY {
        "+Inf".into()
    } else if v == f64::NEG_INFINITY {
        "-Inf".into()
    } else {
        v.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_and_gauges_with_help_and_type() {
        let mut s = MetricsSnapshot::default();
        s.counters.insert("frames_captured_total".into(), 42);
        s.gauges.insert("fps_achieved".into(), 89.5);
        s.gauges.insert("late".into(), f64::INFINITY);
        s.gauges.insert("unknown".into(), f64::NAN);
        let text = render(&s);
        let expected = "\
# HELP lightstage_frames_captured_total lightstage counter frames_captured_total.
# TYPE lightstage_frames_captured_total counter
lightstage_frames_captured_total 42
# HELP lightstage_fps_achieved lightstage gauge fps_achieved.
# TYPE lightstage_fps_achieved gauge
lightstage_fps_achieved 89.5
# HELP lightstage_late lightstage gauge late.
# TYPE lightstage_late gauge
lightstage_late +Inf
# HELP lightstage_unknown lightstage gauge unknown.
# TYPE lightstage_unknown gauge
lightstage_unknown NaN
# HELP lightstage_api_metrics_dropped lightstage gauge api_metrics_dropped.
# TYPE lightstage_api_metrics_dropped gauge
lightstage_api_metrics_dropped 0
";
        assert_eq!(text, expected);
    }

    #[test]
    fn invalid_and_duplicate_names_are_dropped_and_counted() {
        let mut s = MetricsSnapshot::default();
        s.counters.insert("bad name".into(), 1);
        s.counters.insert("bytes".into(), 1);
        s.counters.insert(String::new(), 1);
        s.gauges.insert("bytes".into(), 2.0);
        s.gauges.insert("a-b".into(), 2.0);
        let text = render(&s);
        assert!(
            !text.contains("bad name") && !text.contains("a-b"),
            "{text}"
        );
        assert_eq!(text.matches("\nlightstage_bytes ").count(), 1, "{text}");
        assert!(
            text.ends_with("lightstage_api_metrics_dropped 4\n"),
            "{text}"
        );
    }

    #[test]
    fn labelled_gauges_share_one_help_and_escape_their_values() {
        let gauge = |kind: &str, id: &str, v: f64| lightstage_schemas::LabeledGauge {
            name: "device_present".into(),
            labels: [
                ("kind".to_string(), kind.to_string()),
                ("id".into(), id.into()),
            ]
            .into_iter()
            .collect(),
            value: v,
        };
        let mut s = MetricsSnapshot::default();
        s.labeled_gauges.push(gauge("camera", "3", 1.0));
        s.labeled_gauges.push(gauge("led_bus", "a\"b\\c\nd", 0.0));
        s.labeled_gauges.push(lightstage_schemas::LabeledGauge {
            name: "bad".into(),
            labels: [("0x".to_string(), "v".to_string())].into_iter().collect(),
            value: 1.0,
        });
        let text = render(&s);
        assert_eq!(
            text.matches("# TYPE lightstage_device_present gauge")
                .count(),
            1
        );
        assert!(
            text.contains("lightstage_device_present{id=\"3\",kind=\"camera\"} 1\n"),
            "{text}"
        );
        assert!(
            text.contains(r#"lightstage_device_present{id="a\"b\\c\nd",kind="led_bus"} 0"#),
            "{text}"
        );
        assert!(!text.contains("lightstage_bad"), "{text}");
        assert!(
            text.ends_with("lightstage_api_metrics_dropped 1\n"),
            "{text}"
        );
    }
}
