//! LED bus protocol: golden bytes worked out by hand, round trips, and a
//! decoder that never panics.

use lightstage_drivers::led::protocol::*;
use proptest::prelude::*;

fn frame(address: u8, seq: u8, message: Message) -> Frame {
    Frame {
        address,
        seq,
        message,
    }
}

#[test]
fn crc16_matches_the_ccitt_false_check_value() {
    assert_eq!(crc16(b"123456789"), 0x29B1);
    assert_eq!(crc16(&[]), 0xFFFF);
}

#[test]
fn status_request_golden_bytes() {
    // raw 05 01 05, CRC 0x44F8; no zero inside, so one COBS block of 6.
    let bytes = encode_frame(&frame(5, 1, Message::Status)).unwrap();
    assert_eq!(bytes, [0x00, 0x06, 0x05, 0x01, 0x05, 0x44, 0xF8, 0x00]);
}

#[test]
fn arm_broadcast_golden_bytes() {
    let bytes = encode_frame(&frame(BROADCAST, 0x10, Message::Arm)).unwrap();
    assert_eq!(bytes, [0x00, 0x06, 0xFF, 0x10, 0x04, 0x40, 0x08, 0x00]);
}

#[test]
fn load_golden_bytes_with_zeros_stuffed() {
    // raw: FF 02 03 | 00 00 00 00 02 | 01 07 00 FF FF | FF 40 00 | 79 7E
    let message = Message::Load {
        first_step: 0,
        steps: vec![
            StepLevels::Sparse(vec![Entry {
                address: 7,
                channel: 0,
                level: 0xFFFF,
            }]),
            StepLevels::All(0x4000),
        ],
    };
    let bytes = encode_frame(&frame(BROADCAST, 2, message.clone())).unwrap();
    let expected = [
        0x00, 0x04, 0xFF, 0x02, 0x03, 0x01, 0x01, 0x01, 0x04, 0x02, 0x01, 0x07, 0x05, 0xFF, 0xFF,
        0xFF, 0x40, 0x03, 0x79, 0x7E, 0x00,
    ];
    assert_eq!(bytes, expected);
    assert_eq!(
        decode_frame(&expected[1..expected.len() - 1]).unwrap(),
        frame(BROADCAST, 2, message)
    );
}

#[test]
fn nack_reply_golden_bytes() {
    let expected = [0x00, 0x08, 0x07, 0x09, 0x81, 0x03, 0x04, 0x9C, 0x12, 0x00];
    let f = decode_frame(&expected[1..9]).unwrap();
    assert_eq!(
        f,
        frame(
            7,
            9,
            Message::Nack {
                command: cmd::LOAD,
                code: NackCode::OverLimit
            }
        )
    );
    assert_eq!(encode_frame(&f).unwrap(), expected);
}

#[test]
fn telemetry_reply_golden_bytes() {
    let expected = [
        0x00, 0x04, 0x07, 0x09, 0x83, 0x01, 0x03, 0x01, 0x02, 0x01, 0x03, 0x01, 0x42, 0x03, 0x40,
        0x01, 0x03, 0x0B, 0xB8, 0x02, 0x01, 0x01, 0x03, 0x94, 0xFF, 0x00,
    ];
    let f = decode_frame(&expected[1..expected.len() - 1]).unwrap();
    let Message::Telemetry(t) = f.message else {
        panic!("not telemetry: {f:?}");
    };
    assert_eq!(
        t,
        Telemetry {
            steps_latched: 258,
            loaded_until: 322,
            ring_fill: 64,
            ring_capacity: 256,
            temperature_centi_c: 3000,
            error_flags: flags::UNDERRUN,
            underruns: 0,
        }
    );
}

#[test]
fn a_flipped_bit_is_a_crc_error() {
    let mut bytes = encode_frame(&frame(5, 1, Message::Status)).unwrap();
    bytes[3] ^= 0x01;
    assert!(matches!(
        decode_frame(&bytes[1..bytes.len() - 1]),
        Err(DecodeError::Crc { .. })
    ));
}

#[test]
fn stream_decoder_resyncs_after_garbage_and_a_partial_frame() {
    let good = encode_frame(&frame(3, 4, Message::Ack { command: cmd::ARM })).unwrap();
    let partial = &encode_frame(&frame(3, 5, Message::Status)).unwrap()[..4];
    let mut stream = vec![0x13, 0x37, 0xAA];
    stream.extend_from_slice(partial);
    stream.extend_from_slice(&good);
    let mut out = Vec::new();
    let mut decoder = FrameDecoder::new();
    // Byte by byte, as a slow port would deliver it.
    for b in &stream {
        decoder.push(std::slice::from_ref(b), |d| out.push(d));
    }
    // The partial frame's leading delimiter ends the garbage; the good
    // frame's leading delimiter ends the partial one.
    assert_eq!(out.len(), 3, "{out:?}");
    assert!(matches!(out[0], Decoded::Error { bytes: 3, .. }), "{out:?}");
    assert!(matches!(out[1], Decoded::Error { bytes: 3, .. }), "{out:?}");
    assert_eq!(
        out[2],
        Decoded::Frame(frame(3, 4, Message::Ack { command: cmd::ARM }))
    );
}

