//! The production U3V driver against the simulated camera, byte for byte.

use std::sync::Arc;

use lightstage_drivers::camera::{
    CameraControl, CameraStream, Feature, FeatureValue, Frame, FrameStatus, PixelFormat,
};
use lightstage_drivers::u3v::{U3vCamera, U3vConfig, U3vControl, U3vError, U3vStream};
use lightstage_simulator::trigger::{TriggerEdge, TriggerLine};
use lightstage_simulator::u3v_camera::{
    SimU3vCamera, SimU3vConfig, SimU3vControlPipe, SimU3vStreamPipe, U3vFaults,
    decode_test_image_index, test_image,
};

type Control = U3vControl<SimU3vControlPipe>;
type Stream = U3vStream<SimU3vStreamPipe>;

const FRAME_TIMEOUT_MS: u32 = 2_000;
const PERIOD_NS: u64 = 11_111_111;

fn open(sim: SimU3vConfig, driver: U3vConfig) -> (Arc<TriggerLine>, Control, Stream) {
    let line = TriggerLine::new();
    let cam = SimU3vCamera::new(sim, Some(line.subscribe()));
    let (ctl, st) = U3vCamera::open(cam, driver).expect("bootstrap");
    (line, ctl, st)
}

fn enum_value(s: &str) -> FeatureValue {
    FeatureValue::Enumeration(s.to_owned())
}

/// Sets up external triggering at `width` x `height` and starts acquisition.
fn arm(ctl: &mut Control, st: &mut Stream, width: i64, height: i64) {
    ctl.set_feature(Feature::Width, FeatureValue::Integer(width))
        .unwrap();
    ctl.set_feature(Feature::Height, FeatureValue::Integer(height))
        .unwrap();
    ctl.set_feature(Feature::PixelFormat, enum_value("BayerRG8"))
        .unwrap();
    ctl.set_feature(Feature::TriggerMode, enum_value("On"))
        .unwrap();
    ctl.set_feature(Feature::TriggerSource, enum_value("Line0"))
        .unwrap();
    st.start(ctl).unwrap();
}

fn fire(line: &TriggerLine, indices: std::ops::Range<u64>) {
    for index in indices {
        line.fire(TriggerEdge {
            index,
            device_time_ns: index * PERIOD_NS,
        });
    }
}

/// The frame's image is the one its trigger counter names.
fn assert_image_matches_trigger(frame: &Frame) {
    let tc = frame.trigger_counter.expect("trigger counter chunk");
    assert_eq!(decode_test_image_index(frame.image()), Some(tc));
    assert_eq!(
        frame.image(),
        test_image(tc, frame.width, frame.height, frame.pixel_format).as_slice()
    );
}

fn small_transfers() -> U3vConfig {
    // Several payload transfers per frame plus a final one.
    U3vConfig {
        max_transfer_size: 48,
        ..U3vConfig::default()
    }
}

#[test]
fn bootstrap_reads_abrm_sbrm_and_sirm() {
    let sim = SimU3vConfig {
        serial: "CAM042".into(),
        ..SimU3vConfig::default()
    };
    let (_line, mut ctl, _st) = open(sim, U3vConfig::default());
    assert_eq!(ctl.abrm().manufacturer_name, "lightstage");
    assert_eq!(ctl.abrm().model_name, "SimU3V");
    assert_eq!(ctl.abrm().serial_number, "CAM042");
    assert_eq!(ctl.abrm().sbrm_address, 0x2000);
    assert_eq!(ctl.sbrm().max_ack_transfer_len, 1024);
    assert_eq!(ctl.sbrm().sirm_address, 0x3000);
    let si = ctl.sirm().unwrap();
    // 16 x 8 BayerRG8 plus 24 bytes of chunk data.
    assert_eq!(si.required_payload_size, 16 * 8 + 24);
    assert_eq!(si.required_leader_size, 52);
    assert_eq!(si.required_trailer_size, 36);
    // The sim's ABRM says it may take 100 ms to answer; the default is 200.
    assert_eq!(ctl.control_timeout_ms(), 200);
    // The ABRM took several READMEMs at the 64-byte bootstrap ack length.
    assert!(ctl.control_stats().commands > 9);
}

