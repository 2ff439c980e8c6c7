//! U3V parsers on hand-written fixtures from real devices and independent
//! implementations (see `tests/data/u3v/README.md`), plus property tests.

use lightstage_drivers::camera::PixelFormat;
use lightstage_drivers::u3v::gencp::{self, Ack, AckKind, CommandKind, GenCpError, Status};
use lightstage_drivers::u3v::registers::{Abrm, Sbrm, Sirm, TransferPlan, align_up};
use lightstage_drivers::u3v::stream::{
    self, Leader, PacketKind, PayloadStatus, StreamDecodeError, Trailer,
};
use proptest::prelude::*;

/// Parses the fixture format: `#` comments, hex byte pairs, `@0xNNNN` seeks.
fn hex(text: &str) -> Vec<u8> {
    let mut out = Vec::new();
    let mut at = 0usize;
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("");
        for word in line.split_whitespace() {
            if let Some(off) = word.strip_prefix("@0x") {
                at = usize::from_str_radix(off, 16).expect("offset");
                continue;
            }
            let b = u8::from_str_radix(word, 16).expect("hex byte");
            if out.len() <= at {
                out.resize(at + 1, 0);
            }
            out[at] = b;
            at += 1;
        }
    }
    out
}

macro_rules! fixture {
    ($name:literal) => {
        hex(include_str!(concat!("data/u3v/", $name)))
    };
}

#[test]
fn real_leader_from_cameleon_issue_196() {
    let b = fixture!("leader_cameleon_issue196.hex");
    assert_eq!(b.len(), 52);
    assert_eq!(stream::classify(&b), PacketKind::Leader);
    let l = stream::decode_leader(&b).unwrap();
    assert_eq!(l.size, 52);
    assert_eq!(l.block_id, 1);
    assert_eq!(l.payload_type, stream::PAYLOAD_TYPE_IMAGE);
    assert_eq!(l.timestamp, 0x0000_0313_e772_6688);
    assert_eq!(PixelFormat(l.pixel_format), PixelFormat::MONO8);
    assert_eq!((l.width, l.height), (640, 480));
    assert_eq!((l.x_offset, l.y_offset, l.x_padding), (0, 0, 0));
}

#[test]
fn real_trailer_from_cameleon_issue_196() {
    let b = fixture!("trailer_cameleon_issue196.hex");
    assert_eq!(b.len(), 32);
    assert_eq!(stream::classify(&b), PacketKind::Trailer);
    let t = stream::decode_trailer(&b).unwrap();
    assert_eq!(t.size, 32);
    assert_eq!(t.block_id, 2193);
    assert_eq!(t.status, PayloadStatus::SUCCESS);
    assert_eq!(t.valid_payload_size, 640 * 480);
    assert_eq!(t.size_y, Some(480));
    assert_eq!(t.chunk_layout_id, None);
    // The issue's 52-byte buffer (trailer then zeros) still decodes: the
    // declared size bounds the trailer. As a 52-byte *transfer* it would not
    // be one, which is what `classify` judges.
    let mut padded = b.clone();
    padded.resize(52, 0);
    assert_eq!(stream::decode_trailer(&padded).unwrap(), t);
    assert_eq!(stream::classify(&padded), PacketKind::Data);
}

#[test]
fn a_trailer_is_not_a_leader_and_vice_versa() {
    // Issue 196: the host found a trailer where it expected a leader.
    let trailer = fixture!("trailer_cameleon_issue196.hex");
    assert!(matches!(
        stream::decode_leader(&trailer),
        Err(StreamDecodeError::BadMagic {
            found: 0x5456_3355,
            ..
        })
    ));
    let leader = fixture!("leader_cameleon_issue196.hex");
    assert!(matches!(
        stream::decode_trailer(&leader),
        Err(StreamDecodeError::BadMagic {
            found: 0x4C56_3355,
            ..
        })
    ));
}

