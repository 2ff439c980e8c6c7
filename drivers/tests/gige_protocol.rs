//! GVCP and GVSP encode/decode on golden bytes written from the GigE
//! Vision layouts (as Aravis's arvgvcpprivate.h / arvgvspprivate.h lay
//! them out), property round-trips, and decoders that never panic.

use lightstage_drivers::gige::gvcp::{
    self, AckPacket, AckPayload, Command, CommandPacket, DiscoveryInfo, GvcpError, PacketResend,
};
use lightstage_drivers::gige::gvsp::{
    self, GvspError, GvspHeader, GvspPacket, ImageLeader, Trailer,
};
use proptest::prelude::*;

fn encoded(cmd: &Command, id: u16, ack: bool) -> Vec<u8> {
    let mut out = Vec::new();
    gvcp::encode_command(cmd, id, ack, &mut out).unwrap();
    out
}

#[test]
fn gvcp_command_golden_bytes() {
    let cases: Vec<(Command, u16, bool, Vec<u8>)> = vec![
        (
            Command::Discovery,
            5,
            true,
            // Ack required | allow broadcast ack (0x11), as Aravis sends it.
            vec![0x42, 0x11, 0x00, 0x02, 0x00, 0x00, 0x00, 0x05],
        ),
        (
            Command::ReadReg {
                addresses: vec![0x0A00],
            },
            1,
            true,
            vec![
                0x42, 0x01, 0x00, 0x80, 0x00, 0x04, 0x00, 0x01, 0x00, 0x00, 0x0A, 0x00,
            ],
        ),
        (
            Command::WriteReg {
                writes: vec![(0x0A00, 2)],
            },
            2,
            true,
            vec![
                0x42, 0x01, 0x00, 0x82, 0x00, 0x08, 0x00, 0x02, 0x00, 0x00, 0x0A, 0x00, 0x00, 0x00,
                0x00, 0x02,
            ],
        ),
        (
            Command::ReadMem {
                address: 0x0200,
                count: 512,
            },
            3,
            true,
            vec![
                0x42, 0x01, 0x00, 0x84, 0x00, 0x08, 0x00, 0x03, 0x00, 0x00, 0x02, 0x00, 0x00, 0x00,
                0x02, 0x00,
            ],
        ),
        (
            Command::WriteMem {
                address: 0x0100,
                data: vec![1, 2, 3, 4],
            },
            4,
            true,
            vec![
                0x42, 0x01, 0x00, 0x86, 0x00, 0x08, 0x00, 0x04, 0x00, 0x00, 0x01, 0x00, 1, 2, 3, 4,
            ],
        ),
        (
            Command::PacketResend(PacketResend {
                stream_channel: 0,
                block_id: 0x1234,
                first_packet: 5,
                last_packet: 7,
                extended_ids: false,
            }),
            6,
            false,
            vec![
                0x42, 0x00, 0x00, 0x40, 0x00, 0x0C, 0x00, 0x06, 0x00, 0x00, 0x12, 0x34, 0x00, 0x00,
                0x00, 0x05, 0x00, 0x00, 0x00, 0x07,
            ],
        ),
        (
            Command::PacketResend(PacketResend {
                stream_channel: 0,
                block_id: 0x0001_0203,
                first_packet: 5,
                last_packet: 7,
                extended_ids: true,
            }),
            7,
            false,
            vec![
                0x42, 0x10, 0x00, 0x40, 0x00, 0x14, 0x00, 0x07, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
                0x00, 0x05, 0x00, 0x00, 0x00, 0x07, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x02, 0x03,
            ],
        ),
    ];
    for (cmd, id, ack, bytes) in cases {
        assert_eq!(encoded(&cmd, id, ack), bytes, "{cmd:?}");
        let back = gvcp::decode_command(&bytes).unwrap();
        assert_eq!(back.command, cmd);
        assert_eq!(back.request_id, id);
        assert_eq!(back.ack_required(), ack);
    }
}

