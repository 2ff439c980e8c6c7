//! TLS with real peers (docs/security.md): `serve` and `node serve` over
//! HTTPS against curl and `openssl s_client`, plain HTTP on the TLS port
//! refused, a certificate and key that do not belong together refused at
//! start, a non-loopback bind without TLS refused (inside a network
//! namespace of the test's own), and the controller's pinned node links
//! refusing a wrong certificate before any token leaves.
//!
//! curl and openssl are the peers: without them a test skips, unless `CI`
//! is set, where it fails.

mod cert_support;
mod peer_support;

use cert_support::{Made, certs_make};

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const TOKEN: &str = "tls-test-token-0123456789abcdef";
const BIN: &str = env!("CARGO_BIN_EXE_lightstage");

/// A running daemon, killed when dropped.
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

/// The first of `tools` not on PATH, as a reason to skip.
fn missing_tool(tools: &[&str]) -> Option<String> {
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

/// Starts `lightstage ARGS...` with the token and waits for its
/// `listening on` line; returns it with the log lines before that line.
fn spawn_listening(command: &mut Command, prefix: &str) -> (Daemon, Vec<String>) {
    let mut child = command
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the daemon starts");
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut before = Vec::new();
    let listening = format!("{prefix}: listening on ");
    let addr = loop {
        let line = match lines.next() {
            Some(Ok(line)) => line,
            _ => panic!("the daemon ended before listening: {before:#?}"),
        };
        if let Some(rest) = line.strip_prefix(&listening) {
            break rest.split_whitespace().next().unwrap().parse().unwrap();
        }
        before.push(line);
    };
    std::thread::spawn(move || for _ in lines.map_while(Result::ok) {});
    (Daemon { child, addr }, before)
}

/// Runs `command`, which must refuse to start: returns its log. Should it
/// listen instead, it is killed and the test fails (rather than waiting
/// on a daemon that never ends).
fn refused_at_start(command: &mut Command) -> String {
    let mut child = command
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the command runs");
    let mut log = String::new();
    for line in BufReader::new(child.stderr.take().unwrap())
        .lines()
        .map_while(Result::ok)
    {
        if line.contains(": listening on ") {
            let _ = child.kill();
            let _ = child.wait();
            panic!("it started instead of refusing: {log}{line}");
        }
        log.push_str(&line);
        log.push('\n');
    }
    let status = child.wait().unwrap();
    assert!(!status.success(), "it exited 0: {log}");
    log
}

fn serve_tls(data: &Path, made: &Made) -> (Daemon, Vec<String>) {
    let mut command = Command::new(BIN);
    command
        .args(["serve", "--sim", "--bind", "127.0.0.1:0", "--data"])
        .arg(data)
        .arg("--tls-cert")
        .arg(&made.cert)
        .arg("--tls-key")
        .arg(&made.key);
    spawn_listening(&mut command, "lightstage")
}

/// `curl` with the made certificate as its CA; returns (status, body).
/// It gives up after 5 s, half the server's handshake timeout: a server
/// whose accepts waited on another client's handshake would fail it.
/// It sends the daemon's token, as every read but `/live` needs one.
fn curl(made: &Made, addr: SocketAddr, version: &[&str], path: &str) -> (String, String) {
    let out = Command::new("curl")
        .args(["-sS", "--max-time", "5", "--cacert"])
        .arg(&made.cert)
        .args(["-H", &format!("Authorization: Bearer {TOKEN}")])
        .args(version)
        .args(["-w", "\n%{http_code}"])
        .arg(format!("https://localhost:{}{path}", addr.port()))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "curl {version:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let (body, status) = text.rsplit_once('\n').unwrap();
    (status.to_owned(), body.to_owned())
}

/// `openssl s_client` with one protocol version; returns its output.
fn s_client(made: &Made, addr: SocketAddr, version: &str) -> String {
    let out = Command::new("openssl")
        .args(["s_client", "-connect", &addr.to_string(), version])
        .args([
            "-servername",
            "localhost",
            "-verify_return_error",
            "-CAfile",
        ])
        .arg(&made.cert)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "openssl s_client {version}: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

/// Sends a plain HTTP request to `addr` and returns every byte that came
/// back before the server closed the connection.
fn plain_http(addr: SocketAddr) -> Vec<u8> {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    stream
        .write_all(b"GET /api/v1/health HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .unwrap();
    let mut got = Vec::new();
    // EOF (or a reset) ends it; a timeout would mean the server kept the
    // connection open, which the caller's assertion then reports.
    let _ = stream.read_to_end(&mut got);
    got
}

#[test]
fn serve_speaks_tls_1_2_and_1_3_to_curl_and_openssl_and_refuses_plain_http() {
    if !peer_support::peer_present("TLS", missing_tool(&["curl", "openssl"])) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let made = certs_make(&dir.path().join("certs"));
    let (daemon, log) = serve_tls(&dir.path().join("data"), &made);
    assert!(
        log.iter()
            .any(|l| l.contains(&format!("TLS certificate sha256 {}", made.sha256))),
        "the daemon logs the fingerprint it serves: {log:#?}"
    );
    // A client that connects and says nothing holds no one else up: its
    // handshake waits in a task of its own.
    let silent = TcpStream::connect(daemon.addr).unwrap();
    for version in [&["--tlsv1.2", "--tls-max", "1.2"][..], &["--tlsv1.3"][..]] {
        let (status, body) = curl(&made, daemon.addr, version, "/api/v1/health");
        assert_eq!(status, "200", "{version:?}: {body}");
        assert!(body.contains("\"dome\""), "{body}");
    }
    // The console's files over HTTPS.
    let (status, body) = curl(&made, daemon.addr, &[], "/");
    assert_eq!(status, "200");
    assert!(
        body.contains("<html") || body.contains("<!doctype"),
        "{body}"
    );
    for (flag, protocol) in [("-tls1_2", "TLSv1.2"), ("-tls1_3", "TLSv1.3")] {
        let text = s_client(&made, daemon.addr, flag);
        assert!(
            text.contains(&format!("Protocol  : {protocol}"))
                || text.contains(&format!("New, {protocol}")),
            "{flag}: {text}"
        );
        assert!(
            text.contains("Verify return code: 0 (ok)"),
            "{flag}: {text}"
        );
    }
    // Plain HTTP to the TLS port: no HTTP answer, the connection closed.
    let got = plain_http(daemon.addr);
    assert!(
        !got.starts_with(b"HTTP/"),
        "plain HTTP was answered: {:?}",
        String::from_utf8_lossy(&got)
    );
    let out = Command::new("curl")
        .args(["-sS", "--max-time", "20"])
        .arg(format!("http://{}/api/v1/health", daemon.addr))
        .output()
        .unwrap();
    assert!(!out.status.success(), "curl over plain HTTP succeeded");
    drop(silent);
}

#[test]
fn a_key_that_is_not_the_certificates_is_refused_at_start_naming_both_files() {
    let dir = tempfile::tempdir().unwrap();
    let a = certs_make(&dir.path().join("a"));
    let b = certs_make(&dir.path().join("b"));
    for role in [&["serve", "--sim"][..], &["node", "serve"][..]] {
        let err = refused_at_start(
            Command::new(BIN)
                .args(role)
                .args(["--bind", "127.0.0.1:0", "--data"])
                .arg(dir.path().join("data"))
                .arg("--tls-cert")
                .arg(&a.cert)
                .arg("--tls-key")
                .arg(&b.key),
        );
        assert!(err.contains(&a.cert.display().to_string()), "{err}");
        assert!(err.contains(&b.key.display().to_string()), "{err}");
        assert!(err.contains("is not the key of"), "{err}");
    }
}

/// `lightstage ARGS...` inside a network namespace of its own
/// (`tests/netns/run.sh`: 192.0.2.1 and 192.0.2.2 on a veth pair).
fn in_netns(args: &[&str], data: &Path) -> Command {
    let mut command = Command::new(peer_support::repo().join("tests/netns/run.sh"));
    command.arg(BIN).args(args).arg("--data").arg(data);
    command
}

#[test]
fn a_non_loopback_bind_needs_tls_or_insecure_http_which_warns() {
    let why = peer_support::missing(&["unshare", "ip"]);
    if !peer_support::peer_present("non-loopback bind", why) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    for role in [&["serve", "--sim"][..], &["node", "serve"][..]] {
        let mut args = role.to_vec();
        args.extend(["--bind", "192.0.2.1:0"]);
        let err = refused_at_start(&mut in_netns(&args, &data));
        assert!(
            err.contains("bind 192.0.2.1:0 (flag) is reachable"),
            "{err}"
        );
        assert!(err.contains("--insecure-http"), "{err}");
        args.push("--insecure-http");
        let prefix = if role[0] == "node" {
            "lightstage node"
        } else {
            "lightstage"
        };
        let (daemon, log) = spawn_listening(&mut in_netns(&args, &data), prefix);
        assert_eq!(daemon.addr.ip().to_string(), "192.0.2.1");
        assert!(
            log.iter()
                .any(|l| l.contains("serving plain HTTP on 192.0.2.1:0 to other hosts")),
            "{role:?}: no warning: {log:#?}"
        );
    }
    // With TLS, the same bind starts without the warning.
    let made = certs_make(&dir.path().join("certs"));
    let (cert, key) = (
        made.cert.display().to_string(),
        made.key.display().to_string(),
    );
    let args = ["serve", "--sim", "--bind", "192.0.2.1:0"];
    let tls = ["--tls-cert", &cert, "--tls-key", &key];
    let args: Vec<&str> = args.iter().chain(&tls).copied().collect();
    let (_daemon, log) = spawn_listening(&mut in_netns(&args, &data), "lightstage");
    assert!(!log.iter().any(|l| l.contains("plain HTTP")), "{log:#?}");
}

/// What a TLS listener standing in for a node saw: the requests it
/// answered, and every byte it read over TLS.
#[derive(Debug, Default)]
struct Seen {
    requests: usize,
    bytes: Vec<u8>,
}

/// A TLS server on loopback with `made`'s certificate that records what
/// it receives and answers every request `200 {}` with the node's info.
fn recording_node(made: &Made) -> (SocketAddr, Arc<Mutex<Seen>>) {
    let config = rustls_config(&made.cert, &made.key);
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let seen = Arc::new(Mutex::new(Seen::default()));
    let record = Arc::clone(&seen);
    std::thread::spawn(move || {
        for tcp in listener.incoming().map_while(Result::ok) {
            let _ = tcp.set_read_timeout(Some(Duration::from_secs(10)));
            let conn = rustls::ServerConnection::new(Arc::clone(&config)).unwrap();
            let mut stream = rustls::StreamOwned::new(conn, tcp);
            let mut buf = [0u8; 4096];
            loop {
                match stream.read(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        let mut seen = record.lock().unwrap();
                        seen.bytes.extend_from_slice(&buf[..n]);
                        if seen.bytes.windows(4).any(|w| w == b"\r\n\r\n") {
                            seen.requests += 1;
                            drop(seen);
                            let body = br#"{"error":"not_found","message":"stand-in"}"#;
                            let head = format!(
                                "HTTP/1.1 404 Not Found\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
                                body.len()
                            );
                            let _ = stream.write_all(head.as_bytes());
                            let _ = stream.write_all(body);
                            let _ = stream.flush();
                            break;
                        }
                    }
                }
            }
        }
    });
    (addr, seen)
}

/// A rustls server configuration from PEM files (the stand-in's own, so
/// the test does not go through the code it checks).
fn rustls_config(cert: &Path, key: &Path) -> Arc<rustls::ServerConfig> {
    use rustls::pki_types::pem::PemObject;
    let chain = rustls::pki_types::CertificateDer::pem_file_iter(cert)
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap();
    let key = rustls::pki_types::PrivateKeyDer::from_pem_file(key).unwrap();
    let provider = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    Arc::new(
        rustls::ServerConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_no_client_auth()
            .with_single_cert(chain, key)
            .unwrap(),
    )
}

#[test]
fn a_wrong_pin_refuses_the_node_before_any_token_is_sent() {
    use lightstage_capture::node_client::{NodeClient, NodeError};
    let dir = tempfile::tempdir().unwrap();
    let node_cert = certs_make(&dir.path().join("node"));
    let other = certs_make(&dir.path().join("other"));
    let (addr, seen) = recording_node(&node_cert);
    let url = format!("https://127.0.0.1:{}", addr.port());
    let timeout = Duration::from_secs(10);

    // Pinned to another certificate: refused, naming the node and both
    // fingerprints, and the stand-in read not one byte of a request.
    let client = NodeClient::new("node-7", &url, Some(&other.sha256), TOKEN);
    let err = client.info(timeout).unwrap_err();
    assert!(matches!(err, NodeError::Tls { .. }), "{err:?}");
    let text = err.to_string();
    assert!(text.contains("node node-7"), "{text}");
    assert!(text.contains(&node_cert.sha256), "{text}");
    assert!(text.contains(&other.sha256), "{text}");
    // The take readers: the same refusal.
    let pin = lightstage_schemas::nodes::parse_tls_sha256(&other.sha256).unwrap();
    let store = lightstage_take::remote::HttpStore::with_pin(
        &url,
        "t1",
        Some(TOKEN),
        Some(("node-7", pin)),
    )
    .unwrap();
    use lightstage_take::store::TakeStore;
    let err = store.file_len("take.json").unwrap_err().to_string();
    assert!(
        err.contains(&node_cert.sha256) && err.contains(&other.sha256),
        "{err}"
    );
    {
        let seen = seen.lock().unwrap();
        assert_eq!(seen.requests, 0, "{seen:?}");
        assert!(
            seen.bytes.is_empty(),
            "{:?}",
            String::from_utf8_lossy(&seen.bytes)
        );
    }
    // https:// without a pin: refused before connecting.
    let err = NodeClient::new("node-7", &url, None, TOKEN)
        .info(timeout)
        .unwrap_err();
    assert!(err.to_string().contains("no tls_sha256"), "{err}");
    assert!(seen.lock().unwrap().bytes.is_empty());

    // The right pin (in openssl's colon form): the request, token and
    // all, reaches the node, so the empty record above was no accident.
    let colons = node_cert
        .sha256
        .as_bytes()
        .chunks(2)
        .map(|c| std::str::from_utf8(c).unwrap().to_ascii_uppercase())
        .collect::<Vec<_>>()
        .join(":");
    let client = NodeClient::new("node-7", &url, Some(&colons), TOKEN);
    let err = client.info(timeout).unwrap_err();
    assert!(
        matches!(err, NodeError::Refused { status: 404, .. }),
        "{err:?}"
    );
    let seen = seen.lock().unwrap();
    let text = String::from_utf8_lossy(&seen.bytes).to_ascii_lowercase();
    assert!(
        text.contains(&format!(
            "authorization: bearer {}",
            TOKEN.to_ascii_lowercase()
        )),
        "{text}"
    );
}

#[test]
fn a_node_served_over_tls_answers_its_pinned_controller() {
    use lightstage_capture::node_client::NodeClient;
    let dir = tempfile::tempdir().unwrap();
    let made = certs_make(&dir.path().join("certs"));
    let mut command = Command::new(BIN);
    command
        .args(["node", "serve", "--bind", "127.0.0.1:0", "--data"])
        .arg(dir.path().join("node"))
        .arg("--tls-cert")
        .arg(&made.cert)
        .arg("--tls-key")
        .arg(&made.key);
    let (node, _) = spawn_listening(&mut command, "lightstage node");
    let url = format!("https://127.0.0.1:{}", node.addr.port());
    let info = NodeClient::new("node-1", &url, Some(&made.sha256), TOKEN)
        .info(Duration::from_secs(10))
        .unwrap();
    assert!(info.software_version.starts_with("lightstage "), "{info:?}");
    // A wrong token is the node's 401, over TLS.
    let err = NodeClient::new(
        "node-1",
        &url,
        Some(&made.sha256),
        "wrong-token-0123456789abc",
    )
    .info(Duration::from_secs(10))
    .unwrap_err();
    assert!(err.to_string().contains("401"), "{err}");
}
