//! The simulated GigE Vision camera driven by the production driver over
//! loopback UDP, and by Aravis's `arv-camera-test-0.8` as an independent
//! client (skipped when aravis-tools is absent, unless
//! `LIGHTSTAGE_REQUIRE_ARAVIS=1`).

use std::net::{Ipv4Addr, SocketAddr};
use std::process::Command;
use std::time::{Duration, Instant};

use lightstage_drivers::camera::{
    CameraControl, CameraStream, Feature, FeatureValue, FrameStatus, PixelFormat,
};
use lightstage_drivers::gige::gvcp::GVCP_PORT;
use lightstage_drivers::gige::registers as reg;
use lightstage_drivers::gige::{
    GigeCamera, GigeError, GigeStream, GvcpClient, GvcpConfig, StreamOptions, UdpTransport,
};
use lightstage_simulator::gige_camera::{GigeFaults, SimGigeCamera, SimGigeConfig, spawn_cameras};
use lightstage_simulator::trigger::{TriggerEdge, TriggerLine};
use lightstage_simulator::u3v_camera::{decode_test_image_index, test_image};

fn sim(last_octet: u8, config: SimGigeConfig) -> SimGigeCamera {
    SimGigeCamera::spawn(
        SimGigeConfig {
            address: Ipv4Addr::new(127, 0, 1, last_octet),
            ..config
        },
        None,
    )
    .expect("bind the simulated camera")
}

fn transport(camera: Ipv4Addr) -> UdpTransport {
    UdpTransport::bind(Ipv4Addr::LOCALHOST, SocketAddr::from((camera, GVCP_PORT))).unwrap()
}

fn open(camera: Ipv4Addr) -> GigeCamera<UdpTransport> {
    GigeCamera::open(transport(camera), GvcpConfig::default()).expect("open")
}

fn stream(
    camera: &GigeCamera<UdpTransport>,
    address: Ipv4Addr,
    options: StreamOptions,
) -> GigeStream<UdpTransport, UdpTransport> {
    let socket = transport(address);
    socket.set_recv_buffer(4 << 20).unwrap();
    let port = socket.local_addr().unwrap().port();
    camera
        .open_stream(socket, Ipv4Addr::LOCALHOST, port, options)
        .unwrap()
}

fn set(camera: &mut GigeCamera<UdpTransport>, f: Feature, v: FeatureValue) {
    camera.set_feature(f, v.clone()).unwrap();
    assert_eq!(camera.feature(f).unwrap(), v, "{f} read back");
}

/// Block ids of a standard stream: 16-bit, skipping 0.
fn next_block_id(id: u64) -> u64 {
    if id >= 0xFFFF { 1 } else { id + 1 }
}