#[test]
fn truncated_stream_packets_are_typed_errors() {
    let leader = fixture!("leader_cameleon_issue196.hex");
    for n in 0..leader.len() {
        assert!(stream::decode_leader(&leader[..n]).is_err(), "len {n}");
        assert_ne!(stream::classify(&leader[..n]), PacketKind::Leader);
    }
    let trailer = fixture!("trailer_cameleon_issue196.hex");
    for n in 0..stream::GENERIC_TRAILER_LEN {
        assert!(matches!(
            stream::decode_trailer(&trailer[..n]),
            Err(StreamDecodeError::Truncated { .. })
        ));
    }
    // Declared size beyond the bytes present.
    assert!(matches!(
        stream::decode_trailer(&trailer[..30]),
        Err(StreamDecodeError::SizeMismatch {
            declared: 32,
            got: 30,
            ..
        })
    ));
}

#[test]
fn unsupported_leader_payload_type_is_a_typed_error() {
    let mut b = fixture!("leader_cameleon_issue196.hex");
    b[18..20].copy_from_slice(&0x1001u16.to_le_bytes()); // GenDC container
    assert_eq!(
        stream::decode_leader(&b),
        Err(StreamDecodeError::UnsupportedPayloadType {
            payload_type: 0x1001
        })
    );
}

#[test]
fn readmem_command_matches_the_one_sent_to_a_flir_camera() {
    let want = fixture!("readmem_cmd_cameleon_issue94.hex");
    let mut got = Vec::new();
    gencp::encode_read_mem(&mut got, 77, 1_610_678_271, 1012);
    assert_eq!(got, want);
    assert_eq!(got.len(), gencp::READMEM_CMD_LEN);
    let cmd = gencp::decode_command(&want).unwrap();
    assert_eq!(cmd.flags, gencp::FLAG_REQUEST_ACK);
    assert_eq!(cmd.request_id, 77);
    assert_eq!(
        cmd.kind,
        CommandKind::ReadMem {
            address: 0x6000_ffff,
            length: 1012
        }
    );
}

#[test]
fn ack_fixtures_decode() {
    let (sbrm, write, pending, invalid) = (
        fixture!("readmem_ack_sbrm_address.hex"),
        fixture!("writemem_ack.hex"),
        fixture!("pending_ack.hex"),
        fixture!("readmem_ack_invalid_address.hex"),
    );
    let ack = gencp::decode_ack(&sbrm).unwrap();
    assert_eq!(ack.status, Status::SUCCESS);
    assert_eq!(ack.request_id, 42);
    assert_eq!(
        ack.kind,
        AckKind::ReadMem {
            data: &0x2000u64.to_le_bytes()
        }
    );

    let ack = gencp::decode_ack(&write).unwrap();
    assert_eq!(ack.request_id, 43);
    assert_eq!(ack.kind, AckKind::WriteMem { length_written: 4 });

    let ack = gencp::decode_ack(&pending).unwrap();
    assert_eq!(ack.request_id, 44);
    assert_eq!(ack.kind, AckKind::Pending { timeout_ms: 700 });

    let ack = gencp::decode_ack(&invalid).unwrap();
    assert_eq!(ack.status, Status::INVALID_ADDRESS);
    assert_eq!(ack.status.to_string(), "0x8003 (invalid address)");
    assert_eq!(ack.request_id, 77);
    assert_eq!(ack.kind, AckKind::ReadMem { data: &[] });
}

#[test]
fn bad_gencp_packets_are_typed_errors() {
    let good = fixture!("pending_ack.hex");
    let mut bad = good.clone();
    bad[3] = b'X';
    assert!(matches!(
        gencp::decode_ack(&bad),
        Err(GenCpError::BadMagic { found: 0x5856_3355 })
    ));
    for n in 0..gencp::PREFIX_LEN {
        assert_eq!(
            gencp::decode_ack(&good[..n]),
            Err(GenCpError::Truncated { needed: 12, got: n })
        );
    }
    // SCD shorter than declared.
    assert_eq!(
        gencp::decode_ack(&good[..14]),
        Err(GenCpError::ScdLength {
            declared: 4,
            available: 2
        })
    );
    let mut unknown = good;
    unknown[6..8].copy_from_slice(&0x0c00u16.to_le_bytes()); // EVENT_CMD
    assert_eq!(
        gencp::decode_ack(&unknown),
        Err(GenCpError::UnknownCommand { id: 0x0c00 })
    );
}