#[test]
fn gvcp_ack_golden_bytes() {
    let cases = vec![
        (
            vec![
                0x00, 0x00, 0x00, 0x81, 0x00, 0x04, 0x00, 0x01, 0x12, 0x34, 0x56, 0x78,
            ],
            AckPacket {
                status: 0,
                ack_id: 1,
                payload: AckPayload::ReadReg {
                    values: vec![0x1234_5678],
                },
            },
        ),
        (
            vec![
                0x00, 0x00, 0x00, 0x83, 0x00, 0x04, 0x00, 0x02, 0x00, 0x00, 0x00, 0x01,
            ],
            AckPacket {
                status: 0,
                ack_id: 2,
                payload: AckPayload::WriteReg { index: 1 },
            },
        ),
        (
            vec![
                0x00, 0x00, 0x00, 0x85, 0x00, 0x08, 0x00, 0x03, 0x00, 0x00, 0x02, 0x00, b'L', b'o',
                b'c', b'a',
            ],
            AckPacket {
                status: 0,
                ack_id: 3,
                payload: AckPayload::ReadMem {
                    address: 0x200,
                    data: b"Loca".to_vec(),
                },
            },
        ),
        (
            vec![
                0x00, 0x00, 0x00, 0x89, 0x00, 0x04, 0x00, 0x09, 0x00, 0x00, 0x01, 0xF4,
            ],
            AckPacket {
                status: 0,
                ack_id: 9,
                payload: AckPayload::Pending { timeout_ms: 500 },
            },
        ),
        (
            vec![
                0x80, 0x06, 0x00, 0x83, 0x00, 0x04, 0x00, 0x02, 0x00, 0x00, 0x00, 0x00,
            ],
            AckPacket {
                status: gvcp::status::ACCESS_DENIED,
                ack_id: 2,
                payload: AckPayload::WriteReg { index: 0 },
            },
        ),
    ];
    for (bytes, ack) in cases {
        assert_eq!(gvcp::decode_ack(&bytes).unwrap(), ack);
        let mut out = Vec::new();
        gvcp::encode_ack(&ack, &mut out);
        assert_eq!(out, bytes);
    }
}

#[test]
fn gvcp_errors_are_typed() {
    assert_eq!(
        gvcp::decode_ack(&[0, 0, 0]),
        Err(GvcpError::Truncated { len: 3, needed: 8 })
    );
    assert_eq!(
        gvcp::decode_ack(&[0, 0, 0x00, 0x81, 0x00, 0x08, 0, 1, 0, 0, 0, 0]),
        Err(GvcpError::LengthMismatch {
            declared: 8,
            actual: 4
        })
    );
    assert_eq!(
        gvcp::decode_ack(&[0, 0, 0x12, 0x34, 0, 0, 0, 1]),
        Err(GvcpError::UnknownCode { code: 0x1234 })
    );
    assert_eq!(
        gvcp::decode_command(&[0x43, 1, 0, 2, 0, 0, 0, 1]),
        Err(GvcpError::BadKey { key: 0x43 })
    );
    let too_many = Command::ReadReg {
        addresses: vec![0; 200],
    };
    assert!(matches!(
        gvcp::encode_command(&too_many, 1, true, &mut Vec::new()),
        Err(GvcpError::TooLong { len: 800, .. })
    ));
}

#[test]
fn discovery_block_fields() {
    let mut d = vec![0u8; gvcp::DISCOVERY_DATA_LEN];
    d[0..4].copy_from_slice(&[0, 2, 0, 0]);
    d[0x0A..0x10].copy_from_slice(&[0x02, 0, 0, 0, 0, 0x05]);
    d[0x24..0x28].copy_from_slice(&[127, 0, 1, 5]);
    d[0x48..0x4F].copy_from_slice(b"Acme ls");
    d[0xD8..0xDB].copy_from_slice(b"S05");
    let info = DiscoveryInfo::parse(&d).unwrap();
    assert_eq!(info.spec_version_major, 2);
    assert_eq!(info.current_ip, [127, 0, 1, 5]);
    assert_eq!(info.mac, [2, 0, 0, 0, 0, 5]);
    assert_eq!(info.manufacturer, "Acme ls");
    assert_eq!(info.serial, "S05");
    assert!(DiscoveryInfo::parse(&d[..100]).is_err());
}

fn leader() -> ImageLeader {
    ImageLeader {
        timestamp: 0x0000_0001_0000_0002,
        pixel_format: 0x0108_0001,
        width: 4,
        height: 2,
        x_offset: 0,
        y_offset: 0,
        x_padding: 0,
        y_padding: 0,
    }
}

