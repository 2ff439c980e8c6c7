//! Disk retention (`serve --retain`) against a real object store, Garage
//! (`tests/garage/start-garage.sh`, then `. /tmp/lightstage-garage/env`):
//! the real `lightstage serve --sim` over HTTP with a token, takes pushed
//! by its offload, verified against the bucket at deletion time, free
//! space from statvfs of the test's own file systems. Skips without
//! Garage's settings; fails without them when `CI` is set.

mod api_support;

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use api_support::request;
use serde_json::{Value, json};

const TOKEN: &str = "retention-test-token-0123456789abcdef";

/// One simulated dome at a time in this binary (each starts 140 camera
/// threads; two would only slow each other down).
static ONE_DOME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_dome() -> std::sync::MutexGuard<'static, ()> {
    ONE_DOME.lock().unwrap_or_else(|e| e.into_inner())
}

/// The bucket, or `None` (skip) outside CI.
fn bucket() -> Option<String> {
    match std::env::var("LIGHTSTAGE_S3_BUCKET") {
        Ok(b) if std::env::var("AWS_ENDPOINT_URL").is_ok() => Some(b),
        _ if std::env::var_os("CI").is_some() => panic!(
            "CI is set but the Garage settings are not: source $GARAGE_DIR/env (tests/garage/start-garage.sh)"
        ),
        _ => {
            eprintln!(
                "skipping: no object store (run tests/garage/start-garage.sh and source /tmp/lightstage-garage/env)"
            );
            None
        }
    }
}

/// `s3://BUCKET/retention-tests/NAME-PID-NS`, and everything under it
/// deleted when dropped.
struct Target {
    url: String,
}

impl Target {
    fn new(bucket: &str, name: &str) -> Self {
        let ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos();
        Self {
            url: format!(
                "s3://{bucket}/retention-tests/{name}-{}-{ns}",
                std::process::id()
            ),
        }
    }

    fn bucket(&self) -> (lightstage_store::Bucket, lightstage_store::S3Url) {
        let url = lightstage_store::S3Url::parse(&self.url).unwrap();
        (
            lightstage_store::Bucket::from_env(&url.bucket).unwrap(),
            url,
        )
    }
}

impl Drop for Target {
    fn drop(&mut self) {
        use object_store::ObjectStoreExt;
        let (bucket, url) = self.bucket();
        if let Ok(objects) = bucket.list(&url.prefix) {
            for (key, _) in objects {
                let _ = bucket.block_on(
                    bucket
                        .store()
                        .delete(&object_store::path::Path::from(key.as_str())),
                );
            }
        }
    }
}

/// `lightstage serve --sim`, its log read line by line.
struct Daemon {
    child: Child,
    addr: SocketAddr,
    lines: mpsc::Receiver<String>,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serve(data: &Path, extra: &[&str]) -> Daemon {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["serve", "--sim", "--bind", "127.0.0.1:0", "--data"])
        .arg(data)
        .args(extra)
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the daemon starts");
    let (tx, lines) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("daemon: {line}");
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let addr = loop {
        let line = lines
            .recv_timeout(Duration::from_secs(120))
            .expect("the daemon logs where it listens");
        if let Some(rest) = line.strip_prefix("lightstage: listening on ") {
            break rest.split_whitespace().next().unwrap().parse().unwrap();
        }
    };
    Daemon { child, addr, lines }
}

impl Daemon {
    fn auth() -> String {
        format!("Bearer {TOKEN}")
    }

    fn get(&self, path: &str) -> Value {
        let auth = Self::auth();
        let r = request(self.addr, "GET", path, &[("authorization", &auth)], None);
        assert_eq!(r.status, 200, "{path}: {}", r.text());
        r.json()
    }

    /// POST; the status and the body.
    fn post(&self, path: &str, body: &Value) -> (u16, Value) {
        let auth = Self::auth();
        let headers = [
            ("content-type", "application/json"),
            ("authorization", auth.as_str()),
        ];
        let body = body.to_string();
        let r = request(self.addr, "POST", path, &headers, Some(body.as_bytes()));
        (r.status, r.json())
    }

    fn create(&self, seconds: f64) -> (u16, Value) {
        self.post(
            "/api/v1/sessions",
            &json!({
                "pattern": {"kind": "group", "k": 5},
                "duration": {"seconds": seconds},
                "cameras": [0, 1, 2, 3],
                "photosensitivity_acknowledged": true,
            }),
        )
    }

    /// Starts `take_id` and waits on the event stream for its end.
    fn run(&self, take_id: &str) -> Value {
        let mut events = api_support::EventStream::open_token(self.addr, TOKEN);
        let (status, body) = self.post(&format!("/api/v1/takes/{take_id}/start"), &json!({}));
        assert!(status < 300, "start {take_id}: {status} {body}");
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
        self.get(&format!("/api/v1/takes/{take_id}"))
    }

