//! The GigE Vision driver against an independent peer: Aravis's
//! `arv-fake-gv-camera-0.8` on 127.0.0.1 (start it with
//! `tests/aravis/start-fake-camera.sh`). Each test skips, with a message,
//! when no fake camera answers, unless `LIGHTSTAGE_REQUIRE_ARAVIS=1`.
//! With `LIGHTSTAGE_ARAVIS_LOSSY=1` the camera is expected to have been
//! started with `--gvsp-lost-ratio` and the lossy test requires losses.

use std::net::{Ipv4Addr, SocketAddr};
use std::sync::{Mutex, MutexGuard};

use lightstage_drivers::camera::{CameraControl, CameraStream, Feature, FeatureValue, FrameStatus};
use lightstage_drivers::gige::gvcp::GVCP_PORT;
use lightstage_drivers::gige::{
    GigeCamera, GigeError, GvcpClient, GvcpConfig, StreamOptions, UdpTransport,
};

/// One fake camera serves every test: take turns holding control.
static CAMERA: Mutex<()> = Mutex::new(());

const ADDRESS: Ipv4Addr = Ipv4Addr::LOCALHOST;
/// The fake camera's test register (ARV_FAKE_CAMERA_REGISTER_TEST) and its reset value.
const TEST_REGISTER: u32 = 0x1F0;
const TEST_REGISTER_VALUE: u32 = 0x1234_5678;

fn peer() -> SocketAddr {
    SocketAddr::from((ADDRESS, GVCP_PORT))
}

/// The lock, if the fake camera answers a discovery; otherwise skips (or
/// fails when Aravis is required).
fn fake_camera(test: &str) -> Option<MutexGuard<'static, ()>> {
    let guard = CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let transport = UdpTransport::bind(Ipv4Addr::LOCALHOST, peer()).expect("bind");
    let mut client = GvcpClient::new(
        transport,
        GvcpConfig {
            timeout_ms: 100,
            retries: 2,
        },
    );
    match client.discover() {
        Ok(info) if info.manufacturer == "Aravis" => Some(guard),
        other => {
            let why = format!("no Aravis fake camera at {ADDRESS}:3956 ({other:?})");
            if std::env::var("LIGHTSTAGE_REQUIRE_ARAVIS").as_deref() == Ok("1") {
                panic!("{test}: {why}, and LIGHTSTAGE_REQUIRE_ARAVIS=1");
            }
            eprintln!(
                "SKIP {test}: {why}; run tests/aravis/start-fake-camera.sh (aravis-tools) to enable"
            );
            None
        }
    }
}

fn open() -> GigeCamera<UdpTransport> {
    let transport = UdpTransport::bind(Ipv4Addr::LOCALHOST, peer()).expect("bind");
    GigeCamera::open(transport, GvcpConfig::default()).expect("open the fake camera")
}

/// arvfakecamera.c's diagonal ramp at gain 0 and 10 ms exposure (scale 1):
/// pixel (x, y) of frame `id` is (x + y + id) mod 255.
fn ramp_pixel(x: u32, y: u32, block_id: u64) -> u8 {
    ((u64::from(x) + u64::from(y) + block_id) % 255) as u8
}

/// Fake camera frame ids are 16-bit and skip 0.
fn next_block_id(id: u64) -> u64 {
    if id >= 0xFFFF { 1 } else { id + 1 }
}

fn assert_ramp(image: &[u8], width: u32, height: u32, block_id: u64) {
    assert_eq!(image.len(), (width * height) as usize);
    for y in 0..height {
        for x in 0..width {
            let got = image[(y * width + x) as usize];
            assert_eq!(
                got,
                ramp_pixel(x, y, block_id),
                "pixel ({x}, {y}) of block {block_id}"
            );
        }
    }
}

fn configure(camera: &mut GigeCamera<UdpTransport>, width: i64, height: i64) {
    camera
        .set_feature(Feature::Width, FeatureValue::Integer(width))
        .unwrap();
    camera
        .set_feature(Feature::Height, FeatureValue::Integer(height))
        .unwrap();
    camera
        .set_feature(
            Feature::PixelFormat,
            FeatureValue::Enumeration("Mono8".into()),
        )
        .unwrap();
    // Scale 1 in the fake camera's pattern.
    camera
        .set_feature(Feature::ExposureTime, FeatureValue::Float(10_000.0))
        .unwrap();
    camera
        .set_feature(Feature::Gain, FeatureValue::Integer(0))
        .unwrap();
    camera
        .set_feature(
            Feature::TriggerMode,
            FeatureValue::Enumeration("Off".into()),
        )
        .unwrap();
    // Through a Converter (1e6 / FROM) onto the frame period register.
    camera.write_number("AcquisitionFrameRate", 100.0).unwrap();
}

