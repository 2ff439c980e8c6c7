//! GigE Vision 2.x action commands: ACTION_CMD / ACTION_ACK on golden bytes
//! written from the spec's layout (key 0x42, flags 0x01 acknowledge and 0x80
//! scheduled, code 0x0100; device key, group key, group mask, then the
//! 64-bit action time when scheduled; ACTION_ACK 0x0101, no payload),
//! property round trips, and a decoder that never panics.

use lightstage_drivers::gige::gvcp::{
    self, AckPacket, AckPayload, ActionCommand, ActionError, Command, GvcpError, status,
};
use proptest::prelude::*;

fn encoded(cmd: &Command, id: u16, ack: bool) -> Vec<u8> {
    let mut out = Vec::new();
    gvcp::encode_command(cmd, id, ack, &mut out).unwrap();
    out
}

#[test]
fn scheduled_action_command_golden_bytes() {
    let cmd = Command::Action(ActionCommand {
        device_key: 0x1122_3344,
        group_key: 0x0000_0001,
        group_mask: 0xFFFF_FFFF,
        action_time_ns: Some(0x0102_0304_0506_0708),
    });
    let bytes = vec![
        0x42, 0x81, 0x01, 0x00, 0x00, 0x14, 0x00,
        0x07, // key, ack|scheduled, 0x0100, 20 bytes, id 7
        0x11, 0x22, 0x33, 0x44, // device key
        0x00, 0x00, 0x00, 0x01, // group key
        0xFF, 0xFF, 0xFF, 0xFF, // group mask
        0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, // action time
    ];
    assert_eq!(encoded(&cmd, 7, true), bytes);
    let back = gvcp::decode_command(&bytes).unwrap();
    assert!(back.ack_required());
    assert_eq!(back.flags, 0x81);
    assert_eq!(back.request_id, 7);
    assert_eq!(back.command, cmd);
}

#[test]
fn immediate_action_command_golden_bytes() {
    let cmd = Command::Action(ActionCommand {
        device_key: 0xDEAD_BEEF,
        group_key: 0x0000_0024,
        group_mask: 0x0000_0003,
        action_time_ns: None,
    });
    let bytes = vec![
        0x42, 0x00, 0x01, 0x00, 0x00, 0x0C, 0x12, 0x34, // no flags, 12 bytes, id 0x1234
        0xDE, 0xAD, 0xBE, 0xEF, 0x00, 0x00, 0x00, 0x24, 0x00, 0x00, 0x00, 0x03,
    ];
    assert_eq!(encoded(&cmd, 0x1234, false), bytes);
    let back = gvcp::decode_command(&bytes).unwrap();
    assert!(!back.ack_required());
    assert_eq!(back.command, cmd);
}

#[test]
fn action_ack_golden_bytes_and_statuses() {
    let cases = [
        (
            vec![0x00, 0x00, 0x01, 0x01, 0x00, 0x00, 0x00, 0x07],
            status::SUCCESS,
        ),
        (
            vec![0x80, 0x13, 0x01, 0x01, 0x00, 0x00, 0x00, 0x07],
            status::NO_REF_TIME,
        ),
        (
            vec![0x80, 0x15, 0x01, 0x01, 0x00, 0x00, 0x00, 0x07],
            status::OVERFLOW,
        ),
        (
            vec![0x80, 0x16, 0x01, 0x01, 0x00, 0x00, 0x00, 0x07],
            status::ACTION_LATE,
        ),
    ];
    for (bytes, code) in cases {
        let ack = AckPacket {
            status: code,
            ack_id: 7,
            payload: AckPayload::Action,
        };
        assert_eq!(gvcp::decode_ack(&bytes).unwrap(), ack);
        let mut out = Vec::new();
        gvcp::encode_ack(&ack, &mut out);
        assert_eq!(out, bytes);
    }
    assert_eq!(
        (status::NO_REF_TIME, status::OVERFLOW, status::ACTION_LATE),
        (0x8013, 0x8015, 0x8016)
    );
}

#[test]
fn action_statuses_are_typed_errors() {
    assert_eq!(ActionError::from_status(status::SUCCESS), None);
    assert_eq!(
        ActionError::from_status(0x8013),
        Some(ActionError::NoRefTime)
    );
    assert_eq!(
        ActionError::from_status(0x8015),
        Some(ActionError::Overflow)
    );
    assert_eq!(ActionError::from_status(0x8016), Some(ActionError::Late));
    assert_eq!(
        ActionError::from_status(status::NOT_IMPLEMENTED),
        Some(ActionError::Refused { status: 0x8001 })
    );
    for e in [
        ActionError::NoRefTime,
        ActionError::Overflow,
        ActionError::Late,
        ActionError::Refused { status: 0x8001 },
    ] {
        assert_eq!(ActionError::from_status(e.status()), Some(e));
    }
    assert!(ActionError::Late.to_string().contains("ACTION_LATE"));
}

