//! Offload and s3:// readers against a real object store (Garage,
//! `tests/garage/`): capture
//! nodes push each finished part while the next take captures, the
//! controller pushes its own files, and the last push writes the take's
//! `objects.json`. Needs the AWS_* settings of `tests/garage/start-garage.sh`
//! and LIGHTSTAGE_S3_BUCKET; skips without them, fails without them in CI.

mod api_support;

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use api_support::request;
use serde_json::{Value, json};

const TOKEN: &str = "offload-test-token-0123456789abcdef";

/// The simulated GigE cameras listen on fixed loopback addresses: one
/// dome at a time in this binary.
static ONE_DOME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_dome() -> std::sync::MutexGuard<'static, ()> {
    ONE_DOME.lock().unwrap_or_else(|e| e.into_inner())
}

/// The bucket the tests push to, or `None` (skip) outside CI.
fn bucket() -> Option<String> {
    match std::env::var("LIGHTSTAGE_S3_BUCKET") {
        Ok(b) if std::env::var("AWS_ENDPOINT_URL").is_ok() => Some(b),
        _ if std::env::var_os("CI").is_some() => {
            panic!(
                "CI is set but the Garage settings are not: source $GARAGE_DIR/env (tests/garage/start-garage.sh)"
            )
        }
        _ => {
            eprintln!(
                "skipping: no object store (run tests/garage/start-garage.sh and source /tmp/lightstage-garage/env)"
            );
            None
        }
    }
}

/// A prefix no other run uses.
fn unique_prefix(name: &str) -> String {
    let ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    format!("offload-tests/{name}-{}-{ns}", std::process::id())
}

fn lightstage(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .output()
        .expect("lightstage runs")
}

