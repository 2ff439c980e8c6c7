//! sACN (E1.31) and Art-Net: golden bytes written out field by field from
//! the standards, round trips, decoders on arbitrary bytes, the patch, and
//! the output driver's sending rules.

use lightstage_drivers::dmx::driver::{KEEP_ALIVE_NS, SACN_REPEATS};
use lightstage_drivers::dmx::transport::RecordingTransport;
use lightstage_drivers::dmx::{
    Bits, DmxSender, OutputUrl, Patch, PatchEntry, PatchError, Protocol, artnet, e131,
};
use proptest::prelude::*;

const CID: [u8; 16] = [
    0x01, 0x23, 0x45, 0x67, 0x89, 0xab, 0xcd, 0xef, 0xfe, 0xdc, 0xba, 0x98, 0x76, 0x54, 0x32, 0x10,
];

fn data_packet(slots: Vec<u8>) -> e131::DataPacket {
    e131::DataPacket {
        cid: CID,
        source_name: "lightstage".into(),
        priority: 100,
        sync_address: 7,
        sequence: 42,
        options: 0,
        universe: 1,
        start_code: 0,
        slots,
    }
}

#[test]
fn an_e131_data_packet_has_the_standards_bytes() {
    let bytes = data_packet(vec![0xff, 0x00, 0x80, 0x01]).encode().unwrap();
    let mut want = Vec::new();
    // Root layer: preamble 0x0010, postamble 0, "ASC-E1.17" and 3 nulls.
    want.extend([0x00, 0x10, 0x00, 0x00]);
    want.extend(b"ASC-E1.17\0\0\0");
    // Flags 0x7 and length 130 - 16 = 114; VECTOR_ROOT_E131_DATA; CID.
    want.extend([0x70, 114, 0, 0, 0, 4]);
    want.extend(CID);
    // Framing layer: length 130 - 38 = 92; VECTOR_E131_DATA_PACKET.
    want.extend([0x70, 92, 0, 0, 0, 2]);
    let mut name = [0u8; 64];
    name[..10].copy_from_slice(b"lightstage");
    want.extend(name);
    // Priority 100, sync address 7, sequence 42, options 0, universe 1.
    want.extend([100, 0, 7, 42, 0, 0, 1]);
    // DMP layer: length 130 - 115 = 15; SET_PROPERTY; 0xa1; first address
    // 0, increment 1, 5 values (start code and 4 slots).
    want.extend([0x70, 15, 0x02, 0xa1, 0, 0, 0, 1, 0, 5]);
    want.extend([0x00, 0xff, 0x00, 0x80, 0x01]);
    assert_eq!(bytes, want);
    assert_eq!(bytes.len(), 126 + 4);
    // A full universe is 638 bytes with the standard's lengths.
    let full = data_packet(vec![0; 512]).encode().unwrap();
    assert_eq!(full.len(), 638);
    assert_eq!(&full[16..18], &[0x72, 0x6e]); // 622
    assert_eq!(&full[38..40], &[0x72, 0x58]); // 600
    assert_eq!(&full[115..117], &[0x72, 0x0b]); // 523
}

#[test]
fn an_e131_sync_packet_has_the_standards_bytes() {
    let bytes = e131::SyncPacket {
        cid: CID,
        sequence: 9,
        sync_address: 7,
    }
    .encode();
    let mut want = vec![0x00, 0x10, 0x00, 0x00];
    want.extend(b"ASC-E1.17\0\0\0");
    // Root: length 33, VECTOR_ROOT_E131_EXTENDED (8); framing: length 11,
    // VECTOR_E131_EXTENDED_SYNCHRONIZATION (1), sequence, address, reserved.
    want.extend([0x70, 33, 0, 0, 0, 8]);
    want.extend(CID);
    want.extend([0x70, 11, 0, 0, 0, 1, 9, 0, 7, 0, 0]);
    assert_eq!(bytes, want);
}

#[test]
fn art_net_packets_have_the_specs_bytes() {
    let dmx = artnet::ArtDmx {
        sequence: 5,
        physical: 0,
        port_address: 0x0123,
        slots: vec![1, 2, 3, 4],
    }
    .encode()
    .unwrap();
    let mut want = b"Art-Net\0".to_vec();
    // OpDmx 0x5000 little-endian, ProtVer 14, sequence, physical, SubUni
    // 0x23, Net 0x01, length 4 big-endian, data.
    want.extend([0x00, 0x50, 0, 14, 5, 0, 0x23, 0x01, 0, 4, 1, 2, 3, 4]);
    assert_eq!(dmx, want);
    let mut sync = b"Art-Net\0".to_vec();
    sync.extend([0x00, 0x52, 0, 14, 0, 0]);
    assert_eq!(artnet::encode_sync(), sync);
    assert_eq!(artnet::decode(&sync), Ok(artnet::Packet::Sync));
}

