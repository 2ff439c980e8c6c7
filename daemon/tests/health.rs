//! Device health as the service keeps it (issue 27, points 1 to 5): node
//! cameras probed through their node, cameras checked against their
//! calibration, `GET /api/v1/health` answered without reaching a device,
//! the node's server answering while a camera arms slowly, and what a
//! running take holds said to be busy while the rest is still checked.
//!
//! Every fault is the simulator's, at the device: a camera that answers
//! another size, a silent GigE camera, one that acknowledges its trigger
//! mode only after PENDING acks for 5 s.

mod api_support;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use lightstage_api::service::{CaptureService, ServiceError};
use lightstage_capture::remote::{NodeLink, NodeLossPolicy};
use lightstage_capture::rig::Rig;
use lightstage_daemon::service::DomeService;
use lightstage_schemas::{
    DomeCalibration, DomeHealth, HealthCheck, NodeAssignment, PatternKind, PatternSpec,
    SessionConfig, TakeLength, TakeState,
};
use lightstage_simulator::faults::{SimFault, SimFaults};
use lightstage_simulator::render::CI_SCALE;

const TOKEN: &str = "health-token-0123456789abcdef";

/// The simulated GigE cameras bind 127.0.1.N:3956: one such dome at a time.
static ONE_GIGE_DOME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn faults(specs: &[&str]) -> SimFaults {
    SimFaults::new(
        specs
            .iter()
            .map(|s| s.parse::<SimFault>().unwrap())
            .collect(),
    )
}

fn sim_rig(specs: &[&str]) -> Rig {
    let dome = DomeCalibration::simulated(&Default::default());
    Rig::open_sim_with_faults(&dome, CI_SCALE, 3_000_000, None, &faults(specs)).unwrap()
}

fn session(cameras: &[u32], seconds: f64) -> SessionConfig {
    let mut c = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Seconds(seconds),
    );
    c.photosensitivity_acknowledged = true;
    c.cameras = Some(cameras.to_vec());
    c
}

fn device_error(e: ServiceError) -> (String, String) {
    match e {
        ServiceError::Device { device, message } => (device, message),
        other => panic!("a 503 naming the device, not {other:?}"),
    }
}

fn takes_written(data: &Path) -> usize {
    std::fs::read_dir(data.join("takes"))
        .map(|d| d.count())
        .unwrap_or(0)
}

#[test]
fn a_camera_answering_another_size_than_its_calibration_is_refused_with_both() {
    let rig = sim_rig(&["camera-size=2:256x128"]);
    let cam = rig.calibration.camera(2).unwrap().clone();
    let data = tempfile::tempdir().unwrap();
    let (service, _) = DomeService::new(rig, data.path()).unwrap();
    let (device, message) =
        device_error(service.create_session(session(&[1, 2], 1.0)).unwrap_err());
    assert_eq!(device, "camera 2 (sim://dome/camera/2)");
    let calibrated = format!("{} x {}", cam.width, cam.height);
    assert!(
        message.contains("256 x 128") && message.contains(&calibrated),
        "both sizes: {message}"
    );
    assert_eq!(takes_written(data.path()), 0, "no take is written");
    let health = service.health();
    let entry = health
        .devices
        .iter()
        .find(|d| d.kind == "camera" && d.id == 2)
        .unwrap();
    assert!(!entry.ok, "{entry:?}");
    assert_eq!(entry.check, HealthCheck::Probed);
    assert!(entry.detail.contains("256 x 128"), "{entry:?}");
    let other = health
        .devices
        .iter()
        .find(|d| d.kind == "camera" && d.id == 1)
        .unwrap();
    assert!(other.ok, "{other:?}");
}

/// The API on a real socket, over `service`.
struct Api {
    addr: SocketAddr,
    _shutdown: tokio::sync::oneshot::Sender<()>,
}

fn serve(service: DomeService) -> Api {
    let config = lightstage_api::ApiConfig::new(lightstage_api::Token::new(TOKEN).unwrap());
    let router = lightstage_api::router(Arc::new(service), config);
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let (shutdown, shutdown_rx) = tokio::sync::oneshot::channel::<()>();
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async move {
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            addr_tx.send(listener.local_addr().unwrap()).unwrap();
            let _ = lightstage_api::serve(listener, router, async {
                let _ = shutdown_rx.await;
            })
            .await;
        });
    });
    Api {
        addr: addr_rx.recv().unwrap(),
        _shutdown: shutdown,
    }
}

