//! The daemons' config file (`--config F`, docs/config.md): `serve` takes
//! every setting from it, flags over environment over file; JSON log
//! lines; `config show` names each value's source and redacts secrets;
//! unknown or misplaced keys are refused naming the key and the line.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

fn lightstage() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_lightstage"));
    // The machine's own environment must not leak into these runs.
    for (k, _) in std::env::vars() {
        if k.starts_with("LIGHTSTAGE_") || k.starts_with("AWS_") {
            c.env_remove(k);
        }
    }
    c
}

#[test]
fn serve_takes_its_settings_from_the_file_with_flags_on_top_and_logs_json() {
    let dir = tempfile::tempdir().unwrap();
    let token = "a-token-from-a-file-0123456789";
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, format!("{token}\n")).unwrap();
    let data = dir.path().join("data");
    let config = dir.path().join("config.toml");
    std::fs::write(
        &config,
        format!(
            "bind = \"127.0.0.1:1\"\ndata = {data:?}\ntoken_file = {token_file:?}\n\
             log_format = \"json\"\nsim = true\n\n[limits]\npreviews_per_s = 3\n"
        ),
    )
    .unwrap();
    // The flag's bind beats the file's (port 1 would be refused).
    let mut child = lightstage()
        .args(["serve", "--config"])
        .arg(&config)
        .args(["--bind", "127.0.0.1:0"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut seen = Vec::new();
    let addr: std::net::SocketAddr = loop {
        let Some(Ok(line)) = lines.next() else {
            let _ = child.kill();
            panic!("the daemon ended before listening: {seen:?}");
        };
        let v: serde_json::Value =
            serde_json::from_str(&line).unwrap_or_else(|e| panic!("not a JSON line ({e}): {line}"));
        assert!(v["ts_unix_ns"].as_u64().unwrap() > 0, "{line}");
        assert_eq!(v["source"], "lightstage", "{line}");
        let message = v["message"].as_str().unwrap().to_owned();
        seen.push(message.clone());
        if let Some(rest) = message.strip_prefix("listening on ") {
            break rest.split_whitespace().next().unwrap().parse().unwrap();
        }
    };
    assert!(
        seen.iter()
            .any(|m| m.contains(&token_file.display().to_string())),
        "the token's source is logged: {seen:?}"
    );
    assert!(!seen.iter().any(|m| m.contains(token)), "{seen:?}");
    // The file's token opens the API; another does not.
    let auth = |t: &str| {
        ureq::post(&format!("http://{addr}/api/v1/auth"))
            .header("Authorization", &format!("Bearer {t}"))
            .send_empty()
            .map(|r| r.status().as_u16())
            .unwrap_or_else(|e| match e {
                ureq::Error::StatusCode(c) => c,
                other => panic!("{other}"),
            })
    };
    assert_eq!(auth(token), 200);
    assert_eq!(auth("the-wrong-token-0123456789"), 401);
    // The takes live where the file says.
    assert!(data.join("takes").is_dir(), "{}", data.display());
    let _ = child.kill();
    let _ = child.wait();
}

#[test]
fn config_show_names_each_source_and_redacts_secrets() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("config.toml");
    std::fs::write(
        &config,
        "sim = true\nbind = \"127.0.0.1:9100\"\ndata = \"/srv/a\"\n",
    )
    .unwrap();
    let out = lightstage()
        .args(["config", "show", "--json", "--config"])
        .arg(&config)
        .env("LIGHTSTAGE_DATA", "/srv/from-env")
        .env("AWS_SECRET_ACCESS_KEY", "do-not-print-me")
        .env("LIGHTSTAGE_TOKEN", "nor-me-0123456789abcdef")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        !text.contains("do-not-print-me") && !text.contains("nor-me"),
        "{text}"
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let get = |key: &str| {
        v["settings"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["key"] == key)
            .cloned()
            .unwrap_or_else(|| panic!("no {key}: {v}"))
    };
    let file = config.display().to_string();
    assert_eq!(get("bind")["value"], "127.0.0.1:9100");
    assert_eq!(get("bind")["source"], format!("{file} line 2"));
    assert_eq!(get("data")["value"], "/srv/from-env");
    assert_eq!(get("data")["source"], "environment LIGHTSTAGE_DATA");
    assert_eq!(get("log_format")["source"], "default");
    assert_eq!(get("tokens_file")["value"], "/srv/from-env/tokens.json");
    assert_eq!(get("tokens_file")["source"], "default");
    assert_eq!(v["environment"]["AWS_SECRET_ACCESS_KEY"], "<redacted>");
    assert_eq!(v["config_file"], file);
}

