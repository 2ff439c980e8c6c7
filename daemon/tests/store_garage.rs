//! Takes in object storage against a real S3 server: Garage on 127.0.0.1
//! (`tests/garage/start-garage.sh`, then `. /tmp/lightstage-garage/env`).
//! Without its settings in the environment every test skips with a
//! message; with `CI` set they fail instead. The tests run one at a time
//! (one of them kills and restarts the server), each under its own prefix.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use lightstage_store::push::PushOptions;
use lightstage_store::{Bucket, S3Url, StoreError};
use lightstage_take::TakeReader;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStoreExt, PutPayload};

static SERIAL: Mutex<()> = Mutex::new(());

struct Garage {
    dir: PathBuf,
    bucket: String,
    _serial: MutexGuard<'static, ()>,
}

/// The server, or `None` (a skip) when its settings are not in the
/// environment; with `CI` set that is a failure.
fn garage(test: &str) -> Option<Garage> {
    let serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let bucket = std::env::var("LIGHTSTAGE_S3_BUCKET")
        .ok()
        .filter(|b| !b.is_empty());
    let endpoint = std::env::var("AWS_ENDPOINT_URL")
        .ok()
        .filter(|b| !b.is_empty());
    let (Some(bucket), Some(_)) = (bucket, endpoint) else {
        assert!(
            std::env::var_os("CI").is_none(),
            "{test}: CI is set but Garage is not: run tests/garage/start-garage.sh and source /tmp/lightstage-garage/env"
        );
        eprintln!(
            "{test}: skipped: no Garage (run tests/garage/start-garage.sh and source /tmp/lightstage-garage/env)"
        );
        return None;
    };
    let g = Garage {
        dir: std::env::var("GARAGE_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|_| PathBuf::from("/tmp/lightstage-garage")),
        bucket,
        _serial: serial,
    };
    // A test that killed the server and then failed leaves it down.
    if !g.running() {
        g.start();
    }
    Some(g)
}

impl Garage {
    fn pid(&self) -> Option<i32> {
        std::fs::read_to_string(self.dir.join("pid"))
            .ok()?
            .trim()
            .parse()
            .ok()
    }

    fn running(&self) -> bool {
        self.pid().is_some_and(alive)
    }

    /// SIGKILLs the server and waits until it is gone (or a zombie: its
    /// new parent reaps it in its own time).
    fn kill(&self) {
        let pid = self.pid().expect("garage's pid file");
        assert!(kill_pid(pid, 9), "kill -9 {pid}");
        let deadline = Instant::now() + Duration::from_secs(10);
        while alive(pid) {
            assert!(
                Instant::now() < deadline,
                "garage (pid {pid}) survived SIGKILL"
            );
            std::thread::yield_now();
        }
    }

    fn start(&self) {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/garage/start-garage.sh");
        let out = Command::new(script)
            .env("GARAGE_DIR", &self.dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "start-garage.sh: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    fn bucket(&self) -> Bucket {
        Bucket::from_env(&self.bucket).unwrap()
    }

    /// A prefix no other test or run uses.
    fn prefix(&self, test: &str) -> S3Url {
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap()
            .as_nanos();
        S3Url::parse(&format!(
            "s3://{}/tests/{test}-{}-{nanos}",
            self.bucket,
            std::process::id()
        ))
        .unwrap()
    }
}

/// Whether `pid` is a live process: it exists and is not a zombie.
fn alive(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| {
            // `pid (comm) S ...`: the state follows the last `)`.
            let state = stat.rsplit_once(')')?.1.trim_start().chars().next()?;
            Some(state != 'Z' && state != 'X')
        })
        .unwrap_or(false)
}

/// kill(2) through the `kill` command (the crate forbids unsafe code).
fn kill_pid(pid: i32, signal: i32) -> bool {
    Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(pid.to_string())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn lightstage() -> Command {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
}

/// A simulated take of 4 cameras; at `scale` 1/16 its frame files are
/// about 11 MB each, so they go up as multipart uploads.
fn capture(out: &Path, seconds: &str, scale: &str) -> PathBuf {
    let run = lightstage()
        .args([
            "capture",
            "--sim",
            "--pattern",
            "group5",
            "--seconds",
            seconds,
        ])
        .args(["--cameras", "0,1,2,3", "--scale", scale, "--quiet", "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(summary["state"], "complete", "{summary}");
    PathBuf::from(summary["take"].as_str().unwrap())
}

fn take_id(dir: &Path) -> String {
    dir.file_name().unwrap().to_str().unwrap().to_owned()
}

/// Every file of a take directory that a push sends, relative, sorted.
fn pushed_files(dir: &Path) -> Vec<String> {
    fn walk(root: &Path, rel: &str, out: &mut Vec<String>) {
        for e in std::fs::read_dir(root.join(rel)).unwrap() {
            let e = e.unwrap();
            let name = e.file_name().into_string().unwrap();
            let r = if rel.is_empty() {
                name
            } else {
                format!("{rel}/{name}")
            };
            if !lightstage_store::layout::is_pushed(&r) {
                continue;
            }
            if e.file_type().unwrap().is_dir() {
                walk(root, &r, out);
            } else {
                out.push(r);
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, "", &mut out);
    out.sort();
    out
}

fn run_ok(cmd: &mut Command) -> serde_json::Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn run_err(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        !out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8(out.stderr).unwrap()
}

#[test]
fn a_push_killed_midway_completes_when_run_again_and_pulls_back_byte_identical() {
    let Some(g) = garage("kill_push") else { return };
    let tmp = tempfile::tempdir().unwrap();
    let take = capture(tmp.path(), "3", "1/16");
    let dest = g.prefix("kill-push");
    let take_url = dest.join(&take_id(&take));
    let bucket = g.bucket();

    // Capped at 4 MB/s, the push takes seconds: SIGKILL it once it has
    // completed an object and sent a whole 8 MiB part (so a multipart
    // upload is under way or done) while other objects are still going.
    let mut child = lightstage()
        .args(["take", "push"])
        .arg(&take)
        .arg(dest.to_string())
        .args([
            "--rate-limit-mb-s",
            "4",
            "--max-memory-mib",
            "16",
            "--concurrency",
            "2",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = BufReader::new(child.stderr.take().unwrap());
    let mut seen = None;
    for line in stderr.lines() {
        let line = line.unwrap();
        if let Some(json) = line.strip_prefix("progress ") {
            let p: serde_json::Value = serde_json::from_str(json).unwrap();
            let done = p["objects_done"].as_u64().unwrap();
            if done >= 1
                && p["bytes_sent"].as_u64().unwrap() >= 8 << 20
                && done < p["objects_total"].as_u64().unwrap()
            {
                seen = Some(p);
                break;
            }
        }
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let seen = seen.expect("the push reported progress before it ended");
    eprintln!("killed at {seen}");

    // Killed: not complete, and what is listed is whole.
    assert!(
        bucket
            .head(&take_url.key("objects.json"))
            .unwrap()
            .is_none()
    );
    let listed = bucket.list(&take_url.prefix).unwrap();
    assert!(!listed.is_empty(), "nothing landed before the kill");
    for (key, size) in &listed {
        let rel = key.strip_prefix(&format!("{}/", take_url.prefix)).unwrap();
        assert_eq!(
            *size,
            std::fs::metadata(take.join(rel)).unwrap().len(),
            "{key} is listed but not whole"
        );
    }

    let again = run_ok(
        lightstage()
            .args(["take", "push"])
            .arg(&take)
            .arg(dest.to_string()),
    );
    assert_eq!(again["finalized"], true, "{again}");
    assert_eq!(again["url"], take_url.to_string());
    assert!(again["objects_verified"].as_u64().unwrap() >= 1, "{again}");
    assert!(
        again["objects_sent"].as_u64().unwrap() < again["objects"].as_u64().unwrap(),
        "{again}"
    );

    let verified = run_ok(
        lightstage()
            .args(["take", "verify"])
            .arg(take_url.to_string()),
    );
    assert_eq!(verified["bad"], serde_json::json!([]), "{verified}");
    assert_eq!(
        verified["objects"].as_u64().unwrap() as usize,
        pushed_files(&take).len()
    );

    let pulled = tmp.path().join("pulled");
    run_ok(
        lightstage()
            .args(["take", "pull"])
            .arg(take_url.to_string())
            .arg(&pulled),
    );
    let mut expected = pushed_files(&take);
    for rel in &expected {
        assert!(
            std::fs::read(take.join(rel)).unwrap() == std::fs::read(pulled.join(rel)).unwrap(),
            "{rel} differs after the pull"
        );
    }
    expected.push("objects.json".into());
    expected.sort();
    assert_eq!(pushed_files_with_manifest(&pulled), expected);
    run_ok(lightstage().args(["take", "verify"]).arg(&pulled));

    // The SHA-256 metadata round-trips through Garage, multipart too.
    let objects: lightstage_schemas::TakeObjects = serde_json::from_slice(
        &bucket
            .get_small(&take_url.key("objects.json"), 1 << 20)
            .unwrap()
            .unwrap(),
    )
    .unwrap();
    let raw = objects
        .objects
        .iter()
        .find(|o| o.key == "cameras/0.raw")
        .unwrap();
    assert!(
        raw.size_bytes > 5 << 20,
        "{} bytes: not a multipart object",
        raw.size_bytes
    );
    let head = bucket
        .head(&take_url.key("cameras/0.raw"))
        .unwrap()
        .unwrap();
    assert_eq!(head.sha256.as_deref(), Some(raw.sha256.as_str()));

    // Read straight from the bucket: the same frames and journal.
    let remote = lightstage_store::open_take(&take_url.to_string()).unwrap();
    let local = TakeReader::open(&take).unwrap();
    assert_eq!(remote.steps().unwrap(), local.steps().unwrap());
    let (rc, lc) = (remote.camera(2).unwrap(), local.camera(2).unwrap());
    let mut a = vec![0u8; rc.frame_bytes() as usize];
    let mut b = vec![0u8; a.len()];
    for frame in [0, 17, local.manifest.frames_journaled - 1] {
        rc.read_frame(frame, &mut a).unwrap();
        lc.read_frame(frame, &mut b).unwrap();
        assert!(a == b, "frame {frame} differs");
        assert_eq!(rc.index(frame).unwrap(), lc.index(frame).unwrap());
    }
}

fn pushed_files_with_manifest(dir: &Path) -> Vec<String> {
    let mut files = pushed_files(dir);
    if dir.join("objects.json").exists() {
        files.push("objects.json".into());
    }
    files.sort();
    files
}

#[test]
fn garage_killed_during_a_push_fails_it_clearly_and_the_next_push_completes() {
    let Some(g) = garage("garage_killed") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let take = capture(tmp.path(), "3", "1/16");
    let dest = g.prefix("garage-killed");
    let (tx, rx) = std::sync::mpsc::channel();
    let opts = PushOptions {
        rate_limit_bytes_per_s: Some(4_000_000),
        max_memory_bytes: 16 << 20,
        concurrency: 2,
        progress: Some(Arc::new(move |p| {
            let _ = tx.send(*p);
        })),
        ..PushOptions::default()
    };
    let pushing = {
        let (take, dest) = (take.clone(), dest.clone());
        std::thread::spawn(move || {
            let r = lightstage_store::push_take(&take, &dest, &opts);
            (r, Instant::now())
        })
    };
    let first = rx.recv_timeout(Duration::from_secs(120)).expect("progress");
    assert!(first.objects_done < first.objects_total, "{first:?}");
    g.kill();
    let killed_at = Instant::now();
    let (result, failed_at) = pushing.join().unwrap();
    let err = result.expect_err("a push whose server died must fail");
    eprintln!(
        "the push failed {:.1} s after the server was killed: {err}",
        failed_at.duration_since(killed_at).as_secs_f64()
    );
    assert!(
        matches!(
            err,
            StoreError::Object { .. } | StoreError::Preflight { .. }
        ),
        "{err}"
    );
    let text = err.to_string();
    assert!(
        text.contains("127.0.0.1:3900"),
        "the endpoint is not named: {text}"
    );
    assert!(text.contains(&g.bucket), "the bucket is not named: {text}");

    g.start();
    let summary = lightstage_store::push_take(&take, &dest, &PushOptions::default()).unwrap();
    assert!(summary.finalized, "{summary:?}");
    let v = lightstage_store::verify::verify_url(&dest.join(&take_id(&take))).unwrap();
    assert!(v.ok(), "{v:?}");
}

#[test]
fn wrong_credentials_a_missing_bucket_and_an_unreachable_endpoint_are_named_and_write_nothing() {
    let Some(g) = garage("bad_config") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let take = capture(tmp.path(), "1", "1/64");
    let dest = g.prefix("bad-config");
    let push = |env: &[(&str, &str)], dest: &str| {
        let mut cmd = lightstage();
        cmd.args(["take", "push"]).arg(&take).arg(dest);
        for (k, v) in env {
            cmd.env(k, v);
        }
        run_err(&mut cmd)
    };
    let secret = push(
        &[(
            "AWS_SECRET_ACCESS_KEY",
            "0000000000000000000000000000000000000000000000000000000000000000",
        )],
        &dest.to_string(),
    );
    assert!(
        secret.contains("access denied") && secret.contains(&g.bucket),
        "{secret}"
    );
    let key = push(
        &[("AWS_ACCESS_KEY_ID", "GK000000000000000000000000")],
        &dest.to_string(),
    );
    assert!(
        key.contains("access denied") && key.contains(&g.bucket),
        "{key}"
    );
    let missing = push(&[], "s3://lightstage-no-such-bucket/p");
    assert!(
        missing.contains("lightstage-no-such-bucket") && missing.contains("no such bucket"),
        "{missing}"
    );
    let unreachable = push(
        &[("AWS_ENDPOINT_URL", "http://127.0.0.1:9")],
        &dest.to_string(),
    );
    assert!(
        unreachable.contains("http://127.0.0.1:9") && unreachable.contains("unreachable"),
        "{unreachable}"
    );
    let http = push(&[("AWS_ALLOW_HTTP", "false")], &dest.to_string());
    assert!(http.contains("AWS_ALLOW_HTTP"), "{http}");
    assert!(
        g.bucket().list(&dest.prefix).unwrap().is_empty(),
        "something was written"
    );
}

#[test]
fn a_take_still_capturing_is_refused_and_readers_refuse_a_take_without_objects_json() {
    let Some(g) = garage("refusals") else { return };
    let tmp = tempfile::tempdir().unwrap();
    let take = capture(tmp.path(), "1", "1/64");
    let dest = g.prefix("refusals");
    let bucket = g.bucket();

    // A copy of the take whose manifest says it is still capturing.
    let capturing = tmp.path().join("capturing").join(take_id(&take));
    std::fs::create_dir_all(capturing.join("cameras")).unwrap();
    for rel in pushed_files(&take) {
        std::fs::copy(take.join(&rel), capturing.join(&rel)).unwrap();
    }
    let mut m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(take.join("take.json")).unwrap()).unwrap();
    m["state"] = "capturing".into();
    std::fs::write(capturing.join("take.json"), serde_json::to_vec(&m).unwrap()).unwrap();
    let err = run_err(
        lightstage()
            .args(["take", "push"])
            .arg(&capturing)
            .arg(dest.to_string()),
    );
    assert!(err.contains("`capturing`, not finished"), "{err}");
    assert!(
        bucket.list(&dest.prefix).unwrap().is_empty(),
        "something was written"
    );

    // A pushed take whose objects.json is gone reads as incomplete.
    let summary = lightstage_store::push_take(&take, &dest, &PushOptions::default()).unwrap();
    let take_url = dest.join(&summary.take_id);
    bucket
        .block_on(
            bucket
                .store()
                .delete(&ObjectPath::from(take_url.key("objects.json"))),
        )
        .unwrap()
        .unwrap();
    let err = lightstage_store::open_take(&take_url.to_string()).unwrap_err();
    assert!(matches!(err, StoreError::Incomplete { .. }), "{err}");
    let err = run_err(
        lightstage()
            .args(["take", "verify"])
            .arg(take_url.to_string()),
    );
    assert!(err.contains("no objects.json"), "{err}");
    let out = tmp.path().join("pulled");
    let err = run_err(
        lightstage()
            .args(["take", "pull"])
            .arg(take_url.to_string())
            .arg(&out),
    );
    assert!(err.contains("no objects.json"), "{err}");
    assert!(!out.exists());
}

#[test]
fn verify_names_an_object_overwritten_in_the_bucket() {
    let Some(g) = garage("corrupt") else { return };
    let tmp = tempfile::tempdir().unwrap();
    let take = capture(tmp.path(), "1", "1/64");
    let dest = g.prefix("corrupt");
    let bucket = g.bucket();
    let summary = lightstage_store::push_take(&take, &dest, &PushOptions::default()).unwrap();
    let take_url = dest.join(&summary.take_id);
    run_ok(
        lightstage()
            .args(["take", "verify"])
            .arg(take_url.to_string()),
    );
    let mut other = std::fs::read(take.join("cameras/1.idx")).unwrap();
    other[40] ^= 0x55;
    bucket
        .block_on(bucket.store().put(
            &ObjectPath::from(take_url.key("cameras/1.idx")),
            PutPayload::from(other),
        ))
        .unwrap()
        .unwrap();
    let err = run_err(
        lightstage()
            .args(["take", "verify"])
            .arg(take_url.to_string()),
    );
    assert!(err.contains("cameras/1.idx: SHA-256"), "{err}");
    assert!(err.contains("1 of"), "{err}");
}
