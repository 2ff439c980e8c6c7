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
    write_metric(
        &mut out,
        "api_metrics_dropped",
        "gauge",
        &dropped.to_string(),
    );
    out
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
}
