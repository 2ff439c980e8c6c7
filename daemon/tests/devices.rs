//! Issue 29: an unattended daemon. `serve --dome F` starts with whatever
//! devices are there, keeps a state for each (`GET /api/v1/devices`), and
//! reconnects by itself when they come back. Every fault here comes from
//! outside the daemon's process, as in the field: a separate `sim serve`
//! process holds the LED buses (reached through symlinks the test
//! re-points, as udev's by-id links are) and GigE cameras, and one more
//! camera runs as its own process, SIGKILLed and SIGSTOPped.

mod api_support;
mod device_support;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use device_support::*;
use lightstage_schemas::{PatternKind, PatternSpec, SessionConfig, TakeLength};

const TOKEN: &str = "devices-test-token-0123456789abcdef";
/// A child process killed when dropped.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Proc {
    fn pid(&self) -> String {
        self.0.id().to_string()
    }

    fn signal(&self, signal: &str) {
        let ok = Command::new("kill")
            .args([signal, &self.pid()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill {signal} {}", self.pid());
    }
}

fn lightstage() -> Command {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
}

/// `lightstage sim serve --gige --report-lit`, with what it printed: the
/// LED buses' ptys, the cameras' URIs, and each bus's lit outputs as the
/// boards report them.
struct SimServe {
    proc: Proc,
    ptys: BTreeMap<u16, PathBuf>,
    cameras: BTreeMap<u32, String>,
    lit: Arc<Mutex<BTreeMap<u16, u64>>>,
}

impl SimServe {
    fn start(dome_file: &Path) -> Self {
        let mut child = lightstage()
            .args(["sim", "serve", "--gige", "--gige-base", SIM_GIGE_BASE])
            .args(["--report-lit", "--baud", &BAUD.to_string(), "--dome"])
            .arg(dome_file)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let proc = Proc(child);
        let (mut ptys, mut cameras) = (BTreeMap::new(), BTreeMap::new());
        loop {
            let line = lines.next().expect("sim serve says ready").unwrap();
            if line == "ready" {
                break;
            }
            let parts: Vec<&str> = line.split_whitespace().collect();
            match parts.as_slice() {
                ["led_bus", id, uri, ..] => {
                    let path = uri.trim_start_matches("serial://");
                    let path = path.split('?').next().unwrap();
                    ptys.insert(id.parse().unwrap(), PathBuf::from(path));
                }
                ["camera", id, uri, ..] if uri.starts_with("gige://") => {
                    cameras.insert(id.parse().unwrap(), (*uri).to_owned());
                }
                _ => {}
            }
        }
        let lit = Arc::new(Mutex::new(BTreeMap::new()));
        let seen = Arc::clone(&lit);
        std::thread::spawn(move || {
            for line in lines.map_while(Result::ok) {
                if let ["lit", bus, n] = line.split_whitespace().collect::<Vec<_>>().as_slice() {
                    seen.lock()
                        .unwrap()
                        .insert(bus.parse().unwrap(), n.parse().unwrap());
                }
            }
        });
        Self {
            proc,
            ptys,
            cameras,
            lit,
        }
    }

    fn lit_total(&self) -> Option<u64> {
        let lit = self.lit.lock().unwrap();
        (lit.len() == self.ptys.len()).then(|| lit.values().sum())
    }
}

/// `lightstage sim gige-camera --address LONE_CAMERA`, once it is ready.
fn lone_camera() -> Proc {
    camera_at(LONE_CAMERA)
}

/// `lightstage serve --dome F` on a loopback port.
fn serve(dome_file: &Path, data: &Path) -> (Proc, SocketAddr) {
    let mut child = lightstage()
        .args(["serve", "--bind", "127.0.0.1:0", "--dome"])
        .arg(dome_file)
        .arg("--data")
        .arg(data)
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let proc = Proc(child);
    let addr = loop {
        let line = lines.next().expect("serve says where it listens").unwrap();
        eprintln!("serve: {line}");
        if let Some(rest) = line.strip_prefix("lightstage: listening on ") {
            break rest.split_whitespace().next().unwrap().parse().unwrap();
        }
    };
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            eprintln!("serve: {line}");
        }
    });
    (proc, addr)
}