#[test]
fn driver_sets_features_through_genapi_and_streams_free_running_frames() {
    let address = Ipv4Addr::new(127, 0, 1, 11);
    let _sim = sim(11, SimGigeConfig::default());
    let mut camera = open(address);
    assert_eq!(camera.info().manufacturer, "lightstage");
    assert_eq!(camera.info().current_ip, address.octets());
    set(&mut camera, Feature::Width, FeatureValue::Integer(200));
    set(&mut camera, Feature::Height, FeatureValue::Integer(100));
    set(
        &mut camera,
        Feature::PixelFormat,
        FeatureValue::Enumeration("Mono8".into()),
    );
    set(
        &mut camera,
        Feature::ExposureTime,
        FeatureValue::Float(1234.5),
    );
    set(&mut camera, Feature::Gain, FeatureValue::Float(6.0));
    set(
        &mut camera,
        Feature::TriggerMode,
        FeatureValue::Enumeration("Off".into()),
    );
    set(
        &mut camera,
        Feature::TriggerSource,
        FeatureValue::Enumeration("Software".into()),
    );
    camera.write_number("AcquisitionFrameRate", 250.0).unwrap();
    assert_eq!(camera.read_number("AcquisitionFrameRate").unwrap(), 250.0);
    assert_eq!(camera.payload_size().unwrap(), 200 * 100);
    // Out of range for the XML's Min/pMax: refused before any write.
    assert!(matches!(
        camera.set_feature(Feature::Width, FeatureValue::Integer(100_000)),
        Err(GigeError::GenApi(_))
    ));
    assert!(matches!(
        camera.set_feature(
            Feature::PixelFormat,
            FeatureValue::Enumeration("RGB8".into())
        ),
        Err(GigeError::GenApi(_))
    ));

    let mut stream = stream(&camera, address, StreamOptions::default());
    camera.execute(Feature::AcquisitionStart).unwrap();
    let mut last: Option<(u64, u64)> = None;
    for _ in 0..6 {
        let frame = stream.next_frame(2_000).unwrap();
        assert_eq!(frame.status, FrameStatus::Complete);
        assert_eq!((frame.width, frame.height), (200, 100));
        assert_eq!(frame.pixel_format, PixelFormat::MONO8);
        let index = decode_test_image_index(frame.image()).unwrap();
        assert_eq!(
            frame.image(),
            test_image(index, 200, 100, PixelFormat::MONO8)
        );
        if let Some((block, idx)) = last {
            assert_eq!(frame.block_id, next_block_id(block));
            assert_eq!(index, idx + 1);
        }
        last = Some((frame.block_id, index));
        stream.requeue(frame);
    }
    camera.execute(Feature::AcquisitionStop).unwrap();
    let stats = stream.stats();
    assert_eq!(stats.completed, 6);
    assert_eq!(stats.failed, 0);
    camera.close().unwrap();
}

#[test]
fn external_trigger_frames_carry_the_edge_index_and_time() {
    let address = Ipv4Addr::new(127, 0, 1, 12);
    let line = TriggerLine::new();
    let _sim = SimGigeCamera::spawn(
        SimGigeConfig {
            address,
            width: 64,
            height: 32,
            ..SimGigeConfig::default()
        },
        Some(line.subscribe()),
    )
    .unwrap();
    let mut camera = open(address);
    set(
        &mut camera,
        Feature::TriggerMode,
        FeatureValue::Enumeration("On".into()),
    );
    set(
        &mut camera,
        Feature::TriggerSource,
        FeatureValue::Enumeration("Line0".into()),
    );
    let mut stream = stream(&camera, address, StreamOptions::default());
    camera.execute(Feature::AcquisitionStart).unwrap();
    for index in [10u64, 11, 12, 14] {
        line.fire(TriggerEdge {
            index,
            device_time_ns: 1_000_000 * index,
        });
        let frame = stream.next_frame(2_000).unwrap();
        assert!(frame.status.is_complete());
        assert_eq!(decode_test_image_index(frame.image()), Some(index));
        assert_eq!(frame.device_timestamp, 1_000_000 * index);
        // Its ticks are ns (1 GHz in 0x093C/0x0940), as a PTP camera's.
        assert_eq!(stream.leader_time_ns(&frame), Some(1_000_000 * index));
        assert_eq!(
            frame.image(),
            test_image(index, 64, 32, PixelFormat::BAYER_RG8)
        );
        stream.requeue(frame);
    }
    // No edge, no frame.
    assert!(matches!(
        stream.next_frame(100),
        Err(GigeError::FrameTimeout { timeout_ms: 100 })
    ));
    camera.close().unwrap();
}