#[test]
fn request_ids_skip_zero() {
    assert_eq!(gencp::next_request_id(1), 2);
    assert_eq!(gencp::next_request_id(0xffff), 1);
}

#[test]
fn abrm_fixture_at_aravis_offsets() {
    let b = fixture!("abrm_sparse.hex");
    let a = Abrm::parse(&b);
    assert_eq!(a.gencp_version, 0x0001_0000);
    assert_eq!(a.manufacturer_name, "FLIR");
    assert_eq!(a.model_name, "Blackfly S");
    assert_eq!(a.serial_number, "0123");
    assert_eq!(a.family_name, "");
    assert_eq!(a.max_device_response_time_ms, 200);
    assert_eq!(a.manifest_table_address, 0x8_0000);
    assert_eq!(a.sbrm_address, 0x2_0000);
    assert_eq!(a.timestamp_increment, 1);
    // A short read gives zeros, not a panic.
    assert_eq!(Abrm::parse(&b[..10]).sbrm_address, 0);
}

#[test]
fn sbrm_and_sirm_fixture_at_aravis_offsets() {
    let b = fixture!("sbrm_sirm_sparse.hex");
    let s = Sbrm::parse(&b);
    assert_eq!(
        (s.max_cmd_transfer_len, s.max_ack_transfer_len),
        (1024, 1024)
    );
    assert_eq!(s.num_stream_channels, 1);
    assert_eq!((s.sirm_address, s.sirm_length), (0x3_0000, 0x30));
    let si = Sirm::parse(&b[0x100..]);
    assert_eq!(si.alignment(), 8);
    assert_eq!(si.si_control, 1);
    assert_eq!(si.required_payload_size, 307_200);
    assert_eq!(
        (si.required_leader_size, si.required_trailer_size),
        (52, 32)
    );
    assert_eq!(si.max_leader_size, 56);
    assert_eq!(si.payload_transfer_size, 1 << 20);
    assert_eq!(si.payload_transfer_count, 0);
    assert_eq!(si.payload_final_transfer1_size, 307_200);
    assert_eq!(si.max_trailer_size, 32);
}

#[test]
fn transfer_plan_splits_the_payload() {
    let p = TransferPlan::new(307_200, 1 << 20, 8);
    assert_eq!(
        (p.transfer_size, p.transfer_count, p.final1_size),
        (1 << 20, 0, 307_200)
    );
    let p = TransferPlan::new(100, 48, 8);
    assert_eq!(
        (p.transfer_size, p.transfer_count, p.final1_size),
        (48, 2, 8)
    );
    assert_eq!(
        (0..4).map(|i| p.transfer_len(i)).collect::<Vec<_>>(),
        vec![Some(48), Some(48), Some(8), None]
    );
    assert_eq!(align_up(13, 8), 16);
    assert_eq!(align_up(16, 8), 16);
}

#[test]
fn chunks_walk_from_the_end_and_stop_on_garbage() {
    let mut p = vec![9u8; 5];
    p.extend_from_slice(&1u32.to_le_bytes());
    p.extend_from_slice(&5u32.to_le_bytes());
    p.extend_from_slice(&[7, 7]);
    p.extend_from_slice(&2u32.to_le_bytes());
    p.extend_from_slice(&2u32.to_le_bytes());
    let c: Vec<_> = stream::chunks(&p).collect();
    assert_eq!(c.len(), 2);
    assert_eq!((c[0].id, c[0].data), (2, &[7u8, 7][..]));
    assert_eq!((c[1].id, c[1].data), (1, &[9u8; 5][..]));
    // A length past the start ends the walk.
    let mut bad = vec![0u8; 4];
    bad.extend_from_slice(&1u32.to_le_bytes());
    bad.extend_from_slice(&100u32.to_le_bytes());
    assert_eq!(stream::chunks(&bad).count(), 0);
}