fn call(api: &Api, method: &str, path: &str, body: Option<&str>) -> api_support::Response {
    let auth = format!("Bearer {TOKEN}");
    api_support::request(
        api.addr,
        method,
        path,
        &[
            ("Authorization", &auth),
            ("Content-Type", "application/json"),
        ],
        body.map(str::as_bytes),
    )
}

/// 200 health requests at once, each answered 200.
fn health_storm(api: &Api) {
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..200)
            .map(|_| scope.spawn(|| call(api, "GET", "/api/v1/health", None).status))
            .collect();
        for h in handles {
            assert_eq!(h.join().unwrap(), 200);
        }
    });
}

/// Creates and starts a 1 s session of cameras 0..4 over HTTP, and waits
/// for the take to end.
fn one_take(api: &Api, service: &DomeService) {
    let config = serde_json::to_string(&session(&[0, 1, 2, 3], 1.0)).unwrap();
    let created = call(api, "POST", "/api/v1/sessions", Some(&config));
    assert_eq!(created.status, 201, "{}", created.text());
    let id = created.json()["take_id"].as_str().unwrap().to_owned();
    let started = call(api, "POST", &format!("/api/v1/takes/{id}/start"), None);
    assert_eq!(started.status, 200, "{}", started.text());
    assert!(service.wait_idle(Duration::from_secs(60)), "the take ends");
    let status = service.status(&id).unwrap();
    assert_eq!(status.state, TakeState::Complete, "{status:?}");
}

#[test]
fn health_requests_read_no_camera_register_even_during_create_and_start() {
    let rig = sim_rig(&[]);
    let sim = rig.sim().unwrap();
    let reads = move || sim.lock().unwrap().camera_register_reads();
    let data = tempfile::tempdir().unwrap();
    let (service, _) = DomeService::new(rig, data.path()).unwrap();
    let api = serve(service.clone());

    let before = reads();
    health_storm(&api);
    assert_eq!(
        reads() - before,
        0,
        "200 idle health requests read registers"
    );

    // The same take twice: alone, then with 200 health requests beside
    // its create and start. The requests add no read.
    let before = reads();
    one_take(&api, &service);
    let alone = reads() - before;
    assert!(alone > 0, "a take reads its cameras' registers");
    let before = reads();
    std::thread::scope(|scope| {
        let storm = scope.spawn(|| health_storm(&api));
        one_take(&api, &service);
        storm.join().unwrap();
    });
    let beside = reads() - before;
    assert_eq!(
        beside, alone,
        "health requests beside a take read registers"
    );
    let health: DomeHealth =
        serde_json::from_slice(&call(&api, "GET", "/api/v1/health", None).body).unwrap();
    let camera = health
        .devices
        .iter()
        .find(|d| d.kind == "camera" && d.id == 0)
        .unwrap();
    assert_eq!(camera.check, HealthCheck::Probed, "{camera:?}");
    assert!(camera.ok && camera.checked_unix_ns.is_some(), "{camera:?}");
}

#[test]
fn during_a_take_what_it_holds_is_busy_and_the_rest_is_still_checked() {
    let rig = sim_rig(&["camera-silent=5"]);
    let buses = rig
        .device_uris()
        .iter()
        .filter(|d| d.0 == "led_bus")
        .count();
    assert!(buses > 0);
    let data = tempfile::tempdir().unwrap();
    let (service, _) = DomeService::new(rig, data.path()).unwrap();
    let created = service.create_session(session(&[0, 1], 60.0)).unwrap();
    service.start(&created.take_id).unwrap();

    let health = service.health();
    assert_eq!(
        health.active_take.as_deref(),
        Some(created.take_id.as_str())
    );
    let all = DomeCalibration::simulated(&Default::default());
    let count = |kind: &str| health.devices.iter().filter(|d| d.kind == kind).count();
    assert_eq!(count("led_bus"), buses, "every bus is listed");
    assert_eq!(count("camera"), all.cameras.len(), "every camera is listed");
    for d in &health.devices {
        let held = d.kind != "camera" || d.id <= 1;
        assert_eq!(d.check == HealthCheck::Busy, held, "{d:?}");
    }
    let cam0 = health
        .devices
        .iter()
        .find(|d| d.kind == "camera" && d.id == 0)
        .unwrap();
    assert!(cam0.detail.contains(&created.take_id), "{cam0:?}");

    // A session of a camera the take does not hold is checked now.
    let (device, message) = device_error(service.create_session(session(&[5], 1.0)).unwrap_err());
    assert_eq!(device, "camera 5 (sim://dome/camera/5)", "{message}");
    // One of the take's own cameras is busy, not probed: it plans.
    service.create_session(session(&[1], 1.0)).unwrap();

    service.abort(&created.take_id).unwrap();
    assert!(service.wait_idle(Duration::from_secs(60)));
}

