//! `serve --retain POLICY` as the binary takes it (no object store needed:
//! every case here is refused or printed before a bucket is reached):
//! the flag, the variable and the file's key, their errors naming the
//! field, the limit or the line, and `config show`.

use std::process::{Command, Output};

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

fn refused(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn retain_without_offload_is_refused_at_start_naming_where_it_was_set() {
    let data = tempfile::tempdir().unwrap();
    let out = lightstage()
        .args([
            "serve",
            "--sim",
            "--bind",
            "127.0.0.1:0",
            "--retain",
            "age=7d",
        ])
        .arg("--data")
        .arg(data.path())
        .output()
        .unwrap();
    let err = refused(&out);
    assert!(err.contains("retain (flag) needs offload"), "{err}");
    let out = lightstage()
        .args(["serve", "--sim", "--bind", "127.0.0.1:0"])
        .arg("--data")
        .arg(data.path())
        .env("LIGHTSTAGE_RETAIN", "floor=10G")
        .output()
        .unwrap();
    let err = refused(&out);
    assert!(
        err.contains("retain (environment LIGHTSTAGE_RETAIN) needs offload"),
        "{err}"
    );
    // Nothing was served, nothing deleted: no takes directory holds a take.
    assert!(
        !data.path().join("takes").exists() || {
            std::fs::read_dir(data.path().join("takes"))
                .unwrap()
                .next()
                .is_none()
        }
    );
}

#[test]
fn a_bad_policy_is_one_line_naming_the_field_and_the_limit() {
    for (policy, want) in [
        (
            "age=7y",
            "retain: age \"7y\": expected a whole number of s, m (minutes), h, d or w, from 1s to 36500d",
        ),
        (
            "floor=0",
            "retain: floor \"0\": expected a whole number of bytes",
        ),
        (
            "size=1G",
            "retain: retain \"size=1G\": expected keys age and floor",
        ),
    ] {
        let out = lightstage()
            .args([
                "serve",
                "--sim",
                "--offload",
                "s3://b/p",
                "--retain",
                policy,
            ])
            .output()
            .unwrap();
        let err = refused(&out);
        assert!(err.contains(want), "{policy}: {err}");
        assert!(err.contains("--retain"), "{policy}: {err}");
    }
}

#[test]
fn the_file_key_is_shown_with_its_source_and_refused_by_node_serve() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("config.toml");
    std::fs::write(
        &config,
        "sim = true\noffload = \"s3://takes/dome\"\nretain = \"floor=200G,age=7d\"\n",
    )
    .unwrap();
    let out = lightstage()
        .args(["config", "show", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let line = format!(
        "retain = \"age=1w,floor=200G\"  # {} line 3",
        config.display()
    );
    assert!(text.contains(&line), "{text}");
    // The environment wins over the file.
    let out = lightstage()
        .args(["config", "show", "--json", "--config"])
        .arg(&config)
        .env("LIGHTSTAGE_RETAIN", "age=36h")
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let entry = v["settings"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["key"] == "retain")
        .cloned()
        .unwrap();
    assert_eq!(entry["value"], "age=36h");
    assert_eq!(entry["source"], "environment LIGHTSTAGE_RETAIN");
    // A bad value in the file names its line.
    std::fs::write(
        &config,
        "offload = \"s3://takes/dome\"\n\nretain = \"floor=200X\"\n",
    )
    .unwrap();
    let out = lightstage()
        .args(["config", "show", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    let err = refused(&out);
    assert!(
        err.contains(&format!(
            "{} line 3: retain: floor \"200X\"",
            config.display()
        )),
        "{err}"
    );
    // A node's parts are not retention's.
    let node = dir.path().join("node.toml");
    std::fs::write(
        &node,
        "data = \"/d\"\noffload = \"s3://takes/dome\"\nretain = \"age=7d\"\n",
    )
    .unwrap();
    let out = lightstage()
        .args(["config", "show", "--node", "--config"])
        .arg(&node)
        .output()
        .unwrap();
    let err = refused(&out);
    assert!(
        err.contains("line 3: `retain` is for `lightstage serve`"),
        "{err}"
    );
}

#[test]
fn serve_help_describes_the_policy() {
    let out = lightstage().args(["serve", "--help"]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("--retain <POLICY>"), "{text}");
    assert!(text.contains("age=7d,floor=200G"), "{text}");
}