fn call(addr: SocketAddr, method: &str, path: &str, body: Option<&str>) -> api_support::Response {
    let auth = format!("Bearer {TOKEN}");
    api_support::request(
        addr,
        method,
        path,
        &[
            ("Authorization", &auth),
            ("Content-Type", "application/json"),
        ],
        body.map(str::as_bytes),
    )
}

/// (kind id) to state, from `GET /api/v1/devices`.
fn states(addr: SocketAddr) -> BTreeMap<String, String> {
    let r = call(addr, "GET", "/api/v1/devices", None);
    assert_eq!(r.status, 200, "{}", r.text());
    let list = r.json();
    list["devices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            (
                format!("{} {}", d["kind"].as_str().unwrap(), d["id"]),
                d["state"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

/// Polls `what` until it holds, or panics after `within` with the last
/// devices seen. Returns how long it took.
fn wait_for(
    addr: SocketAddr,
    within: Duration,
    what: &str,
    ok: impl Fn(&BTreeMap<String, String>) -> bool,
) -> Duration {
    let started = Instant::now();
    loop {
        let seen = states(addr);
        if ok(&seen) {
            return started.elapsed();
        }
        assert!(
            started.elapsed() < within,
            "{what}: not within {within:?}; devices: {seen:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn every(state: &'static str) -> impl Fn(&BTreeMap<String, String>) -> bool {
    move |s| !s.is_empty() && s.values().all(|v| v == state)
}

fn session_body(seconds: f64) -> String {
    let mut c = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Seconds(seconds),
    );
    c.photosensitivity_acknowledged = true;
    c.fps = 30.0;
    serde_json::to_string(&c).unwrap()
}

/// Creates and starts a take; returns its id.
fn start_take(addr: SocketAddr, seconds: f64) -> String {
    let r = call(
        addr,
        "POST",
        "/api/v1/sessions",
        Some(&session_body(seconds)),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    let id = r.json()["take_id"].as_str().unwrap().to_owned();
    let r = call(addr, "POST", &format!("/api/v1/takes/{id}/start"), None);
    assert_eq!(r.status, 200, "{}", r.text());
    id
}

fn status(addr: SocketAddr, id: &str) -> serde_json::Value {
    let r = call(addr, "GET", &format!("/api/v1/takes/{id}"), None);
    assert_eq!(r.status, 200, "{}", r.text());
    r.json()
}

fn wait_final(addr: SocketAddr, id: &str, within: Duration) -> serde_json::Value {
    let started = Instant::now();
    loop {
        let s = status(addr, id);
        let state = s["state"].as_str().unwrap();
        if !matches!(state, "planned" | "armed" | "capturing") {
            return s;
        }
        assert!(started.elapsed() < within, "take {id} still {state}: {s}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn complete_take(addr: SocketAddr) {
    let id = start_take(addr, 1.0);
    let s = wait_final(addr, &id, Duration::from_secs(60));
    assert_eq!(s["state"], "complete", "{s}");
    assert_eq!(s["frames_missing"], 0, "{s}");
    assert_eq!(s["frames_triggered"], 30, "{s}");
}

#[test]
fn serve_starts_without_its_devices_and_follows_them_as_they_go_and_come_back() {
    let dir = tempfile::tempdir().unwrap();
    let links = dir.path().join("by-id");
    std::fs::create_dir_all(&links).unwrap();
    let dome = small_dome();
    let sim_file = dir.path().join("sim-dome.json");
    std::fs::write(&sim_file, serde_json::to_vec_pretty(&dome).unwrap()).unwrap();
    let controller_file = dir.path().join("dome.json");
    let controller = controller_dome(&dome, &links);
    std::fs::write(
        &controller_file,
        serde_json::to_vec_pretty(&controller).unwrap(),
    )
    .unwrap();

    // Nothing is there: serve starts anyway, every device missing, and a
    // session is refused naming them.
    let (_serve, addr) = serve(&controller_file, &dir.path().join("data"));
    wait_for(
        addr,
        Duration::from_secs(5),
        "all missing",
        every("missing"),
    );
    let r = call(addr, "POST", "/api/v1/sessions", Some(&session_body(1.0)));
    assert_eq!(r.status, 503, "{}", r.text());
    let refusal = r.text();
    for name in ["led_bus 0", "led_bus 1", "camera 0", "camera 3"] {
        assert!(refusal.contains(name), "{name}: {refusal}");
    }

    // The simulator and the lone camera start, the links appear: every
    // device is present within 15 s and a take completes.
    let sim = SimServe::start(&sim_file);
    for (bus, pty) in &sim.ptys {
        point_link(&links, *bus, pty);
    }
    assert_eq!(sim.cameras.len(), 4, "{:?}", sim.cameras);
    let lone = lone_camera();
    let took = wait_for(
        addr,
        Duration::from_secs(15),
        "all present",
        every("present"),
    );
    eprintln!("figure: all present {took:?} after the devices appeared");
    complete_take(addr);

    // The lone camera is SIGKILLed mid-take: within 2 s the take ends
    // (its fault event names the camera and why) and every board of the
    // simulator is dark; its final state follows once the other cameras'
    // frames in flight have settled.
    let mut events = api_support::EventStream::open_token(addr, TOKEN);
    let id = start_take(addr, 20.0);
    let started = Instant::now();
    while status(addr, &id)["frames_captured"].as_u64().unwrap() == 0 {
        assert!(started.elapsed() < Duration::from_secs(10), "no frame came");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(sim.lit_total().is_some_and(|n| n > 0), "{:?}", sim.lit);
    lone.signal("-KILL");
    let killed = Instant::now();
    let fault = loop {
        let m = events.next_event();
        if m.field("event") == Some("fault") {
            break m.field("data").unwrap_or_default().to_owned();
        }
    };
    let faulted = killed.elapsed();
    assert!(fault.contains(&format!("camera {LONE_ID}")), "{fault}");
    assert!(
        faulted < Duration::from_secs(2),
        "the fault came {faulted:?} after the kill: {fault}"
    );
    while sim.lit_total() != Some(0) {
        assert!(
            killed.elapsed() < Duration::from_secs(2),
            "still lit 2 s after the kill: {:?}",
            sim.lit
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let dark = killed.elapsed();
    let s = wait_final(addr, &id, Duration::from_secs(10));
    let ended = killed.elapsed();
    assert_eq!(s["state"], "failed", "{s}");
    let reason = s["reason"].as_str().unwrap();
    assert!(reason.contains(&format!("camera {LONE_ID}")), "{reason}");
    eprintln!(
        "figure: after the camera's SIGKILL: fault {faulted:?}, boards dark {dark:?}, \
         take final {ended:?}"
    );
    let lone_key = format!("camera {LONE_ID}");
    wait_for(addr, Duration::from_secs(15), "lone camera gone", |s| {
        s[&lone_key] != "present"
    });
    drop(lone);
    let lone = lone_camera();
    wait_for(
        addr,
        Duration::from_secs(15),
        "camera back",
        every("present"),
    );
    complete_take(addr);

    // The simulator is SIGKILLed between takes and started again, with
    // new ptys behind the same links: missing, then present, and the next
    // take completes, with the same serve process.
    sim.proc.signal("-KILL");
    for bus in sim.ptys.keys() {
        remove_link(&links, *bus);
    }
    drop(sim);
    wait_for(addr, Duration::from_secs(20), "buses missing", |s| {
        s["led_bus 0"] == "missing" && s["led_bus 1"] == "missing" && s["camera 0"] != "present"
    });
    let sim = SimServe::start(&sim_file);
    for (bus, pty) in &sim.ptys {
        point_link(&links, *bus, pty);
    }
    let back = wait_for(addr, Duration::from_secs(15), "all back", every("present"));
    eprintln!("figure: all present {back:?} after the simulator restarted");
    complete_take(addr);

    // The lone camera is stopped and resumed between takes.
    lone.signal("-STOP");
    wait_for(addr, Duration::from_secs(20), "stopped camera", |s| {
        matches!(s[&lone_key].as_str(), "error" | "missing")
    });
    lone.signal("-CONT");
    wait_for(
        addr,
        Duration::from_secs(15),
        "resumed camera",
        every("present"),
    );
    complete_take(addr);
}

/// Under `serve --sim`, the sync generator's cable is pulled and plugged
/// back by the simulator's own faults (timed from its start): the device
/// goes `missing` (a session is refused naming it), then `present`, and a
/// take completes, with no restart.
#[test]
fn the_sync_generator_unplugged_and_plugged_back_under_serve_sim() {
    let data = tempfile::tempdir().unwrap();
    let (child, addr) = api_support::spawn_serve_sim(
        data.path(),
        TOKEN,
        &[
            "--sim-fault",
            "sync-unplug@start+2",
            "--sim-fault",
            "sync-replug@start+5",
        ],
        true,
    );
    let _serve = Proc(child);
    let sync_is = |state: &'static str| move |s: &BTreeMap<String, String>| s["sync 0"] == state;
    wait_for(
        addr,
        Duration::from_secs(5),
        "sync present",
        sync_is("present"),
    );
    // The unplug is noticed by the next probe: a session's own check.
    let started = Instant::now();
    let refusal = loop {
        let r = call(addr, "POST", "/api/v1/sessions", Some(&sim_session_body()));
        if r.status == 503 {
            break r.text();
        }
        assert_eq!(r.status, 201, "{}", r.text());
        let id = r.json()["take_id"].as_str().unwrap().to_owned();
        call(addr, "POST", &format!("/api/v1/takes/{id}/abort"), None);
        assert!(started.elapsed() < Duration::from_secs(10), "never refused");
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(refusal.contains("sync 0"), "{refusal}");
    assert_eq!(states(addr)["sync 0"], "missing");
    let back = wait_for(
        addr,
        Duration::from_secs(15),
        "sync back",
        sync_is("present"),
    );
    eprintln!("figure: sync present {back:?} after it was seen missing");
    let r = call(addr, "POST", "/api/v1/sessions", Some(&sim_session_body()));
    assert_eq!(r.status, 201, "{}", r.text());
    let id = r.json()["take_id"].as_str().unwrap().to_owned();
    let r = call(addr, "POST", &format!("/api/v1/takes/{id}/start"), None);
    assert_eq!(r.status, 200, "{}", r.text());
    let s = wait_final(addr, &id, Duration::from_secs(60));
    assert_eq!(s["state"], "complete", "{s}");
    assert_eq!(s["frames_missing"], 0, "{s}");
}

/// A 1 s Group-5 session of three cameras of the default simulated dome.
fn sim_session_body() -> String {
    let mut c = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Seconds(1.0),
    );
    c.photosensitivity_acknowledged = true;
    c.cameras = Some(vec![0, 1, 2]);
    serde_json::to_string(&c).unwrap()
}

/// The lone camera of the figures, apart from the other tests' addresses.
const FIGURE_CAMERA: &str = "127.0.29.101";

/// `sim gige-camera` at `address`, once ready.
fn camera_at(address: &str) -> Proc {
    let mut child = lightstage()
        .args(["sim", "gige-camera", "--address", address])
        .args(["--serial", "SIMLONE003"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let proc = Proc(child);
    let line = lines.next().expect("the camera says ready").unwrap();
    assert!(line.starts_with("ready gige://"), "{line}");
    std::thread::spawn(move || for _ in lines.map_while(Result::ok) {});
    proc
}

fn state_of(
    service: &lightstage_daemon::service::DomeService,
    kind: &str,
    id: u32,
) -> lightstage_schemas::DeviceState {
    use lightstage_api::service::CaptureService;
    let list = service.devices();
    health_of(&list.devices, kind, id).state
}

/// Pulls a device with `plug(false)`, has a session's check find it gone
/// (as an operator's next session would), puts it back with `plug(true)`,
/// and
/// returns how long the service's own supervision took to mark it present.
fn one_replug(
    service: &lightstage_daemon::service::DomeService,
    kind: &str,
    id: u32,
    cameras: &[u32],
    plug: &mut dyn FnMut(bool),
) -> Duration {
    use lightstage_api::service::CaptureService;
    use lightstage_schemas::DeviceState;
    plug(false);
    let mut config: SessionConfig = serde_json::from_str(&session_body(1.0)).unwrap();
    config.cameras = Some(cameras.to_vec());
    let refused = service.create_session(config).unwrap_err();
    assert!(
        format!("{refused:?}").contains(&format!("{kind} {id}")),
        "{refused:?}"
    );
    assert_ne!(state_of(service, kind, id), DeviceState::Present);
    plug(true);
    let back = Instant::now();
    while state_of(service, kind, id) != DeviceState::Present {
        assert!(
            back.elapsed() < Duration::from_secs(20),
            "{kind} {id} never came back"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    back.elapsed()
}

fn median_and_max(mut d: Vec<Duration>) -> (Duration, Duration) {
    d.sort();
    (d[d.len() / 2], *d.last().unwrap())
}

/// The figure of issue 29: from a device's return to `present`, over 10
/// replugs each of an LED bus (a new pty behind its link), the sync
/// generator (its cable) and a GigE camera (its process killed and
/// started again), with the supervision loop the daemon runs.
#[test]
fn replugged_devices_are_present_again_within_the_retry_wait() {
    let dir = tempfile::tempdir().unwrap();
    let (mut sim, mut rig) = linked_rig(dir.path());
    // Camera 3 is a process at an address of its own.
    let mut dome = rig.calibration.clone();
    dome.cameras[3].uri = format!("gige://{FIGURE_CAMERA}");
    drop(rig);
    rig = lightstage_capture::rig::Rig::open_hardware_tolerant(&dome, "linked".into()).unwrap();
    let mut camera = Some(camera_at(FIGURE_CAMERA));
    let data = tempfile::tempdir().unwrap();
    let (linked, _) = lightstage_daemon::service::DomeService::new(rig, data.path()).unwrap();
    let supervision = |service: &lightstage_daemon::service::DomeService| {
        service.set_supervision(Some(lightstage_daemon::service::Supervision {
            probe_every: Duration::from_secs(10),
            tick: None,
        }));
    };
    supervision(&linked);
    let simulated_rig = lightstage_capture::rig::Rig::open_sim(
        &small_dome(),
        lightstage_simulator::render::CI_SCALE,
        BAUD,
    )
    .unwrap();
    let sync = simulated_rig.sim().unwrap().lock().unwrap().sync.clone();
    let data2 = tempfile::tempdir().unwrap();
    let (simulated, _) =
        lightstage_daemon::service::DomeService::new(simulated_rig, data2.path()).unwrap();
    supervision(&simulated);

    let links = dir.path().to_path_buf();
    let (mut bus, mut sync_times, mut cam) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..10 {
        bus.push(one_replug(&linked, "led_bus", 1, &[3], &mut |back| {
            if back {
                point_link(&links, 1, &sim.leds.replug(1).unwrap());
            } else {
                sim.leds.boards[1].unplug();
            }
        }));
        sync_times.push(one_replug(&simulated, "sync", 0, &[0], &mut |back| {
            if back { sync.replug() } else { sync.unplug() }
        }));
        cam.push(one_replug(&linked, "camera", 3, &[3], &mut |back| {
            camera = None;
            if back {
                camera = Some(camera_at(FIGURE_CAMERA));
            }
        }));
    }
    for (kind, times) in [
        ("led bus", bus),
        ("sync generator", sync_times),
        ("camera", cam),
    ] {
        let (median, max) = median_and_max(times);
        eprintln!(
            "figure: {kind}: back to present in median {median:?}, max {max:?} over 10 replugs"
        );
        // The first retry comes 0.5 s after the failure the session's
        // check found; a retry that then fails waits 1 s more.
        assert!(max < Duration::from_secs(3), "{kind}: {max:?}");
    }
}