#[test]
fn out_of_range_fields_are_refused_by_name() {
    let mut p = data_packet(vec![0; 2]);
    p.universe = 64000;
    assert_eq!(p.encode(), Err(e131::EncodeError::Universe(64000)));
    p.universe = 0;
    assert_eq!(p.encode(), Err(e131::EncodeError::Universe(0)));
    let mut p = data_packet(vec![0; 513]);
    assert_eq!(p.encode(), Err(e131::EncodeError::Slots(513)));
    p.slots.clear();
    p.priority = 201;
    assert_eq!(p.encode(), Err(e131::EncodeError::Priority(201)));
    p.priority = 100;
    p.source_name = "x".repeat(64);
    assert_eq!(p.encode(), Err(e131::EncodeError::SourceName(64)));
    let odd = artnet::ArtDmx {
        sequence: 1,
        physical: 0,
        port_address: 1,
        slots: vec![0; 3],
    };
    assert_eq!(odd.encode(), Err(artnet::EncodeError::Slots(3)));
    let high = artnet::ArtDmx {
        port_address: 0x8000,
        slots: vec![0; 2],
        ..odd
    };
    assert_eq!(high.encode(), Err(artnet::EncodeError::PortAddress(0x8000)));
}

#[test]
fn e131_sequence_numbers_follow_the_standards_window() {
    assert!(e131::sequence_is_new(10, 11));
    assert!(e131::sequence_is_new(255, 0));
    assert!(!e131::sequence_is_new(10, 10));
    assert!(!e131::sequence_is_new(10, 9));
    assert!(!e131::sequence_is_new(10, 247)); // 19 behind, across the wrap
    assert!(e131::sequence_is_new(10, 246)); // 20 behind: a restarted source
}

fn arb_data() -> impl Strategy<Value = e131::DataPacket> {
    (
        any::<[u8; 16]>(),
        "[a-zA-Z0-9 ]{0,63}",
        0u8..=200,
        any::<u16>(),
        any::<u8>(),
        any::<u8>(),
        1u16..=63999,
        any::<u8>(),
        proptest::collection::vec(any::<u8>(), 0..=512),
    )
        .prop_map(
            |(cid, source_name, priority, sync_address, sequence, options, universe, sc, slots)| {
                e131::DataPacket {
                    cid,
                    source_name,
                    priority,
                    sync_address,
                    sequence,
                    options,
                    universe,
                    start_code: sc,
                    slots,
                }
            },
        )
}

proptest! {
    #[test]
    fn e131_data_round_trips(p in arb_data()) {
        let bytes = p.encode().unwrap();
        prop_assert_eq!(e131::decode(&bytes), Ok(e131::Packet::Data(p)));
    }

    #[test]
    fn e131_sync_round_trips(cid in any::<[u8; 16]>(), sequence in any::<u8>(), sync_address in any::<u16>()) {
        let p = e131::SyncPacket { cid, sequence, sync_address };
        prop_assert_eq!(e131::decode(&p.encode()), Ok(e131::Packet::Sync(p)));
    }

    #[test]
    fn art_dmx_round_trips(
        sequence in any::<u8>(),
        physical in any::<u8>(),
        port_address in 0u16..=0x7fff,
        half in proptest::collection::vec(any::<[u8; 2]>(), 1..=256),
    ) {
        let p = artnet::ArtDmx { sequence, physical, port_address, slots: half.concat() };
        prop_assert_eq!(artnet::decode(&p.encode().unwrap()), Ok(artnet::Packet::Dmx(p)));
    }

    #[test]
    fn decoders_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..700)) {
        let _ = e131::decode(&bytes);
        let _ = artnet::decode(&bytes);
    }

    #[test]
    fn a_corrupted_valid_packet_never_panics(p in arb_data(), at in any::<usize>(), v in any::<u8>()) {
        let mut bytes = p.encode().unwrap();
        let n = bytes.len();
        bytes[at % n] = v;
        let _ = e131::decode(&bytes);
        bytes.truncate(at % n);
        let _ = e131::decode(&bytes);
    }
}

