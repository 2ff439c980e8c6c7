//! Property tests of the sync generator's HID reports.

use lightstage_drivers::sync::protocol::{
    AckCode, DeviceStatus, InputReport, OutputReport, REPORT_LEN, RunState, SyncConfig,
    config_field_code, config_field_name, error_flag,
};
use proptest::prelude::*;

fn any_config() -> impl Strategy<Value = SyncConfig> {
    (any::<u32>(), any::<u32>(), any::<u32>(), any::<u32>()).prop_map(
        |(period_ns, pulse_width_ns, pulse_count, led_lead_ns)| SyncConfig {
            period_ns,
            pulse_width_ns,
            pulse_count,
            led_lead_ns,
        },
    )
}

fn any_output() -> impl Strategy<Value = OutputReport> {
    prop_oneof![
        (any::<u16>(), any_config())
            .prop_map(|(seq, config)| OutputReport::Configure { seq, config }),
        any::<u16>().prop_map(|seq| OutputReport::Start { seq }),
        any::<u16>().prop_map(|seq| OutputReport::Stop { seq }),
        any::<u16>().prop_map(|seq| OutputReport::TimeQuery { seq }),
        any::<u16>().prop_map(|seq| OutputReport::StatusQuery { seq }),
    ]
}

fn any_input() -> impl Strategy<Value = InputReport> {
    let code = (0u8..6).prop_map(|b| AckCode::from_byte(b).expect("defined code"));
    let state = (0u8..4).prop_map(|b| RunState::from_byte(b).expect("defined state"));
    let status = (
        any::<u16>(),
        state,
        any::<u8>().prop_map(|f| f & error_flag::ALL),
        any_config(),
        any::<u64>(),
        any::<u32>(),
        any::<u32>(),
        any::<u64>(),
    )
        .prop_map(
            |(seq, state, error_flags, config, pulse_counter, missed, late, device_time_ns)| {
                InputReport::Status(DeviceStatus {
                    seq,
                    state,
                    error_flags,
                    config,
                    pulse_counter,
                    missed_pulses: missed,
                    late_pulses: late,
                    device_time_ns,
                })
            },
        );
    prop_oneof![
        (any::<u64>(), any::<u64>()).prop_map(|(index, device_time_ns)| InputReport::Trigger {
            index,
            device_time_ns
        }),
        (any::<u16>(), any::<u64>()).prop_map(|(seq, device_time_ns)| InputReport::TimeReply {
            seq,
            device_time_ns
        }),
        (any::<u16>(), any::<u8>(), code, any::<u8>()).prop_map(|(seq, command, code, detail)| {
            InputReport::Ack {
                seq,
                command,
                code,
                detail,
            }
        }),
        status,
    ]
}

proptest! {
    #[test]
    fn output_reports_round_trip(report in any_output()) {
        let bytes = report.encode();
        prop_assert_eq!(bytes.len(), REPORT_LEN);
        prop_assert_eq!(OutputReport::decode(&bytes), Ok(report));
    }

    #[test]
    fn input_reports_round_trip(report in any_input()) {
        prop_assert_eq!(InputReport::decode(&report.encode()), Ok(report));
    }

    /// Any bytes decode to a report or an error, never a panic; what does
    /// decode is canonical (re-encoding gives a report that decodes the same).
    #[test]
    fn decoders_are_total(bytes in proptest::collection::vec(any::<u8>(), 0..80)) {
        if let Ok(r) = InputReport::decode(&bytes) {
            prop_assert_eq!(InputReport::decode(&r.encode()), Ok(r));
        }
        if let Ok(r) = OutputReport::decode(&bytes) {
            prop_assert_eq!(OutputReport::decode(&r.encode()), Ok(r));
        }
    }

    /// Validation accepts exactly the documented box.
    #[test]
    fn validation_matches_the_documented_limits(config in any_config()) {
        let ok = (100_000..=1_000_000_000).contains(&config.period_ns)
            && config.pulse_width_ns >= 1_000
            && config.pulse_width_ns < config.period_ns
            && u64::from(config.led_lead_ns) + u64::from(config.pulse_width_ns)
                < u64::from(config.period_ns);
        match config.validate() {
            Ok(()) => prop_assert!(ok, "{:?} accepted", config),
            Err(e) => {
                prop_assert!(!ok, "{:?} rejected: {}", config, e);
                let lightstage_drivers::sync::protocol::ConfigError::OutOfRange { field, .. } = e;
                prop_assert_eq!(config_field_name(config_field_code(field)), field);
            }
        }
    }
}