#[test]
fn lost_packets_are_recovered_by_packet_resend() {
    let address = Ipv4Addr::new(127, 0, 1, 13);
    let faults = GigeFaults {
        drop_packets: [(1, 3), (2, 1), (2, 2), (3, 7)].into_iter().collect(),
        ignore_resend: false,
        ..GigeFaults::default()
    };
    let _sim = sim(
        13,
        SimGigeConfig {
            width: 256,
            height: 64,
            frame_rate_hz: 100.0,
            faults,
            ..SimGigeConfig::default()
        },
    );
    let camera = open(address);
    let mut stream = stream(&camera, address, StreamOptions::default());
    let mut camera = camera;
    camera.execute(Feature::AcquisitionStart).unwrap();
    for block in 1..=4u64 {
        let frame = stream.next_frame(2_000).unwrap();
        assert_eq!(frame.block_id, block);
        assert_eq!(frame.status, FrameStatus::Complete, "block {block}");
        let index = decode_test_image_index(frame.image()).unwrap();
        assert_eq!(
            frame.image(),
            test_image(index, 256, 64, PixelFormat::BAYER_RG8)
        );
        stream.requeue(frame);
    }
    camera.execute(Feature::AcquisitionStop).unwrap();
    let c = stream.counters();
    assert!(c.resend_requests >= 3, "{c:?}");
    // Every dropped packet came back by resend. A packet the scheduler
    // delayed past the resend timeout is asked for again and counted too
    // (its late original is then a duplicate), so on a loaded host this
    // can exceed the four dropped.
    assert!(c.recovered_packets >= 4, "{c:?}");
    assert!(c.recovered_packets <= 4 + c.duplicates, "{c:?}");
}

#[test]
fn holes_without_resend_are_delivered_incomplete_never_good() {
    let address = Ipv4Addr::new(127, 0, 1, 14);
    let faults = GigeFaults {
        drop_packets: [(2, 4), (3, 9)].into_iter().collect(),
        ignore_resend: true,
        ..GigeFaults::default()
    };
    let _sim = sim(
        14,
        SimGigeConfig {
            width: 256,
            height: 64,
            frame_rate_hz: 100.0,
            faults,
            ..SimGigeConfig::default()
        },
    );
    let mut camera = open(address);
    let mut stream = stream(
        &camera,
        address,
        StreamOptions {
            resend_timeout_ms: 20,
            ..StreamOptions::default()
        },
    );
    camera.execute(Feature::AcquisitionStart).unwrap();
    let mut statuses = Vec::new();
    for _ in 1..=4u64 {
        let frame = stream.next_frame(2_000).unwrap();
        statuses.push((frame.block_id, frame.status));
        stream.requeue(frame);
    }
    camera.execute(Feature::AcquisitionStop).unwrap();
    let data_len = 1500 - 36;
    assert_eq!(statuses[0], (1, FrameStatus::Complete));
    for (i, block) in [(1usize, 2u64), (2, 3)] {
        assert_eq!(
            statuses[i],
            (
                block,
                FrameStatus::MissingData {
                    expected_bytes: 256 * 64,
                    received_bytes: 256 * 64 - data_len as u64
                }
            ),
            "{statuses:?}"
        );
    }
    assert_eq!(statuses[3], (4, FrameStatus::Complete));
    assert_eq!(stream.stats().failed, 2);
}

#[test]
fn zipped_xml_is_fetched_and_unzipped() {
    let address = Ipv4Addr::new(127, 0, 1, 15);
    let _sim = sim(
        15,
        SimGigeConfig {
            zip_xml: true,
            ..SimGigeConfig::default()
        },
    );
    let mut camera = open(address);
    assert!(camera.xml().contains("<RegisterDescription"));
    assert_eq!(
        camera.feature(Feature::Width).unwrap(),
        FeatureValue::Integer(256)
    );
}