// ---- capture nodes ----

/// A node process, killed and reaped when dropped.
struct NodeChild(Child);

impl Drop for NodeChild {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn node_process(data: &Path) -> (NodeChild, String) {
    node_process_at(data, "127.0.0.1:0")
}

/// A node serving on `bind` (a port of its own, or one a killed node had).
fn node_process_at(data: &Path, bind: &str) -> (NodeChild, String) {
    let mut child = NodeChild(
        Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(["node", "serve", "--bind", bind, "--data"])
            .arg(data)
            .env("LIGHTSTAGE_TOKEN", TOKEN)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut err = BufReader::new(child.0.stderr.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        assert!(err.read_line(&mut line).unwrap_or(0) > 0, "the node exited");
        if let Some(rest) = line.split("listening on ").nth(1) {
            let addr = rest.split_whitespace().next().unwrap().to_string();
            // Drained, so the node never blocks on a full pipe.
            std::thread::spawn(move || for _ in err.lines() {});
            return (child, addr);
        }
    }
}

/// A controller over the simulated dome, its GigE cameras `node_cameras`
/// ingested by a node at `url`.
fn controller(specs: &[&str], url: &str, node_cameras: &[u32], data: &Path) -> DomeService {
    let mut rig = sim_rig(specs);
    rig.use_sim_gige(lightstage_simulator::gige_camera::GigeBase::DEFAULT)
        .unwrap();
    let nodes = [(
        "node-a".to_string(),
        NodeAssignment {
            url: url.into(),
            cameras: node_cameras.to_vec(),
            tls_sha256: None,
        },
    )]
    .into();
    rig.set_nodes(
        nodes,
        NodeLink {
            token: TOKEN.into(),
            on_loss: NodeLossPolicy::Continue,
        },
    )
    .unwrap();
    DomeService::new(rig, data).unwrap().0
}

#[test]
fn a_silent_camera_on_a_node_is_refused_naming_the_node_and_the_camera() {
    let _guard = ONE_GIGE_DOME.lock().unwrap_or_else(|p| p.into_inner());
    let node_dir = tempfile::tempdir().unwrap();
    let (_node, addr) = node_process(node_dir.path());
    let data = tempfile::tempdir().unwrap();
    let service = controller(
        &["camera-silent=1"],
        &format!("http://{addr}"),
        &[0, 1],
        data.path(),
    );
    let (device, message) = device_error(
        service
            .create_session(session(&[0, 1, 2], 1.0))
            .unwrap_err(),
    );
    assert!(
        device.starts_with("camera 1 on node node-a (gige://"),
        "{device}: {message}"
    );
    assert_eq!(takes_written(data.path()), 0, "no take is written");
    let health = service.health();
    let on_node: Vec<_> = health
        .devices
        .iter()
        .filter(|d| d.kind == "camera" && d.node.as_deref() == Some("node-a"))
        .collect();
    assert_eq!(on_node.len(), 2, "{health:?}");
    // The node itself has an entry of its own, present: it answered.
    let node = health.devices.iter().find(|d| d.kind == "node").unwrap();
    assert_eq!(
        (node.node.as_deref(), node.state),
        (Some("node-a"), lightstage_schemas::DeviceState::Present),
        "{node:?}"
    );
    let healthy = on_node.iter().find(|d| d.id == 0).unwrap();
    assert!(
        healthy.ok && healthy.check == HealthCheck::Probed,
        "{healthy:?}"
    );
    assert!(healthy.detail.starts_with("answers "), "{healthy:?}");
    let silent = on_node.iter().find(|d| d.id == 1).unwrap();
    assert!(!silent.ok, "{silent:?}");
    // The local cameras are listed beside them.
    assert!(
        health
            .devices
            .iter()
            .any(|d| d.kind == "camera" && d.id == 2 && d.node.is_none())
    );
}

/// A node of an older release: it answers `GET /api/v1/node` and nothing
/// else (404), as one built before the camera probe would.
fn old_node() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut s) = stream else { return };
            let mut head = Vec::new();
            let mut byte = [0u8; 1];
            while !head.ends_with(b"\r\n\r\n") && s.read(&mut byte).unwrap_or(0) == 1 {
                head.push(byte[0]);
            }
            let head = String::from_utf8_lossy(&head).to_string();
            let length: usize = head
                .lines()
                .find_map(|l| {
                    l.to_ascii_lowercase()
                        .strip_prefix("content-length:")
                        .map(|v| v.trim().parse().unwrap_or(0))
                })
                .unwrap_or(0);
            let mut body = vec![0u8; length];
            let _ = s.read_exact(&mut body);
            let (status, body) = if head.starts_with("GET /api/v1/node ") {
                ("200 OK", r#"{"software_version":"lightstage 0.0.9","active_take":null,"takes":"/old","node_unix_ns":1}"#.to_string())
            } else {
                (
                    "404 Not Found",
                    r#"{"code":"not_found","message":"no such route on a capture node"}"#
                        .to_string(),
                )
            };
            let _ = write!(
                s,
                "HTTP/1.1 {status}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            );
        }
    });
    format!("http://{addr}")
}

