//! Multi-part takes: a controller directory and node parts written with
//! `TakeWriter`, the parts served by the node's files route behind the
//! token layer on 127.0.0.1 (in process), read back through
//! `MultiPartTake`, gathered (library and binary) and exported.

mod cert_support;

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use axum::middleware;
use lightstage_api::Token;
use lightstage_api::node_files::files_router;
use lightstage_dataset::export::{ExportOptions, export_goliath_take};
use lightstage_patterns::Plan;
use lightstage_schemas::nodes::CONTROLLER_PART;
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, EventKind, EventRecord, PartState, PatternKind,
    PatternSpec, SessionConfig, SimDomeSpec, StepRecord, TakeLength, TakeManifest, TakeOutcome,
    TakePart, TakeParts, TakeState,
};
use lightstage_take::remote::{HttpParts, HttpStore};
use lightstage_take::{
    FrameIndex, FrameSlot, MultiPartTake, PartSources, TakeError, TakeReader, TakeStore,
    TakeWriter, TrustedNodes, mark_interrupted,
};

const TOKEN: &str = "node-token-0123456789abcdef";
const TAKE_ID: &str = "take-parts-1";
const FRAMES: u64 = 12;
/// n2 journals frames 0..7, and wrote frame 8's pixels but never its line.
const N2_JOURNALED: u64 = 7;
const FRAME_BYTES: usize = 48;

/// The parts: the controller holds camera 0, node n1 cameras 1 and 3
/// (complete; camera 3 missed frame 5), node n2 cameras 2, 4 and 5 (lost
/// after frame 6, restarted, its part `interrupted`).
const PARTS: [(&str, &[u32]); 3] = [(CONTROLLER_PART, &[0]), ("n1", &[1, 3]), ("n2", &[2, 4, 5])];

fn pixels(camera: u32, frame: u64) -> Vec<u8> {
    (0..FRAME_BYTES)
        .map(|i| (camera as u8).wrapping_mul(31) ^ (frame as u8).wrapping_mul(7) ^ i as u8)
        .collect()
}

fn status(camera: u32, frame: u64) -> CameraFrameStatus {
    if (camera, frame) == (3, 5) {
        CameraFrameStatus::Missing
    } else {
        CameraFrameStatus::Ok
    }
}

struct Fixture {
    _tmp: tempfile::TempDir,
    controller: PathBuf,
    /// Each node's takes root and its part's directory.
    nodes: BTreeMap<&'static str, (PathBuf, PathBuf)>,
    /// A file outside every take, which no request may read.
    secret: PathBuf,
}

fn manifest(cameras: Vec<u32>) -> (TakeManifest, Plan) {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 40,
        cameras: 6,
        ..SimDomeSpec::default()
    });
    for c in &mut dome.cameras {
        (c.width, c.height) = (8, 6);
    }
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(FRAMES),
    );
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).unwrap();
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: TAKE_ID.into(),
        state: TakeState::Planned,
        reason: None,
        created_unix_ns: 1,
        updated_unix_ns: 1,
        software_version: "lightstage test".into(),
        config,
        plan: plan.summarize().unwrap(),
        calibration: dome,
        cameras,
        frames_planned: FRAMES,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    (manifest, plan)
}

/// Writes `frames` of `cameras` into `writer` and journals `journaled`.
fn write_frames(
    writer: &mut TakeWriter,
    plan: &Plan,
    cameras: &[u32],
    frames: u64,
    journaled: u64,
) {
    for step in plan.steps().take(frames as usize) {
        let mut statuses = BTreeMap::new();
        for &camera in cameras {
            statuses.insert(camera, status(camera, step.frame));
            if status(camera, step.frame) == CameraFrameStatus::Ok {
                let entry = FrameIndex {
                    frame: step.frame,
                    block_id: step.frame + 100,
                    device_timestamp_ns: step.t_ns,
                    trigger_counter: Some(step.frame as u32),
                    slot: FrameSlot::Ok,
                };
                writer
                    .camera(camera)
                    .unwrap()
                    .write_frame(&entry, &pixels(camera, step.frame))
                    .unwrap();
            }
        }
        if step.frame < journaled {
            writer
                .append_step(&StepRecord {
                    frame: step.frame,
                    t_ns: step.t_ns,
                    pattern: step.pattern,
                    cameras: statuses,
                    ok: None,
                    t_source: None,
                })
                .unwrap();
        }
    }
}

fn fixture() -> Fixture {
    let tmp = tempfile::tempdir().unwrap();
    let all: Vec<u32> = (0..6).collect();
    let (ctrl_manifest, plan) = manifest(all);
    let mut ctrl = TakeWriter::create(&tmp.path().join("controller"), ctrl_manifest).unwrap();
    ctrl.write_pattern_table(&plan.pattern_table()).unwrap();
    write_frames(&mut ctrl, &plan, &[0], FRAMES, FRAMES);
    ctrl.append_event(&EventRecord {
        t_ns: 0,
        frame: Some(0),
        kind: EventKind::SegmentStart { name: "all".into() },
    })
    .unwrap();
    let mut nodes = BTreeMap::new();
    for (name, cameras) in &PARTS[1..] {
        let root = tmp.path().join(name).join("takes");
        let (m, _) = manifest(cameras.to_vec());
        let mut part = TakeWriter::create(&root, m).unwrap();
        part.set_state(TakeState::Capturing, None).unwrap();
        part.append_event(&EventRecord {
            t_ns: 5,
            frame: None,
            kind: EventKind::Fault {
                device: format!("{name}-cam"),
                code: "node".into(),
                message: format!("an event of {name}"),
            },
        })
        .unwrap();
        if *name == "n2" {
            write_frames(&mut part, &plan, cameras, N2_JOURNALED + 2, N2_JOURNALED);
            part.sync().unwrap();
            // SIGKILLed: the restarted node marks its part interrupted.
            drop(part);
            assert_eq!(mark_interrupted(&root).unwrap(), vec![TAKE_ID]);
        } else {
            write_frames(&mut part, &plan, cameras, FRAMES, FRAMES);
            part.set_state(TakeState::Complete, None).unwrap();
        }
        nodes.insert(*name, (root.clone(), root.join(TAKE_ID)));
    }
    ctrl.set_outcome(TakeOutcome {
        frames_triggered: FRAMES,
        frames_captured: 0,
        frames_missing: 0,
        frames_mismatched: 0,
        late_frames: 0,
        bytes_written: 0,
        fps_achieved: 90.0,
        fps_source: lightstage_schemas::FpsSource::SyncClockModel,
        ingest_cpu_ns: None,
        fps_reason: None,
        clock_sample_errors: 0,
        bus_bytes_per_step: 0.0,
    });
    ctrl.set_state(TakeState::Complete, None).unwrap();
    let secret = tmp.path().join("n1").join("takes").join("secret");
    std::fs::write(&secret, b"SECRET-BYTES-OUTSIDE-THE-TAKE").unwrap();
    std::os::unix::fs::symlink(&secret, nodes["n1"].1.join("escape")).unwrap();
    let controller = ctrl.dir().to_owned();
    let f = Fixture {
        _tmp: tmp,
        controller,
        nodes,
        secret,
    };
    f.write_parts(&BTreeMap::new());
    f
}

