//! GigE Vision discovery and FORCEIP against independent peers, inside a
//! network namespace of the test's own (`tests/netns/run.sh`): our
//! discovery finds Aravis's fake camera; Aravis's own discovery finds our
//! simulated camera; `camera force-ip` moves ours from a subnet the host is
//! not on onto the host's, where Aravis finds it again and frames stream.
//!
//! Needs root, `unshare`, Aravis's tools and its GObject bindings
//! (gir1.2-aravis-0.8, python3-gi): without them it skips with a message,
//! and fails when `CI` is set.

mod peer_support;

use std::path::Path;
use std::process::Command;

use serde_json::Value;

fn missing_peer() -> Option<String> {
    if let Some(why) = peer_support::missing(&["unshare", "arv-fake-gv-camera-0.8"]) {
        return Some(why);
    }
    let gi = Command::new("/usr/bin/python3")
        .args(["-c", "import gi; gi.require_version('Aravis', '0.8')"])
        .output()
        .is_ok_and(|o| o.status.success());
    (!gi).then(|| "Aravis's GObject bindings (gir1.2-aravis-0.8, python3-gi) are missing".into())
}

fn read(dir: &Path, name: &str) -> Value {
    let text = std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}: {text}"))
}

#[test]
fn discovery_and_force_ip_agree_with_aravis() {
    if let Some(why) = missing_peer() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set, so the discovery test must run: {why}"
        );
        eprintln!("skipping the GigE discovery test: {why}");
        return;
    }
    let work = tempfile::tempdir().unwrap();
    let out = Command::new(peer_support::repo().join("tests/netns/run.sh"))
        .arg(peer_support::repo().join("tests/gige/discovery-in-netns.sh"))
        .arg(env!("CARGO_BIN_EXE_lightstage"))
        .arg(work.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );

    // Ours finds Aravis's fake camera, and ours on the wrong subnet.
    let ours = read(work.path(), "ours.json");
    let found = ours["gige"]["devices"].as_array().unwrap();
    let fake = found
        .iter()
        .find(|d| d["manufacturer"] == "Aravis")
        .unwrap_or_else(|| panic!("our discovery did not find Aravis's fake camera: {ours}"));
    assert_eq!(fake["ip"], "192.0.2.11");
    assert_eq!(fake["uri"], "gige://192.0.2.11");
    assert_eq!(fake["reachable"], true);
    let sim = found
        .iter()
        .find(|d| d["serial"] == "SIMGIGE900")
        .unwrap_or_else(|| panic!("our discovery did not find the simulated camera: {ours}"));
    assert_eq!(sim["ip"], "198.51.100.5");
    assert_eq!(
        sim["reachable"], false,
        "198.51.100.5 is not on veth0's 192.0.2.0/24"
    );

    // Aravis's own discovery lists ours.
    let listed = |name: &str| -> Vec<(String, String)> {
        read(work.path(), name)
            .as_array()
            .unwrap()
            .iter()
            .map(|d| {
                (
                    d["serial"].as_str().unwrap().to_owned(),
                    d["address"].as_str().unwrap().to_owned(),
                )
            })
            .collect()
    };
    let before = listed("aravis-before.json");
    assert!(
        before.contains(&("SIMGIGE900".into(), "198.51.100.5".into())),
        "Aravis did not list the simulated camera: {before:?}"
    );

    // FORCEIP moved it; Aravis sees it there, and it streams there.
    let moved = read(work.path(), "forceip.json");
    assert_eq!(moved["ip"], "192.0.2.21");
    assert_eq!(moved["mac"], sim["mac"]);
    assert_eq!(moved["reachable"], true);
    let after = listed("aravis-after.json");
    assert!(
        after.contains(&("SIMGIGE900".into(), "192.0.2.21".into())),
        "Aravis does not see the camera at its new address: {after:?}"
    );
    let grab = read(work.path(), "grab.json");
    assert_eq!(grab["completed"], 2, "{grab}");
    assert_eq!(grab["failed"], 0, "{grab}");
}

#[test]
fn a_plain_listing_never_discovers() {
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["devices", "list", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v.get("gige").is_none(), "{v}");
    // --interface without --discover is refused rather than ignored.
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["devices", "list", "--interface", "eth0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--discover"));
}