#[test]
fn gvsp_golden_bytes() {
    let h = GvspHeader {
        status: 0,
        block_id: 1,
        packet_id: 0,
        extended_ids: false,
    };
    let mut out = Vec::new();
    gvsp::encode_leader(&h, &leader(), &mut out);
    let golden_leader = [
        0x00, 0x00, 0x00, 0x01, 0x01, 0x00, 0x00, 0x00, // status, block 1, leader, packet 0
        0x00, 0x00, 0x00, 0x01, // reserved, payload type image
        0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x02, // timestamp
        0x01, 0x08, 0x00, 0x01, // Mono8
        0x00, 0x00, 0x00, 0x04, 0x00, 0x00, 0x00, 0x02, // 4 x 2
        0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // offsets
        0x00, 0x00, 0x00, 0x00, // padding
    ];
    assert_eq!(out, golden_leader);
    assert_eq!(
        gvsp::decode(&golden_leader).unwrap(),
        GvspPacket::Leader(h, leader())
    );

    let payload = [0x00, 0x00, 0x00, 0x01, 0x03, 0x00, 0x00, 0x05, 9, 8, 7];
    let ph = GvspHeader { packet_id: 5, ..h };
    gvsp::encode_payload(&ph, &[9, 8, 7], &mut out);
    assert_eq!(out, payload);
    assert_eq!(
        gvsp::decode(&payload).unwrap(),
        GvspPacket::Payload(ph, &[9, 8, 7])
    );

    let trailer = [
        0x00, 0x00, 0x00, 0x01, 0x02, 0x00, 0x00, 0x0A, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00,
        0xF0,
    ];
    let th = GvspHeader { packet_id: 10, ..h };
    let t = Trailer {
        payload_type: 1,
        size_y: 240,
    };
    gvsp::encode_trailer(&th, &t, &mut out);
    assert_eq!(out, trailer);
    assert_eq!(gvsp::decode(&trailer).unwrap(), GvspPacket::Trailer(th, t));

    let eh = GvspHeader {
        status: 0,
        block_id: 0x0102_0304_0506_0708,
        packet_id: 0x0A0B_0C0D,
        extended_ids: true,
    };
    gvsp::encode_payload(&eh, &[0xEE], &mut out);
    assert_eq!(
        out,
        [
            0x00, 0x00, 0x00, 0x00, 0x83, 0x00, 0x00, 0x00, 1, 2, 3, 4, 5, 6, 7, 8, 0x0A, 0x0B,
            0x0C, 0x0D, 0xEE
        ]
    );
    assert_eq!(
        gvsp::decode(&out).unwrap(),
        GvspPacket::Payload(eh, &[0xEE])
    );
}

#[test]
fn gvsp_errors_are_typed() {
    assert_eq!(
        gvsp::decode(&[0, 0, 0, 1, 3]),
        Err(GvspError::Truncated { len: 5, needed: 8 })
    );
    assert_eq!(
        gvsp::decode(&[0, 0, 0, 1, 0x07, 0, 0, 0]),
        Err(GvspError::UnknownFormat { format: 7 })
    );
    assert_eq!(
        gvsp::decode(&[0, 0, 0, 1, 0x01, 0, 0, 0, 0, 0, 0x40, 0x01]),
        Err(GvspError::UnsupportedPayloadType {
            payload_type: 0x4001
        })
    );
    assert!(matches!(
        gvsp::decode(&[0, 0, 0, 1, 0x01, 0, 0, 0, 0, 0, 0, 1, 0, 0]),
        Err(GvspError::Truncated { .. })
    ));
    assert!(matches!(
        gvsp::decode(&[0, 0, 0, 1, 0x83, 0, 0, 0]),
        Err(GvspError::Truncated { needed: 20, .. })
    ));
}

fn command_strategy() -> impl Strategy<Value = Command> {
    prop_oneof![
        Just(Command::Discovery),
        prop::collection::vec(any::<u32>(), 1..50)
            .prop_map(|addresses| Command::ReadReg { addresses }),
        prop::collection::vec((any::<u32>(), any::<u32>()), 1..30)
            .prop_map(|writes| Command::WriteReg { writes }),
        (any::<u32>(), any::<u16>())
            .prop_map(|(address, count)| Command::ReadMem { address, count }),
        (any::<u32>(), prop::collection::vec(any::<u8>(), 0..512))
            .prop_map(|(address, data)| Command::WriteMem { address, data }),
        (any::<u16>(), 0u32..0x0100_0000, 0u32..0x0100_0000).prop_map(|(b, f, l)| {
            Command::PacketResend(PacketResend {
                stream_channel: 0,
                block_id: u64::from(b),
                first_packet: f,
                last_packet: l,
                extended_ids: false,
            })
        }),
        (any::<u64>(), any::<u32>(), any::<u32>()).prop_map(|(b, f, l)| {
            Command::PacketResend(PacketResend {
                stream_channel: 0,
                block_id: b,
                first_packet: f,
                last_packet: l,
                extended_ids: true,
            })
        }),
        (
            any::<u32>(),
            any::<u32>(),
            any::<u32>(),
            prop::option::of(any::<u64>())
        )
            .prop_map(|(device_key, group_key, group_mask, action_time_ns)| {
                Command::Action(gvcp::ActionCommand {
                    device_key,
                    group_key,
                    group_mask,
                    action_time_ns,
                })
            }),
    ]
}