impl Fixture {
    /// `parts.json` with each node's URL where it is served.
    fn write_parts(&self, urls: &BTreeMap<&str, String>) {
        let parts = PARTS
            .iter()
            .map(|(name, cameras)| {
                let lost = *name == "n2";
                TakePart {
                    name: name.to_string(),
                    url: urls.get(name).cloned(),
                    dir: match self.nodes.get(name) {
                        Some((_, dir)) => dir.display().to_string(),
                        None => self.controller.display().to_string(),
                    },
                    cameras: cameras.to_vec(),
                    state: if lost {
                        PartState::Lost
                    } else {
                        PartState::Complete
                    },
                    reason: lost.then(|| "no answer for 2 s".to_owned()),
                    frames_captured: 0,
                    frames_missing: 0,
                    frames_mismatched: 0,
                    lost_at_frame: lost.then_some(N2_JOURNALED),
                    lost_at_ns: lost.then_some(77_777_777),
                    clock_offset_ns: None,
                    clock_rtt_ns: None,
                }
            })
            .collect();
        let file = TakeParts {
            schema_version: lightstage_schemas::SCHEMA_VERSION,
            take_id: TAKE_ID.into(),
            parts,
        };
        std::fs::write(
            self.controller.join("parts.json"),
            serde_json::to_vec_pretty(&file).unwrap(),
        )
        .unwrap();
    }
}

/// One node's files route behind the token layer, as the node serves it,
/// on 127.0.0.1 port 0; stops when dropped.
struct Node {
    addr: SocketAddr,
    scheme: &'static str,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Node {
    fn serve(takes_root: &Path) -> Self {
        Self::serve_with(takes_root, None)
    }

    /// The node's files over TLS with `tls` (its URL is then https://).
    fn serve_with(takes_root: &Path, tls: Option<lightstage_api::tls::ServerTls>) -> Self {
        let token = Token::new(TOKEN).unwrap();
        let router = files_router(takes_root.to_owned()).layer(middleware::from_fn_with_state(
            token,
            lightstage_api::require_bearer,
        ));
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let tls_given = tls.is_some();
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
                addr_tx.send(listener.local_addr().unwrap()).unwrap();
                let listener = match &tls {
                    Some(tls) => lightstage_api::tls::ApiListener::tls(listener, tls),
                    None => listener.into(),
                };
                lightstage_api::serve(listener, router, async {
                    let _ = stopped.await;
                })
                .await
                .unwrap();
            });
        });
        Self {
            addr: addr_rx.recv().unwrap(),
            scheme: if tls_given { "https" } else { "http" },
            stop: Some(stop),
            thread: Some(thread),
        }
    }

    fn url(&self) -> String {
        format!("{}://{}", self.scheme, self.addr)
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// One raw HTTP/1.1 exchange (the path is sent exactly as given).
struct Reply {
    status: u16,
    headers: BTreeMap<String, String>,
    body: Vec<u8>,
}

fn http(addr: SocketAddr, method: &str, path: &str, headers: &[(&str, &str)]) -> Reply {
    let mut stream = TcpStream::connect(addr).unwrap();
    let mut request = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in headers {
        request.push_str(&format!("{k}: {v}\r\n"));
    }
    request.push_str("\r\n");
    stream.write_all(request.as_bytes()).unwrap();
    let mut raw = Vec::new();
    stream.read_to_end(&mut raw).unwrap();
    let end = raw.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8(raw[..end].to_vec()).unwrap();
    let mut lines = head.lines();
    let status = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers = lines
        .filter_map(|l| l.split_once(": "))
        .map(|(k, v)| (k.to_ascii_lowercase(), v.to_owned()))
        .collect::<BTreeMap<_, _>>();
    let mut body = raw[end + 4..].to_vec();
    if headers.get("transfer-encoding").map(String::as_str) == Some("chunked") {
        body = dechunk(&body);
    }
    Reply {
        status,
        headers,
        body,
    }
}

fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let eol = b.windows(2).position(|w| w == b"\r\n").unwrap();
        let n = usize::from_str_radix(std::str::from_utf8(&b[..eol]).unwrap(), 16).unwrap();
        if n == 0 {
            return out;
        }
        out.extend_from_slice(&b[eol + 2..eol + 2 + n]);
        b = &b[eol + 2 + n + 2..];
    }
}

const AUTH: (&str, &str) = ("Authorization", "Bearer node-token-0123456789abcdef");

fn files_path(rel: &str) -> String {
    format!("/api/v1/takes/{TAKE_ID}/files/{rel}")
}