    /// A complete take of `seconds`, its id.
    fn capture(&self, seconds: f64) -> String {
        let (status, created) = self.create(seconds);
        assert_eq!(status, 201, "{created}");
        let id = created["take_id"].as_str().unwrap().to_owned();
        let done = self.run(&id);
        assert_eq!(done["state"], "complete", "{done}");
        id
    }

    /// The log lines up to the first that `want` accepts (failing after
    /// `limit`), that one last.
    fn wait_line(&self, limit: Duration, want: impl Fn(&str) -> bool) -> Vec<String> {
        let until = Instant::now() + limit;
        let mut seen = Vec::new();
        loop {
            let left = until.saturating_duration_since(Instant::now());
            let line = self
                .lines
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("not logged within {limit:?}; saw {seen:#?}"));
            let done = want(&line);
            seen.push(line);
            if done {
                return seen;
            }
        }
    }

    /// Waits until the offload logged each of `ids` pushed.
    fn wait_pushed(&self, ids: &[String]) {
        for id in ids {
            self.wait_line(Duration::from_secs(120), |l| {
                assert!(!l.contains(&format!("offload: take {id} failed")), "{l}");
                l.contains(&format!("offload: take {id} pushed"))
            });
        }
    }

    /// `GET /api/v1/takes`, by take id.
    fn takes(&self) -> std::collections::BTreeMap<String, Value> {
        self.get("/api/v1/takes")
            .as_array()
            .expect("a list")
            .iter()
            .map(|t| (t["take_id"].as_str().unwrap().to_owned(), t.clone()))
            .collect()
    }

    /// Polls the takes list until `done` holds of it (or fails after `limit`).
    fn takes_until(
        &self,
        limit: Duration,
        done: impl Fn(&std::collections::BTreeMap<String, Value>) -> bool,
    ) -> std::collections::BTreeMap<String, Value> {
        let until = Instant::now() + limit;
        loop {
            let takes = self.takes();
            if done(&takes) {
                return takes;
            }
            assert!(Instant::now() < until, "takes after {limit:?}: {takes:#?}");
            // Wait on the daemon's log rather than a fixed sleep: any line
            // (a deletion among them) may be the change.
            let _ = self.lines.recv_timeout(Duration::from_millis(200));
        }
    }
}

/// Every file left under `dir`, relative.
fn files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().display().to_string());
            }
        }
    }
    out.sort();
    out
}

fn lightstage(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .output()
        .expect("lightstage runs")
}