fn leader_strategy() -> impl Strategy<Value = Leader> {
    (
        any::<u64>(),
        prop_oneof![Just(0x0001u16), Just(0x4001u16)],
        any::<u64>(),
        any::<u32>(),
        any::<(u32, u32, u32, u32, u16)>(),
    )
        .prop_map(
            |(block_id, payload_type, timestamp, pixel_format, (w, h, x, y, pad))| Leader {
                size: 52,
                block_id,
                payload_type,
                timestamp,
                pixel_format,
                width: w,
                height: h,
                x_offset: x,
                y_offset: y,
                x_padding: pad,
            },
        )
}

proptest! {
    #[test]
    fn leader_round_trips(l in leader_strategy()) {
        let b = stream::encode_leader(&l);
        prop_assert_eq!(stream::classify(&b), PacketKind::Leader);
        prop_assert_eq!(stream::decode_leader(&b), Ok(l));
    }

    #[test]
    fn trailer_round_trips(block_id: u64, status: u16, valid: u64, size_y: u32, chunk: Option<u32>) {
        let t = Trailer {
            size: if chunk.is_some() { 36 } else { 32 },
            block_id,
            status: PayloadStatus(status),
            valid_payload_size: valid,
            size_y: Some(size_y),
            chunk_layout_id: chunk,
        };
        let mut b = Vec::new();
        stream::encode_trailer(&t, &mut b);
        prop_assert_eq!(b.len(), usize::from(t.size));
        prop_assert_eq!(stream::classify(&b), PacketKind::Trailer);
        prop_assert_eq!(stream::decode_trailer(&b), Ok(t));
    }

    #[test]
    fn acks_round_trip(id: u16, status: u16, data in proptest::collection::vec(any::<u8>(), 0..600), kind in 0u8..3, n: u16) {
        let kind = match kind {
            0 => AckKind::ReadMem { data: &data },
            1 => AckKind::WriteMem { length_written: n },
            _ => AckKind::Pending { timeout_ms: n },
        };
        let ack = Ack { status: Status(status), request_id: id, kind };
        let mut b = Vec::new();
        gencp::encode_ack(&mut b, &ack).unwrap();
        prop_assert_eq!(gencp::decode_ack(&b), Ok(ack));
    }

    #[test]
    fn commands_round_trip(id: u16, address: u64, len: u16, data in proptest::collection::vec(any::<u8>(), 0..600)) {
        let mut b = Vec::new();
        gencp::encode_read_mem(&mut b, id, address, len);
        let c = gencp::decode_command(&b).unwrap();
        prop_assert_eq!((c.request_id, c.kind), (id, CommandKind::ReadMem { address, length: len }));
        b.clear();
        gencp::encode_write_mem(&mut b, id, address, &data).unwrap();
        let c = gencp::decode_command(&b).unwrap();
        prop_assert_eq!((c.request_id, c.kind), (id, CommandKind::WriteMem { address, data: &data }));
    }

    #[test]
    fn decoders_never_panic(b in proptest::collection::vec(any::<u8>(), 0..80)) {
        let _ = gencp::decode_ack(&b);
        let _ = gencp::decode_command(&b);
        let _ = stream::decode_leader(&b);
        let _ = stream::decode_trailer(&b);
        let _ = stream::classify(&b);
        let _ = stream::chunks(&b).count();
        let _ = Abrm::parse(&b);
        let _ = Sirm::parse(&b);
    }

    #[test]
    fn magic_prefixed_garbage_never_panics(tail in proptest::collection::vec(any::<u8>(), 0..60), which in 0u8..3) {
        let magic: u32 = [gencp::PREFIX_MAGIC, stream::LEADER_MAGIC, stream::TRAILER_MAGIC][usize::from(which)];
        let mut b = magic.to_le_bytes().to_vec();
        b.extend_from_slice(&tail);
        let _ = gencp::decode_ack(&b);
        let _ = stream::decode_leader(&b);
        let _ = stream::decode_trailer(&b);
    }
}