#[test]
fn the_default_patch_is_16_bit_coarse_then_fine_256_lights_a_universe() {
    let lights: Vec<u32> = (0..460).rev().collect();
    let patch = Patch::default_for(&lights, 0, 1);
    let e = patch.entry(0).unwrap();
    assert_eq!((e.universe, e.slot, e.bits), (1, 1, Bits::Sixteen));
    let e = patch.entry(255).unwrap();
    assert_eq!((e.universe, e.slot), (1, 511));
    let e = patch.entry(256).unwrap();
    assert_eq!((e.universe, e.slot), (2, 1));
    assert_eq!(patch.universes().get(&(0, 1)), Some(&512));
    assert_eq!(patch.universes().get(&(0, 2)), Some(&((460 - 256) * 2)));

    let frame = patch
        .frame(&[(1, 1.0), (256, 0.5), (3, 1.0 / 65535.0)])
        .unwrap();
    let u1 = &frame.universes[&(0, 1)];
    assert_eq!(&u1[2..4], &[0xff, 0xff]);
    assert_eq!(&u1[6..8], &[0x00, 0x01]);
    assert!(u1[..2].iter().chain(&u1[8..]).all(|b| *b == 0));
    // round(0.5 × 65535) = 32768 = 0x8000.
    assert_eq!(&frame.universes[&(0, 2)][0..2], &[0x80, 0x00]);
    assert_eq!(
        patch.level_of(256, &frame.universes[&(0, 2)]),
        Some(32768.0 / 65535.0)
    );
}

#[test]
fn a_patch_refuses_overlaps_overruns_and_unpatched_lights() {
    let at = |light, slot, bits| PatchEntry {
        light,
        output: 0,
        universe: 1,
        slot,
        bits,
        gamma: 1.0,
    };
    assert!(matches!(
        Patch::new([at(0, 1, Bits::Sixteen), at(1, 2, Bits::Eight)]),
        Err(PatchError::Overlap { a: 0, b: 1, .. })
    ));
    assert!(matches!(
        Patch::new([at(0, 512, Bits::Sixteen)]),
        Err(PatchError::SlotRange {
            light: 0,
            slot: 512,
            width: 2
        })
    ));
    assert!(matches!(
        Patch::new([at(0, 0, Bits::Eight)]),
        Err(PatchError::SlotRange { .. })
    ));
    assert!(matches!(
        Patch::new([at(0, 1, Bits::Eight), at(0, 5, Bits::Eight)]),
        Err(PatchError::Duplicate(0))
    ));
    let patch = Patch::new([at(0, 512, Bits::Eight)]).unwrap();
    assert_eq!(patch.frame(&[(9, 1.0)]), Err(PatchError::Unpatched(9)));
    assert!(matches!(
        patch.frame(&[(0, 1.5)]),
        Err(PatchError::Level { light: 0, .. })
    ));
    // 8 bits: round(level × 255).
    let f = patch.frame(&[(0, 0.5)]).unwrap();
    assert_eq!(f.universes[&(0, 1)][511], 128);
    // A gamma of 2.2: round(0.5^2.2 × 255) = round(55.49) = 55.
    let curved = Patch::new([PatchEntry {
        gamma: 2.2,
        ..at(0, 1, Bits::Eight)
    }])
    .unwrap();
    assert_eq!(curved.frame(&[(0, 0.5)]).unwrap().universes[&(0, 1)][0], 55);
}

fn sacn() -> Protocol {
    Protocol::Sacn {
        cid: CID,
        source_name: "lightstage".into(),
        priority: 100,
        sync_universe: 1,
    }
}

fn decoded(sent: &[Vec<u8>]) -> Vec<e131::Packet> {
    sent.iter().map(|d| e131::decode(d).unwrap()).collect()
}

