//! `lightstage serve --sim` as a process: the API contract against the
//! real pipeline and the simulated dome, the session script, and a daemon
//! killed mid-take.

mod api_support;

use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command};

use api_support::{Response, request};
use lightstage_schemas::TakeState;
use serde_json::{Value, json};

const TOKEN: &str = "serve-sim-test-token-0123456789";

/// The simulated GigE cameras bind fixed loopback addresses: one such
/// daemon at a time.
static GIGE: std::sync::Mutex<()> = std::sync::Mutex::new(());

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

fn serve(data: &Path) -> Daemon {
    serve_with(data, &[])
}

fn serve_with(data: &Path, extra: &[&str]) -> Daemon {
    let (child, addr) = api_support::spawn_serve_sim(data, TOKEN, extra, false);
    Daemon { child, addr }
}

impl Daemon {
    fn get(&self, path: &str) -> Response {
        let auth = format!("Bearer {TOKEN}");
        request(self.addr, "GET", path, &[("authorization", &auth)], None)
    }
    fn post(&self, path: &str, body: &Value, token: Option<&str>) -> Response {
        let auth = token.map(|t| format!("Bearer {t}"));
        let mut headers = vec![("content-type", "application/json")];
        if let Some(a) = &auth {
            headers.push(("authorization", a.as_str()));
        }
        let body = body.to_string();
        request(self.addr, "POST", path, &headers, Some(body.as_bytes()))
    }
    fn create(&self, seconds: f64) -> String {
        let r = self.post(
            "/api/v1/sessions",
            &json!({
                "pattern": {"kind": "group", "k": 5},
                "duration": {"seconds": seconds},
                "cameras": [0, 1, 2],
                "photosensitivity_acknowledged": true,
            }),
            Some(TOKEN),
        );
        assert_eq!(r.status, 201, "{}", r.text());
        r.json()["take_id"].as_str().unwrap().to_owned()
    }
    /// Follows `/api/v1/events` until `done` says so.
    fn follow(&self, mut done: impl FnMut(&str, &Value) -> bool) {
        let mut events = api_support::EventStream::open_token(self.addr, TOKEN);
        loop {
            let m = events.next_event();
            let (Some(kind), Some(data)) = (m.field("event"), m.field("data")) else {
                continue;
            };
            let data: Value = serde_json::from_str(data).unwrap();
            if done(kind, &data) {
                return;
            }
        }
    }
}

