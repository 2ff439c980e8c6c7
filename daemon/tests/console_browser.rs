//! The operator console in a real browser: `tests/console/console_test.py`
//! (Selenium, Debian's chromium and chromedriver) against `lightstage serve
//! --sim`, then the take the browser made, checked over the API.
//!
//! Without chromium, chromedriver or python3-selenium it skips with a
//! message, except under `CI`, where it fails (`.ci/run` installs them).

mod api_support;
mod cert_support;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use api_support::{Response, request};
use serde_json::Value;

/// The single (admin) token, for the test's own API calls.
const TOKEN: &str = "console-browser-test-token-0123456789";
/// The browser's tokens, from the tokens file (issue 28).
const OPERATOR: &str = "console-browser-operator-0123456789";
const VIEWER: &str = "console-browser-viewer-0123456789";
const PYTHON: &str = "/usr/bin/python3";
const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

/// A running `lightstage serve --sim`, killed when dropped.
struct Daemon {
    child: Child,
    addr: SocketAddr,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `data/tokens.json` with an operator and a viewer token (mode 600).
fn write_tokens_file(data: &Path) {
    use lightstage_api::auth::{hex, sha256};
    use lightstage_schemas::{Scope, TokenEntry, TokensFile};
    use std::os::unix::fs::PermissionsExt;
    let entry = |name: &str, secret: &str, scope| TokenEntry {
        name: name.into(),
        scope,
        sha256: hex(&sha256(secret.as_bytes())),
        created_unix_ns: 0,
    };
    let file = TokensFile {
        version: 1,
        tokens: vec![
            entry("operator-1", OPERATOR, Scope::Operator),
            entry("viewer-1", VIEWER, Scope::Viewer),
        ],
    };
    std::fs::create_dir_all(data).unwrap();
    let path = data.join("tokens.json");
    std::fs::write(&path, serde_json::to_string(&file).unwrap()).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
}

fn serve(data: &Path) -> Daemon {
    write_tokens_file(data);
    let (child, addr) = api_support::spawn_serve_sim(data, TOKEN, &[], true);
    Daemon { child, addr }
}

impl Daemon {
    /// A GET with the single (admin) token.
    fn get(&self, path: &str) -> Response {
        let auth = format!("Bearer {TOKEN}");
        request(self.addr, "GET", path, &[("Authorization", &auth)], None)
    }
}

/// What is missing for the browser test, if anything.
fn missing_browser() -> Option<String> {
    for path in [PYTHON, CHROMIUM, CHROMEDRIVER] {
        if !Path::new(path).exists() {
            return Some(format!("{path} is not installed"));
        }
    }
    let selenium = Command::new(PYTHON)
        .args(["-c", "import selenium"])
        .output()
        .ok()?;
    (!selenium.status.success()).then(|| format!("selenium is not importable by {PYTHON}"))
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/console/console_test.py")
}

/// Where the screenshots go: `LIGHTSTAGE_CONSOLE_SCREENSHOTS` (the
/// regeneration script sets it to `docs/console`), else a temporary one.
fn screenshots_dir(tmp: &Path) -> PathBuf {
    std::env::var_os("LIGHTSTAGE_CONSOLE_SCREENSHOTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| tmp.join("screenshots"))
}

#[test]
fn the_console_serves_its_files_with_their_headers() {
    let data = tempfile::tempdir().unwrap();
    let daemon = serve(data.path());
    let index = daemon.get("/");
    assert_eq!(index.status, 200);
    assert_eq!(
        index.header("content-type"),
        Some("text/html; charset=utf-8")
    );
    assert_eq!(index.header("x-content-type-options"), Some("nosniff"));
    let csp = index.header("content-security-policy").unwrap();
    assert!(csp.contains("script-src 'self'"), "{csp}");
    assert!(csp.contains("frame-ancestors 'none'"), "{csp}");
    for asset in lightstage_api::console::ASSETS {
        let r = daemon.get(&format!("/console/{}", asset.name));
        assert_eq!(r.status, 200, "{}", asset.name);
        assert_eq!(r.header("content-type"), Some(asset.content_type));
        assert_eq!(r.header("cache-control"), Some("no-cache"));
        assert_eq!(r.body, asset.bytes, "{}", asset.name);
    }
    for unknown in ["/console/nope.js", "/console/", "/favicon.ico"] {
        let r = daemon.get(unknown);
        assert_eq!(r.status, 404, "{unknown}");
        assert_eq!(r.json()["error"], "not_found", "{unknown}");
    }
}

/// Each browser run is a Chromium, a simulated dome and a 120 s take on
/// two cores: two at once starve each other's thumbnails past the 45 s
/// the script allows, so they run one at a time.
static ONE_BROWSER: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_browser() -> std::sync::MutexGuard<'static, ()> {
    ONE_BROWSER.lock().unwrap_or_else(|p| p.into_inner())
}

#[test]
fn a_take_run_from_the_console_in_chromium() {
    let _browser = one_browser();
    if let Some(why) = missing_browser() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI needs the browser test: {why}"
        );
        eprintln!("skipped: {why} (apt-get install chromium chromium-driver python3-selenium)");
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let daemon = serve(data.path());
    let shots = screenshots_dir(data.path());
    let run = Command::new(PYTHON)
        .arg(script())
        .args(["--url", &format!("http://{}", daemon.addr)])
        .args(["--token", OPERATOR])
        .args(["--viewer-token", VIEWER])
        .arg("--screenshots")
        .arg(&shots)
        .stderr(Stdio::inherit())
        .output()
        .expect("python3 runs");
    check_console_take(&daemon, &run, &shots);
}

