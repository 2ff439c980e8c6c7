//! Tokens and the audit log against `lightstage serve --sim` as a process
//! (`docs/security.md`): `token add` and `token revoke` take effect on
//! SIGHUP without a restart (a revoked token's browser sessions too), a
//! bad tokens file on reload keeps the tokens in use, no secret reaches
//! the log, an answer or `config show`, and a SIGKILL while clients keep
//! posting loses no answered request's record and leaves at most one torn
//! line, which the reader skips and counts.

mod api_support;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use api_support::{Response, request};
use serde_json::Value;

const ADMIN: &str = "serve-auth-single-token-0123456789";
/// How long any one wait for the daemon may take before the test fails.
const DEADLINE: Duration = Duration::from_secs(120);

fn lightstage() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_lightstage"));
    for (k, _) in std::env::vars() {
        if k.starts_with("LIGHTSTAGE_") || k.starts_with("AWS_") {
            c.env_remove(k);
        }
    }
    c
}

/// A running `lightstage serve --sim` whose log lines arrive on a channel
/// (and are all kept, for the secret check); killed when dropped.
struct Serve {
    child: Child,
    addr: SocketAddr,
    lines: mpsc::Receiver<String>,
    log: Arc<Mutex<Vec<String>>>,
}

impl Serve {
    fn start(data: &Path) -> Self {
        let mut child = lightstage()
            .args(["serve", "--sim", "--bind", "127.0.0.1:0", "--data"])
            .arg(data)
            .env("LIGHTSTAGE_TOKEN", ADMIN)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the daemon starts");
        let (tx, lines) = mpsc::channel();
        let log = Arc::new(Mutex::new(Vec::new()));
        let kept = Arc::clone(&log);
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                kept.lock().unwrap().push(line.clone());
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut serve = Self {
            child,
            addr: "127.0.0.1:0".parse().unwrap(),
            lines,
            log,
        };
        let line = serve.wait_for("lightstage: listening on ");
        serve.addr = line
            .strip_prefix("lightstage: listening on ")
            .unwrap()
            .split_whitespace()
            .next()
            .unwrap()
            .parse()
            .unwrap();
        serve
    }

    /// The next log line containing `needle` (lines before it are skipped).
    fn wait_for(&self, needle: &str) -> String {
        loop {
            match self.lines.recv_timeout(DEADLINE) {
                Ok(line) if line.contains(needle) => return line,
                Ok(_) => {}
                Err(e) => panic!("no log line with {needle:?} ({e})"),
            }
        }
    }

    fn signal(&self, signal: nix::sys::signal::Signal) {
        let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
        nix::sys::signal::kill(pid, signal).unwrap();
    }

    /// SIGHUP, then the reload's log line.
    fn reload(&self) -> String {
        self.signal(nix::sys::signal::Signal::SIGHUP);
        self.wait_for("SIGHUP: ")
    }

    fn get(&self, path: &str, token: &str) -> Response {
        let auth = format!("Bearer {token}");
        request(self.addr, "GET", path, &[("Authorization", &auth)], None)
    }