#[test]
fn features_round_trip_through_registers() {
    let (_line, mut ctl, _st) = open(SimU3vConfig::default(), U3vConfig::default());
    ctl.set_feature(Feature::Width, FeatureValue::Integer(32))
        .unwrap();
    ctl.set_feature(Feature::Height, FeatureValue::Integer(4))
        .unwrap();
    ctl.set_feature(Feature::PixelFormat, enum_value("Mono16"))
        .unwrap();
    ctl.set_feature(Feature::ExposureTime, FeatureValue::Float(2500.0))
        .unwrap();
    ctl.set_feature(Feature::Gain, FeatureValue::Float(6.0))
        .unwrap();
    ctl.set_feature(Feature::TriggerMode, enum_value("On"))
        .unwrap();
    ctl.set_feature(Feature::TriggerSource, enum_value("Line0"))
        .unwrap();
    assert_eq!(
        ctl.feature(Feature::Width).unwrap(),
        FeatureValue::Integer(32)
    );
    assert_eq!(
        ctl.feature(Feature::Height).unwrap(),
        FeatureValue::Integer(4)
    );
    assert_eq!(
        ctl.feature(Feature::PixelFormat).unwrap(),
        enum_value("Mono16")
    );
    assert_eq!(
        ctl.feature(Feature::ExposureTime).unwrap(),
        FeatureValue::Float(2500.0)
    );
    assert_eq!(
        ctl.feature(Feature::Gain).unwrap(),
        FeatureValue::Float(6.0)
    );
    assert_eq!(ctl.feature(Feature::TriggerMode).unwrap(), enum_value("On"));
    assert_eq!(
        ctl.feature(Feature::TriggerSource).unwrap(),
        enum_value("Line0")
    );
    // The device's required payload follows the geometry.
    assert_eq!(ctl.sirm().unwrap().required_payload_size, 32 * 4 * 2 + 24);
}