proptest! {
    #[test]
    fn gvcp_commands_round_trip(cmd in command_strategy(), id in 1u16.., ack in any::<bool>()) {
        let ack = ack && !matches!(cmd, Command::PacketResend(_));
        let bytes = encoded(&cmd, id, ack);
        let back = gvcp::decode_command(&bytes).unwrap();
        prop_assert_eq!(back.ack_required(), ack);
        let flags = back.flags;
        prop_assert_eq!(back, CommandPacket { flags, request_id: id, command: cmd });
    }

    #[test]
    fn gvcp_read_mem_acks_round_trip(status in any::<u16>(), id in any::<u16>(), address in any::<u32>(),
                                     data in prop::collection::vec(any::<u8>(), 0..536)) {
        let ack = AckPacket { status, ack_id: id, payload: AckPayload::ReadMem { address, data } };
        let mut out = Vec::new();
        gvcp::encode_ack(&ack, &mut out);
        prop_assert_eq!(gvcp::decode_ack(&out).unwrap(), ack);
    }

    #[test]
    fn gvsp_packets_round_trip(block in any::<u64>(), packet in any::<u32>(), ext in any::<bool>(),
                               data in prop::collection::vec(any::<u8>(), 0..1500),
                               w in any::<u32>(), ts in any::<u64>()) {
        let h = GvspHeader {
            status: 0,
            block_id: if ext { block } else { block & 0xFFFF },
            packet_id: if ext { packet } else { packet & 0x00FF_FFFF },
            extended_ids: ext,
        };
        let mut out = Vec::new();
        gvsp::encode_payload(&h, &data, &mut out);
        prop_assert_eq!(gvsp::decode(&out).unwrap(), GvspPacket::Payload(h, &data));
        let l = ImageLeader { timestamp: ts, width: w, ..leader() };
        gvsp::encode_leader(&h, &l, &mut out);
        prop_assert_eq!(gvsp::decode(&out).unwrap(), GvspPacket::Leader(h, l));
    }

    #[test]
    fn decoders_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..700)) {
        let _ = gvcp::decode_ack(&bytes);
        let _ = gvcp::decode_command(&bytes);
        let _ = gvsp::decode(&bytes);
    }
}

#[test]
fn forceip_has_the_specs_bytes_and_round_trips() {
    use lightstage_drivers::gige::gvcp::{self, Command, ForceIp};
    let f = ForceIp {
        mac: [0x00, 0x02, 0x6c, 0x73, 0x00, 0x05],
        ip: [192, 0, 2, 21],
        subnet_mask: [255, 255, 255, 0],
        gateway: [192, 0, 2, 1],
    };
    let mut out = Vec::new();
    gvcp::encode_command(&Command::ForceIp(f), 0x0102, true, &mut out).unwrap();
    // Key 0x42, flags: ack required | allow broadcast ack, FORCEIP_CMD,
    // 56 payload bytes, request id.
    let mut want = vec![0x42, 0x11, 0x00, 0x04, 0x00, 56, 0x01, 0x02];
    let mut body = [0u8; 56];
    body[2..8].copy_from_slice(&f.mac);
    body[20..24].copy_from_slice(&f.ip);
    body[36..40].copy_from_slice(&f.subnet_mask);
    body[52..56].copy_from_slice(&f.gateway);
    want.extend(body);
    assert_eq!(out, want);
    let decoded = gvcp::decode_command(&out).unwrap();
    assert_eq!(decoded.command, Command::ForceIp(f));
    // Its acknowledge has no payload.
    let ack = gvcp::AckPacket {
        status: 0,
        ack_id: 0x0102,
        payload: gvcp::AckPayload::ForceIp,
    };
    gvcp::encode_ack(&ack, &mut out);
    assert_eq!(out, [0, 0, 0x00, 0x05, 0, 0, 0x01, 0x02]);
    assert_eq!(gvcp::decode_ack(&out), Ok(ack));
    // A short FORCEIP is a typed error.
    assert!(gvcp::decode_command(&want[..40]).is_err());
}