#[test]
fn an_output_sends_what_changed_then_a_sync_and_keeps_alive() {
    let mut out = DmxSender::new(RecordingTransport::default(), sacn());
    let a = vec![1u8; 4];
    let b = vec![2u8; 4];
    // First frame: both universes, then one sync.
    let sent = out
        .send_frame([(1, a.as_slice()), (2, b.as_slice())], 0)
        .unwrap();
    assert_eq!((sent.data_packets, sent.sync_packets), (2, 1));
    let packets = decoded(&out.transport().sent);
    assert!(matches!(&packets[0], e131::Packet::Data(p) if p.universe == 1 && p.sync_address == 1));
    assert!(matches!(&packets[2], e131::Packet::Sync(s) if s.sync_address == 1));
    assert_eq!(sent.bytes, 2 * 130 + 49);
    // Unchanged data repeats three times, then is suppressed.
    let period = 11_111_111;
    let mut t = 0;
    for _ in 0..SACN_REPEATS {
        t += period;
        let s = out
            .send_frame([(1, a.as_slice()), (2, b.as_slice())], t)
            .unwrap();
        assert_eq!(s.data_packets, 2);
    }
    t += period;
    let s = out
        .send_frame([(1, a.as_slice()), (2, b.as_slice())], t)
        .unwrap();
    // Nothing changed, yet the frame is still a sync edge.
    assert_eq!((s.data_packets, s.sync_packets, s.bytes), (0, 1, 49));
    assert!(out.last_frame().is_empty());
    // One universe changes: only it is sent.
    let c = vec![3u8; 4];
    t += period;
    let s = out
        .send_frame([(1, a.as_slice()), (2, c.as_slice())], t)
        .unwrap();
    assert_eq!(s.data_packets, 1);
    let last = decoded(&out.transport().sent[out.transport().sent.len() - 2..]);
    assert!(matches!(&last[0], e131::Packet::Data(p) if p.universe == 2 && p.slots == c));
    // Universe 1, unchanged since t = 3 periods, gets its keep-alive.
    let s = out
        .send_frame(
            [(1, a.as_slice()), (2, c.as_slice())],
            3 * period + KEEP_ALIVE_NS,
        )
        .unwrap();
    assert_eq!(s.data_packets, 2, "a keep-alive and a repeat of the change");
    assert_eq!(out.stats().keep_alive_packets, 1);
    let log = out.last_frame();
    assert_eq!((log[0].universe, log[0].keep_alive), (1, true), "{log:?}");
    assert_eq!((log[1].universe, log[1].keep_alive), (2, false), "{log:?}");
    // Universe 1 sent frames 0-3 (seq 0-3), then this keep-alive: seq 4.
    assert_eq!(log[0].sequence, 4, "{log:?}");
    // Per-universe sequence numbers count every packet of the universe.
    let seq: Vec<u8> = decoded(&out.transport().sent)
        .iter()
        .filter_map(|p| match p {
            e131::Packet::Data(d) if d.universe == 1 => Some(d.sequence),
            _ => None,
        })
        .collect();
    assert_eq!(seq, (0..seq.len() as u8).collect::<Vec<_>>());
}

#[test]
fn termination_darkens_then_ends_each_stream() {
    let mut out = DmxSender::new(RecordingTransport::default(), sacn());
    out.send_frame([(5, [9u8, 9].as_slice())], 0).unwrap();
    let before = out.transport().sent.len();
    out.terminate().unwrap();
    let tail = decoded(&out.transport().sent[before..]);
    assert!(matches!(&tail[0], e131::Packet::Data(p) if p.slots == [0, 0] && p.options == 0));
    assert!(matches!(tail[1], e131::Packet::Sync(_)));
    let ended = tail[2..]
        .iter()
        .filter(|p| matches!(p, e131::Packet::Data(d) if d.options & e131::options::STREAM_TERMINATED != 0))
        .count();
    assert_eq!(ended, 3);
    // The packet log lists them: the dark data (sequence 1, after the
    // frame's 0), then the three terminations.
    let log: Vec<(u16, u8, bool, bool)> = out
        .last_frame()
        .iter()
        .map(|d| (d.universe, d.sequence, d.keep_alive, d.terminated))
        .collect();
    assert_eq!(
        log,
        [
            (5, 1, false, false),
            (5, 2, false, true),
            (5, 3, false, true),
            (5, 4, false, true)
        ]
    );
}

#[test]
fn art_net_sequences_skip_zero_and_each_frame_ends_with_art_sync() {
    let mut out = DmxSender::new(RecordingTransport::default(), Protocol::ArtNet);
    for f in 0..300u64 {
        let level = [(f % 256) as u8, 0];
        out.send_frame([(0, level.as_slice())], f * 11_111_111)
            .unwrap();
    }
    let sent = &out.transport().sent;
    let mut seqs = Vec::new();
    for pair in sent.chunks(2) {
        match (artnet::decode(&pair[0]), artnet::decode(&pair[1])) {
            (Ok(artnet::Packet::Dmx(d)), Ok(artnet::Packet::Sync)) => seqs.push(d.sequence),
            other => panic!("{other:?}"),
        }
    }
    assert!(!seqs.contains(&0));
    assert_eq!(&seqs[..3], &[1, 2, 3]);
    assert_eq!(seqs[255], 1, "255 wraps to 1");
}

#[test]
fn output_urls_parse_with_default_ports() {
    let u = OutputUrl::parse("sacn://192.0.2.2").unwrap();
    assert_eq!(
        (u.artnet, u.host.as_str(), u.port),
        (false, "192.0.2.2", 5568)
    );
    let u = OutputUrl::parse("artnet://gateway.local:6455").unwrap();
    assert_eq!(
        (u.artnet, u.host.as_str(), u.port),
        (true, "gateway.local", 6455)
    );
    let u = OutputUrl::parse("sacn://[::1]:5568").unwrap();
    assert_eq!(u.host, "::1");
    for bad in [
        "dmx://x",
        "sacn://",
        "artnet://x:0",
        "sacn://x:99999",
        "sacn://a/b",
    ] {
        assert!(OutputUrl::parse(bad).is_err(), "{bad}");
    }
}