#[test]
fn node_files_serve_exact_ranges_and_nothing_without_the_token_or_outside_the_take() {
    let f = fixture();
    let (root, dir) = &f.nodes["n1"];
    let node = Node::serve(root);
    let raw = std::fs::read(dir.join("cameras/3.raw")).unwrap();
    assert_eq!(raw.len(), FRAMES as usize * FRAME_BYTES);
    let path = files_path("cameras/3.raw");

    // A frame in the middle: exactly its bytes.
    let r = http(node.addr, "GET", &path, &[AUTH, ("Range", "bytes=96-143")]);
    assert_eq!(r.status, 206);
    assert_eq!(r.body, raw[96..144]);
    assert_eq!(r.body, pixels(3, 2));
    assert_eq!(
        r.headers["content-range"],
        format!("bytes 96-143/{}", raw.len())
    );
    assert_eq!(r.headers["content-length"], "48");
    // Open-ended and suffix ranges, clamped to the file.
    let r = http(node.addr, "GET", &path, &[AUTH, ("Range", "bytes=500-")]);
    assert_eq!((r.status, r.body.as_slice()), (206, &raw[500..]));
    let r = http(node.addr, "GET", &path, &[AUTH, ("Range", "bytes=-10")]);
    assert_eq!((r.status, r.body.as_slice()), (206, &raw[raw.len() - 10..]));
    let r = http(
        node.addr,
        "GET",
        &path,
        &[AUTH, ("Range", "bytes=570-9999")],
    );
    assert_eq!((r.status, r.body.as_slice()), (206, &raw[570..]));
    // The whole file, and its length from HEAD.
    let r = http(node.addr, "GET", &path, &[AUTH]);
    assert_eq!((r.status, &r.body), (200, &raw));
    assert_eq!(r.headers["accept-ranges"], "bytes");
    let r = http(node.addr, "HEAD", &path, &[AUTH]);
    assert_eq!(r.status, 200);
    assert_eq!(r.headers["content-length"], raw.len().to_string());
    assert!(r.body.is_empty());
    // Past the end, and more than one range: 416 naming the length.
    for range in ["bytes=576-", "bytes=0-1,4-5", "bytes=9-2"] {
        let r = http(node.addr, "GET", &path, &[AUTH, ("Range", range)]);
        assert_eq!(r.status, 416, "{range}");
        assert_eq!(r.headers["content-range"], format!("bytes */{}", raw.len()));
    }

    // Without the token, or with a wrong one: 401 and none of the bytes.
    for headers in [
        vec![],
        vec![("Authorization", "Bearer wrong-token-0123456789abc")],
        vec![("Authorization", "node-token-0123456789abcdef")],
    ] {
        for method in ["GET", "HEAD"] {
            let mut h = headers.clone();
            h.push(("Range", "bytes=96-143"));
            let r = http(node.addr, method, &path, &h);
            assert_eq!(r.status, 401, "{method} {headers:?}");
            assert_eq!(r.headers["www-authenticate"], "Bearer");
            assert!(!r.headers.contains_key("content-range"));
            assert!(
                !r.body.windows(8).any(|w| raw.windows(8).any(|x| x == w)),
                "{method} {headers:?}: the body holds frame bytes"
            );
        }
    }
    // Escapes, with the token: 404, never the secret.
    let secret = std::fs::read(&f.secret).unwrap();
    for bad in [
        "/api/v1/takes/take-parts-1/files/../secret".to_owned(),
        "/api/v1/takes/take-parts-1/files/%2e%2e/secret".to_owned(),
        "/api/v1/takes/take-parts-1/files/cameras/..%2f..%2fsecret".to_owned(),
        "/api/v1/takes/take-parts-1/files/escape".to_owned(),
        "/api/v1/takes/take-parts-1/files//etc/passwd".to_owned(),
        "/api/v1/takes/take-parts-1/files/%2Fetc%2Fpasswd".to_owned(),
        "/api/v1/takes/../files/secret".to_owned(),
        "/api/v1/takes/%2e%2e/files/secret".to_owned(),
        "/api/v1/takes/take-parts-1/files/.reserve".to_owned(),
        "/api/v1/takes/take-parts-1/files/cameras".to_owned(),
        files_path("absent.raw"),
    ] {
        let r = http(node.addr, "GET", &bad, &[AUTH]);
        assert_eq!(r.status, 404, "{bad}: {}", String::from_utf8_lossy(&r.body));
        assert!(!r.body.windows(secret.len()).any(|w| w == secret), "{bad}");
    }

    // The reader's HTTP store: exact ranges, the length, the end.
    let store = HttpStore::new(&node.url(), TAKE_ID, Some(TOKEN)).unwrap();
    let mut out = vec![0u8; 48];
    assert_eq!(store.read_at("cameras/3.raw", 96, &mut out).unwrap(), 48);
    assert_eq!(out, raw[96..144]);
    let mut tail = vec![0u8; 100];
    assert_eq!(store.read_at("cameras/3.raw", 560, &mut tail).unwrap(), 16);
    assert_eq!(tail[..16], raw[560..]);
    assert_eq!(store.read_at("cameras/3.raw", 576, &mut out).unwrap(), 0);
    assert_eq!(
        store.file_len("cameras/3.raw").unwrap(),
        Some(raw.len() as u64)
    );
    assert_eq!(store.file_len("absent.raw").unwrap(), None);
    let manifest = store.read_all("take.json", 1 << 20).unwrap();
    assert_eq!(manifest, std::fs::read(dir.join("take.json")).unwrap());
    match store.read_all("take.json", 100) {
        Err(e @ TakeError::OutOfRange { .. }) => assert!(e.to_string().contains("100 bytes")),
        other => panic!("{other:?}"),
    }
    let wrong = HttpStore::new(&node.url(), TAKE_ID, Some("wrong-token-0123456789abc")).unwrap();
    match wrong.read_at("cameras/3.raw", 0, &mut out) {
        Err(e @ TakeError::Remote { .. }) => {
            assert!(e.to_string().contains("401"), "{e}");
            assert!(e.to_string().contains("LIGHTSTAGE_TOKEN"), "{e}");
        }
        other => panic!("{other:?}"),
    }
}