#[test]
fn malformed_actions_are_typed_errors() {
    // The scheduled flag without the time (12 bytes) and the time without
    // the flag (20 bytes) are both malformed.
    let mut scheduled_short = vec![0x42, 0x80, 0x01, 0x00, 0x00, 0x0C, 0x00, 0x01];
    scheduled_short.extend_from_slice(&[0; 12]);
    assert_eq!(
        gvcp::decode_command(&scheduled_short),
        Err(GvcpError::BadPayload {
            what: "ACTION",
            len: 12
        })
    );
    let mut immediate_long = vec![0x42, 0x00, 0x01, 0x00, 0x00, 0x14, 0x00, 0x01];
    immediate_long.extend_from_slice(&[0; 20]);
    assert_eq!(
        gvcp::decode_command(&immediate_long),
        Err(GvcpError::BadPayload {
            what: "ACTION",
            len: 20
        })
    );
    // Declared longer than what follows.
    let truncated = [0x42, 0x80, 0x01, 0x00, 0x00, 0x14, 0x00, 0x01, 0, 0, 0, 0];
    assert_eq!(
        gvcp::decode_command(&truncated),
        Err(GvcpError::LengthMismatch {
            declared: 20,
            actual: 4
        })
    );
    // ACTION_ACK has no payload.
    let ack_with_payload = [0, 0, 0x01, 0x01, 0x00, 0x04, 0x00, 0x01, 0, 0, 0, 0];
    assert_eq!(
        gvcp::decode_ack(&ack_with_payload),
        Err(GvcpError::BadPayload {
            what: "ACTION ack",
            len: 4
        })
    );
}

fn action_strategy() -> impl Strategy<Value = ActionCommand> {
    (
        any::<u32>(),
        any::<u32>(),
        any::<u32>(),
        prop::option::of(any::<u64>()),
    )
        .prop_map(
            |(device_key, group_key, group_mask, action_time_ns)| ActionCommand {
                device_key,
                group_key,
                group_mask,
                action_time_ns,
            },
        )
}

proptest! {
    #[test]
    fn action_commands_round_trip(a in action_strategy(), id in 1u16.., ack in any::<bool>()) {
        let bytes = encoded(&Command::Action(a), id, ack);
        prop_assert_eq!(bytes.len(), 8 + if a.action_time_ns.is_some() { 20 } else { 12 });
        let back = gvcp::decode_command(&bytes).unwrap();
        prop_assert_eq!(back.request_id, id);
        prop_assert_eq!(back.ack_required(), ack);
        prop_assert_eq!(back.flags & gvcp::FLAG_SCHEDULED_ACTION != 0, a.action_time_ns.is_some());
        prop_assert_eq!(back.command, Command::Action(a));
    }

    #[test]
    fn action_acks_round_trip(code in any::<u16>(), id in any::<u16>()) {
        let ack = AckPacket { status: code, ack_id: id, payload: AckPayload::Action };
        let mut out = Vec::new();
        gvcp::encode_ack(&ack, &mut out);
        prop_assert_eq!(gvcp::decode_ack(&out).unwrap(), ack);
        prop_assert_eq!(ActionError::from_status(code).is_none(), code == status::SUCCESS);
    }

    /// Action-coded datagrams of any flags, declared length and body: a
    /// value or a typed error, never a panic.
    #[test]
    fn action_decoders_never_panic(flags in any::<u8>(), declared in any::<u16>(),
                                   body in prop::collection::vec(any::<u8>(), 0..64)) {
        let mut cmd = vec![0x42, flags, 0x01, 0x00];
        cmd.extend_from_slice(&declared.to_be_bytes());
        cmd.extend_from_slice(&[0, 1]);
        cmd.extend_from_slice(&body);
        let _ = gvcp::decode_command(&cmd);
        let mut ack = vec![flags, 0, 0x01, 0x01];
        ack.extend_from_slice(&declared.to_be_bytes());
        ack.extend_from_slice(&[0, 1]);
        ack.extend_from_slice(&body);
        let _ = gvcp::decode_ack(&ack);
    }
}

mod sender {
    use std::collections::VecDeque;

    use lightstage_drivers::gige::action::{PtpStatus, ieee1588_state_name, ticks_to_ns};
    use lightstage_drivers::gige::gvcp::{
        self, AckPacket, AckPayload, ActionCommand, ActionError, status,
    };
    use lightstage_drivers::gige::{ActionAcks, ActionSender, DatagramTransport, TransportError};

    /// Every datagram sent is kept; `replies` answers each with the acks
    /// the devices behind a broadcast address would send.
    struct Wire<F> {
        replies: F,
        sent: Vec<Vec<u8>>,
        inbox: VecDeque<Vec<u8>>,
    }

