//! `lightstage certs make` for the tests that serve over TLS.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// A made certificate: its files and the fingerprint `certs make` printed.
pub struct Made {
    pub cert: PathBuf,
    pub key: PathBuf,
    pub sha256: String,
}

/// `lightstage certs make --name localhost --ip 127.0.0.1 --out DIR`.
pub fn certs_make(dir: &Path) -> Made {
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args([
            "certs",
            "make",
            "--name",
            "localhost",
            "--ip",
            "127.0.0.1",
            "--out",
        ])
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let sha256 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("tls_sha256 = \""))
        .and_then(|l| l.strip_suffix('"'))
        .unwrap_or_else(|| panic!("no fingerprint printed: {stdout}"))
        .to_owned();
    Made {
        cert: dir.join("cert.pem"),
        key: dir.join("key.pem"),
        sha256,
    }
}
