//! The daemons' log lines on stderr: `SOURCE: message` text (the default),
//! or one JSON object a line for journald or a log shipper
//! (`--log-format json`): `{"ts_unix_ns": N, "level": "info"|"warn",
//! "source": "lightstage"|"lightstage node", "message": "..."}`.

use std::io::Write as _;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::settings::LogFormat;

static JSON: AtomicBool = AtomicBool::new(false);

/// Every later line in `format`.
pub fn set_format(format: LogFormat) {
    JSON.store(format == LogFormat::Json, Ordering::Relaxed);
}

/// An informational line from `source`.
pub fn info(source: &str, message: impl std::fmt::Display) {
    write("info", source, &message.to_string());
}

/// A line that asks the operator to look.
pub fn warn(source: &str, message: impl std::fmt::Display) {
    write("warn", source, &message.to_string());
}

/// The line as it is written (without its newline).
pub fn format_line(
    json: bool,
    ts_unix_ns: u64,
    level: &str,
    source: &str,
    message: &str,
) -> String {
    if json {
        serde_json::json!({
            "ts_unix_ns": ts_unix_ns,
            "level": level,
            "source": source,
            "message": message,
        })
        .to_string()
    } else if level == "warn" && !message.starts_with("warning") {
        format!("{source}: warning: {message}")
    } else {
        format!("{source}: {message}")
    }
}

fn write(level: &str, source: &str, message: &str) {
    let line = format_line(
        JSON.load(Ordering::Relaxed),
        lightstage_take::unix_now_ns(),
        level,
        source,
        message,
    );
    // Not eprintln!: a closed stderr (a parent gone) must not panic.
    let _ = writeln!(std::io::stderr(), "{line}");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_json_line_is_one_object_with_the_fields_and_text_keeps_its_form() {
        let line = format_line(true, 42, "info", "lightstage", "listening on \"x\"\nnext");
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["ts_unix_ns"], 42);
        assert_eq!(v["level"], "info");
        assert_eq!(v["source"], "lightstage");
        assert_eq!(v["message"], "listening on \"x\"\nnext");
        assert!(!line.contains('\n'), "one line: {line}");
        assert_eq!(
            format_line(false, 0, "info", "lightstage node", "stopped"),
            "lightstage node: stopped"
        );
        assert_eq!(
            format_line(false, 0, "warn", "lightstage", "reachable"),
            "lightstage: warning: reachable"
        );
    }
}