#[test]
fn a_node_too_old_to_probe_its_cameras_is_named_not_checkable_never_healthy() {
    let _guard = ONE_GIGE_DOME.lock().unwrap_or_else(|p| p.into_inner());
    let data = tempfile::tempdir().unwrap();
    let service = controller(&[], &old_node(), &[0, 1], data.path());
    let created = service.create_session(session(&[0, 1, 2], 1.0)).unwrap();
    assert!(
        created
            .warnings
            .iter()
            .any(|w| w.contains("camera 0 on node node-a") && w.contains("not checkable")),
        "{:?}",
        created.warnings
    );
    let health = service.health();
    for id in [0, 1] {
        let d = health
            .devices
            .iter()
            .find(|d| d.kind == "camera" && d.id == id)
            .unwrap();
        assert_eq!(d.check, HealthCheck::NotCheckable, "{d:?}");
        assert!(!d.ok, "not checkable is not healthy: {d:?}");
    }
}

fn node_info_latency(addr: &str) -> (Duration, serde_json::Value) {
    let t = Instant::now();
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET /api/v1/node HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let body = text.split("\r\n\r\n").nth(1).unwrap_or_default();
    (t.elapsed(), serde_json::from_str(body).unwrap())
}

#[test]
fn the_node_answers_while_one_of_its_cameras_takes_5_s_to_arm() {
    let _guard = ONE_GIGE_DOME.lock().unwrap_or_else(|p| p.into_inner());
    let node_dir = tempfile::tempdir().unwrap();
    let (_node, addr) = node_process(node_dir.path());
    let data = tempfile::tempdir().unwrap();
    let service = controller(
        &["camera-arm-delay=0:5"],
        &format!("http://{addr}"),
        &[0, 1],
        data.path(),
    );
    let created = service.create_session(session(&[0, 1], 1.0)).unwrap();
    let started = AtomicBool::new(false);
    let armed_after = std::thread::scope(|scope| {
        let t0 = Instant::now();
        let start = scope.spawn(|| {
            let s = service.start(&created.take_id);
            started.store(true, Ordering::SeqCst);
            s
        });
        // Asked until the node says it has the part (it arms from then).
        let mut answered_during_arm = Vec::new();
        while !started.load(Ordering::SeqCst) {
            let (latency, info) = node_info_latency(&addr);
            // A poll interval, not a synchronisation: the flag ends the loop.
            std::thread::sleep(Duration::from_millis(20));
            if info["active_take"].as_str() == Some(created.take_id.as_str())
                && !started.load(Ordering::SeqCst)
            {
                answered_during_arm.push(latency);
            }
        }
        start.join().unwrap().unwrap();
        (t0.elapsed(), answered_during_arm)
    });
    let (arm, during) = armed_after;
    assert!(
        arm >= Duration::from_secs(5),
        "the arm took the delay: {arm:?}"
    );
    assert!(!during.is_empty(), "the node was asked while it armed");
    let slowest = during.iter().max().unwrap();
    assert!(
        *slowest < Duration::from_secs(2),
        "GET /api/v1/node waited {slowest:?} behind the 5 s arm ({} answers during it)",
        during.len()
    );
    assert!(service.wait_idle(Duration::from_secs(60)));
}

/// Lights of the simulated dome that are not on `bus`.
fn lights_off_bus(dome: &DomeCalibration, bus: u16) -> Vec<u32> {
    dome.lights
        .iter()
        .filter(|l| l.dmx.is_none() && l.bus != bus)
        .map(|l| l.id)
        .collect()
}

/// Pulls LED bus `bus`'s cable: its board closes the pty.
fn unplug_bus(rig: &Rig, bus: u16) {
    unplug_sim_bus(&rig.sim().unwrap(), bus);
}