    impl<F: FnMut(&gvcp::CommandPacket) -> Vec<AckPacket>> DatagramTransport for Wire<F> {
        fn send(&mut self, data: &[u8]) -> Result<(), TransportError> {
            let cmd = gvcp::decode_command(data).expect("the sender sends valid GVCP");
            for ack in (self.replies)(&cmd) {
                let mut out = Vec::new();
                gvcp::encode_ack(&ack, &mut out);
                self.inbox.push_back(out);
            }
            self.sent.push(data.to_vec());
            Ok(())
        }
        fn recv(&mut self, buf: &mut [u8], _: u32) -> Result<Option<usize>, TransportError> {
            // An empty inbox is a timeout at once: the test never waits.
            Ok(self.inbox.pop_front().map(|d| {
                buf[..d.len()].copy_from_slice(&d);
                d.len()
            }))
        }
    }

    fn wire<F: FnMut(&gvcp::CommandPacket) -> Vec<AckPacket>>(replies: F) -> Wire<F> {
        Wire {
            replies,
            sent: Vec::new(),
            inbox: VecDeque::new(),
        }
    }

    fn ack(id: u16, code: u16) -> AckPacket {
        AckPacket {
            status: code,
            ack_id: id,
            payload: AckPayload::Action,
        }
    }

    const ACTION: ActionCommand = ActionCommand {
        device_key: 0x1122_3344,
        group_key: 1,
        group_mask: 0xFFFF_FFFF,
        action_time_ns: Some(0x0102_0304_0506_0708),
    };

    #[test]
    fn one_datagram_with_the_spec_bytes_and_acks_counted_by_status() {
        let mut sender = ActionSender::new(wire(|c: &gvcp::CommandPacket| {
            let id = c.request_id;
            vec![
                ack(id.wrapping_sub(1), status::SUCCESS), // a late ack of an earlier command
                ack(id, status::SUCCESS),
                ack(id, status::ACTION_LATE),
                ack(id, status::NO_REF_TIME),
            ]
        }));
        let acks = sender.send(&ACTION, Some(3), 100).unwrap();
        assert_eq!(
            acks,
            ActionAcks {
                acknowledged: 1,
                refused: vec![ActionError::Late, ActionError::NoRefTime],
            }
        );
    }

    #[test]
    fn the_datagram_is_sent_once_and_without_ack_when_none_are_wanted() {
        let mut sender = ActionSender::new(wire(|c: &gvcp::CommandPacket| {
            assert!(!c.ack_required());
            Vec::new()
        }));
        assert_eq!(
            sender.send(&ACTION, None, 100).unwrap(),
            ActionAcks::default()
        );
        let w = sender.into_inner();
        assert_eq!(w.sent.len(), 1);
        assert_eq!(
            w.sent[0],
            [
                0x42, 0x80, 0x01, 0x00, 0x00, 0x14, 0x00, 0x01, 0x11, 0x22, 0x33, 0x44, 0, 0, 0, 1,
                0xFF, 0xFF, 0xFF, 0xFF, 1, 2, 3, 4, 5, 6, 7, 8
            ]
        );
    }

    #[test]
    fn missing_acks_are_not_resent() {
        let mut sender = ActionSender::new(wire(|c: &gvcp::CommandPacket| {
            vec![ack(c.request_id, status::SUCCESS)]
        }));
        let acks = sender.send(&ACTION, Some(4), 50).unwrap();
        let w = sender.into_inner();
        assert_eq!(acks.acknowledged, 1);
        assert_eq!(w.sent.len(), 1, "an action is never resent");
    }

    #[test]
    fn leader_ticks_become_ns() {
        assert_eq!(
            ticks_to_ns(123_456_789_012, 1_000_000_000),
            Some(123_456_789_012)
        );
        assert_eq!(ticks_to_ns(125_000_000, 125_000_000), Some(1_000_000_000));
        // Past u64 in the intermediate product: 10^11 s of 1 GHz ticks.
        assert_eq!(ticks_to_ns(u64::MAX / 2, 2_000_000_000), Some(u64::MAX / 4));
        assert_eq!(ticks_to_ns(1, 0), None);
    }

    #[test]
    fn ptp_states_and_lock() {
        assert_eq!(ieee1588_state_name(9), "Slave");
        assert_eq!(ieee1588_state_name(0x16), "Master");
        assert_eq!(ieee1588_state_name(0), "Unknown");
        let slave = |offset| PtpStatus {
            state: "Slave".into(),
            offset_from_master_ns: offset,
        };
        assert!(slave(Some(-900)).is_locked(1000));
        assert!(!slave(Some(-1001)).is_locked(1000));
        assert!(!slave(None).is_locked(1000));
        let master = PtpStatus {
            state: "Master".into(),
            offset_from_master_ns: Some(0),
        };
        assert!(!master.is_locked(1000));
    }
}