fn node_urls(nodes: &[(&'static str, &Node)]) -> BTreeMap<&'static str, String> {
    nodes.iter().map(|(n, node)| (*n, node.url())).collect()
}

/// The operator's nodes: each part at the URL it is served on.
fn trusted(urls: &BTreeMap<&str, String>) -> TrustedNodes {
    let mut nodes = TrustedNodes::new();
    for (name, url) in urls {
        nodes.insert(name, url, "the test").unwrap();
    }
    nodes
}

/// Node parts over HTTP with the token, to the nodes `urls` only.
fn http_sources(urls: &BTreeMap<&str, String>) -> PartSources {
    PartSources {
        local: BTreeMap::new(),
        remote: Some(Arc::new(HttpParts::new(Some(TOKEN.into()), trusted(urls)))),
    }
}

/// Every camera's frames and index records of `take` against the part
/// that wrote them.
fn assert_frames_equal_parts(take: &MultiPartTake, f: &Fixture) {
    for (name, cameras) in PARTS {
        let dir = f
            .nodes
            .get(name)
            .map_or(f.controller.clone(), |(_, d)| d.clone());
        let part = TakeReader::open(&dir).unwrap();
        for &camera in cameras {
            let ours = take.camera(camera).unwrap();
            let theirs = part.camera(camera).unwrap();
            let (mut a, mut b) = (vec![0u8; FRAME_BYTES], vec![0u8; FRAME_BYTES]);
            for frame in 0..FRAMES {
                let (ia, ib) = (ours.index(frame).unwrap(), theirs.index(frame).unwrap());
                assert_eq!(ia, ib, "camera {camera} frame {frame}");
                if ib.slot != FrameSlot::NotWritten {
                    ours.read_frame(frame, &mut a).unwrap();
                    theirs.read_frame(frame, &mut b).unwrap();
                    assert_eq!(a, b, "camera {camera} frame {frame}");
                    assert_eq!(a, pixels(camera, frame));
                }
            }
        }
    }
}

#[test]
fn a_multi_part_take_reads_as_one_over_the_nodes_and_local_parts() {
    let f = fixture();
    let (n1, n2) = (Node::serve(&f.nodes["n1"].0), Node::serve(&f.nodes["n2"].0));

    // Without URLs and without --part, a node part cannot be read.
    match MultiPartTake::open(&f.controller, &http_sources(&BTreeMap::new())) {
        Err(e @ TakeError::Part { .. }) => assert!(e.to_string().contains("--part n1=DIR"), "{e}"),
        other => panic!("{other:?}"),
    }
    let urls = node_urls(&[("n1", &n1), ("n2", &n2)]);
    f.write_parts(&urls);
    // A reader without the HTTP side says where the part is.
    match MultiPartTake::open(&f.controller, &PartSources::default()) {
        Err(e @ TakeError::Part { .. }) => assert!(e.to_string().contains(&n1.url()), "{e}"),
        other => panic!("{other:?}"),
    }
    // Nodes the reader was not given are not read, whatever parts.json says.
    // The directory it recorded is on this host: the error says so.
    match MultiPartTake::open(&f.controller, &http_sources(&BTreeMap::new())) {
        Err(e @ TakeError::UntrustedNode { .. }) => {
            let n1_dir = f.nodes["n1"].1.display().to_string();
            let text = e.to_string();
            let TakeError::UntrustedNode {
                part,
                url,
                recorded_dir,
                ..
            } = e
            else {
                unreachable!()
            };
            assert_eq!((part.as_str(), url), ("n1", n1.url()));
            assert_eq!(recorded_dir, Some(n1_dir.clone()));
            assert!(text.contains(&format!("--part n1={n1_dir}")), "{text}");
        }
        other => panic!("{other:?}"),
    }
    // Both nodes over HTTP; then n2 from its disk instead.
    let over_http = MultiPartTake::open(&f.controller, &http_sources(&urls)).unwrap();
    let mut mixed_sources = http_sources(&urls);
    mixed_sources
        .local
        .insert("n2".into(), f.nodes["n2"].1.clone());
    let mixed = MultiPartTake::open(&f.controller, &mixed_sources).unwrap();
    assert!(
        mixed.parts()[2]
            .source
            .starts_with(f.nodes["n2"].1.to_str().unwrap())
    );
    assert!(over_http.parts()[2].source.starts_with(&n2.url()));
    for take in [&over_http, &mixed] {
        assert_eq!(take.manifest.cameras, vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(take.parts()[2].manifest.state, TakeState::Interrupted);
        assert_eq!(take.parts()[2].info.state, PartState::Lost);
        let merged = take.merge_steps().unwrap();
        assert_eq!(merged.steps.len() as u64, FRAMES);
        for step in &merged.steps {
            let want: BTreeMap<u32, CameraFrameStatus> = (0..6)
                .map(|c| {
                    let short = [2, 4, 5].contains(&c) && step.frame >= N2_JOURNALED;
                    let s = if short {
                        CameraFrameStatus::Missing
                    } else {
                        status(c, step.frame)
                    };
                    (c, s)
                })
                .collect();
            assert_eq!(step.cameras, want, "frame {}", step.frame);
        }
        assert_eq!(merged.parts[2].frames_journaled, N2_JOURNALED);
        assert_eq!(merged.parts[2].frames_ok, 3 * N2_JOURNALED);
        assert_eq!(merged.parts[2].frames_missing, 3 * (FRAMES - N2_JOURNALED));
        assert_eq!(merged.parts[1].frames_missing, 1);
        assert_eq!(take.events().unwrap().len(), 1);
        assert_eq!(take.parts()[1].events().unwrap().len(), 1);
        assert_eq!(take.pattern_table().unwrap().len(), 9);
        assert_frames_equal_parts(take, &f);
    }
    // A part directory of another take is refused by name.
    let mut wrong = PartSources::default();
    wrong.local.insert("n1".into(), f.nodes["n2"].1.clone());
    wrong.local.insert("n2".into(), f.nodes["n2"].1.clone());
    match MultiPartTake::open(&f.controller, &wrong) {
        Err(e @ TakeError::Part { .. }) => {
            assert!(e.to_string().contains("part `n1`"), "{e}");
            assert!(e.to_string().contains("camera 1"), "{e}");
        }
        other => panic!("{other:?}"),
    }
    // A take without parts.json reads as today: one directory.
    std::fs::remove_file(f.controller.join("parts.json")).unwrap();
    let single = MultiPartTake::open(&f.controller, &PartSources::default()).unwrap();
    assert_eq!(single.parts().len(), 1);
    assert_eq!(
        single.steps().unwrap(),
        TakeReader::open(&f.controller).unwrap().steps().unwrap()
    );
}

#[test]
fn gather_copies_every_part_into_an_ordinary_take_byte_for_byte() {
    let f = fixture();
    let n1 = Node::serve(&f.nodes["n1"].0);
    let urls = node_urls(&[("n1", &n1)]);
    f.write_parts(&urls);
    let mut sources = http_sources(&urls);
    sources.local.insert("n2".into(), f.nodes["n2"].1.clone());
    let take = MultiPartTake::open(&f.controller, &sources).unwrap();
    let out = f.controller.parent().unwrap().join("gathered");
    let summary = lightstage_take::gather::gather(&take, &out).unwrap();

    assert_eq!(summary.state, TakeState::Complete);
    assert_eq!(summary.frames_journaled, FRAMES);
    // n2's frames 7 and 8 are on its disk (8 never journaled): copied.
    assert_eq!(
        summary.frames_copied,
        FRAMES + (2 * FRAMES - 1) + 3 * (N2_JOURNALED + 2)
    );
    let n2 = &summary.parts[2];
    assert_eq!((n2.name.as_str(), n2.state), ("n2", PartState::Lost));
    assert_eq!(n2.lost_at_frame, Some(N2_JOURNALED));
    assert_eq!(n2.part_state, TakeState::Interrupted);
    assert_eq!(n2.frames_journaled, N2_JOURNALED);
    assert_eq!(n2.frames_captured, 3 * N2_JOURNALED);
    assert_eq!(summary.parts[1].part_state, TakeState::Complete);
    assert!(summary.parts[1].source.starts_with(&n1.url()));

    // An ordinary take: TakeReader reads it, with every camera and the
    // merged journal, and each frame equals its part's byte for byte.
    assert!(!out.join("parts.json").exists());
    let gathered = TakeReader::open(&out).unwrap();
    assert_eq!(gathered.manifest.state, TakeState::Complete);
    assert_eq!(gathered.manifest.cameras, vec![0, 1, 2, 3, 4, 5]);
    assert_eq!(gathered.manifest.frames_journaled, FRAMES);
    let outcome = gathered.manifest.outcome.clone().unwrap();
    assert_eq!(
        outcome.frames_captured,
        6 * FRAMES - 1 - 3 * (FRAMES - N2_JOURNALED)
    );
    assert_eq!(outcome.frames_missing, 1 + 3 * (FRAMES - N2_JOURNALED));
    assert_eq!(outcome.fps_achieved, 90.0);
    assert_eq!(gathered.steps().unwrap(), take.steps().unwrap());
    assert_eq!(gathered.events().unwrap(), take.events().unwrap());
    assert_eq!(
        gathered.pattern_table().unwrap(),
        take.pattern_table().unwrap()
    );
    for (name, cameras) in PARTS {
        let dir = f
            .nodes
            .get(name)
            .map_or(f.controller.clone(), |(_, d)| d.clone());
        let part = TakeReader::open(&dir).unwrap();
        for &camera in cameras {
            let (ours, theirs) = (
                gathered.camera(camera).unwrap(),
                part.camera(camera).unwrap(),
            );
            let (mut a, mut b) = (vec![0u8; FRAME_BYTES], vec![0u8; FRAME_BYTES]);
            for frame in 0..FRAMES {
                let index = theirs.index(frame).unwrap();
                assert_eq!(
                    ours.index(frame).unwrap(),
                    index,
                    "camera {camera} frame {frame}"
                );
                if index.slot != FrameSlot::NotWritten {
                    ours.read_frame(frame, &mut a).unwrap();
                    theirs.read_frame(frame, &mut b).unwrap();
                    assert_eq!(a, b, "camera {camera} frame {frame}");
                }
            }
        }
    }
    let as_multi = MultiPartTake::open(&out, &PartSources::default()).unwrap();
    assert_frames_equal_parts(&as_multi, &f);
    for name in ["n1", "n2"] {
        assert_eq!(
            std::fs::read(out.join("parts").join(name).join("events.jsonl")).unwrap(),
            std::fs::read(f.nodes[name].1.join("events.jsonl")).unwrap()
        );
    }
    assert!(!out.join(".reserve").exists());

    // Never into a non-empty directory.
    match lightstage_take::gather::gather(&take, &out) {
        Err(e @ TakeError::OutNotEmpty { .. }) => assert!(e.to_string().contains("--out")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_multi_part_take_exports_every_camera_and_lists_the_short_parts_missing_frames() {
    let f = fixture();
    let n2 = Node::serve(&f.nodes["n2"].0);
    let urls = node_urls(&[("n2", &n2)]);
    f.write_parts(&urls);
    let mut sources = http_sources(&urls);
    sources.local.insert("n1".into(), f.nodes["n1"].1.clone());
    let take = MultiPartTake::open(&f.controller, &sources).unwrap();
    let out = f.controller.parent().unwrap().join("export");
    let summary = export_goliath_take(&take, &out, &ExportOptions::default()).unwrap();
    assert_eq!(summary.cameras, vec![0, 1, 2, 3, 4, 5]);
    let short = 3 * (FRAMES - N2_JOURNALED);
    assert_eq!(summary.images, 6 * FRAMES - 1 - short);
    let csv = std::fs::read_to_string(out.join("missing_frames.csv")).unwrap();
    let mut want = vec!["frame,camera,reason".to_owned()];
    for frame in 0..FRAMES {
        for camera in 0..6u32 {
            let lost = [2, 4, 5].contains(&camera) && frame >= N2_JOURNALED;
            if lost || (camera, frame) == (3, 5) {
                want.push(format!("{frame},{camera},missing"));
            }
        }
    }
    assert_eq!(csv.lines().collect::<Vec<_>>(), want);
    for camera in 0..6 {
        assert!(out.join(format!("image/cam{camera}.zip")).exists());
    }
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("capture_meta.json")).unwrap()).unwrap();
    assert_eq!(meta["missing_frames"], short + 1);
    assert_eq!(meta["cameras"].as_array().unwrap().len(), 6);
}

/// A take whose node has stopped (issue 27): the part is read from the
/// directory it recorded when that is on this host (no token needed), by
/// the library and by `take gather`; otherwise the error names the node,
/// its URL and `--part NAME=DIR`, not a bare "connection refused".
#[test]
fn a_stopped_nodes_part_is_read_from_its_recorded_directory_or_named_with_the_remedy() {
    let f = fixture();
    let stopped = Node::serve(&f.nodes["n1"].0).url();
    let n2 = Node::serve(&f.nodes["n2"].0);
    let mut urls = node_urls(&[("n2", &n2)]);
    urls.insert("n1", stopped.clone());
    f.write_parts(&urls);

    let take = MultiPartTake::open(&f.controller, &http_sources(&urls)).unwrap();
    let n1_dir = f.nodes["n1"].1.to_str().unwrap();
    assert!(
        take.parts()[1].source.starts_with(n1_dir),
        "{}",
        take.parts()[1].source
    );
    assert!(take.parts()[2].source.starts_with(&n2.url()));
    assert_frames_equal_parts(&take, &f);

    let out = f.controller.parent().unwrap().join("gathered-from-disk");
    let gathered = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["take", "gather"])
        .arg(&f.controller)
        .arg("--out")
        .arg(&out)
        .args(["--node", &format!("n1={stopped}")])
        .args(["--node", &format!("n2={}", n2.url())])
        .env("LIGHTSTAGE_TOKEN", TOKEN)
        .output()
        .unwrap();
    assert!(
        gathered.status.success(),
        "{}",
        String::from_utf8_lossy(&gathered.stderr)
    );
    assert_frames_equal_parts(
        &MultiPartTake::open(&out, &PartSources::default()).unwrap(),
        &f,
    );

    // The node's disk is not on this host: the error says what to do.
    let away = f.nodes["n1"].1.with_extension("elsewhere");
    std::fs::rename(&f.nodes["n1"].1, &away).unwrap();
    let err = MultiPartTake::open(&f.controller, &http_sources(&urls)).unwrap_err();
    std::fs::rename(&away, &f.nodes["n1"].1).unwrap();
    let text = err.to_string();
    assert!(matches!(err, TakeError::Part { .. }), "{err:?}");
    for needed in [
        "part `n1`",
        stopped.as_str(),
        "does not answer",
        "--part n1=DIR",
        n1_dir,
    ] {
        assert!(text.contains(needed), "{needed:?} not in: {text}");
    }
}

#[test]
fn take_gather_reads_a_pinned_https_node_and_refuses_a_wrong_pin_naming_both() {
    let f = fixture();
    let certs = f.controller.parent().unwrap().join("certs");
    let make = |dir: &Path| cert_support::certs_make(dir).sha256;
    let pin = make(&certs.join("n1"));
    let other = make(&certs.join("other"));
    let tls =
        lightstage_api::tls::load(&certs.join("n1/cert.pem"), &certs.join("n1/key.pem")).unwrap();
    let n1 = Node::serve_with(&f.nodes["n1"].0, Some(tls));
    f.write_parts(&node_urls(&[("n1", &n1)]));
    let out = f.controller.parent().unwrap().join("gathered");
    let n2_part = format!("n2={}", f.nodes["n2"].1.display());
    let gather = |pin: &str| {
        Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(["take", "gather"])
            .arg(&f.controller)
            .arg("--out")
            .arg(&out)
            .args(["--part", &n2_part])
            .args(["--node", &format!("n1={},tls_sha256={pin}", n1.url())])
            .env("LIGHTSTAGE_TOKEN", TOKEN)
            .output()
            .unwrap()
    };
    let wrong = gather(&other);
    assert!(
        !wrong.status.success(),
        "{} {}",
        String::from_utf8_lossy(&wrong.stdout),
        String::from_utf8_lossy(&wrong.stderr)
    );
    let err = String::from_utf8_lossy(&wrong.stderr);
    assert!(
        err.contains("node n1") && err.contains(&pin) && err.contains(&other),
        "{err}"
    );
    let done = gather(&pin);
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    let gathered = MultiPartTake::open(&out, &PartSources::default()).unwrap();
    assert_frames_equal_parts(&gathered, &f);
}

#[test]
fn take_gather_and_export_run_from_the_binary_on_a_multi_part_take() {
    let f = fixture();
    let n1 = Node::serve(&f.nodes["n1"].0);
    f.write_parts(&node_urls(&[("n1", &n1)]));
    let out = f.controller.parent().unwrap().join("gathered");
    let n2_part = format!("n2={}", f.nodes["n2"].1.display());
    let n1_node = format!("n1={}", n1.url());
    let run = |args: &[&str], token: Option<&str>| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightstage"));
        cmd.args(args)
            .args(["--node", &n1_node])
            .env_remove("LIGHTSTAGE_TOKEN");
        if let Some(t) = token {
            cmd.env("LIGHTSTAGE_TOKEN", t);
        }
        cmd.output().unwrap()
    };
    let ctrl = f.controller.to_str().unwrap();
    let out_s = out.to_str().unwrap();

    // No token: n1 refuses, and the error says which part and why.
    let no_token = run(
        &["take", "gather", ctrl, "--out", out_s, "--part", &n2_part],
        None,
    );
    assert!(!no_token.status.success());
    let err = String::from_utf8_lossy(&no_token.stderr);
    assert!(err.contains("401") && err.contains(&n1.url()), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");

    let done = run(
        &["take", "gather", ctrl, "--out", out_s, "--part", &n2_part],
        Some(TOKEN),
    );
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&done.stdout).unwrap();
    assert_eq!(summary["state"], "complete");
    assert_eq!(summary["cameras"], 6);
    assert_eq!(summary["parts"][2]["state"], "lost");
    assert_eq!(summary["parts"][2]["lost_at_frame"], N2_JOURNALED);
    assert_eq!(summary["parts"][2]["part_state"], "interrupted");
    assert_eq!(summary["parts"][2]["frames_journaled"], N2_JOURNALED);
    assert_eq!(summary["parts"][2]["frames_copied"], 3 * (N2_JOURNALED + 2));
    let gathered = MultiPartTake::open(&out, &PartSources::default()).unwrap();
    assert_frames_equal_parts(&gathered, &f);

    // Again into the same, now non-empty, directory: refused.
    let again = run(
        &["take", "gather", ctrl, "--out", out_s, "--part", &n2_part],
        Some(TOKEN),
    );
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));
    // A malformed --part is refused by clap, naming the form.
    let bad = run(
        &[
            "take",
            "gather",
            ctrl,
            "--out",
            "/nonexistent",
            "--part",
            "n2",
        ],
        None,
    );
    assert!(String::from_utf8_lossy(&bad.stderr).contains("NAME=DIR"));

    // `lightstage export` reads the same parts.
    let export = f.controller.parent().unwrap().join("export");
    let exported = run(
        &[
            "export",
            ctrl,
            "--out",
            export.to_str().unwrap(),
            "--part",
            &n2_part,
        ],
        Some(TOKEN),
    );
    assert!(
        exported.status.success(),
        "{}",
        String::from_utf8_lossy(&exported.stderr)
    );
    let csv = std::fs::read_to_string(export.join("missing_frames.csv")).unwrap();
    assert_eq!(
        csv.lines().count() as u64,
        1 + 1 + 3 * (FRAMES - N2_JOURNALED)
    );
    assert!(csv.contains(&format!("{N2_JOURNALED},2,missing")));
}

#[test]
fn a_file_of_many_chunks_streams_whole_and_in_ranges_across_chunk_boundaries() {
    use lightstage_api::node_files::FILE_CHUNK_BYTES;
    let f = fixture();
    let (root, dir) = &f.nodes["n1"];
    // A frame file of 12 chunks and 17 bytes, every byte telling its offset.
    let len = 12 * FILE_CHUNK_BYTES as usize + 17;
    let big: Vec<u8> = (0..len)
        .map(|i| (i % 251) as u8 ^ (i >> 16) as u8)
        .collect();
    std::fs::write(dir.join("cameras/9.raw"), &big).unwrap();
    let node = Node::serve(root);
    let path = files_path("cameras/9.raw");
    let r = http(node.addr, "GET", &path, &[AUTH]);
    assert_eq!(r.status, 200);
    assert!(
        r.body == big,
        "the whole file, {} of {len} bytes",
        r.body.len()
    );
    let chunk = FILE_CHUNK_BYTES as usize;
    let (a, b) = (chunk - 3, 5 * chunk + 2);
    let r = http(
        node.addr,
        "GET",
        &path,
        &[AUTH, ("Range", &format!("bytes={a}-{b}"))],
    );
    assert_eq!(r.status, 206);
    assert!(r.body == big[a..=b]);
    let store = HttpStore::new(&node.url(), TAKE_ID, Some(TOKEN)).unwrap();
    let mut out = vec![0u8; 3 * chunk + 5];
    assert_eq!(
        store.read_at("cameras/9.raw", a as u64, &mut out).unwrap(),
        out.len()
    );
    assert!(out == big[a..a + out.len()]);
}

/// A listener standing where only a take's `parts.json` points: it keeps
/// the first bytes of every connection made to it and closes each.
/// [`Tripwire::finish`], called once the command under test has exited,
/// connects once more itself with [`TRIPWIRE_STOP`]; connections are
/// accepted in the order they were made, so every one the command made
/// has been counted by the time the stop is read.
struct Tripwire {
    addr: SocketAddr,
    thread: std::thread::JoinHandle<Vec<Vec<u8>>>,
}

const TRIPWIRE_STOP: &[u8] = b"!";

impl Tripwire {
    fn new() -> Self {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let thread = std::thread::spawn(move || {
            let mut seen = Vec::new();
            for stream in listener.incoming() {
                let Ok(mut stream) = stream else { continue };
                // The client's exit ends the read anyway; this bounds a
                // test that has gone wrong.
                let _ = stream.set_read_timeout(Some(std::time::Duration::from_secs(60)));
                let mut buf = vec![0u8; 4096];
                let n = stream.read(&mut buf).unwrap_or(0);
                buf.truncate(n);
                if buf == TRIPWIRE_STOP {
                    break;
                }
                seen.push(buf);
            }
            seen
        });
        Self { addr, thread }
    }

    fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// What every connection but the stop sent first, as text.
    fn finish(self) -> Vec<String> {
        TcpStream::connect(self.addr)
            .unwrap()
            .write_all(TRIPWIRE_STOP)
            .unwrap();
        let seen = self.thread.join().unwrap();
        seen.iter()
            .map(|b| String::from_utf8_lossy(b).into_owned())
            .collect()
    }
}

/// A `lightstage node serve` process, killed and reaped when dropped.
struct NodeChild(std::process::Child);

impl Drop for NodeChild {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `lightstage node serve` on `data` with the test's token, and its URL
/// (once it says it listens).
fn node_process(data: &Path) -> (NodeChild, String) {
    use std::io::BufRead;
    let mut child = NodeChild(
        Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(["node", "serve", "--bind", "127.0.0.1:0", "--data"])
            .arg(data)
            .env("LIGHTSTAGE_TOKEN", TOKEN)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut err = std::io::BufReader::new(child.0.stderr.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        if err.read_line(&mut line).unwrap_or(0) == 0 {
            panic!("the node exited: {:?}", child.0.wait());
        }
        if let Some(rest) = line.split("listening on ").nth(1) {
            let addr = rest.split_whitespace().next().unwrap().to_string();
            // Drained, so the node never blocks on a full pipe.
            std::thread::spawn(move || for _ in err.lines() {});
            return (child, format!("http://{addr}"));
        }
    }
}

/// Issue 27, point 10: `parts.json` is as editable as any file of the
/// take, so a URL only it names never gets the token. With
/// LIGHTSTAGE_TOKEN set, `take gather` and `export` refuse a part whose
/// node the operator did not give, naming the part, its URL and the
/// remedies, and the listener at that URL sees no connection at all. Given
/// the node (`--node`, the config file's `[nodes]`, a `--dome` file), the
/// same take is read from a real `lightstage node serve`.
#[test]
fn the_token_goes_only_to_nodes_the_operator_gave_never_to_a_url_only_the_take_names() {
    let f = fixture();
    let wire = Tripwire::new();
    f.write_parts(&[("n1", wire.url())].into());
    // n1's disk is not on this host, as on a real controller.
    let away = f.nodes["n1"].1.with_extension("elsewhere");
    std::fs::rename(&f.nodes["n1"].1, &away).unwrap();
    let work = f.controller.parent().unwrap().to_owned();
    let ctrl = f.controller.to_str().unwrap().to_owned();
    let n2_part = format!("n2={}", f.nodes["n2"].1.display());
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_lightstage"))
            .args(args)
            .args(["--part", &n2_part])
            .env("LIGHTSTAGE_TOKEN", TOKEN)
            .output()
            .unwrap()
    };
    let out = |name: &str| work.join(name).display().to_string();

    let wire_url = wire.url();
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            vec![
                "take".into(),
                "gather".into(),
                ctrl.clone(),
                "--out".into(),
                out("g1"),
            ],
            vec![],
        ),
        (
            vec!["export".into(), ctrl.clone(), "--out".into(), out("e1")],
            vec![],
        ),
        (
            vec![
                "take".into(),
                "gather".into(),
                ctrl.clone(),
                "--out".into(),
                out("g2"),
                "--node".into(),
                "n1=http://127.0.0.1:9".into(),
            ],
            vec!["its node `n1` is at http://127.0.0.1:9, from --node"],
        ),
        (
            vec![
                "take".into(),
                "gather".into(),
                ctrl.clone(),
                "--out".into(),
                out("g3"),
                "--node".into(),
                format!("n9={wire_url}"),
            ],
            vec![],
        ),
    ];
    let refused: Vec<(Vec<&str>, &Vec<&str>, std::process::Output)> = cases
        .iter()
        .map(|(args, extra)| {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            let done = run(&args);
            (args, extra, done)
        })
        .collect();
    // Nothing reached the URL only parts.json names: not the token, not a
    // connection.
    let seen = wire.finish();
    assert!(
        seen.is_empty(),
        "the URL only parts.json names got {} connections: {seen:?}",
        seen.len()
    );
    for (args, extra, done) in &refused {
        let err = String::from_utf8_lossy(&done.stderr);
        assert!(!done.status.success(), "{args:?} read the part: {err}");
        for needed in [
            "part `n1`",
            wire_url.as_str(),
            "nothing was sent there",
            "--node n1=URL",
            "[nodes]",
            "--dome",
            "--part n1=DIR",
        ]
        .iter()
        .chain(extra.iter())
        {
            assert!(err.contains(needed), "{args:?}: {needed:?} not in: {err}");
        }
        assert!(!err.contains(TOKEN), "{err}");
    }

    // The same take, n1 on a real node the operator names.
    std::fs::rename(&away, &f.nodes["n1"].1).unwrap();
    let (_node, url) = node_process(f.nodes["n1"].0.parent().unwrap());
    f.write_parts(&[("n1", url.clone())].into());
    let config = work.join("config.toml");
    // Trailing slash and upper case: the same scheme, host and port.
    let loud = url.replace("http://", "HTTP://") + "/";
    std::fs::write(&config, format!("[nodes]\nn1 = \"{loud}\"\n")).unwrap();
    let dome_file = work.join("dome.json");
    let mut dome = TakeReader::open(&f.controller)
        .unwrap()
        .manifest
        .calibration;
    dome.devices = Some(lightstage_schemas::DomeDevices {
        sync: None,
        led_buses: BTreeMap::new(),
        led_outputs: Vec::new(),
        nodes: [
            (
                "n1".to_string(),
                lightstage_schemas::NodeAssignment {
                    url: url.clone(),
                    cameras: vec![1, 3],
                    tls_sha256: None,
                },
            ),
            (
                "n2".to_string(),
                lightstage_schemas::NodeAssignment {
                    url: "http://127.0.0.1:9".into(),
                    cameras: vec![2, 4, 5],
                    tls_sha256: None,
                },
            ),
        ]
        .into(),
    });
    std::fs::write(&dome_file, serde_json::to_vec_pretty(&dome).unwrap()).unwrap();
    let node_flag = format!("n1={url}");
    let (config_s, dome_s) = (
        config.display().to_string(),
        dome_file.display().to_string(),
    );
    for (name, how) in [
        ("g-node", ["--node", node_flag.as_str()]),
        ("g-config", ["--config", config_s.as_str()]),
        ("g-dome", ["--dome", dome_s.as_str()]),
    ] {
        let gathered = work.join(name);
        let mut args = vec!["take", "gather", &ctrl, "--out", gathered.to_str().unwrap()];
        args.extend(how);
        let done = run(&args);
        assert!(
            done.status.success(),
            "{how:?}: {}",
            String::from_utf8_lossy(&done.stderr)
        );
        let summary: serde_json::Value = serde_json::from_slice(&done.stdout).unwrap();
        let source = summary["parts"][1]["source"].as_str().unwrap();
        assert!(source.starts_with(&url), "{how:?}: n1 read from {source}");
        assert_frames_equal_parts(
            &MultiPartTake::open(&gathered, &PartSources::default()).unwrap(),
            &f,
        );
    }
    let export = work.join("export");
    let done = run(&[
        "export",
        &ctrl,
        "--out",
        export.to_str().unwrap(),
        "--config",
        &config_s,
    ]);
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    assert!(export.join("image/cam1.zip").exists());
}