#[test]
fn unknown_and_misplaced_keys_are_refused_naming_the_key_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("config.toml");
    std::fs::write(&config, "sim = true\n# a comment\nbnd = \"127.0.0.1:0\"\n").unwrap();
    let out = lightstage()
        .args(["serve", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let want = format!("{} line 3: unknown key `bnd`", config.display());
    assert!(err.contains(&want), "{err}");

    std::fs::write(&config, "data = \"/tmp/x\"\ndome = \"dome.json\"\n").unwrap();
    let out = lightstage()
        .args(["node", "serve", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let want = format!(
        "{} line 2: `dome` is for `lightstage serve`",
        config.display()
    );
    assert!(err.contains(&want), "{err}");

    // A --config that does not exist is an error, not a silent default.
    let out = lightstage()
        .args(["serve", "--sim", "--config", "/nonexistent/lightstage.toml"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("/nonexistent/lightstage.toml"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Without a dome from anywhere, serve says where one can come from.
    let out = lightstage()
        .args(["serve", "--config"])
        .arg({
            std::fs::write(&config, "data = \"/tmp/x\"\n").unwrap();
            &config
        })
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("needs a dome") && err.contains("--sim"),
        "{err}"
    );
}

/// Under systemd (`Type=notify`, `WatchdogSec=`), `serve` says `READY=1`
/// once its API listens, keeps `STATUS=` current, and its supervision
/// loop itself sends `WATCHDOG=1` at least every half `WatchdogSec`; when
/// that loop wedges (a test-only fault), the pings stop (issue 29).
#[test]
fn serve_notifies_systemd_ready_then_watchdog_until_its_loop_wedges() {
    use std::os::unix::net::UnixDatagram;
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    let socket_path = dir.path().join("notify");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    let watchdog = Duration::from_secs(2);
    let data = dir.path().join("data");
    let mut child = lightstage()
        .args(["serve", "--sim", "--bind", "127.0.0.1:0", "--data"])
        .arg(&data)
        .args(["--wedge-supervision-after", "5"])
        .env("NOTIFY_SOCKET", &socket_path)
        .env("WATCHDOG_USEC", watchdog.as_micros().to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let log = std::thread::spawn(move || {
        BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<_>>()
    });
    let mut buf = [0u8; 4096];
    let mut next = |timeout: Duration| -> Option<(Instant, String)> {
        socket.set_read_timeout(Some(timeout)).unwrap();
        let n = socket.recv(&mut buf).ok()?;
        Some((
            Instant::now(),
            String::from_utf8_lossy(&buf[..n]).into_owned(),
        ))
    };
    // Everything before READY=1 (the first pings) is allowed; READY names
    // the address, which answers at once.
    let ready = loop {
        let (_, m) = next(Duration::from_secs(60)).expect("READY=1 within a minute");
        if m.starts_with("READY=1") {
            break m;
        }
    };
    let addr = ready
        .split("listening on ")
        .nth(1)
        .and_then(|a| a.split_whitespace().next())
        .expect("READY's status names the address")
        .to_owned();
    let token = std::fs::read_to_string(data.join("token")).unwrap();
    let health = ureq::get(&format!("http://{addr}/api/v1/health"))
        .header("Authorization", &format!("Bearer {}", token.trim()))
        .call()
        .expect("the API answers once READY=1 is sent");
    assert_eq!(health.status().as_u16(), 200);
    // Pings until the wedge, never further apart than half WatchdogSec
    // plus the scheduler's slack (systemd acts only past WatchdogSec).
    let mut pings = Vec::new();
    let mut statuses = Vec::new();
    let give_up = Instant::now() + Duration::from_secs(60);
    while let Some((at, m)) = next(watchdog * 2) {
        assert!(at < give_up, "the pings never stopped");
        if m == "WATCHDOG=1" {
            pings.push(at);
        } else if let Some(s) = m.strip_prefix("STATUS=") {
            statuses.push(s.to_owned());
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    let log = log.join().unwrap();
    assert!(pings.len() >= 3, "{} pings: {log:?}", pings.len());
    let widest = pings.windows(2).map(|w| w[1] - w[0]).max().unwrap();
    assert!(widest < watchdog, "pings {widest:?} apart");
    assert!(
        statuses.iter().any(|s| s.contains("devices present")),
        "{statuses:?}"
    );
    // The loop wedged: the last ping came, then none for twice WatchdogSec.
    assert!(
        log.iter().any(|l| l.contains("wedged on purpose")),
        "{log:?}"
    );
}

/// `node serve` under systemd: `READY=1` once it listens, then pings with
/// its status from its own thread.
#[test]
fn node_serve_notifies_ready_then_pings() {
    use std::os::unix::net::UnixDatagram;
    use std::time::Duration;
    let dir = tempfile::tempdir().unwrap();
    let socket_path = dir.path().join("notify");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let mut child = lightstage()
        .args(["node", "serve", "--bind", "127.0.0.1:0", "--data"])
        .arg(dir.path().join("data"))
        .env("NOTIFY_SOCKET", &socket_path)
        .env("WATCHDOG_USEC", "1000000")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 1024];
    let mut messages = Vec::new();
    while messages.len() < 4 {
        let Ok(n) = socket.recv(&mut buf) else { break };
        messages.push(String::from_utf8_lossy(&buf[..n]).into_owned());
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(
        messages[0].starts_with("READY=1\nSTATUS=listening on 127.0.0.1:"),
        "{messages:?}"
    );
    assert!(messages.contains(&"WATCHDOG=1".to_string()), "{messages:?}");
    assert!(
        messages.contains(&"STATUS=idle".to_string()),
        "{messages:?}"
    );
}