fn unplug_sim_bus(sim: &std::sync::Mutex<lightstage_simulator::dome::SimDome>, bus: u16) {
    let mut sim = sim.lock().unwrap();
    let board = sim.leds.boards.iter_mut().find(|b| b.bus() == bus).unwrap();
    board.unplug();
}

/// Issue 29, point 3: devices a session does not use never block it; the
/// ones it needs that fail are all named in one 503, and `start` checks
/// again.
#[test]
fn a_session_is_refused_only_for_the_devices_it_needs_naming_each() {
    let rig = sim_rig(&["camera-silent=3"]);
    unplug_bus(&rig, 5);
    let lights = lights_off_bus(&rig.calibration, 5);
    let data = tempfile::tempdir().unwrap();
    let (service, _) = DomeService::new(rig, data.path()).unwrap();
    // Neither bus 5 nor camera 3 is this session's: it is created.
    let mut fine = session(&[1, 2], 1.0);
    fine.lights = Some(lights.clone());
    service
        .create_session(fine)
        .expect("bus 5 and camera 3 are not needed");
    // Every light and camera 3: both devices named in one answer.
    let (device, message) =
        device_error(service.create_session(session(&[1, 3], 1.0)).unwrap_err());
    assert!(
        device.contains("led_bus 5 (") && device.contains("camera 3 ("),
        "{device}"
    );
    assert!(
        message.contains("led_bus 5") && message.contains("camera 3"),
        "{message}"
    );
}

#[test]
fn start_checks_the_devices_again() {
    let rig = sim_rig(&[]);
    let sim = rig.sim().unwrap();
    let lights: Vec<u32> = rig
        .calibration
        .lights
        .iter()
        .filter(|l| l.dmx.is_none() && l.bus == 4)
        .map(|l| l.id)
        .collect();
    let data = tempfile::tempdir().unwrap();
    let (service, _) = DomeService::new(rig, data.path()).unwrap();
    let mut config = session(&[1], 1.0);
    config.lights = Some(lights);
    let created = service.create_session(config).unwrap();
    // The bus the session's lights are on goes between create and start.
    unplug_sim_bus(&sim, 4);
    let (device, _) = device_error(service.start(&created.take_id).unwrap_err());
    assert!(device.starts_with("led_bus 4 ("), "{device}");
    let status = service.status(&created.take_id).unwrap();
    assert_eq!(status.state, TakeState::Planned, "nothing started");
}

/// Issue 29, point 2: a capture node killed and started again (on its
/// port) is `missing` once a check finds it gone, then `present` again by
/// the service's own retries, with no restart of the controller: over 10
/// restarts.
#[test]
fn a_restarted_capture_node_is_present_again_without_a_restart() {
    use lightstage_schemas::DeviceState;
    let _guard = ONE_GIGE_DOME.lock().unwrap_or_else(|p| p.into_inner());
    let node_dir = tempfile::tempdir().unwrap();
    let (node, addr) = node_process(node_dir.path());
    let mut node = Some(node);
    let data = tempfile::tempdir().unwrap();
    let service = controller(&[], &format!("http://{addr}"), &[0, 1], data.path());
    service.set_supervision(Some(lightstage_daemon::service::Supervision {
        probe_every: Duration::from_secs(10),
        tick: None,
    }));
    let node_state = || {
        let health = service.health();
        let d = health.devices.iter().find(|d| d.kind == "node").unwrap();
        (d.state, d.name())
    };
    assert_eq!(node_state().0, DeviceState::Present);
    let mut times = Vec::new();
    for _ in 0..10 {
        drop(node.take());
        let (device, message) =
            device_error(service.create_session(session(&[0, 2], 1.0)).unwrap_err());
        assert!(
            device.contains("node node-a (http://"),
            "{device}: {message}"
        );
        assert_eq!(node_state().0, DeviceState::Missing, "{message}");
        node = Some(node_process_at(node_dir.path(), &addr).0);
        let back = Instant::now();
        while node_state().0 != DeviceState::Present {
            assert!(
                back.elapsed() < Duration::from_secs(15),
                "{:?}",
                node_state()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        times.push(back.elapsed());
    }
    times.sort();
    eprintln!(
        "figure: capture node: back to present in median {:?}, max {:?} over 10 restarts",
        times[5], times[9]
    );
    // A session that needs it is created again.
    service
        .create_session(session(&[0, 2], 1.0))
        .expect("the node is back");
}
