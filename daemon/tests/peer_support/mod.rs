//! For the tests that need a peer (OLA, Aravis) inside a network namespace
//! of their own: what is missing, and skipping locally but failing in CI.

#![allow(dead_code)]

use std::path::Path;
use std::process::Command;

/// The repository's root (for `tests/netns/run.sh` and its scripts).
pub fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

pub fn is_root() -> bool {
    let uid = std::fs::metadata("/proc/self").map(|m| std::os::unix::fs::MetadataExt::uid(&m));
    uid.ok() == Some(0)
}

/// The first of `tools` not on PATH, said as a reason to skip; or that
/// `unshare -n` needs root.
pub fn missing(tools: &[&str]) -> Option<String> {
    if !is_root() {
        return Some("needs root for unshare -n".into());
    }
    tools
        .iter()
        .find(|tool| {
            !Command::new("sh")
                .args(["-c", &format!("command -v {tool}")])
                .output()
                .is_ok_and(|o| o.status.success())
        })
        .map(|tool| format!("{tool} is not installed"))
}

/// True when the test may go on. Without its peer it prints why and
/// skips, unless `CI` is set, where it fails.
pub fn peer_present(what: &str, missing: Option<String>) -> bool {
    let Some(why) = missing else {
        return true;
    };
    assert!(
        std::env::var_os("CI").is_none(),
        "CI is set, so the {what} test must run: {why}"
    );
    eprintln!("skipping the {what} test: {why}");
    false
}