#[test]
fn control_privilege_excludes_a_second_host_until_the_heartbeat_lapses() {
    let address = Ipv4Addr::new(127, 0, 1, 16);
    let sim = sim(16, SimGigeConfig::default());
    let camera = open(address);
    assert!(sim.has_controller());
    let mut other = GvcpClient::new(
        transport(address),
        GvcpConfig {
            timeout_ms: 50,
            retries: 0,
        },
    );
    // Reads are open to all; writes are the controller's.
    assert_eq!(other.read_reg(0x0904).unwrap(), 1);
    assert!(matches!(
        other.write_reg(reg::CONTROL_CHANNEL_PRIVILEGE, reg::CCP_CONTROL),
        Err(GigeError::Status { status: 0x8006, .. })
    ));
    camera.write_number("Width", 128.0).unwrap();
    let mut camera = camera;
    camera
        .write_register(u64::from(reg::HEARTBEAT_TIMEOUT), &60u32.to_be_bytes())
        .unwrap();
    let commands = camera.gvcp_stats().commands;
    let heartbeat = camera.start_heartbeat().unwrap();
    // While the heartbeat runs (4 beats at 20 ms span more than the 60 ms
    // timeout), the other host stays locked out, attempt after attempt.
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut attempts = 0;
    while camera.gvcp_stats().commands < commands + 5 && Instant::now() < deadline {
        assert!(matches!(
            other.write_reg(reg::CONTROL_CHANNEL_PRIVILEGE, reg::CCP_CONTROL),
            Err(GigeError::Status { status: 0x8006, .. })
        ));
        attempts += 1;
    }
    let beats = heartbeat.stop();
    assert!(beats >= 4, "{beats} heartbeats, {attempts} attempts");
    let deadline = Instant::now() + Duration::from_secs(3);
    let mut took = false;
    while Instant::now() < deadline {
        if other
            .write_reg(reg::CONTROL_CHANNEL_PRIVILEGE, reg::CCP_CONTROL)
            .is_ok()
        {
            took = true;
            break;
        }
    }
    assert!(took, "control never lapsed");
    assert!(matches!(
        camera.set_feature(Feature::Width, FeatureValue::Integer(64)),
        Err(GigeError::GenApi(_))
    ));
}

fn aravis_tool(name: &str, test: &str) -> bool {
    let found = Command::new("sh")
        .args(["-c", &format!("command -v {name}")])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !found {
        if std::env::var("LIGHTSTAGE_REQUIRE_ARAVIS").as_deref() == Ok("1") {
            panic!("{test}: {name} not installed and LIGHTSTAGE_REQUIRE_ARAVIS=1");
        }
        eprintln!("SKIP {test}: {name} not installed (apt-get install aravis-tools)");
    }
    found
}

#[test]
fn aravis_camera_test_reads_features_and_streams_from_the_simulated_camera() {
    let test = "aravis_camera_test_streams_from_the_simulated_camera";
    if !aravis_tool("arv-camera-test-0.8", test) {
        return;
    }
    let _sim = sim(
        17,
        SimGigeConfig {
            serial: "SIMGIGE017".into(),
            frame_rate_hz: 50.0,
            ..SimGigeConfig::default()
        },
    );
    // arv-camera-test prints its statistics when interrupted.
    let out = Command::new("timeout")
        .args(["-s", "INT", "3", "stdbuf", "-oL", "arv-camera-test-0.8"])
        .args(["-n", "127.0.1.17", "-f", "50", "-w", "64", "-h", "48"])
        .output()
        .expect("run arv-camera-test-0.8");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    let field = |name: &str| -> Option<String> {
        text.lines()
            .find(|l| l.trim_start().starts_with(name) && l.contains('='))
            .map(|l| l.split_once('=').map_or("", |p| p.1).trim().to_string())
    };
    assert_eq!(
        field("vendor name").as_deref(),
        Some("lightstage"),
        "{text}"
    );
    assert_eq!(
        field("device serial number").as_deref(),
        Some("SIMGIGE017"),
        "{text}"
    );
    assert_eq!(field("image width").as_deref(), Some("64"), "{text}");
    assert_eq!(field("payload").as_deref(), Some("3072 bytes"), "{text}");
    let completed: u64 = field("n_completed_buffers")
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    assert!(completed >= 20, "{text}");
    assert_eq!(field("n_failures").as_deref(), Some("0"), "{text}");
}