/// The same browser run against `serve` over TLS (docs/security.md): the
/// console's relative URLs, its event stream and previews all over HTTPS.
#[test]
fn a_take_run_from_the_console_over_https_in_chromium() {
    let _browser = one_browser();
    if let Some(why) = missing_browser() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI needs the browser test: {why}"
        );
        eprintln!("skipped: {why} (apt-get install chromium chromium-driver python3-selenium)");
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let certs = data.path().join("certs");
    let made = cert_support::certs_make(&certs);
    let (cert, key) = (made.cert, made.key);
    let tls = [
        "--tls-cert",
        cert.to_str().unwrap(),
        "--tls-key",
        key.to_str().unwrap(),
    ];
    // A viewer token in the daemon's tokens file, as an operator makes one.
    let data_dir = data.path().join("data");
    let added = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["token", "add", "watcher", "--scope", "viewer", "--data"])
        .arg(&data_dir)
        .output()
        .unwrap();
    assert!(
        added.status.success(),
        "{}",
        String::from_utf8_lossy(&added.stderr)
    );
    let viewer = String::from_utf8_lossy(&added.stdout).trim().to_owned();
    let (child, addr) = api_support::spawn_serve_sim(&data_dir, TOKEN, &tls, true);
    let _daemon = Daemon { child, addr };
    let shots = screenshots_dir(data.path());
    let run = Command::new(PYTHON)
        .arg(script())
        .args(["--url", &format!("https://localhost:{}", addr.port())])
        .args(["--token", TOKEN])
        .args(["--viewer-token", &viewer])
        .arg("--cafile")
        .arg(&cert)
        .arg("--screenshots")
        .arg(&shots)
        .stderr(Stdio::inherit())
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "the browser test over HTTPS failed: {stdout}"
    );
    let last = stdout.lines().last().expect("the script prints the take");
    let printed: Value = serde_json::from_str(last).unwrap();
    assert!(printed["take_id"].is_string(), "{printed}");
    assert!(shots.join("capturing.png").is_file());
}

/// The take the browser ran, checked over the API, and its screenshots.
fn check_console_take(daemon: &Daemon, run: &std::process::Output, shots: &Path) {
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "the browser test failed: {stdout}\nthe daemon's takes then: {}",
        daemon.get("/api/v1/takes").text()
    );
    let last = stdout.lines().last().expect("the script prints the take");
    let printed: Value = serde_json::from_str(last).unwrap();
    let take_id = printed["take_id"].as_str().unwrap();

    // The console drove a real take, and watching it cost the capture
    // nothing: every triggered frame of every camera is on disk.
    let take = daemon.get(&format!("/api/v1/takes/{take_id}")).json();
    assert_eq!(take["state"], "aborted", "{take}");
    assert_eq!(take["cameras"].as_array().unwrap().len(), 140, "{take}");
    let triggered = take["frames_triggered"].as_u64().unwrap();
    assert!(triggered > 90, "{take}");
    assert_eq!(take["frames_missing"], 0, "{take}");
    assert_eq!(take["frames_mismatched"], 0, "{take}");
    for name in [
        "login.png",
        "session-error.png",
        "capturing.png",
        "camera-dialog.png",
        "takes.png",
        "viewer.png",
    ] {
        assert!(shots.join(name).is_file(), "{name} was not saved");
    }
}
