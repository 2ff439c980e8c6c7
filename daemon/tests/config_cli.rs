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