#[test]
fn discovery_bootstrap_and_genapi_reads_from_the_aravis_fake_camera() {
    let Some(_lock) = fake_camera("discovery_bootstrap_and_genapi_reads") else {
        return;
    };
    let mut camera = open();
    assert_eq!(camera.info().manufacturer, "Aravis");
    assert!(camera.xml().contains("RegisterDescription"));
    let mut reg = [0u8; 4];
    camera
        .read_register(u64::from(TEST_REGISTER), &mut reg)
        .unwrap();
    assert_eq!(u32::from_be_bytes(reg), TEST_REGISTER_VALUE);
    configure(&mut camera, 256, 128);
    assert_eq!(
        camera.feature(Feature::Width).unwrap(),
        FeatureValue::Integer(256)
    );
    assert_eq!(
        camera.feature(Feature::Height).unwrap(),
        FeatureValue::Integer(128)
    );
    assert_eq!(
        camera.feature(Feature::PixelFormat).unwrap(),
        FeatureValue::Enumeration("Mono8".into())
    );
    assert_eq!(
        camera.feature(Feature::ExposureTime).unwrap(),
        FeatureValue::Float(10_000.0)
    );
    let rate = camera.read_number("AcquisitionFrameRate").unwrap();
    assert!((rate - 100.0).abs() < 1e-6, "frame rate {rate}");
    // PayloadSize is an IntSwissKnife over Width, Height and PixelFormat.
    assert_eq!(camera.payload_size().unwrap(), 256 * 128);
    // A feature the fake camera lacks is a typed error.
    assert!(
        matches!(
            camera.feature(Feature::TriggerSoftware),
            Err(GigeError::GenApi(_)) | Err(GigeError::FeatureMissing { .. })
        ) || camera.execute(Feature::TriggerSoftware).is_ok()
    );
    assert!(matches!(
        camera.set_feature(Feature::Width, FeatureValue::Integer(1_000_000)),
        Err(GigeError::GenApi(_))
    ));
    camera.close().unwrap();
}

fn acquire(
    camera: &mut GigeCamera<UdpTransport>,
    frames: usize,
    width: u32,
    height: u32,
) -> (
    Vec<(u64, FrameStatus)>,
    lightstage_drivers::camera::StreamStats,
) {
    let stream_socket =
        UdpTransport::bind(Ipv4Addr::LOCALHOST, peer()).expect("bind stream socket");
    stream_socket.set_recv_buffer(8 << 20).unwrap();
    let port = stream_socket.local_addr().unwrap().port();
    let mut stream = camera
        .open_stream(
            stream_socket,
            Ipv4Addr::LOCALHOST,
            port,
            StreamOptions {
                packet_size: 1400,
                ..StreamOptions::default()
            },
        )
        .unwrap();
    camera.execute(Feature::AcquisitionStart).unwrap();
    let mut seen = Vec::new();
    let mut waits = 0;
    while seen.len() < frames && waits < frames * 4 {
        waits += 1;
        match stream.next_frame(2_000) {
            Ok(frame) => {
                if frame.status.is_complete() {
                    assert_eq!(frame.width, width);
                    assert_eq!(frame.height, height);
                    assert_ramp(frame.image(), width, height, frame.block_id);
                }
                seen.push((frame.block_id, frame.status));
                stream.requeue(frame);
            }
            Err(GigeError::FrameTimeout { .. }) => {}
            Err(e) => panic!("stream: {e}"),
        }
    }
    camera.execute(Feature::AcquisitionStop).unwrap();
    (seen, stream.stats())
}

#[test]
fn acquires_ramp_frames_of_the_size_set_through_genapi_with_consecutive_block_ids() {
    let Some(_lock) = fake_camera("acquires_ramp_frames") else {
        return;
    };
    let mut camera = open();
    configure(&mut camera, 320, 240);
    let (seen, stats) = acquire(&mut camera, 12, 320, 240);
    camera.close().unwrap();
    assert_eq!(seen.len(), 12, "{seen:?}");
    // Loopback without --gvsp-lost-ratio loses nothing.
    if std::env::var("LIGHTSTAGE_ARAVIS_LOSSY").as_deref() != Ok("1") {
        assert!(seen.iter().all(|(_, s)| s.is_complete()), "{seen:?}");
        for pair in seen.windows(2) {
            assert_eq!(pair[1].0, next_block_id(pair[0].0), "{seen:?}");
        }
        assert_eq!(stats.completed, 12);
        assert_eq!(stats.block_id_gaps, 0);
    }
}

