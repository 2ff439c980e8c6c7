//! Capture across machines on one host: `lightstage capture --sim --gige
//! --nodes N` runs the controller and N real `lightstage node serve`
//! processes, so a SIGKILL or SIGSTOP of one is a real node loss.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use lightstage_schemas::{CameraFrameStatus, PartState, TakeParts, TakeState, TimeSource};
use lightstage_simulator::u3v_camera::decode_test_image_index;
use lightstage_take::{FrameSlot, TakeReader};

/// A node process the capture started.
#[derive(Debug, Clone)]
struct NodeProc {
    pid: i32,
}

struct Capture {
    _guard: std::sync::MutexGuard<'static, ()>,
    child: Child,
    nodes: BTreeMap<String, NodeProc>,
    out: PathBuf,
    node_data: PathBuf,
    _dir: tempfile::TempDir,
    log: mpsc::Receiver<String>,
}

/// The controller's and the nodes' token in these tests.
const TOKEN: &str = "nodes-test-token-0123456789abcdef";

/// One whole-dome capture at a time: each is a real-time take of 140
/// cameras over several processes, and two at once on a 2-core machine
/// would measure the machine, not the pipeline.
static ONE_DOME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Starts a capture with `nodes` node processes; returns once every node
/// listens (the capture prints `node NAME pid PID url URL`).
fn start(nodes: u32, seconds: &str, extra: &[&str]) -> Capture {
    let guard = ONE_DOME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("takes");
    let node_data = dir.path().join("nodes");
    let mut child = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["capture", "--sim", "--gige", "--pattern", "group5"])
        .args(["--seconds", seconds, "--nodes", &nodes.to_string()])
        .arg("--out")
        .arg(&out)
        .arg("--node-data")
        .arg(&node_data)
        .args(extra)
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, log) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{line}");
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut found = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while found.len() < nodes as usize {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = log.recv_timeout(left).expect("every node process starts");
        let w: Vec<&str> = line.split_whitespace().collect();
        if let ["node", name, "pid", pid, "url", _url, ..] = w[..] {
            found.insert(
                name.to_string(),
                NodeProc {
                    pid: pid.parse().unwrap(),
                },
            );
        }
    }
    Capture {
        _guard: guard,
        child,
        nodes: found,
        out,
        node_data,
        _dir: dir,
        log,
    }
}

impl Capture {
    /// Blocks until the controller has journaled `steps` triggered steps.
    fn wait_steps(&mut self, steps: usize) {
        let deadline = Instant::now() + Duration::from_secs(90);
        loop {
            if let Some(take) = self.take_dir() {
                let text = std::fs::read(take.join("steps.jsonl")).unwrap_or_default();
                if text.iter().filter(|b| **b == b'\n').count() >= steps {
                    return;
                }
            }
            assert!(
                self.child.try_wait().unwrap().is_none(),
                "the capture ended early"
            );
            assert!(Instant::now() < deadline, "no {steps} steps journaled");
            while self.log.try_recv().is_ok() {}
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn take_dir(&self) -> Option<PathBuf> {
        std::fs::read_dir(&self.out)
            .ok()?
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .find(|p| p.join("take.json").exists())
    }

    /// Waits for the end and returns the printed summary.
    fn finish(mut self) -> (serde_json::Value, PathBuf, PathBuf, Self) {
        let deadline = Instant::now() + Duration::from_secs(180);
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() >= deadline {
                let _ = self.child.kill();
                panic!("the capture hangs");
            }
            while self.log.try_recv().is_ok() {}
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut stdout = String::new();
        self.child
            .stdout
            .take()
            .unwrap()
            .read_to_string(&mut stdout)
            .unwrap();
        let summary: serde_json::Value = serde_json::from_str(&stdout)
            .unwrap_or_else(|e| panic!("a summary ({e}, exit {status}): {stdout}"));
        let take = self.take_dir().unwrap();
        let data = self.node_data.clone();
        (summary, take, data, self)
    }
}

fn signal(pid: i32, sig: nix::sys::signal::Signal) {
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), sig).unwrap();
}