    fn log_text(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `lightstage token ARGS... --data DATA`: (status, stdout, stderr).
fn token_cmd(data: &Path, args: &[&str]) -> (bool, String, String) {
    let out = lightstage()
        .arg("token")
        .args(args)
        .arg("--data")
        .arg(data)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn login_cookie(serve: &Serve, token: &str) -> String {
    let auth = format!("Bearer {token}");
    let r = request(
        serve.addr,
        "POST",
        "/api/v1/auth",
        &[("Authorization", &auth)],
        None,
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let set = r.header("set-cookie").unwrap();
    set.split(';').next().unwrap().to_owned()
}

fn with_cookie(serve: &Serve, path: &str, cookie: &str) -> u16 {
    request(serve.addr, "GET", path, &[("Cookie", cookie)], None).status
}

/// A token added while the daemon runs works after SIGHUP, with no
/// restart; revoked, it stops working after the next, and so do its
/// browser sessions. No secret is ever in the daemon's log, an answer,
/// the tokens file, the audit log or `config show`.
#[test]
fn token_add_and_revoke_take_effect_on_sighup_and_no_secret_is_shown() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let serve = Serve::start(&data);
    let tokens = data.join("tokens.json");
    let (ok, secret, stderr) = token_cmd(&data, &["add", "bob", "--scope", "viewer"]);
    assert!(ok, "{stderr}");
    let secret = secret.trim().to_owned();
    assert_eq!(secret.len(), 64, "{secret}");
    assert!(!stderr.contains(&secret), "{stderr}");
    let file = std::fs::read_to_string(&tokens).unwrap();
    assert!(!file.contains(&secret), "the tokens file holds the secret");
    let mode = std::fs::metadata(&tokens).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let (ok, _, stderr) = token_cmd(&data, &["add", "bob", "--scope", "admin"]);
    assert!(
        !ok && stderr.contains("there is a token bob already"),
        "{stderr}"
    );

    // Not yet: the daemon reads the file on SIGHUP.
    assert_eq!(serve.get("/api/v1/takes", &secret).status, 401);
    let reloaded = serve.reload();
    assert!(reloaded.contains("reloaded the tokens"), "{reloaded}");
    assert!(reloaded.contains("1 viewer"), "{reloaded}");
    assert_eq!(serve.get("/api/v1/takes", &secret).status, 200);
    // A viewer reads but does not operate.
    let r = request(
        serve.addr,
        "POST",
        "/api/v1/sessions",
        &[("Authorization", &format!("Bearer {secret}"))],
        Some(b"{}"),
    );
    assert_eq!(r.status, 403, "{}", r.text());
    assert!(r.text().contains("operator"), "{}", r.text());
    let cookie = login_cookie(&serve, &secret);
    assert_eq!(with_cookie(&serve, "/api/v1/health", &cookie), 200);
    let (ok, listed, _) = token_cmd(&data, &["list"]);
    assert!(ok && listed.contains("bob\tviewer"), "{listed}");

    // Revoked: the token and its session stop at the next SIGHUP.
    let (ok, _, stderr) = token_cmd(&data, &["revoke", "bob"]);
    assert!(ok, "{stderr}");
    assert_eq!(serve.get("/api/v1/takes", &secret).status, 200);
    let reloaded = serve.reload();
    assert!(reloaded.contains("ended 1 sessions"), "{reloaded}");
    assert_eq!(serve.get("/api/v1/takes", &secret).status, 401);
    assert_eq!(with_cookie(&serve, "/api/v1/health", &cookie), 401);
    let (ok, _, stderr) = token_cmd(&data, &["revoke", "bob"]);
    assert!(!ok && stderr.contains("no token \"bob\""), "{stderr}");

    // A tokens file others could read is refused at reload, naming it and
    // its mode; the tokens in use stay.
    let (ok, carol, _) = token_cmd(&data, &["add", "carol", "--scope", "operator"]);
    assert!(ok);
    let carol = carol.trim().to_owned();
    serve.reload();
    assert_eq!(serve.get("/api/v1/takes", &carol).status, 200);
    std::fs::set_permissions(&tokens, std::fs::Permissions::from_mode(0o644)).unwrap();
    let kept = serve.reload();
    assert!(kept.contains("kept the tokens in use"), "{kept}");
    assert!(
        kept.contains(&tokens.display().to_string()) && kept.contains("mode 644"),
        "{kept}"
    );
    assert_eq!(serve.get("/api/v1/takes", &carol).status, 200);
    std::fs::write(&tokens, "{not json").unwrap();
    std::fs::set_permissions(&tokens, std::fs::Permissions::from_mode(0o600)).unwrap();
    assert!(serve.reload().contains("kept the tokens in use"));
    assert_eq!(serve.get("/api/v1/takes", &carol).status, 200);

    // The token management is in the audit log, by name, never by secret.
    let page = serve.get("/api/v1/audit?limit=1000", ADMIN).json();
    let cli: Vec<(String, String)> = page["records"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["method"] == "CLI")
        .map(|r| {
            assert!(r["user"].as_str().unwrap().starts_with("uid "), "{r}");
            (
                r["route"].as_str().unwrap().to_owned(),
                r["subject"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    let expected: Vec<(String, String)> = [
        ("token add", "carol"),
        ("token revoke", "bob"),
        ("token add", "bob"),
    ]
    .iter()
    .map(|(a, b)| ((*a).to_owned(), (*b).to_owned()))
    .collect();
    assert_eq!(cli, expected, "newest first");

    // A wrong token and a wrong cookie: refused, and echoed nowhere.
    let guess = "guessed-secret-0123456789abcdef";
    let r = serve.get("/api/v1/takes", guess);
    assert!(!r.text().contains(guess));
    let audit = std::fs::read_to_string(data.join("audit.jsonl")).unwrap();
    let log = serve.log_text();
    let cookie_value = cookie.split_once('=').unwrap().1.to_owned();
    let shown = lightstage()
        .args(["config", "show"])
        .env("LIGHTSTAGE_DATA", &data)
        .env("LIGHTSTAGE_TOKEN", ADMIN)
        .output()
        .unwrap();
    let shown = String::from_utf8_lossy(&shown.stdout).into_owned();
    assert!(
        shown.contains(&format!("tokens_file = {:?}", tokens.display().to_string())),
        "{shown}"
    );
    for secret in [ADMIN, &secret, &carol, guess, &cookie_value] {
        assert!(
            !log.contains(secret),
            "the daemon's log holds a secret:\n{log}"
        );
        assert!(!audit.contains(secret), "the audit log holds a secret");
        assert!(
            !shown.contains(secret),
            "config show holds a secret:\n{shown}"
        );
    }
    assert!(log.contains("API tokens: "), "{log}");
}

/// One POST over a fresh connection, or `None` once the daemon is gone.
fn post_auth(addr: SocketAddr) -> Option<u16> {
    let mut stream = TcpStream::connect(addr).ok()?;
    stream.set_read_timeout(Some(DEADLINE)).ok()?;
    let head = format!(
        "POST /api/v1/auth HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {ADMIN}\r\n\
         Content-Length: 0\r\nConnection: close\r\n\r\n"
    );
    stream.write_all(head.as_bytes()).ok()?;
    let mut answer = String::new();
    stream.read_to_string(&mut answer).ok()?;
    answer.split_whitespace().nth(1)?.parse().ok()
}

/// The log's records, its complete lines that are not records, and its
/// last line if the file ends mid-line.
fn lines_of(path: &Path) -> (Vec<Value>, usize, Option<String>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut parts: Vec<&str> = text.split('\n').collect();
    let last = parts.pop().unwrap();
    let torn = (!last.is_empty()).then(|| last.to_owned());
    let parsed: Vec<Option<Value>> = parts
        .iter()
        .filter(|l| !l.is_empty())
        .map(|l| serde_json::from_str(l).ok())
        .collect();
    let bad = parsed.iter().filter(|p| p.is_none()).count();
    (parsed.into_iter().flatten().collect(), bad, torn)
}

/// Every record and the skipped lines through `GET /api/v1/audit`.
fn read_all(serve: &Serve) -> (usize, u64) {
    let (mut records, mut skipped, mut cursor) = (0, 0, String::new());
    loop {
        let page = serve.get(&format!("/api/v1/audit?limit=1000{cursor}"), ADMIN);
        assert_eq!(page.status, 200, "{}", page.text());
        let page = page.json();
        records += page["records"].as_array().unwrap().len();
        skipped += page["skipped_lines"].as_u64().unwrap();
        match page["next_cursor"].as_str() {
            Some(c) => cursor = format!("&cursor={c}"),
            None => return (records, skipped),
        }
    }
}

/// SIGKILL while two clients keep posting: every request answered before
/// the kill has its record, at most the last line is torn, and the reader
/// of the restarted daemon skips and counts it. A line torn mid-record
/// (as a power cut can leave it) is ended on restart and counted once.
#[test]
fn a_sigkill_mid_write_loses_no_answered_record_and_tears_at_most_the_last_line() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let serve = Serve::start(&data);
    let (acked_tx, acked_rx) = mpsc::channel::<()>();
    let clients: Vec<_> = (0..2)
        .map(|_| {
            let (addr, acked) = (serve.addr, acked_tx.clone());
            std::thread::spawn(move || {
                let mut answered = 0usize;
                while let Some(status) = post_auth(addr) {
                    assert_eq!(status, 200);
                    answered += 1;
                    let _ = acked.send(());
                }
                answered
            })
        })
        .collect();
    drop(acked_tx);
    // Kill once 300 requests have been answered, while both still post.
    for _ in 0..300 {
        acked_rx
            .recv_timeout(DEADLINE)
            .expect("answers keep coming");
    }
    let mut serve = serve;
    serve.signal(nix::sys::signal::Signal::SIGKILL);
    let _ = serve.child.wait();
    let answered: usize = clients.into_iter().map(|c| c.join().unwrap()).sum();
    drop(serve);

    let path = data.join("audit.jsonl");
    let (records, bad, torn) = lines_of(&path);
    assert_eq!(bad, 0, "only the last line may be torn");
    let logins = records
        .iter()
        .filter(|r| r["route"] == "/api/v1/auth" && r["status"] == 200)
        .count();
    assert!(
        logins >= answered,
        "{answered} requests were answered but only {logins} records are on disk"
    );
    eprintln!(
        "sigkill: {answered} answered, {} records, torn final line: {}",
        records.len(),
        torn.is_some()
    );

    // The restarted daemon ends a torn line and its reader counts it.
    let serve = Serve::start(&data);
    let (seen, skipped) = read_all(&serve);
    assert_eq!(seen, records.len());
    assert_eq!(skipped, u64::from(torn.is_some()));
    drop(serve);

    // Cut the last record in half, as a crash of the disk's cache can
    // leave it (a record has one `}`, at its end).
    let text = std::fs::read_to_string(&path).unwrap();
    let end = text.rfind("}\n").unwrap() + 2;
    let start = text[..end - 1].rfind('\n').map_or(0, |i| i + 1);
    std::fs::write(&path, &text[..start + (end - start) / 2]).unwrap();
    let serve = Serve::start(&data);
    assert_eq!(post_auth(serve.addr), Some(200));
    let (seen, skipped) = read_all(&serve);
    assert_eq!(skipped, 1, "the cut line is skipped and counted once");
    assert_eq!(seen, records.len(), "one record cut, one new");
    let (after, bad, torn) = lines_of(&path);
    assert_eq!((bad, torn), (1, None));
    assert_eq!(after.last().unwrap()["route"], "/api/v1/auth");
}