#[test]
fn the_api_contract_holds_against_the_simulated_dome() {
    let data = tempfile::tempdir().unwrap();
    let daemon = serve(data.path());
    let health = daemon.get("/api/v1/health").json();
    assert_eq!(health["dome"], "sim");
    assert_eq!(health["cameras"], 140);
    assert!(
        health["devices"]
            .as_array()
            .unwrap()
            .iter()
            .all(|d| d["ok"] == true),
        "{health}"
    );

    // 401 without the token, or with a wrong one; nothing is created.
    let body = json!({"pattern": {"kind": "olat", "k": 1}, "duration": {"frames": 9}});
    assert_eq!(daemon.post("/api/v1/sessions", &body, None).status, 401);
    assert_eq!(
        daemon
            .post("/api/v1/sessions", &body, Some("wrong-token-0123456789"))
            .status,
        401
    );
    assert!(
        daemon
            .get("/api/v1/takes")
            .json()
            .as_array()
            .unwrap()
            .is_empty()
    );

    // Validation answers name the field and the limit.
    let r = daemon.post(
        "/api/v1/sessions",
        &json!({"pattern": {"kind": "group", "k": 5}, "duration": {"frames": 9}, "fps": 0}),
        Some(TOKEN),
    );
    assert!(r.status == 400 || r.status == 422, "{}", r.text());
    assert_eq!(r.json()["field"], "fps", "{}", r.text());
    let r = daemon.post(
        "/api/v1/sessions",
        &json!({"pattern": {"kind": "group", "k": 5}, "duration": {"frames": 9}, "cameras": [999], "photosensitivity_acknowledged": true}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 422, "{}", r.text());
    assert_eq!(r.json()["field"], "cameras", "{}", r.text());
    let r = daemon.post(
        "/api/v1/sessions",
        &json!({"pattern": {"kind": "group", "k": 5}, "duration": {"frames": 9}, "colour": "red"}),
        Some(TOKEN),
    );
    assert!(r.status == 400 || r.status == 422, "{}", r.text());

    // Flashes not acknowledged: the plan's refusal, its field named once
    // (the daemon used to answer "photosensitivity_acknowledged:
    // `photosensitivity_acknowledged`: ...").
    let r = daemon.post(
        "/api/v1/sessions",
        &json!({"pattern": {"kind": "group", "k": 5}, "duration": {"frames": 9}}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 422, "{}", r.text());
    let body = r.json();
    assert_eq!(body["field"], "photosensitivity_acknowledged", "{body}");
    let message = body["message"].as_str().unwrap_or_default();
    assert_eq!(
        message.matches("photosensitivity_acknowledged").count(),
        1,
        "{message}"
    );
    assert!(message.contains("flash"), "{message}");

    // Longer than the 24 h maximum: refused before any per-frame work.
    let r = daemon.post(
        "/api/v1/sessions",
        &json!({"pattern": {"kind": "group", "k": 5}, "duration": {"seconds": 1e10}, "photosensitivity_acknowledged": true}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 422, "{}", r.text());
    assert_eq!(r.json()["field"], "duration", "{}", r.text());
    let message = r.json()["message"].as_str().unwrap_or_default().to_owned();
    assert_eq!(message.matches("duration").count(), 1, "{message}");
    assert!(
        r.json()["limit"]
            .as_str()
            .is_some_and(|l| l.contains("max_take_ns")),
        "{}",
        r.text()
    );

    // One capture at a time: the second start is 409, the first goes on.
    let first = daemon.create(20.0);
    let second = daemon.create(1.0);
    let r = daemon.post(
        &format!("/api/v1/takes/{first}/start"),
        &json!({}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let r = daemon.post(
        &format!("/api/v1/takes/{second}/start"),
        &json!({}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 409, "{}", r.text());
    let r = daemon.post(
        &format!("/api/v1/takes/{first}/segments"),
        &json!({"name": "sentence-12", "edge": "start"}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 204, "{}", r.text());
    let r = daemon.post(
        &format!("/api/v1/takes/{first}/segments"),
        &json!({"name": "no spaces", "edge": "start"}),
        Some(TOKEN),
    );
    assert!(r.status == 400 || r.status == 422, "{}", r.text());
    let r = daemon.post(
        &format!("/api/v1/takes/{first}/abort"),
        &json!({}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    daemon.follow(|kind, data| {
        kind == "state" && data["take_id"] == first.as_str() && data["state"] == "aborted"
    });
    let status = daemon.get(&format!("/api/v1/takes/{first}")).json();
    assert_eq!(status["state"], "aborted");
    assert_eq!(status["reason"], "aborted on request");
    assert!(status["frames_triggered"].as_u64().unwrap() < 1800);
    // Now the second may run.
    let r = daemon.post(
        &format!("/api/v1/takes/{second}/start"),
        &json!({}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    daemon.follow(|kind, data| {
        kind == "state" && data["take_id"] == second.as_str() && data["state"] == "complete"
    });
    let preview = daemon.get("/api/v1/cameras/1/preview.png");
    assert_eq!(preview.status, 200);
    assert_eq!(&preview.body[1..4], b"PNG");
    let metrics = daemon.get("/metrics").text();
    assert!(
        metrics.contains("lightstage_takes_complete_total 1"),
        "{metrics}"
    );
    assert!(
        metrics.contains("lightstage_takes_aborted_total 1"),
        "{metrics}"
    );
}

/// What `docs/api.md` promises an operator: a planned take that is stopped
/// ends `aborted` ("stopped before it started") without reaching a device,
/// cannot start afterwards, and a second stop is 409.
#[test]
fn stopping_a_planned_take_ends_it_aborted_and_it_cannot_start() {
    let data = tempfile::tempdir().unwrap();
    let daemon = serve(data.path());
    let id = daemon.create(1.0);
    let r = daemon.post(&format!("/api/v1/takes/{id}/stop"), &json!({}), Some(TOKEN));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["state"], "aborted");
    assert_eq!(r.json()["reason"], "stopped before it started");
    assert_eq!(r.json()["frames_triggered"], 0);
    let r = daemon.post(
        &format!("/api/v1/takes/{id}/start"),
        &json!({}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 409, "{}", r.text());
    let r = daemon.post(&format!("/api/v1/takes/{id}/stop"), &json!({}), Some(TOKEN));
    assert_eq!(r.status, 409, "{}", r.text());
    assert_eq!(
        daemon.get(&format!("/api/v1/takes/{id}")).json()["state"],
        "aborted"
    );
}

/// Found by schemathesis: every planned take keeps two files open per
/// camera until it starts or ends, so planning without starting ran the
/// daemon out of file descriptors ("Too many open files", answered 507).
/// Now at most `MAX_PLANNED_TAKES` wait; one more is 409, and ending one
/// makes room.
#[test]
fn planned_takes_are_bounded_and_ending_one_makes_room() {
    use lightstage_daemon::service::MAX_PLANNED_TAKES;
    let data = tempfile::tempdir().unwrap();
    let daemon = serve(data.path());
    let all_cameras = json!({
        "pattern": {"kind": "olat"},
        "duration": {"frames": 3},
        "fully_lit_every": 0,
    });
    let mut ids = Vec::new();
    for _ in 0..MAX_PLANNED_TAKES {
        let r = daemon.post("/api/v1/sessions", &all_cameras, Some(TOKEN));
        assert_eq!(r.status, 201, "{}", r.text());
        ids.push(r.json()["take_id"].as_str().unwrap().to_owned());
    }
    let r = daemon.post("/api/v1/sessions", &all_cameras, Some(TOKEN));
    assert_eq!(r.status, 409, "{}", r.text());
    assert_eq!(r.json()["error"], "conflict");
    assert!(
        r.json()["message"]
            .as_str()
            .unwrap()
            .contains(&format!("({MAX_PLANNED_TAKES})")),
        "{}",
        r.text()
    );
    let r = daemon.post(
        &format!("/api/v1/takes/{}/abort", ids[0]),
        &json!({}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let r = daemon.post("/api/v1/sessions", &all_cameras, Some(TOKEN));
    assert_eq!(r.status, 201, "{}", r.text());
}

#[test]
fn the_session_script_completes_a_take_on_the_simulated_dome() {
    let data = tempfile::tempdir().unwrap();
    let daemon = serve(data.path());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/session_script.py");
    let out = Command::new("python3")
        .arg(script)
        .env("LIGHTSTAGE_URL", format!("http://{}", daemon.addr))
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .env("LIGHTSTAGE_SECONDS", "4")
        .env("LIGHTSTAGE_CAMERAS", "0,1,2,3")
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["state"], "complete");
    assert_eq!(summary["frames_missing"], 0);
    let take =
        lightstage_take::TakeReader::open(Path::new(summary["take"].as_str().unwrap())).unwrap();
    assert_eq!(take.manifest.state, TakeState::Complete);
    let marks = take
        .events()
        .unwrap()
        .into_iter()
        .filter(|e| {
            matches!(
                e.kind,
                lightstage_schemas::EventKind::SegmentStart { .. }
                    | lightstage_schemas::EventKind::SegmentEnd { .. }
            )
        })
        .count();
    assert_eq!(marks, 8, "four segments, each with a start and an end");
}

#[test]
fn a_killed_daemon_leaves_an_interrupted_take_with_its_frames() {
    let data = tempfile::tempdir().unwrap();
    let take_id;
    {
        let daemon = serve(data.path());
        take_id = daemon.create(30.0);
        let r = daemon.post(
            &format!("/api/v1/takes/{take_id}/start"),
            &json!({}),
            Some(TOKEN),
        );
        assert_eq!(r.status, 200, "{}", r.text());
        daemon.follow(|kind, data| {
            kind == "progress" && data["frames_triggered"].as_u64().unwrap() >= 180
        });
        // Dropping kills it with SIGKILL: no orderly shutdown.
    }
    let dir = data.path().join("takes").join(&take_id);
    let killed = lightstage_take::TakeReader::open(&dir).unwrap();
    assert_eq!(killed.manifest.state, TakeState::Capturing);
    let daemon = serve(data.path());
    let status = daemon.get(&format!("/api/v1/takes/{take_id}")).json();
    assert_eq!(status["state"], "interrupted", "{status}");
    let take = lightstage_take::TakeReader::open(&dir).unwrap();
    let steps = take.steps().unwrap();
    assert!(steps.len() >= 90, "{} steps", steps.len());
    let mut buf = vec![0u8; 42 * 64];
    for cam in [0u32, 1, 2] {
        let file = take.camera(cam).unwrap();
        for r in &steps {
            assert_eq!(r.cameras[&cam], lightstage_schemas::CameraFrameStatus::Ok);
            file.read_frame(r.frame, &mut buf).unwrap();
            assert_eq!(
                lightstage_simulator::u3v_camera::decode_test_image_index(&buf),
                Some(r.frame)
            );
        }
    }
}

#[test]
fn a_session_on_a_dome_with_a_silent_camera_is_refused_naming_it() {
    let data = tempfile::tempdir().unwrap();
    let daemon = serve_with(data.path(), &["--sim-fault", "camera-silent=5"]);
    let health = daemon.get("/api/v1/health").json();
    let camera5 = health["devices"]
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["kind"] == "camera" && d["id"] == 5)
        .unwrap()
        .clone();
    assert_eq!(camera5["ok"], false, "{camera5}");
    let r = daemon.post(
        "/api/v1/sessions",
        &json!({
            "pattern": {"kind": "group", "k": 5},
            "duration": {"seconds": 1},
            "cameras": [0, 5],
            "photosensitivity_acknowledged": true,
        }),
        Some(TOKEN),
    );
    assert_eq!(r.status, 503, "{}", r.text());
    assert!(r.text().contains("camera 5"), "{}", r.text());
    assert_eq!(
        daemon.get("/api/v1/takes").json().as_array().unwrap().len(),
        0
    );
    let takes = data.path().join("takes");
    let written = std::fs::read_dir(&takes).map_or(0, |d| d.count());
    assert_eq!(written, 0, "nothing is written");
}

/// Two GigE takes in a row on one daemon: the second captures every frame
/// too. A GigE frame's trigger is counted from its block id; the second
/// take's ids ran on from the first's and every frame was missing. Now a
/// take counts from its first block (and the simulated camera restarts its
/// ids when the stream channel opens).
#[test]
fn consecutive_gige_takes_each_capture_every_frame() {
    let _gige = GIGE.lock().unwrap_or_else(|p| p.into_inner());
    let data = tempfile::tempdir().unwrap();
    let daemon = serve_with(data.path(), &["--gige"]);
    for _ in 0..2 {
        let id = daemon.create(0.5);
        let mut events = api_support::EventStream::open_token(daemon.addr, TOKEN);
        let r = daemon.post(
            &format!("/api/v1/takes/{id}/start"),
            &json!({}),
            Some(TOKEN),
        );
        assert_eq!(r.status, 200, "{}", r.text());
        loop {
            let m = events.next_event();
            let (Some("state"), Some(data)) = (m.field("event"), m.field("data")) else {
                continue;
            };
            let data: Value = serde_json::from_str(data).unwrap();
            if data["take_id"] == id.as_str() && data["state"] == "complete" {
                break;
            }
        }
        let status = daemon.get(&format!("/api/v1/takes/{id}")).json();
        assert_eq!(status["frames_missing"], 0, "{status}");
        assert_eq!(status["frames_mismatched"], 0, "{status}");
        assert_eq!(status["frames_captured"], 45 * 3, "{status}");
    }
}

/// The lit lights of a `DomeStep` list as (light, level code).
fn lit_codes(list: &Value) -> Vec<(u64, u64)> {
    let mut out: Vec<(u64, u64)> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|l| {
            let level = l["level"].as_f64().unwrap();
            (
                l["light"].as_u64().unwrap(),
                (level * 65535.0).round() as u64,
            )
        })
        .collect();
    out.sort_unstable();
    out
}

/// Runs `take` to its end, checking the console's views at every progress
/// event: a latched step is the planned one, and the write rate is
/// measured. Returns how many steps were seen latched and the top rate.
fn follow_views(daemon: &Daemon, take: &str) -> (usize, f64) {
    let (mut latched_seen, mut top_rate) = (0, 0.0f64);
    daemon.follow(|kind, data| {
        if kind == "progress" && data["take_id"] == take {
            let step = daemon.get("/api/v1/dome/step").json();
            if step["take_id"] == take
                && let Some(latched) = step["latched"].as_array()
            {
                latched_seen += 1;
                assert!(!latched.is_empty(), "{step}");
                assert_eq!(
                    lit_codes(&step["latched"]),
                    lit_codes(&step["planned"]),
                    "frame {}",
                    step["frame"]
                );
            }
            let storage = daemon.get("/api/v1/storage").json();
            top_rate = top_rate.max(storage["write_bytes_per_s"].as_f64().unwrap());
        }
        kind == "state" && data["take_id"] == take && data["state"] != "capturing"
    });
    (latched_seen, top_rate)
}

#[test]
fn the_console_views_follow_a_take_on_the_simulated_dome() {
    let data = tempfile::tempdir().unwrap();
    let daemon = serve(data.path());

    // The map: every light and camera, on the preview's projection.
    let dome = daemon.get("/api/v1/dome").json();
    let lights = dome["lights"].as_array().unwrap();
    assert_eq!(lights.len(), 460);
    assert_eq!(dome["cameras"].as_array().unwrap().len(), 140);
    for l in lights {
        let (lon, lat) = (
            l["lon_deg"].as_f64().unwrap(),
            l["lat_deg"].as_f64().unwrap(),
        );
        assert!(
            (l["x"].as_f64().unwrap() - (lon + 180.0) / 360.0).abs() < 1e-9,
            "{l}"
        );
        assert!(
            (l["y"].as_f64().unwrap() - (90.0 - lat) / 180.0).abs() < 1e-9,
            "{l}"
        );
    }
    let idle = daemon.get("/api/v1/dome/step").json();
    assert_eq!(idle["take_id"], Value::Null);
    assert_eq!(idle["planned"], json!([]));
    let storage = daemon.get("/api/v1/storage").json();
    assert!(storage["free_bytes"].as_u64().unwrap() > 0);
    assert!(storage["total_bytes"].as_u64() >= storage["free_bytes"].as_u64());
    assert_eq!(storage["write_bytes_per_s"], 0.0);

    // Two takes in a row: the second's latched steps are its own.
    for _ in 0..2 {
        let take = daemon.create(3.0);
        let planned = daemon.get(&format!("/api/v1/takes/{take}/cameras")).json();
        assert_eq!(planned["state"], "planned");
        assert!(
            planned["cameras"]
                .as_array()
                .unwrap()
                .iter()
                .all(|c| c["condition"] == "waiting" && c["frames_captured"] == 0),
            "{planned}"
        );
        let started = daemon.post(
            &format!("/api/v1/takes/{take}/start"),
            &json!({}),
            Some(TOKEN),
        );
        assert_eq!(started.status, 200, "{}", started.text());
        let (latched_seen, top_rate) = follow_views(&daemon, &take);
        assert!(latched_seen > 0, "no latched step was seen");
        assert!(top_rate > 0.0, "no write rate was measured");

        // Once ended, every camera's counters add up to the take's.
        let status = daemon.get(&format!("/api/v1/takes/{take}")).json();
        assert_eq!(status["state"], "complete", "{status}");
        let cams = daemon.get(&format!("/api/v1/takes/{take}/cameras")).json();
        let cameras = cams["cameras"].as_array().unwrap();
        assert_eq!(cameras.len(), 3);
        let sum = |k: &str| cameras.iter().map(|c| c[k].as_u64().unwrap()).sum::<u64>();
        assert_eq!(
            sum("frames_captured"),
            status["frames_captured"].as_u64().unwrap()
        );
        assert_eq!(sum("frames_missing"), 0);
        let last = status["frames_triggered"].as_u64().unwrap() - 1;
        for c in cameras {
            assert_eq!(c["condition"], "ok", "{c}");
            assert_eq!(c["last_frame"].as_u64(), Some(last), "{c}");
            assert_eq!(c["node"], Value::Null);
        }
        assert_eq!(
            daemon.get("/api/v1/storage").json()["write_bytes_per_s"],
            0.0
        );
    }
    assert_eq!(daemon.get("/api/v1/takes/no-such-take/cameras").status, 404);
}

#[test]
fn previews_over_the_rate_limit_are_429_with_retry_after() {
    let data = tempfile::tempdir().unwrap();
    let daemon = serve(data.path());
    let take = daemon.create(0.5);
    let started = daemon.post(
        &format!("/api/v1/takes/{take}/start"),
        &json!({}),
        Some(TOKEN),
    );
    assert_eq!(started.status, 200, "{}", started.text());
    daemon.follow(|kind, data| {
        kind == "state" && data["take_id"] == take && data["state"] != "capturing"
    });

    // 8 clients at once, 10 requests each: far over 20 a second.
    let began = std::time::Instant::now();
    let statuses: Vec<(u16, Option<String>)> = std::thread::scope(|s| {
        let clients: Vec<_> = (0..8)
            .map(|_| {
                s.spawn(|| {
                    (0..10)
                        .map(|_| {
                            let r = daemon.get("/api/v1/cameras/0/preview.png?max_width=8");
                            (r.status, r.header("retry-after").map(str::to_owned))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        clients
            .into_iter()
            .flat_map(|c| c.join().unwrap())
            .collect()
    });
    let elapsed_s = began.elapsed().as_secs_f64();
    let ok = statuses.iter().filter(|(s, _)| *s == 200).count();
    let limited: Vec<_> = statuses.iter().filter(|(s, _)| *s == 429).collect();
    assert_eq!(ok + limited.len(), 80, "{statuses:?}");
    assert!(ok >= 1);
    // A burst of 20, then 20 a second.
    assert!(
        ok as f64 <= 21.0 + 20.0 * elapsed_s,
        "{ok} previews in {elapsed_s:.2} s"
    );
    assert!(
        limited
            .iter()
            .all(|(_, retry)| retry.as_deref() == Some("1"))
    );
}

#[test]
fn node_cameras_report_their_counters_through_the_controller() {
    let _gige = GIGE.lock().unwrap_or_else(|p| p.into_inner());
    let data = tempfile::tempdir().unwrap();
    let daemon = serve_with(data.path(), &["--gige", "--nodes", "2"]);
    let layout = daemon.get("/api/v1/dome").json();
    let on_nodes = layout["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["node"].is_string())
        .count();
    assert!(
        on_nodes > 0,
        "no camera is on a node: {}",
        layout["cameras"][0]
    );
    // Each node's disk, as it answers.
    let storage = daemon.get("/api/v1/storage").json();
    let nodes = storage["nodes"].as_array().unwrap();
    assert_eq!(nodes.len(), 2, "{storage}");
    for n in nodes {
        assert_eq!(n["error"], Value::Null, "{n}");
        assert!(n["free_bytes"].as_u64().unwrap() > 0, "{n}");
        assert!(n["total_bytes"].as_u64() >= n["free_bytes"].as_u64(), "{n}");
    }
    let id = daemon.create(1.0);
    let r = daemon.post(
        &format!("/api/v1/takes/{id}/start"),
        &json!({}),
        Some(TOKEN),
    );
    assert_eq!(r.status, 200, "{}", r.text());
    daemon.follow(|kind, data| {
        kind == "state" && data["take_id"] == id && data["state"] != "capturing"
    });
    let status = daemon.get(&format!("/api/v1/takes/{id}")).json();
    assert_eq!(status["state"], "complete", "{status}");
    let cams = daemon.get(&format!("/api/v1/takes/{id}/cameras")).json();
    let cameras = cams["cameras"].as_array().unwrap();
    assert_eq!(cameras.len(), 3, "{cams}");
    let nodes: std::collections::BTreeSet<&str> =
        cameras.iter().filter_map(|c| c["node"].as_str()).collect();
    assert!(!nodes.is_empty(), "{cams}");
    let captured: u64 = cameras
        .iter()
        .map(|c| c["frames_captured"].as_u64().unwrap())
        .sum();
    assert_eq!(
        captured,
        status["frames_captured"].as_u64().unwrap(),
        "{cams}"
    );
    let last = status["frames_triggered"].as_u64().unwrap() - 1;
    for c in cameras {
        assert_eq!(c["frames_captured"].as_u64(), Some(last + 1), "{c}");
        assert_eq!(c["condition"], "ok", "{c}");
    }
}