#[test]
fn lossy_stream_delivers_correct_frames_or_counts_them_incomplete() {
    let Some(_lock) = fake_camera("lossy_stream") else {
        return;
    };
    let lossy = std::env::var("LIGHTSTAGE_ARAVIS_LOSSY").as_deref() == Ok("1");
    let mut camera = open();
    configure(&mut camera, 640, 480);
    let (seen, stats) = acquire(&mut camera, 30, 640, 480);
    camera.close().unwrap();
    // Every frame called complete had the right content (checked in
    // acquire); the others were counted as failed, and leaders lost
    // entirely show up as block id gaps.
    let complete = seen.iter().filter(|(_, s)| s.is_complete()).count() as u64;
    eprintln!("lossy={lossy}: {stats:?}");
    assert_eq!(stats.completed, complete);
    assert_eq!(stats.failed, seen.len() as u64 - complete);
    if lossy {
        // Aravis 0.8's fake camera ignores PACKETRESEND, so at a few per
        // mille of 230 packets per frame some frames must be incomplete.
        assert!(
            stats.failed + stats.block_id_gaps > 0,
            "no loss seen with LIGHTSTAGE_ARAVIS_LOSSY=1: {stats:?}"
        );
    } else {
        assert_eq!(stats.failed, 0, "{seen:?}");
    }
}

fn register(camera: &mut GigeCamera<UdpTransport>, address: u64) -> u32 {
    let mut b = [0u8; 4];
    camera.read_register(address, &mut b).unwrap();
    u32::from_be_bytes(b)
}

#[test]
fn strings_and_the_trigger_selector_through_genapi_on_the_aravis_fake_camera() {
    let Some(_lock) = fake_camera("strings_and_the_trigger_selector") else {
        return;
    };
    let mut camera = open();
    // StringReg nodes, read by READMEM through the XML's addresses.
    assert_eq!(camera.read_string("DeviceVendorName").unwrap(), "Aravis");
    let model = camera.info().model.clone();
    assert!(!model.is_empty());
    assert_eq!(camera.read_string("DeviceModelName").unwrap(), model);
    // TestStringReg is a 32-byte window on the first URL register (0x200):
    // it reads the URL's start, and writing back what was read (32 bytes,
    // no NUL) round-trips without changing the camera.
    let url_start = camera.read_string("TestStringReg").unwrap();
    assert!(url_start.starts_with("Local:"), "{url_start:?}");
    camera.write_string("TestStringReg", &url_start).unwrap();
    assert_eq!(camera.read_string("TestStringReg").unwrap(), url_start);
    let mut raw = vec![0u8; 512];
    camera.read_register(0x200, &mut raw).unwrap();
    assert!(lightstage_drivers::gige::xml_url::parse_local_url(&raw).is_ok());

    // Aravis 0.8's XML indexes the trigger registers (0x300 + 0x20 x
    // selector) by TriggerSelector's value, without <pSelected>.
    assert!(
        camera
            .genapi()
            .selectors_of("TriggerMode")
            .contains(&"TriggerSelector".to_string())
    );
    const FRAME_START_MODE: u64 = 0x300;
    const ACQUISITION_START_MODE: u64 = 0x320;
    camera
        .write_enum("TriggerSelector", "AcquisitionStart")
        .unwrap();
    camera.write_enum("TriggerMode", "On").unwrap();
    assert_eq!(register(&mut camera, ACQUISITION_START_MODE), 1);
    camera.write_enum("TriggerMode", "Off").unwrap();
    assert_eq!(register(&mut camera, ACQUISITION_START_MODE), 0);
    // The camera abstraction's TriggerMode is the frame trigger: it selects
    // FrameStart first, whatever the selector was left at.
    camera
        .write_enum("TriggerSelector", "AcquisitionStart")
        .unwrap();
    camera
        .set_feature(Feature::TriggerMode, FeatureValue::Enumeration("On".into()))
        .unwrap();
    assert_eq!(camera.read_enum("TriggerSelector").unwrap(), "FrameStart");
    assert_eq!(register(&mut camera, FRAME_START_MODE), 1);
    assert_eq!(register(&mut camera, ACQUISITION_START_MODE), 0);
    assert_eq!(
        camera.feature(Feature::TriggerMode).unwrap(),
        FeatureValue::Enumeration("On".into())
    );
    camera
        .set_feature(
            Feature::TriggerMode,
            FeatureValue::Enumeration("Off".into()),
        )
        .unwrap();
    assert_eq!(register(&mut camera, FRAME_START_MODE), 0);
    camera.close().unwrap();
}

/// Aravis's fake camera answers neither actions nor PTP (Aravis issue 184):
/// its capability register lacks scheduled actions, so the action trigger
/// kind refuses it, naming it and quoting the register.
#[test]
fn the_aravis_fake_camera_is_refused_for_scheduled_actions_by_name() {
    let Some(_guard) =
        fake_camera("the_aravis_fake_camera_is_refused_for_scheduled_actions_by_name")
    else {
        return;
    };
    let camera = open();
    let capability = camera.gvcp_capability().unwrap();
    let err = camera.require_scheduled_actions().unwrap_err();
    match &err {
        GigeError::MissingCapability {
            camera: named,
            capability: read,
            ..
        } => {
            assert_eq!(*read, capability);
            assert!(named.contains(&camera.info().serial), "{named}");
        }
        other => panic!("{other:?}"),
    }
    assert!(
        err.to_string().contains(&format!("0x{capability:08x}")),
        "{err}"
    );
    camera.close().unwrap();
}