#[test]
fn bad_feature_values_are_typed_errors_naming_the_value() {
    let (_line, mut ctl, _st) = open(SimU3vConfig::default(), U3vConfig::default());
    let err = ctl
        .set_feature(Feature::Width, FeatureValue::Integer(0))
        .unwrap_err();
    assert!(
        matches!(
            err,
            U3vError::OutOfRange {
                feature: Feature::Width,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("outside 1..=4096"), "{err}");
    let err = ctl
        .set_feature(Feature::Gain, FeatureValue::Float(f64::NAN))
        .unwrap_err();
    assert!(matches!(
        err,
        U3vError::OutOfRange {
            feature: Feature::Gain,
            ..
        }
    ));
    let err = ctl
        .set_feature(Feature::TriggerMode, enum_value("Maybe"))
        .unwrap_err();
    assert!(err.to_string().contains("\"Maybe\""), "{err}");
    let err = ctl
        .set_feature(Feature::Width, enum_value("On"))
        .unwrap_err();
    assert!(matches!(
        err,
        U3vError::WrongValueType {
            expected: "integer",
            ..
        }
    ));
    assert!(matches!(
        ctl.execute(Feature::Width).unwrap_err(),
        U3vError::NotCommand { .. }
    ));
    // An unmapped address is the device's INVALID_ADDRESS status, typed.
    let mut b = [0u8; 4];
    let err = ctl.read_register(0x7777_0000, &mut b).unwrap_err();
    assert!(err.to_string().contains("invalid address"), "{err}");
    // The ABRM is read-only.
    let err = ctl.write_register(0x0, &[1, 2, 3, 4]).unwrap_err();
    assert!(err.to_string().contains("write protect"), "{err}");
}

#[test]
fn acquires_triggered_frames_with_consecutive_block_ids() {
    let (line, mut ctl, mut st) = open(SimU3vConfig::default(), small_transfers());
    arm(&mut ctl, &mut st, 24, 6);
    const N: u64 = 12;
    fire(&line, 0..N);
    let mut block_ids = Vec::new();
    for i in 0..N {
        let frame = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
        assert_eq!(frame.status, FrameStatus::Complete, "frame {i}");
        assert_eq!(frame.trigger_counter, Some(i));
        assert_eq!((frame.width, frame.height), (24, 6));
        assert_eq!(frame.pixel_format, PixelFormat::BAYER_RG8);
        assert_eq!(frame.device_timestamp, i * PERIOD_NS + 1_000);
        assert_image_matches_trigger(&frame);
        block_ids.push(frame.block_id);
        st.requeue(frame);
    }
    assert!(
        block_ids.windows(2).all(|w| w[1] == w[0] + 1),
        "{block_ids:?}"
    );
    let s = st.stats();
    assert_eq!(s.completed, N);
    assert_eq!(s.failed, 0);
    assert_eq!(
        (s.block_id_gaps, s.trigger_counter_gaps, s.underruns),
        (0, 0, 0)
    );
    assert_eq!(s.bytes, N * (24 * 6 + 24));
    // Nothing more was triggered: the next wait times out and is counted.
    assert!(matches!(
        st.next_frame(5),
        Err(U3vError::FrameTimeout { .. })
    ));
    assert_eq!(st.stats().timeouts, 1);
    ctl.stop_acquisition().unwrap();
}

#[test]
fn ignored_trigger_is_a_trigger_counter_gap_not_a_block_gap() {
    let faults = U3vFaults {
        ignore_triggers: [3].into(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let (line, mut ctl, mut st) = open(sim, small_transfers());
    arm(&mut ctl, &mut st, 16, 4);
    fire(&line, 0..6);
    let mut counters = Vec::new();
    for _ in 0..5 {
        let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
        assert!(f.status.is_complete());
        assert_image_matches_trigger(&f);
        counters.push(f.trigger_counter.unwrap());
        st.requeue(f);
    }
    assert_eq!(counters, vec![0, 1, 2, 4, 5]);
    let s = st.stats();
    assert_eq!((s.trigger_counter_gaps, s.block_id_gaps), (1, 0));
    assert_eq!(s.completed, 5);
}

#[test]
fn dropped_frame_is_a_block_id_gap() {
    let faults = U3vFaults {
        drop_frames: [2].into(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let (line, mut ctl, mut st) = open(sim, small_transfers());
    arm(&mut ctl, &mut st, 16, 4);
    fire(&line, 0..5);
    let mut seen = Vec::new();
    for _ in 0..4 {
        let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
        assert_image_matches_trigger(&f);
        seen.push((f.block_id, f.trigger_counter.unwrap()));
        st.requeue(f);
    }
    assert_eq!(seen, vec![(1, 0), (2, 1), (4, 3), (5, 4)]);
    let s = st.stats();
    assert_eq!((s.block_id_gaps, s.trigger_counter_gaps), (1, 1));
    assert_eq!((s.completed, s.failed), (4, 0));
}

#[test]
fn two_leaders_in_a_row_report_the_first_block_interrupted() {
    let faults = U3vFaults {
        double_leader: [1].into(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let (line, mut ctl, mut st) = open(sim, small_transfers());
    arm(&mut ctl, &mut st, 16, 4);
    fire(&line, 0..3);
    let statuses: Vec<_> = (0..4)
        .map(|_| {
            let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
            let r = (f.block_id, f.status, f.trigger_counter);
            if f.status.is_complete() {
                assert_image_matches_trigger(&f);
            }
            st.requeue(f);
            r
        })
        .collect();
    assert_eq!(
        statuses,
        vec![
            (1, FrameStatus::Complete, Some(0)),
            (2, FrameStatus::Interrupted, None),
            (3, FrameStatus::Complete, Some(1)),
            (4, FrameStatus::Complete, Some(2)),
        ]
    );
    let s = st.stats();
    assert_eq!((s.completed, s.failed, s.block_id_gaps), (3, 1, 0));
}

fn trailer_fault(code: u16, expected: FrameStatus) {
    let faults = U3vFaults {
        trailer_status: [(1, code)].into(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let (line, mut ctl, mut st) = open(sim, U3vConfig::default());
    arm(&mut ctl, &mut st, 16, 4);
    fire(&line, 0..3);
    let statuses: Vec<_> = (0..3)
        .map(|_| {
            let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
            let status = f.status;
            st.requeue(f);
            status
        })
        .collect();
    assert_eq!(
        statuses,
        vec![FrameStatus::Complete, expected, FrameStatus::Complete]
    );
    assert_eq!((st.stats().completed, st.stats().failed), (2, 1));
}

#[test]
fn trailer_data_discarded_is_counted_failed() {
    trailer_fault(0xA100, FrameStatus::DataDiscarded);
}

#[test]
fn trailer_data_overrun_is_counted_failed() {
    trailer_fault(0xA101, FrameStatus::DataOverrun);
}

#[test]
fn trailer_unknown_status_is_kept() {
    trailer_fault(0xC123, FrameStatus::DeviceStatus { code: 0xC123 });
}

#[test]
fn short_payload_is_missing_data() {
    let faults = U3vFaults {
        short_payload: [0].into(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let (line, mut ctl, mut st) = open(sim, small_transfers());
    arm(&mut ctl, &mut st, 16, 4);
    fire(&line, 0..2);
    let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
    let full = 16 * 4 + 24;
    assert_eq!(
        f.status,
        FrameStatus::MissingData {
            expected_bytes: full,
            received_bytes: full / 2
        }
    );
    // No chunk tags arrived, so no trigger counter is invented.
    assert_eq!(f.trigger_counter, None);
    st.requeue(f);
    let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
    assert!(f.status.is_complete());
    assert_image_matches_trigger(&f);
    st.requeue(f);
    assert_eq!((st.stats().completed, st.stats().failed), (1, 1));
}

#[test]
fn holding_every_buffer_counts_underruns_and_recovers() {
    let driver = U3vConfig {
        buffer_count: 2,
        ..U3vConfig::default()
    };
    let (line, mut ctl, mut st) = open(SimU3vConfig::default(), driver);
    arm(&mut ctl, &mut st, 16, 4);
    fire(&line, 0..4);
    let a = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
    let b = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
    // Blocks 3 and 4 find no free buffer and are dropped.
    assert!(matches!(
        st.next_frame(20),
        Err(U3vError::FrameTimeout { .. })
    ));
    assert_eq!(st.stats().underruns, 2);
    st.requeue(a);
    st.requeue(b);
    fire(&line, 4..5);
    let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
    assert_eq!(f.trigger_counter, Some(4));
    assert!(f.status.is_complete());
    // Underruns show as trigger-counter gaps too, not as block-id gaps.
    assert_eq!(st.stats().trigger_counter_gaps, 2);
    assert_eq!(st.stats().block_id_gaps, 0);
}

#[test]
fn pending_ack_extends_the_wait_and_lost_ack_is_resent() {
    let faults = U3vFaults {
        pending_commands: [0, 5].into(),
        lose_acks: [2].into(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let driver = U3vConfig {
        control_timeout_ms: 5,
        ..U3vConfig::default()
    };
    let (_line, ctl, _st) = open(sim, driver);
    // Raised from 5 ms to the device's maximum response time (100 ms).
    assert_eq!(ctl.control_timeout_ms(), 100);
    let s = ctl.control_stats();
    assert_eq!(s.pending_acks, 2);
    assert_eq!(s.retries, 1);
    // The resent command got a fresh answer; bootstrap still read right.
    assert_eq!(ctl.abrm().model_name, "SimU3V");
}

#[test]
fn every_ack_lost_is_a_control_timeout() {
    let faults = U3vFaults {
        lose_acks: (0..10).collect(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let driver = U3vConfig {
        control_timeout_ms: 1,
        control_retries: 2,
        ..U3vConfig::default()
    };
    let err = U3vCamera::open(SimU3vCamera::new(sim, None), driver).unwrap_err();
    assert!(
        matches!(
            err,
            U3vError::ControlTimeout {
                address: 0,
                attempts: 3
            }
        ),
        "{err}"
    );
}

#[test]
fn geometry_is_locked_while_acquiring() {
    let (_line, mut ctl, mut st) = open(SimU3vConfig::default(), U3vConfig::default());
    arm(&mut ctl, &mut st, 16, 4);
    let err = ctl
        .set_feature(Feature::Width, FeatureValue::Integer(8))
        .unwrap_err();
    assert!(err.to_string().contains("access denied"), "{err}");
    ctl.stop_acquisition().unwrap();
    ctl.set_feature(Feature::Width, FeatureValue::Integer(8))
        .unwrap();
}

#[test]
fn free_running_and_software_trigger_modes_stream_without_the_line() {
    let (_line, mut ctl, mut st) = open(SimU3vConfig::default(), U3vConfig::default());
    ctl.set_feature(Feature::TriggerMode, enum_value("Off"))
        .unwrap();
    st.start(&mut ctl).unwrap();
    for i in 0..3 {
        let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
        assert_eq!(f.trigger_counter, Some(i));
        st.requeue(f);
    }
    ctl.stop_acquisition().unwrap();
    ctl.set_feature(Feature::TriggerMode, enum_value("On"))
        .unwrap();
    ctl.set_feature(Feature::TriggerSource, enum_value("Software"))
        .unwrap();
    st.start(&mut ctl).unwrap();
    assert!(matches!(
        st.next_frame(5),
        Err(U3vError::FrameTimeout { .. })
    ));
    ctl.execute(Feature::TriggerSoftware).unwrap();
    let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
    assert!(f.status.is_complete());
}

#[test]
fn aligned_transfers_with_padding_still_assemble() {
    // 8-byte alignment: the final transfer is padded in the plan but the
    // device sends only the bytes it has.
    let sim = SimU3vConfig {
        alignment_log2: 3,
        ..SimU3vConfig::default()
    };
    let driver = U3vConfig {
        max_transfer_size: 40,
        ..U3vConfig::default()
    };
    let (line, mut ctl, mut st) = open(sim, driver);
    arm(&mut ctl, &mut st, 13, 3);
    fire(&line, 0..2);
    for _ in 0..2 {
        let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
        assert!(f.status.is_complete(), "{:?}", f.status);
        assert_image_matches_trigger(&f);
        st.requeue(f);
    }
}

#[test]
fn duplicated_ack_is_skipped_as_stale() {
    let faults = U3vFaults {
        duplicate_acks: [1, 4].into(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let (_line, ctl, _st) = open(sim, U3vConfig::default());
    assert_eq!(ctl.control_stats().stale_acks, 2);
    assert_eq!(ctl.abrm().serial_number, "SIM0001");
}

#[test]
fn pending_acks_past_the_limit_are_a_typed_error() {
    let faults = U3vFaults {
        pending_commands: [0].into(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let driver = U3vConfig {
        pending_limit_ms: 10,
        ..U3vConfig::default()
    };
    let err = U3vCamera::open(SimU3vCamera::new(sim, None), driver).unwrap_err();
    assert!(
        matches!(
            err,
            U3vError::PendingLimit {
                address: 0,
                limit_ms: 10
            }
        ),
        "{err}"
    );
}

#[test]
fn next_frame_before_start_is_not_streaming() {
    let (_line, _ctl, mut st) = open(SimU3vConfig::default(), U3vConfig::default());
    assert!(matches!(st.next_frame(5), Err(U3vError::NotStreaming)));
}

#[test]
fn restart_recovers_buffers_of_a_half_assembled_block() {
    let faults = U3vFaults {
        double_leader: [0].into(),
        ..U3vFaults::default()
    };
    let sim = SimU3vConfig {
        faults,
        ..SimU3vConfig::default()
    };
    let driver = U3vConfig {
        buffer_count: 2,
        max_transfer_size: 32,
        ..U3vConfig::default()
    };
    let (line, mut ctl, mut st) = open(sim, driver);
    arm(&mut ctl, &mut st, 16, 4);
    fire(&line, 0..1);
    // The stray first leader yields an interrupted frame at once, while the
    // real block is only begun (one buffer in assembly).
    let f = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
    assert_eq!(f.status, FrameStatus::Interrupted);
    st.requeue(f);
    ctl.stop_acquisition().unwrap();
    st.start(&mut ctl).unwrap();
    fire(&line, 1..3);
    // Both buffers are available again: two frames held at once, no underrun.
    let a = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
    let b = st.next_frame(FRAME_TIMEOUT_MS).unwrap();
    assert_eq!((a.trigger_counter, b.trigger_counter), (Some(1), Some(2)));
    assert_eq!(st.stats().underruns, 0);
}

#[test]
fn a_stream_starts_only_through_its_own_cameras_control_handle() {
    let a = SimU3vConfig {
        serial: "CAM_A".into(),
        ..SimU3vConfig::default()
    };
    let b = SimU3vConfig {
        serial: "CAM_B".into(),
        ..SimU3vConfig::default()
    };
    let (_line_a, _ctl_a, mut st_a) = open(a, U3vConfig::default());
    let (_line_b, mut ctl_b, _st_b) = open(b, U3vConfig::default());
    let err = st_a.start(&mut ctl_b).unwrap_err();
    assert!(
        matches!(&err, U3vError::ForeignControl { stream_serial, control_serial }
            if stream_serial == "CAM_A" && control_serial == "CAM_B"),
        "{err}"
    );
    assert!(!st_a.is_started());
    // Camera B was not touched: its stream is still disabled.
    let si = ctl_b.sirm().unwrap();
    assert_eq!((si.si_control, si.payload_transfer_size), (0, 0));
}