/// The test: three takes offloaded and verified, one whose copy
/// in the bucket was overwritten after its push; with the floor above the
/// free space, exactly the verified ones are deleted, oldest first, the
/// other stays whole, and the takes list shows each deleted take's
/// location.
#[test]
fn under_the_floor_exactly_the_verified_takes_go_oldest_first_with_their_location() {
    let Some(bucket) = bucket() else { return };
    let _dome = one_dome();
    let target = Target::new(&bucket, "floor");
    let data = tempfile::tempdir().unwrap();
    let ids: Vec<String> = {
        let daemon = serve(data.path(), &["--offload", &target.url]);
        let ids: Vec<String> = (0..4).map(|_| daemon.capture(0.5)).collect();
        daemon.wait_pushed(&ids);
        ids
    };
    // The second take's copy is spoiled in the bucket after its push.
    let spoiled = &ids[1];
    {
        use object_store::ObjectStoreExt;
        let (bucket, url) = target.bucket();
        let key = url.join(spoiled).key("cameras/2.idx");
        let mut bytes = std::fs::read(
            data.path()
                .join("takes")
                .join(spoiled)
                .join("cameras/2.idx"),
        )
        .unwrap();
        bytes[0] ^= 0x5a;
        bucket
            .block_on(bucket.store().put(
                &object_store::path::Path::from(key.as_str()),
                object_store::PutPayload::from(bytes),
            ))
            .unwrap()
            .unwrap();
    }
    let spoiled_files = files(&data.path().join("takes").join(spoiled));
    // A floor above all the space this file system has: under it whatever
    // the deletions free (statvfs, not a fake).
    let (_, total) = lightstage_take::disk_space(data.path()).unwrap();
    let floor = format!("floor={}", total + (1 << 30));
    let daemon = serve(data.path(), &["--offload", &target.url, "--retain", &floor]);
    let verified: Vec<&String> = ids.iter().filter(|id| *id != spoiled).collect();
    let mut deleted = Vec::new();
    let mut kept = Vec::new();
    // One decision logged for each take: deleted, or kept.
    while deleted.len() + kept.len() < ids.len() {
        let lines = daemon.wait_line(Duration::from_secs(120), |l| l.contains("retention: "));
        let line = lines.last().unwrap();
        for id in &ids {
            if line.contains(&format!("deleted the local copy of take {id} ")) {
                assert!(line.contains("bytes freed"), "{line}");
                assert!(line.contains(&format!("{}/{id}", target.url)), "{line}");
                deleted.push(id.clone());
            }
            if line.contains(&format!("kept take {id}: not verified")) {
                assert!(line.contains("cameras/2.idx"), "{line}");
                kept.push(id.clone());
            }
        }
    }
    // Oldest first, the spoiled one skipped, each logged.
    assert_eq!(deleted.iter().collect::<Vec<_>>(), verified, "{deleted:?}");
    assert_eq!(kept, std::slice::from_ref(spoiled));
    let takes = daemon.takes_until(Duration::from_secs(30), |t| {
        verified
            .iter()
            .all(|id| t[id.as_str()]["location"].is_string())
    });
    for id in &ids {
        let t = &takes[id.as_str()];
        assert_eq!(t["state"], "complete", "{t}");
        let dir = data.path().join("takes").join(id);
        if id == spoiled {
            assert!(t.get("location").is_none(), "{t}");
            assert_eq!(
                files(&dir),
                spoiled_files,
                "the unverified take stays whole"
            );
            continue;
        }
        let location = format!("{}/{id}", target.url);
        assert_eq!(t["location"], location.as_str(), "{t}");
        assert_eq!(files(&dir), ["take.json"]);
        let m = lightstage_take::read_manifest(&dir).unwrap();
        let tomb = m.tombstone.unwrap();
        assert_eq!(tomb.location, location);
        assert!(
            tomb.bytes_freed > 0 && tomb.objects_verified > 0,
            "{tomb:?}"
        );
        // Readers of the take say where it went; the copy there verifies.
        let out = lightstage(&["export", dir.to_str().unwrap(), "--out", "/nonexistent/x"]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&format!("verified at {location}")), "{err}");
        let out = lightstage(&["take", "verify", &location]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // Deleted in the order the takes were made.
    let deleted_at: Vec<u64> = verified
        .iter()
        .map(|id| {
            let dir = data.path().join("takes").join(id.as_str());
            let m = lightstage_take::read_manifest(&dir).unwrap();
            m.tombstone.unwrap().deleted_unix_ns
        })
        .collect();
    assert!(deleted_at.windows(2).all(|w| w[0] < w[1]), "{deleted_at:?}");
    // A single take's status says so too.
    let one = daemon.get(&format!("/api/v1/takes/{}", verified[0]));
    assert_eq!(
        one["location"],
        format!("{}/{}", target.url, verified[0]).as_str()
    );
}

/// A tmpfs of `mib` MiB mounted over a temporary directory, unmounted on drop.
struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    fn mount(mib: u64) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
            .arg(dir.path())
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "mounting a tmpfs needs root (CI runs as root)");
        Self { dir }
    }

    fn path(&self) -> PathBuf {
        self.dir.path().to_owned()
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}

/// The 507 path: on a small tmpfs, with a floor that never deletes by
/// itself, takes are captured and offloaded until the next session does
/// not fit; that session is not refused: retention deletes the oldest
/// verified take first, and the session is created.
#[test]
fn a_session_that_does_not_fit_is_created_after_retention_makes_room() {
    let Some(bucket) = bucket() else { return };
    let _dome = one_dome();
    let target = Target::new(&bucket, "session");
    let disk = Tmpfs::mount(112);
    let data = disk.path().join("data");
    // About 14 MB a take at 1/16 scale: four cameras, 1 s at 90 fps.
    let daemon = serve(
        &data,
        &[
            "--scale",
            "1/16",
            "--offload",
            &target.url,
            "--retain",
            "floor=1M",
        ],
    );
    let mut ids = Vec::new();
    let created = loop {
        let free = daemon.get("/api/v1/storage")["free_bytes"]
            .as_u64()
            .unwrap();
        let (status, created) = daemon.create(1.0);
        assert_eq!(status, 201, "{created}");
        let need = created["bytes_planned"].as_u64().unwrap() + (64 << 20);
        if free < need {
            // It did not fit when asked: retention made the room.
            break created;
        }
        let id = created["take_id"].as_str().unwrap().to_owned();
        let done = daemon.run(&id);
        assert_eq!(done["state"], "complete", "{done}");
        daemon.wait_pushed(std::slice::from_ref(&id));
        ids.push(id);
        assert!(ids.len() < 12, "the tmpfs never filled: {ids:?}");
    };
    assert!(ids.len() >= 2, "{ids:?}");
    let takes = daemon.takes();
    let oldest = &ids[0];
    assert_eq!(
        takes[oldest.as_str()]["location"],
        format!("{}/{oldest}", target.url).as_str(),
        "{takes:#?}"
    );
    assert_eq!(takes[oldest.as_str()]["state"], "complete");
    // Only as much as the session needed: the newest take is still here.
    let newest = ids.last().unwrap();
    assert!(
        takes[newest.as_str()].get("location").is_none(),
        "{takes:#?}"
    );
    // And the session that now fits runs.
    let id = created["take_id"].as_str().unwrap();
    assert_eq!(daemon.run(id)["state"], "complete");
}