#[test]
fn every_dome_camera_answers_discovery_on_its_own_address() {
    // 127.0.1.1..=3: clear of the addresses the other tests bind.
    let line = TriggerLine::new();
    let cameras = spawn_cameras(3, &line, &SimGigeConfig::default()).unwrap();
    assert_eq!(line.listener_count(), 3);
    for (cam, i) in cameras.iter().zip(0u8..) {
        assert_eq!(cam.uri(), format!("gige://127.0.1.{}", i + 1));
        let mut c = GvcpClient::new(transport(cam.address()), GvcpConfig::default());
        let info = c.discover().unwrap();
        assert_eq!(info.serial, format!("SIMGIGE{i:03}"));
        assert_eq!(info.current_ip, cam.address().octets());
    }
}

#[test]
fn a_payload_above_the_stream_limit_is_refused_before_any_buffer_exists() {
    let address = Ipv4Addr::new(127, 0, 1, 23);
    let _sim = sim(23, SimGigeConfig::default());
    let camera = open(address);
    let payload = camera.payload_size().unwrap();
    let socket = transport(address);
    let port = socket.local_addr().unwrap().port();
    let err = camera
        .open_stream(
            socket,
            Ipv4Addr::LOCALHOST,
            port,
            StreamOptions {
                max_payload_bytes: payload - 1,
                ..StreamOptions::default()
            },
        )
        .unwrap_err();
    match &err {
        GigeError::PayloadTooLarge { bytes, max } => {
            assert_eq!((*bytes, *max), (payload, payload - 1));
        }
        other => panic!("{other:?}"),
    }
    assert!(err.to_string().contains("PayloadSize"), "{err}");
}

/// The simulated camera, like Aravis's fake camera, advertises no
/// scheduled actions: the action trigger kind refuses it, naming it and
/// the register; an ACTION_CMD sent to it anyway is answered NOT_IMPLEMENTED.
#[test]
fn a_camera_without_scheduled_actions_is_refused_by_name() {
    use lightstage_drivers::gige::gvcp::{ActionCommand, ActionError};
    use lightstage_drivers::gige::{ActionKeys, ActionSender};
    let address = Ipv4Addr::new(127, 0, 1, 30);
    let _sim = sim(
        30,
        SimGigeConfig {
            serial: "SIMACT30".into(),
            ..SimGigeConfig::default()
        },
    );
    let camera = open(address);
    let capability = camera.gvcp_capability().unwrap();
    assert_eq!(capability & reg::capability::SCHEDULED_ACTION, 0);
    let err = camera.require_scheduled_actions().unwrap_err();
    let GigeError::MissingCapability {
        camera: named,
        capability: read,
        ..
    } = &err
    else {
        panic!("{err:?}");
    };
    assert_eq!(*read, capability);
    assert!(
        named.contains("SIMACT30") && named.contains("127.0.1.30"),
        "{named}"
    );
    let text = err.to_string();
    assert!(text.contains(&format!("0x{capability:08x}")), "{text}");
    // Configuring it for actions is refused before any feature is written.
    let keys = ActionKeys {
        device_key: 1,
        group_key: 1,
        group_mask: 1,
        signal: 1,
    };
    assert!(matches!(
        camera.configure_actions(&keys),
        Err(GigeError::MissingCapability { .. })
    ));
    assert!(matches!(
        camera.enable_ptp(),
        Err(GigeError::MissingCapability { bit, .. }) if bit == reg::capability::IEEE1588
    ));
    // The broadcast-capable socket a dome uses, aimed at one camera here.
    let socket =
        UdpTransport::bind_broadcast(Ipv4Addr::LOCALHOST, SocketAddr::from((address, GVCP_PORT)))
            .unwrap();
    let mut sender = ActionSender::new(socket);
    let acks = sender
        .send(
            &ActionCommand {
                device_key: 1,
                group_key: 1,
                group_mask: 1,
                action_time_ns: Some(1_000_000),
            },
            Some(1),
            1000,
        )
        .unwrap();
    assert_eq!(acks.acknowledged, 0);
    assert_eq!(
        acks.refused,
        vec![ActionError::Refused {
            status: lightstage_drivers::gige::gvcp::status::NOT_IMPLEMENTED
        }]
    );
    assert_eq!(camera.timestamp_tick_frequency_hz().unwrap(), 1_000_000_000);
}