fn parts(take: &Path) -> TakeParts {
    let text = std::fs::read_to_string(take.join("parts.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Every journaled `ok` frame of a part is on disk, in the step its trigger
/// counter says, and is the image of that trigger. Returns (ok frames, the
/// newest ok frame).
fn check_part(dir: &Path) -> (u64, Option<u64>) {
    let take = TakeReader::open(dir).unwrap();
    let steps = take.steps().unwrap();
    let (mut ok, mut newest) = (0u64, None);
    for cam in &take.manifest.cameras {
        let file = take.camera(*cam).unwrap();
        let mut buf = vec![0u8; file.frame_bytes() as usize];
        for r in &steps {
            if r.cameras[cam] != CameraFrameStatus::Ok {
                continue;
            }
            let index = file.index(r.frame).unwrap();
            assert_eq!(index.slot, FrameSlot::Ok, "camera {cam} frame {}", r.frame);
            assert_eq!(index.trigger_counter, u32::try_from(r.frame).ok());
            file.read_frame(r.frame, &mut buf).unwrap();
            assert_eq!(decode_test_image_index(&buf), Some(r.frame), "camera {cam}");
            ok += 1;
            newest = newest.max(Some(r.frame));
        }
    }
    (ok, newest)
}

fn summary_nodes(summary: &serde_json::Value) -> BTreeMap<String, serde_json::Value> {
    summary["nodes"]
        .as_array()
        .expect("the summary lists the nodes")
        .iter()
        .map(|n| (n["name"].as_str().unwrap().to_string(), n.clone()))
        .collect()
}

#[test]
fn a_three_node_take_captures_every_frame_in_its_step() {
    let capture = start(3, "10", &[]);
    let (summary, take, _, _c) = capture.finish();
    assert_eq!(summary["state"], "complete", "{summary}");
    assert_eq!(summary["frames_triggered"], 900);
    assert_eq!(summary["frames_missing"], 0, "{summary}");
    assert_eq!(summary["frames_mismatched"], 0);
    assert_eq!(summary["frames_captured"], 900 * 140);
    assert_eq!(summary["cameras"], 140);
    // The nodes' ingest threads' CPU reaches the controller's summary.
    assert!(
        summary["ingest_cpu_s"].as_f64().is_some_and(|s| s > 0.0),
        "{summary}"
    );
    let parts = parts(&take);
    let nodes = summary_nodes(&summary);
    let controller_steps = TakeReader::open(&take).unwrap().steps().unwrap();
    assert_eq!(controller_steps.len(), 900);
    let mut all: Vec<u32> = Vec::new();
    for part in parts.parts.iter().filter(|p| p.url.is_some()) {
        assert_eq!(part.state, PartState::Complete, "{part:?}");
        let n = &nodes[&part.name];
        assert_eq!(n["state"], "complete");
        assert_eq!(n["frames_captured"], part.frames_captured);
        assert_eq!(n["frames_missing"], 0);
        let (ok, _) = check_part(Path::new(&part.dir));
        assert_eq!(ok, part.frames_captured);
        assert_eq!(ok, 900 * part.cameras.len() as u64);
        // Each step's time is the one the controller measured, carried
        // by the heartbeats, and the same as the controller's own.
        let node_steps = TakeReader::open(Path::new(&part.dir))
            .unwrap()
            .steps()
            .unwrap();
        for (n, c) in node_steps.iter().zip(&controller_steps) {
            assert_eq!(n.t_source, Some(TimeSource::SyncDevice), "{n:?}");
            assert_eq!((n.frame, n.t_ns), (c.frame, c.t_ns), "{n:?} vs {c:?}");
        }
        assert!(
            part.clock_rtt_ns.is_some_and(|r| r > 0),
            "a clock offset was estimated"
        );
        all.extend(&part.cameras);
    }
    all.sort_unstable();
    assert_eq!(
        all,
        (0..140).collect::<Vec<u32>>(),
        "every camera under one node"
    );
}

#[test]
fn a_killed_node_loses_only_its_cameras_and_only_after_the_kill() {
    let mut capture = start(3, "10", &[]);
    capture.wait_steps(450);
    let victim = capture.nodes["node-2"].clone();
    signal(victim.pid, nix::sys::signal::Signal::SIGKILL);
    let (summary, take, node_data, _c) = capture.finish();
    assert_eq!(summary["state"], "complete", "the take goes on: {summary}");
    assert_eq!(summary["frames_triggered"], 900);
    let parts = parts(&take);
    let nodes = summary_nodes(&summary);
    let lost = parts.parts.iter().find(|p| p.name == "node-2").unwrap();
    assert_eq!(lost.state, PartState::Lost);
    assert_eq!(nodes["node-2"]["state"], "lost");
    let lost_at = lost.lost_at_frame.expect("when it was lost");
    assert!(lost_at >= 450, "lost after the kill, at frame {lost_at}");
    let (ok, newest) = check_part(Path::new(&lost.dir));
    assert!(
        newest.is_some_and(|f| f < lost_at),
        "no frame journaled after the loss"
    );
    assert!(
        ok >= 400 * lost.cameras.len() as u64,
        "frames before the kill are kept: {ok}"
    );
    assert!(lost.frames_missing > 0);
    assert_eq!(nodes["node-2"]["frames_missing"], lost.frames_missing);
    for part in parts
        .parts
        .iter()
        .filter(|p| p.url.is_some() && p.name != "node-2")
    {
        assert_eq!(part.state, PartState::Complete, "{part:?}");
        assert_eq!(
            part.frames_missing, 0,
            "only the lost node's cameras miss frames"
        );
        assert_eq!(nodes[&part.name]["frames_missing"], 0);
    }
    let missing: u64 = parts.parts.iter().map(|p| p.frames_missing).sum();
    assert_eq!(
        summary["frames_missing"], missing,
        "the summary and parts.json agree"
    );
    // The node restarts: it marks its own part interrupted and keeps it.
    let mut out = NodeChild(
        Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(["node", "serve", "--bind", "127.0.0.1:0", "--data"])
            .arg(node_data.join("node-2"))
            .env("LIGHTSTAGE_TOKEN", "restart-token-0123456789abcdef")
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut err = BufReader::new(out.stderr.take().unwrap());
    let mut line = String::new();
    let mut said = String::new();
    while err.read_line(&mut line).unwrap() > 0 {
        said.push_str(&line);
        if line.contains("listening on") {
            break;
        }
        line.clear();
    }
    let _ = out.kill();
    let _ = out.wait();
    assert!(said.contains("interrupted"), "{said}");
    let part = TakeReader::open(Path::new(&lost.dir)).unwrap();
    assert_eq!(part.manifest.state, TakeState::Interrupted);
    assert_eq!(
        check_part(Path::new(&lost.dir)).0,
        ok,
        "every journaled frame kept"
    );
    gather_and_export(&take, &parts, lost);
}

/// The multi-part take `gather`s into an ordinary take that reads back
/// byte for byte, and exports to Goliath's layout with every camera and exactly
/// the lost node's unjournaled frames listed missing.
fn gather_and_export(take: &Path, parts: &TakeParts, lost: &lightstage_schemas::TakePart) {
    let work = tempfile::tempdir().unwrap();
    let gathered = work.path().join("gathered");
    // The capture stopped its node processes when it ended, so every part
    // is read from its disk (reading over a node's API is tested against
    // the node's file routes in take_parts.rs).
    let part_args: Vec<String> = parts
        .parts
        .iter()
        .filter(|p| p.url.is_some())
        .flat_map(|p| ["--part".to_string(), format!("{}={}", p.name, p.dir)])
        .collect();
    let run = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(args)
            .args(&part_args)
            .env("LIGHTSTAGE_TOKEN", TOKEN)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let summary = run(&[
        "take".as_ref(),
        "gather".as_ref(),
        take.as_os_str(),
        "--out".as_ref(),
        gathered.as_os_str(),
    ]);
    assert!(
        summary.contains("\"lost\""),
        "gather reports the lost node: {summary}"
    );
    assert!(
        summary.contains("\"interrupted\""),
        "and its own part's state: {summary}"
    );
    let whole = TakeReader::open(&gathered).unwrap();
    assert_eq!(whole.manifest.cameras.len(), 140);
    for part in parts.parts.iter().filter(|p| p.url.is_some()) {
        let from = TakeReader::open(Path::new(&part.dir)).unwrap();
        let frames = from.steps().unwrap().len() as u64;
        for cam in &part.cameras {
            let (a, b) = (from.camera(*cam).unwrap(), whole.camera(*cam).unwrap());
            let mut x = vec![0u8; a.frame_bytes() as usize];
            let mut y = vec![0u8; b.frame_bytes() as usize];
            for f in 0..frames {
                assert_eq!(
                    a.index(f).unwrap(),
                    b.index(f).unwrap(),
                    "camera {cam} frame {f}"
                );
                a.read_frame(f, &mut x).unwrap();
                b.read_frame(f, &mut y).unwrap();
                assert!(x == y, "camera {cam} frame {f} reads back byte for byte");
            }
        }
    }
    let export = work.path().join("export");
    run(&[
        "export".as_ref(),
        take.as_os_str(),
        "--out".as_ref(),
        export.as_os_str(),
    ]);
    let missing = std::fs::read_to_string(export.join("missing_frames.csv")).unwrap();
    let mut rows: BTreeMap<u32, u64> = BTreeMap::new();
    for line in missing.lines().skip(1) {
        let camera: u32 = line.split(',').nth(1).unwrap().parse().unwrap();
        *rows.entry(camera).or_default() += 1;
    }
    let lost_part = TakeReader::open(Path::new(&lost.dir)).unwrap();
    let journaled = lost_part.steps().unwrap();
    for cam in 0..140u32 {
        let want = if lost.cameras.contains(&cam) {
            let ok = journaled
                .iter()
                .filter(|r| r.cameras.get(&cam) == Some(&CameraFrameStatus::Ok))
                .count() as u64;
            900 - ok
        } else {
            0
        };
        assert_eq!(
            rows.get(&cam).copied().unwrap_or(0),
            want,
            "missing rows of camera {cam}"
        );
        assert!(
            export.join("image").join(format!("cam{cam}.zip")).exists(),
            "camera {cam} exported"
        );
    }
}

#[test]
fn a_node_stopped_for_3_s_is_declared_lost_within_2_s() {
    let mut capture = start(3, "10", &[]);
    capture.wait_steps(270);
    let victim = capture.nodes["node-1"].clone();
    let stopped_at_steps = 270u64;
    signal(victim.pid, nix::sys::signal::Signal::SIGSTOP);
    // Stopped for 3 s by the clock of the controller's journal: 270 frames.
    capture.wait_steps(270 + 270);
    signal(victim.pid, nix::sys::signal::Signal::SIGCONT);
    let (summary, take, _, _c) = capture.finish();
    assert_eq!(summary["state"], "complete", "{summary}");
    let parts = parts(&take);
    let lost = parts.parts.iter().find(|p| p.name == "node-1").unwrap();
    assert_eq!(lost.state, PartState::Lost, "{lost:?}");
    let at = lost.lost_at_frame.unwrap();
    // Declared within 2 s (180 frames) of the stop, give or take the
    // journal's lag behind the triggers.
    assert!(
        at >= stopped_at_steps && at <= stopped_at_steps + 180 + 30,
        "lost at frame {at}"
    );
    for part in parts
        .parts
        .iter()
        .filter(|p| p.url.is_some() && p.name != "node-1")
    {
        assert_eq!(part.frames_missing, 0, "{part:?}");
    }
}

#[test]
fn losing_a_node_under_abort_turns_the_lights_off_and_aborts() {
    let mut capture = start(2, "10", &["--on-node-loss", "abort"]);
    capture.wait_steps(180);
    let victim = capture.nodes["node-1"].clone();
    signal(victim.pid, nix::sys::signal::Signal::SIGKILL);
    let (summary, take, _, _c) = capture.finish();
    assert_eq!(summary["state"], "aborted", "{summary}");
    assert!(
        summary["reason"]
            .as_str()
            .unwrap()
            .contains("node node-1 lost")
    );
    let latency = summary["lights_off_latency_us"].as_u64().expect("reported");
    assert!(
        latency < 2_000_000,
        "lights off {latency} us after the decision"
    );
    let triggered = summary["frames_triggered"].as_u64().unwrap();
    assert!(triggered < 900, "no trigger after the abort: {triggered}");
    let parts = parts(&take);
    assert_eq!(
        parts
            .parts
            .iter()
            .find(|p| p.name == "node-1")
            .unwrap()
            .state,
        PartState::Lost
    );
    let other = parts.parts.iter().find(|p| p.name == "node-2").unwrap();
    assert_eq!(other.state, PartState::Aborted);
}

/// A node process, killed and reaped when dropped, so that a test that
/// fails part-way leaves none behind.
struct NodeChild(Child);

impl Drop for NodeChild {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl std::ops::Deref for NodeChild {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for NodeChild {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

/// A node process with `token`, and the address it listens on.
fn node_process(data: &Path, token: &str) -> (NodeChild, String) {
    let mut child = NodeChild(
        Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(["node", "serve", "--bind", "127.0.0.1:0", "--data"])
            .arg(data)
            .env("LIGHTSTAGE_TOKEN", token)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        if err.read_line(&mut line).unwrap_or(0) == 0 {
            let status = child.wait();
            panic!("the node exited: {status:?}");
        }
        if let Some(rest) = line.split("listening on ").nth(1) {
            let addr = rest.split_whitespace().next().unwrap().to_string();
            return (child, addr);
        }
    }
}

/// One HTTP/1.1 request; the status code and body.
fn http(addr: &str, request: &str) -> (u16, String) {
    use std::io::Write;
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let code = text.split_whitespace().nth(1).unwrap().parse().unwrap();
    let body = text
        .split("\r\n\r\n")
        .nth(1)
        .unwrap_or_default()
        .to_string();
    (code, body)
}

#[test]
fn every_node_endpoint_needs_the_token_reads_included() {
    let dir = tempfile::tempdir().unwrap();
    let token = "node-token-0123456789abcdef0123";
    let (mut node, addr) = node_process(dir.path(), token);
    // A part on the node's disk, so a file route has something to leak.
    std::fs::create_dir_all(dir.path().join("takes/t1")).unwrap();
    std::fs::write(dir.path().join("takes/t1/take.json"), "{}").unwrap();
    for path in [
        "/api/v1/node",
        "/api/v1/takes/t1",
        "/api/v1/takes/t1/files/take.json",
        "/no/such/route",
    ] {
        let (code, body) = http(
            &addr,
            &format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"),
        );
        assert_eq!(code, 401, "{path}: {body}");
        assert!(
            !body.contains("{}\n") && body.contains("unauthorized"),
            "{path}: {body}"
        );
        let (code, _) = http(
            &addr,
            &format!(
                "GET {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer wrong\r\nConnection: close\r\n\r\n"
            ),
        );
        assert_eq!(code, 401, "{path} with a wrong token");
    }
    let (code, body) = http(
        &addr,
        &format!(
            "GET /api/v1/node HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\nConnection: close\r\n\r\n"
        ),
    );
    assert_eq!(code, 200, "{body}");
    assert!(body.contains("software_version"));
    let _ = node.kill();
    let _ = node.wait();
}

/// A controller (the simulated dome) whose camera 0 is under `url`.
fn controller_service(
    url: &str,
    token: &str,
    data: &Path,
) -> lightstage_daemon::service::DomeService {
    use lightstage_capture::remote::{NodeLink, NodeLossPolicy};
    use lightstage_capture::rig::Rig;
    let dome = lightstage_schemas::DomeCalibration::simulated(&Default::default());
    let mut rig = Rig::open_sim(&dome, lightstage_simulator::render::CI_SCALE, 3_000_000).unwrap();
    let nodes = [(
        "node-a".to_string(),
        lightstage_schemas::NodeAssignment {
            url: url.into(),
            cameras: vec![0],
            tls_sha256: None,
        },
    )]
    .into();
    rig.set_nodes(
        nodes,
        NodeLink {
            token: token.into(),
            on_loss: NodeLossPolicy::Continue,
        },
    )
    .unwrap();
    lightstage_daemon::service::DomeService::new(rig, data)
        .unwrap()
        .0
}

fn one_second_session() -> lightstage_schemas::SessionConfig {
    use lightstage_schemas::{PatternKind, PatternSpec, SessionConfig, TakeLength};
    let mut c = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Seconds(1.0),
    );
    c.photosensitivity_acknowledged = true;
    c.cameras = Some(vec![0, 1]);
    c
}

#[test]
fn a_node_gone_before_the_session_is_refused_naming_it_before_a_take_is_written() {
    use lightstage_api::service::{CaptureService, ServiceError};
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let data = tempfile::tempdir().unwrap();
    let service = controller_service(
        &format!("http://127.0.0.1:{port}"),
        "t-0123456789abcdef",
        data.path(),
    );
    let e = service.create_session(one_second_session()).unwrap_err();
    match &e {
        ServiceError::Device { device, .. } => {
            assert_eq!(
                device,
                &format!("node node-a (http://127.0.0.1:{port})"),
                "{e}"
            )
        }
        other => panic!("a 503 naming the node, not {other:?}"),
    }
    let takes = std::fs::read_dir(data.path().join("takes"))
        .map(|d| d.count())
        .unwrap_or(0);
    assert_eq!(takes, 0, "no take is written");
}

#[test]
fn a_node_that_refuses_the_token_is_refused_naming_it() {
    use lightstage_api::service::{CaptureService, ServiceError};
    let node_dir = tempfile::tempdir().unwrap();
    let (mut node, addr) = node_process(node_dir.path(), "right-token-0123456789abcdef");
    let data = tempfile::tempdir().unwrap();
    let service = controller_service(
        &format!("http://{addr}"),
        "wrong-token-0123456789abcdef",
        data.path(),
    );
    let e = service.create_session(one_second_session()).unwrap_err();
    let _ = node.kill();
    let _ = node.wait();
    match &e {
        ServiceError::Device { device, message } => {
            assert_eq!(device, &format!("node node-a (http://{addr})"));
            assert!(
                message.contains("401") && message.contains("token"),
                "{message}"
            );
        }
        other => panic!("a 503 naming the node, not {other:?}"),
    }
}

#[test]
fn the_daemons_capture_service_is_the_controller_of_a_dome_with_nodes() {
    use lightstage_api::service::CaptureService;
    use lightstage_capture::remote::{NodeLink, NodeLossPolicy};
    use lightstage_capture::rig::Rig;
    let _guard = ONE_DOME.lock().unwrap_or_else(|p| p.into_inner());
    let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
    let mut procs: Vec<(NodeChild, String)> =
        dirs.iter().map(|d| node_process(d.path(), TOKEN)).collect();
    let dome = lightstage_schemas::DomeCalibration::simulated(&Default::default());
    let mut rig = Rig::open_sim(&dome, lightstage_simulator::render::CI_SCALE, 3_000_000).unwrap();
    rig.use_sim_gige(lightstage_simulator::gige_camera::GigeBase::DEFAULT)
        .unwrap();
    let cameras: Vec<u32> = (0..8).collect();
    let dealt =
        lightstage_doctor::nodes_plan::assign_cameras(&rig.calibration, &cameras, 2).unwrap();
    let nodes = dealt
        .iter()
        .zip(&procs)
        .map(|((name, ids), (_, addr))| {
            let url = format!("http://{addr}");
            (
                name.clone(),
                lightstage_schemas::NodeAssignment {
                    url,
                    cameras: ids.clone(),
                    tls_sha256: None,
                },
            )
        })
        .collect();
    let link = NodeLink {
        token: TOKEN.into(),
        on_loss: NodeLossPolicy::Continue,
    };
    rig.set_nodes(nodes, link).unwrap();
    let data = tempfile::tempdir().unwrap();
    let (service, _) = lightstage_daemon::service::DomeService::new(rig, data.path()).unwrap();
    let mut config = one_second_session();
    config.cameras = Some(cameras.clone());
    let created = service.create_session(config).unwrap();
    service.start(&created.take_id).unwrap();
    assert!(service.wait_idle(Duration::from_secs(120)), "the take ends");
    let status = service.status(&created.take_id).unwrap();
    for (child, _) in &mut procs {
        let _ = child.kill();
        let _ = child.wait();
    }
    assert_eq!(status.state, TakeState::Complete, "{status:?}");
    assert_eq!(status.frames_missing, 0, "{status:?}");
    assert_eq!(status.frames_captured, status.frames_triggered * 8);
    let parts = parts(Path::new(&status.take));
    assert_eq!(parts.parts.len(), 3, "the controller's part and two nodes'");
    for part in parts.parts.iter().filter(|p| p.url.is_some()) {
        assert_eq!(part.state, PartState::Complete, "{part:?}");
        let (ok, _) = check_part(Path::new(&part.dir));
        assert_eq!(ok, status.frames_triggered * part.cameras.len() as u64);
    }
}