/// `lightstage take verify` passes, and the keys `objects.json` lists.
fn verify(address: &str) -> Vec<String> {
    let out = lightstage(&["take", "verify", address]);
    assert!(
        out.status.success(),
        "verify {address}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_slice(&out.stdout).expect("verify prints JSON");
    assert_eq!(summary["bad"], json!([]), "{summary}");
    let url = lightstage_store::S3Url::parse(address).unwrap();
    let bucket = lightstage_store::Bucket::from_env(&url.bucket).unwrap();
    let objects = lightstage_store::pull::read_objects(&bucket, &url).unwrap();
    assert_eq!(summary["objects"], objects.objects.len() as u64);
    objects.objects.into_iter().map(|o| o.key).collect()
}

#[test]
fn capture_with_offload_pushes_every_part_and_the_take_verifies() {
    let Some(bucket) = bucket() else { return };
    let target = format!("s3://{bucket}/{}", unique_prefix("capture"));
    let _dome = one_dome();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("takes");
    let out = lightstage(&[
        "capture",
        "--sim",
        "--gige",
        "--nodes",
        "2",
        "--pattern",
        "group5",
        "--seconds",
        "0.5",
        "--cameras",
        "0,1,2,3,4,5",
        "--quiet",
        "--offload",
        &target,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    let offload = &summary["offload"];
    assert_eq!(offload["finalized"], true, "{summary}");
    let nodes = offload["nodes"].as_object().unwrap();
    assert_eq!(nodes.len(), 2, "{offload}");
    for (name, outcome) in nodes {
        assert_eq!(outcome["ok"], true, "{name}: {outcome}");
        assert!(
            outcome["objects"].as_u64().unwrap() >= 2,
            "{name}: {outcome}"
        );
    }
    let take_id = summary["take_id"].as_str().unwrap();
    let address = offload["address"].as_str().unwrap();
    assert_eq!(address, format!("{target}/{take_id}"));
    let keys = verify(address);
    let keys: Vec<&str> = keys.iter().map(String::as_str).collect();
    // Every camera's frames and index are in the bucket, with the nodes'
    // own files under parts/.
    for camera in 0..6 {
        let raw = format!("cameras/{camera}.raw");
        assert!(keys.contains(&raw.as_str()), "{raw} not in {keys:?}");
    }
    for node in ["node-1", "node-2"] {
        let part_manifest = format!("parts/{node}/take.json");
        assert!(
            keys.contains(&part_manifest.as_str()),
            "{part_manifest} not in {keys:?}"
        );
    }
    // The export reads the take straight from the bucket.
    let export = dir.path().join("export");
    let out = lightstage(&["export", address, "--out", export.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(export.join("capture_meta.json").is_file());
}

/// `lightstage serve --sim --gige --nodes 2 --offload ...`, its stderr
/// (and its nodes', which it forwards) read line by line.
struct Daemon {
    child: Child,
    addr: SocketAddr,
    lines: mpsc::Receiver<String>,
    nodes: Vec<(String, String)>,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serve(data: &Path, offload: &[&str]) -> Daemon {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["serve", "--sim", "--gige", "--nodes", "2"])
        .args(["--bind", "127.0.0.1:0"])
        .args(offload)
        .arg("--data")
        .arg(data)
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the daemon starts");
    let (tx, lines) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{line}");
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut nodes = Vec::new();
    let addr = loop {
        let line = lines
            .recv_timeout(Duration::from_secs(60))
            .expect("the daemon logs where it listens");
        // `node NAME pid PID url URL cameras N`
        let words: Vec<&str> = line.split_whitespace().collect();
        if words.first() == Some(&"node") && words.get(4) == Some(&"url") {
            nodes.push((words[1].to_string(), words[5].to_string()));
        }
        if let Some(rest) = line.strip_prefix("lightstage: listening on ") {
            break rest.split_whitespace().next().unwrap().parse().unwrap();
        }
    };
    assert_eq!(nodes.len(), 2, "{nodes:?}");
    Daemon {
        child,
        addr,
        lines,
        nodes,
    }
}

impl Daemon {
    fn post(&self, path: &str, body: &Value) -> Value {
        let auth = format!("Bearer {TOKEN}");
        let headers = [
            ("content-type", "application/json"),
            ("authorization", auth.as_str()),
        ];
        let body = body.to_string();
        let r = request(self.addr, "POST", path, &headers, Some(body.as_bytes()));
        assert!(r.status < 300, "{path}: {} {}", r.status, r.text());
        r.json()
    }

    fn create(&self, seconds: f64, cameras: &[u32]) -> String {
        let created = self.post(
            "/api/v1/sessions",
            &json!({
                "pattern": {"kind": "group", "k": 5},
                "duration": {"seconds": seconds},
                "cameras": cameras,
                "photosensitivity_acknowledged": true,
            }),
        );
        created["take_id"].as_str().unwrap().to_owned()
    }

    /// Starts `take_id` and waits on the event stream for its end.
    fn run(&self, take_id: &str) -> Value {
        let mut events = api_support::EventStream::open_token(self.addr, TOKEN);
        self.post(&format!("/api/v1/takes/{take_id}/start"), &json!({}));
        loop {
            let m = events.next_event();
            let (Some("state"), Some(data)) = (m.field("event"), m.field("data")) else {
                continue;
            };
            let data: Value = serde_json::from_str(data).unwrap();
            let state = data["state"].as_str().unwrap_or_default();
            if data["take_id"] == take_id && !matches!(state, "armed" | "capturing" | "planned") {
                break;
            }
        }
        let auth = format!("Bearer {TOKEN}");
        request(
            self.addr,
            "GET",
            &format!("/api/v1/takes/{take_id}"),
            &[("authorization", &auth)],
            None,
        )
        .json()
    }

    /// A node's `GET /api/v1/node`.
    fn node_info(&self, url: &str) -> Value {
        let addr: SocketAddr = url.trim_start_matches("http://").parse().unwrap();
        let auth = format!("Bearer {TOKEN}");
        request(
            addr,
            "GET",
            "/api/v1/node",
            &[("authorization", &auth)],
            None,
        )
        .json()
    }

    /// Waits until the daemon and both nodes have logged the push of
    /// `take_id` (`offload: take ID pushed ...`).
    fn wait_pushed(&self, take_ids: &[&str], deadline: Duration) -> Vec<String> {
        let until = Instant::now() + deadline;
        let mut seen = Vec::new();
        let want = take_ids.len() * 3;
        while seen.len() < want {
            let left = until.saturating_duration_since(Instant::now());
            let line = self
                .lines
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("pushes logged so far: {seen:?}"));
            assert!(
                !line.contains("offload: take") || !line.contains("failed"),
                "{line}"
            );
            if take_ids
                .iter()
                .any(|id| line.contains(&format!("offload: take {id} pushed")))
            {
                seen.push(line);
            }
        }
        seen
    }
}

#[test]
fn nodes_offload_a_take_while_the_next_captures_without_losing_a_frame() {
    let Some(bucket) = bucket() else { return };
    let target = format!("s3://{bucket}/{}", unique_prefix("serve"));
    let data = tempfile::tempdir().unwrap();
    // Capped at 0.3 MB/s per host: the first take's parts (about 2.4 MB a
    // node) take several seconds to push, longer than the second take.
    let _dome = one_dome();
    let daemon = serve(
        data.path(),
        &["--offload", &target, "--offload-rate-mb-s", "0.3"],
    );
    let cameras: Vec<u32> = (0..20).collect();
    let first = daemon.create(2.0, &cameras);
    let status = daemon.run(&first);
    assert_eq!(status["state"], "complete", "{status}");
    let second = daemon.create(0.5, &cameras);
    let status = daemon.run(&second);
    assert_eq!(status["state"], "complete", "{status}");
    assert_eq!(status["frames_missing"], 0, "{status}");
    assert_eq!(status["frames_mismatched"], 0, "{status}");
    // The second take was captured while the first was still being pushed.
    let mut still_pushing = 0;
    for (name, url) in &daemon.nodes {
        let info = daemon.node_info(url);
        let off = &info["offload"];
        assert_eq!(off["target"], target.as_str(), "{name}: {info}");
        assert_eq!(off["rate_limit_bytes_per_s"], 300_000, "{name}: {info}");
        if off["active"]["take_id"] == first.as_str() {
            still_pushing += 1;
        }
    }
    assert!(
        still_pushing > 0,
        "no node was still pushing {first} when {second} had ended: the cap did not hold"
    );
    let pushed = daemon.wait_pushed(&[&first, &second], Duration::from_secs(240));
    assert!(
        pushed.iter().any(|l| l.contains("objects.json written")),
        "{pushed:?}"
    );
    for id in [&first, &second] {
        let keys = verify(&format!("{target}/{id}"));
        // 20 cameras' frames and indexes, the take's and both parts' files.
        assert!(keys.len() >= 40, "{keys:?}");
    }
}

/// A node that `serve --nodes` started exits when the daemon is SIGKILLed
/// (it watches its parent), rather than living on holding its port.
#[test]
fn a_killed_daemon_takes_its_nodes_with_it() {
    let _dome = one_dome();
    let data = tempfile::tempdir().unwrap();
    let mut daemon = serve(data.path(), &[]);
    let pids: Vec<u32> = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
        .filter(|pid: &u32| {
            std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .ok()
                .and_then(|s| s.rsplit(") ").next().map(str::to_owned))
                .and_then(|rest| rest.split_whitespace().nth(1).map(str::to_owned))
                == Some(daemon.child.id().to_string())
        })
        .collect();
    assert_eq!(pids.len(), 2, "the daemon's two node processes: {pids:?}");
    daemon.child.kill().unwrap();
    daemon.child.wait().unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    for pid in pids {
        // A zombie or a vanished process is gone; each node's parent watch
        // polls every 250 ms.
        loop {
            let state = std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .ok()
                .and_then(|s| s.rsplit(") ").next().map(str::to_owned))
                .and_then(|rest| rest.split_whitespace().next().map(str::to_owned));
            if state.as_deref().is_none_or(|s| s == "Z") {
                break;
            }
            assert!(Instant::now() < deadline, "node {pid} outlived its daemon");
            let _ = daemon.lines.recv_timeout(Duration::from_millis(100));
        }
    }
}

/// Every file under `dir`, by relative path.
fn local_files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// Every object under `s3://BUCKET/PREFIX/`, by key relative to it.
fn bucket_files(url: &str) -> std::collections::BTreeMap<String, Vec<u8>> {
    let url = lightstage_store::S3Url::parse(url).unwrap();
    let bucket = lightstage_store::Bucket::from_env(&url.bucket).unwrap();
    let base = format!("{}/", url.prefix.trim_end_matches('/'));
    bucket
        .list(&url.prefix)
        .unwrap()
        .into_iter()
        .map(|(key, size)| {
            let bytes = bucket.get_range(&key, 0..size).unwrap().to_vec();
            (key.strip_prefix(&base).unwrap().to_owned(), bytes)
        })
        .collect()
}

/// An OLAT take pushed by `capture --offload`, exported from `s3://` to
/// `s3://`: the dataset in the bucket is byte for byte the local export of
/// the same take, and Goliath's reader reads it; OLAT extraction and
/// relighting through the bucket give the local results.
#[test]
fn an_export_from_the_bucket_to_the_bucket_equals_the_local_export() {
    let Some(bucket) = bucket() else { return };
    let target = format!("s3://{bucket}/{}", unique_prefix("export"));
    let dir = tempfile::tempdir().unwrap();
    let takes = dir.path().join("takes");
    let out = lightstage(&[
        "capture",
        "--sim",
        "--pattern",
        "olat",
        "--seconds",
        "0.5",
        "--cameras",
        "0,1,2",
        "--quiet",
        "--offload",
        &format!("{target}/takes"),
        "--out",
        takes.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    let take_dir = summary["take"].as_str().unwrap();
    let address = summary["offload"]["address"].as_str().unwrap();
    let local = dir.path().join("local");
    let out = lightstage(&["export", take_dir, "--out", local.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dataset = format!("{target}/datasets/{}", summary["take_id"].as_str().unwrap());
    let out = lightstage(&["export", address, "--out", &dataset]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let in_bucket = bucket_files(&dataset);
    let on_disk = local_files(&local);
    assert_eq!(
        in_bucket.keys().collect::<Vec<_>>(),
        on_disk.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &on_disk {
        assert!(&in_bucket[name] == bytes, "{name} differs");
    }
    // Goliath's reader on the bucket's copy.
    let copy = dir.path().join("copy");
    for (name, bytes) in &in_bucket {
        let p = copy.join(name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../dataset/tests/goliath_read.py");
    let read = Command::new("python3")
        .arg(&script)
        .arg(&copy)
        .output()
        .unwrap();
    assert!(
        read.status.success(),
        "{}",
        String::from_utf8_lossy(&read.stderr)
    );
    // The same export as Slurm tasks, reading and writing the bucket.
    if slurm_running() {
        let on_slurm = format!(
            "{target}/datasets-slurm/{}",
            summary["take_id"].as_str().unwrap()
        );
        let out = lightstage(&[
            "export",
            address,
            "--out",
            &on_slurm,
            "--executor",
            "slurm",
            "--max-parallel",
            "2",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            bucket_files(&on_slurm) == in_bucket,
            "the Slurm export differs"
        );
    }
    // A second export into the same prefix is refused: it never merges.
    let out = lightstage(&["export", address, "--out", &dataset]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("not empty"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // OLAT extraction from the bucket into the bucket equals the local one,
    // and relight reads it from there.
    let olat_local = dir.path().join("olat");
    let run = |args: &[&str]| {
        let out = lightstage(args);
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    run(&[
        "olat",
        take_dir,
        "--camera",
        "1",
        "--out",
        olat_local.to_str().unwrap(),
    ]);
    let olat_url = format!("{target}/olat/cam1");
    run(&["olat", address, "--camera", "1", "--out", &olat_url]);
    let (in_bucket, on_disk) = (bucket_files(&olat_url), local_files(&olat_local));
    assert!(on_disk.contains_key("olat.json"), "{:?}", on_disk.keys());
    assert_eq!(in_bucket, on_disk);
    let env = dir.path().join("env.hdr");
    let relit = |olat: &str, out: &Path| {
        run(&[
            "relight",
            "--olat",
            olat,
            "--envmap",
            env.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        std::fs::read(out).unwrap()
    };
    write_uniform_hdr(&env);
    let from_disk = relit(olat_local.to_str().unwrap(), &dir.path().join("a.exr"));
    let from_bucket = relit(&olat_url, &dir.path().join("b.exr"));
    assert!(from_disk == from_bucket, "relit images differ");
}

/// A 16x8 Radiance HDR env map of uniform radiance (RGBE, flat scanlines).
fn write_uniform_hdr(path: &Path) {
    let (w, h) = (16, 8);
    let mut bytes = format!("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {h} +X {w}\n").into_bytes();
    for _ in 0..w * h {
        // 0.5 in each channel: mantissa 128, exponent 128.
        bytes.extend_from_slice(&[128, 128, 128, 128]);
    }
    std::fs::write(path, bytes).unwrap();
}

/// Whether a Slurm cluster answers (`tests/slurm/start-slurm.sh`); with
/// `CI` set it must.
fn slurm_running() -> bool {
    let ok = Command::new("squeue")
        .arg("--noheader")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set but Slurm is not running (tests/slurm/start-slurm.sh)"
        );
        eprintln!("skipping the Slurm export: no Slurm (tests/slurm/start-slurm.sh starts one)");
    }
    ok
}

/// A wrong offload target is refused before anything is captured: no take
/// directory, and the error names the bucket.
#[test]
fn capture_refuses_a_missing_offload_bucket_before_capturing() {
    let Some(_) = bucket() else { return };
    let dir = tempfile::tempdir().unwrap();
    let takes = dir.path().join("takes");
    let out = lightstage(&[
        "capture",
        "--sim",
        "--pattern",
        "olat",
        "--seconds",
        "0.2",
        "--cameras",
        "0",
        "--quiet",
        "--offload",
        "s3://no-such-bucket-lightstage/takes",
        "--out",
        takes.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-bucket-lightstage"), "{err}");
    assert!(err.contains("--offload"), "{err}");
    let written = std::fs::read_dir(&takes).map_or(0, |d| d.count());
    assert_eq!(written, 0, "a take was written before the refusal");
}