#[test]
fn over_long_blocks_are_one_error() {
    let mut decoder = FrameDecoder::new();
    let mut out = Vec::new();
    let mut junk = vec![0x55; MAX_ENCODED_FRAME_LEN + 100];
    junk.push(0);
    decoder.push(&junk, |d| out.push(d));
    assert_eq!(out.len(), 1);
    assert!(matches!(
        out[0],
        Decoded::Error {
            error: DecodeError::TooLong { .. },
            bytes
        } if bytes == MAX_ENCODED_FRAME_LEN + 100
    ));
}

#[test]
fn encoder_refuses_frames_that_do_not_fit() {
    let many = StepLevels::Sparse(vec![
        Entry {
            address: 1,
            channel: 0,
            level: 1
        };
        MAX_SPARSE_ENTRIES + 1
    ]);
    assert_eq!(
        encode_frame(&frame(1, 1, Message::SetLevels(many))),
        Err(EncodeError::TooManyEntries {
            entries: MAX_SPARSE_ENTRIES + 1
        })
    );
    let big = StepLevels::Sparse(vec![
        Entry {
            address: 1,
            channel: 0,
            level: 1
        };
        200
    ]);
    let load = Message::Load {
        first_step: 0,
        steps: vec![big; 2],
    };
    assert!(matches!(
        encode_frame(&frame(BROADCAST, 1, load)),
        Err(EncodeError::TooLong { .. })
    ));
}

#[test]
fn baud_rates_outside_the_list_are_refused_by_value() {
    assert_eq!(check_baud(3_000_000), Ok(3_000_000));
    let err = check_baud(3_000_001).unwrap_err();
    assert!(err.to_string().contains("3000001"), "{err}");
}

#[test]
fn level_codes_span_the_range() {
    assert_eq!(level_code(0.0), 0);
    assert_eq!(level_code(1.0), LEVEL_FULL);
    assert_eq!(level_code(0.25), 16384);
}

fn arb_step() -> impl Strategy<Value = StepLevels> {
    prop_oneof![
        any::<u16>().prop_map(StepLevels::All),
        prop::collection::vec(
            (1u8..=MAX_ADDRESS, any::<u8>(), any::<u16>()).prop_map(|(address, channel, level)| {
                Entry {
                    address,
                    channel,
                    level,
                }
            }),
            0..12
        )
        .prop_map(StepLevels::Sparse),
    ]
}

fn arb_message() -> impl Strategy<Value = Message> {
    prop_oneof![
        Just(Message::Identify),
        Just(Message::Arm),
        Just(Message::Status),
        Just(Message::Abort),
        arb_step().prop_map(Message::SetLevels),
        (any::<u32>(), prop::collection::vec(arb_step(), 0..16))
            .prop_map(|(first_step, steps)| Message::Load { first_step, steps }),
        (any::<u8>(), any::<u16>())
            .prop_map(|(channel, max_level)| Message::SetLimits { channel, max_level }),
        any::<u8>().prop_map(|command| Message::Ack { command }),
        (any::<u8>(), any::<u8>()).prop_map(|(command, code)| Message::Nack {
            command,
            code: NackCode::from_byte(code)
        }),
        (any::<u16>(), any::<u8>(), any::<u16>()).prop_map(
            |(firmware, channels, ring_capacity)| {
                Message::Identity(Identity {
                    firmware,
                    channels,
                    ring_capacity,
                })
            }
        ),
        (any::<[u32; 2]>(), any::<[u16; 5]>()).prop_map(|(a, b)| Message::Telemetry(Telemetry {
            steps_latched: a[0],
            loaded_until: a[1],
            ring_fill: b[0],
            ring_capacity: b[1],
            temperature_centi_c: b[2] as i16,
            error_flags: b[3],
            underruns: b[4],
        })),
    ]
}

proptest! {
    #[test]
    fn frames_round_trip(address in any::<u8>(), seq in any::<u8>(), message in arb_message()) {
        let f = Frame { address, seq, message };
        let bytes = encode_frame(&f).unwrap();
        prop_assert_eq!(bytes[0], 0);
        prop_assert_eq!(*bytes.last().unwrap(), 0);
        prop_assert!(!bytes[1..bytes.len() - 1].contains(&0));
        let raw_len = encode_raw(&f).unwrap().len();
        prop_assert!(bytes.len() <= wire_len(raw_len));
        if raw_len < 254 {
            prop_assert_eq!(bytes.len(), wire_len(raw_len));
        }
        let mut out = Vec::new();
        FrameDecoder::new().push(&bytes, |d| out.push(d));
        prop_assert_eq!(out, vec![Decoded::Frame(f)]);
    }

    #[test]
    fn cobs_round_trips(data in prop::collection::vec(any::<u8>(), 0..800)) {
        let mut enc = Vec::new();
        cobs_encode(&data, &mut enc);
        prop_assert!(!enc.contains(&0));
        prop_assert_eq!(cobs_decode(&enc).unwrap(), data);
    }

    #[test]
    fn decoder_never_panics_and_recovers(junk in prop::collection::vec(any::<u8>(), 0..600)) {
        let mut decoder = FrameDecoder::new();
        decoder.push(&junk, |_| {});
        let _ = decode_frame(&junk);
        let _ = decode_raw(&junk);
        // Whatever came before, the next whole frame decodes.
        let f = Frame { address: 9, seq: 1, message: Message::Status };
        let mut out = Vec::new();
        decoder.push(&encode_frame(&f).unwrap(), |d| out.push(d));
        prop_assert_eq!(out.last(), Some(&Decoded::Frame(f)));
    }
}
