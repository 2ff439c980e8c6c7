//! GVSP block assembly: holes, resends, reordering, malformed packets,
//! block id gaps and pool underruns, fed packet by packet.

use std::time::{Duration, Instant};

use lightstage_drivers::camera::{BufferPool, FrameStatus};
use lightstage_drivers::gige::gvsp::{self, GvspHeader, ImageLeader, Trailer};
use lightstage_drivers::gige::stream::{Assembler, AssemblerConfig, ResendRequest};
use proptest::prelude::*;

const DATA: usize = 100;
const W: u32 = 50;
const H: u32 = 9; // 450 bytes: packets 1..=5 (the last 50 bytes), trailer 6

fn assembler(resend: bool, buffers: usize) -> Assembler {
    Assembler::new(
        AssemblerConfig {
            packet_data_len: DATA,
            resend,
            resend_timeout_ms: 50,
            block_timeout_ms: 200,
        },
        BufferPool::new(buffers, (W * H) as usize),
    )
}

fn image(block: u64) -> Vec<u8> {
    (0..W * H).map(|i| (i as u64 * 3 + block) as u8).collect()
}

/// Every packet of `block`, leader first, trailer last.
fn packets(block: u64) -> Vec<Vec<u8>> {
    let h = |packet_id| GvspHeader {
        status: 0,
        block_id: block,
        packet_id,
        extended_ids: false,
    };
    let mut out = Vec::new();
    let mut p = Vec::new();
    gvsp::encode_leader(
        &h(0),
        &ImageLeader {
            timestamp: block * 1000,
            pixel_format: 0x0108_0001,
            width: W,
            height: H,
            x_offset: 0,
            y_offset: 0,
            x_padding: 0,
            y_padding: 0,
        },
        &mut p,
    );
    out.push(p.clone());
    let img = image(block);
    for (i, chunk) in img.chunks(DATA).enumerate() {
        gvsp::encode_payload(&h(i as u32 + 1), chunk, &mut p);
        out.push(p.clone());
    }
    gvsp::encode_trailer(
        &h(6),
        &Trailer {
            payload_type: 1,
            size_y: H,
        },
        &mut p,
    );
    out.push(p);
    out
}

fn feed(a: &mut Assembler, ps: &[Vec<u8>], now: Instant) {
    for p in ps {
        a.push(p, now);
    }
}

#[test]
fn in_order_block_is_complete_with_its_bytes() {
    let mut a = assembler(true, 2);
    feed(&mut a, &packets(7), Instant::now());
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.block_id, 7);
    assert_eq!(f.device_timestamp, 7000);
    assert_eq!(f.image(), image(7));
    assert_eq!(a.stats().completed, 1);
    assert_eq!(a.take_resends().count(), 0);
}

#[test]
fn reordered_payload_is_complete_and_counted() {
    let mut a = assembler(false, 2);
    let mut ps = packets(1);
    ps[1..6].reverse();
    feed(&mut a, &ps, Instant::now());
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.image(), image(1));
    assert_eq!(a.counters().out_of_order, 4);
}

#[test]
fn hole_without_resend_is_missing_data_at_the_trailer() {
    let mut a = assembler(false, 2);
    let mut ps = packets(1);
    ps.remove(3);
    feed(&mut a, &ps, Instant::now());
    let f = a.pop_frame().unwrap();
    assert_eq!(
        f.status,
        FrameStatus::MissingData {
            expected_bytes: 450,
            received_bytes: 350
        }
    );
    assert_eq!(a.stats().failed, 1);
}

#[test]
fn hole_is_requested_then_filled_by_the_resend() {
    let mut a = assembler(true, 2);
    let now = Instant::now();
    let ps = packets(3);
    feed(&mut a, &ps[..2], now);
    feed(&mut a, &ps[4..], now); // packets 2 and 3 lost
    let r: Vec<_> = a.take_resends().collect();
    assert_eq!(
        r[0],
        ResendRequest {
            block_id: 3,
            first_packet: 2,
            last_packet: 3,
            extended_ids: false
        }
    );
    assert!(a.pop_frame().is_none(), "waits for the resend");
    feed(&mut a, &ps[2..4], now);
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.image(), image(3));
    assert_eq!(a.counters().recovered_packets, 2);
}

#[test]
fn unanswered_resend_gives_up_as_missing_data() {
    let mut a = assembler(true, 2);
    let now = Instant::now();
    let mut ps = packets(3);
    ps.remove(2);
    feed(&mut a, &ps, now);
    assert!(a.take_resends().count() >= 1);
    a.poll(now + Duration::from_millis(10));
    assert!(a.pop_frame().is_none());
    a.poll(now + Duration::from_millis(60));
    assert!(matches!(
        a.pop_frame().unwrap().status,
        FrameStatus::MissingData { .. }
    ));
}

#[test]
fn lost_trailer_and_tail_time_out_incomplete() {
    let mut a = assembler(false, 2);
    let now = Instant::now();
    feed(&mut a, &packets(1)[..4], now);
    a.poll(now + Duration::from_millis(250));
    let f = a.pop_frame().unwrap();
    assert!(matches!(f.status, FrameStatus::MissingData { .. }));
}

#[test]
fn next_leader_before_the_trailer_interrupts_the_block() {
    let mut a = assembler(false, 3);
    let now = Instant::now();
    feed(&mut a, &packets(1)[..3], now);
    feed(&mut a, &packets(2), now);
    assert_eq!(a.pop_frame().unwrap().status, FrameStatus::Interrupted);
    assert_eq!(a.pop_frame().unwrap().status, FrameStatus::Complete);
}

#[test]
fn wrong_size_unknown_format_and_stray_packets_are_counted_not_fatal() {
    let mut a = assembler(false, 2);
    let now = Instant::now();
    let ps = packets(1);
    // A payload before any leader is stray.
    a.push(&ps[1], now);
    assert_eq!(a.stats().stray_transfers, 1);
    a.push(&ps[0], now);
    // A payload longer than the negotiated size.
    let mut big = Vec::new();
    gvsp::encode_payload(
        &GvspHeader {
            status: 0,
            block_id: 1,
            packet_id: 1,
            extended_ids: false,
        },
        &[0u8; DATA + 1],
        &mut big,
    );
    a.push(&big, now);
    a.push(&[0, 0, 0, 1, 0x09, 0, 0, 1], now);
    a.push(&[1, 2, 3], now);
    feed(&mut a, &ps[1..], now);
    let c = a.counters();
    assert_eq!((c.wrong_size, c.malformed), (1, 2));
    assert_eq!(a.pop_frame().unwrap().status, FrameStatus::Complete);
}

#[test]
fn block_id_gaps_count_skipped_blocks_across_the_16_bit_wrap() {
    let mut a = assembler(false, 8);
    let now = Instant::now();
    for block in [0xFFFE, 0xFFFF, 1, 2, 5] {
        feed(&mut a, &packets(block), now);
    }
    assert_eq!(a.stats().block_id_gaps, 2);
    assert_eq!(a.stats().completed, 5);
}

#[test]
fn underrun_when_the_consumer_holds_every_buffer() {
    let mut a = assembler(false, 1);
    let now = Instant::now();
    feed(&mut a, &packets(1), now);
    feed(&mut a, &packets(2), now);
    assert_eq!(a.stats().underruns, 1);
    assert_eq!(a.stats().stray_transfers, 0);
    let f = a.pop_frame().unwrap();
    assert!(a.pop_frame().is_none());
    a.requeue(f);
    feed(&mut a, &packets(3), now);
    assert_eq!(a.pop_frame().unwrap().block_id, 3);
}

proptest! {
    /// Whatever subset and order of packets arrives, a frame called
    /// complete carries exactly the sent bytes.
    #[test]
    fn complete_frames_are_always_correct(order in Just((0..7usize).collect::<Vec<_>>()).prop_shuffle(),
                                          keep in prop::collection::vec(any::<bool>(), 7),
                                          resend in any::<bool>(), direct in any::<bool>()) {
        let mut a = assembler(resend, 2);
        let now = Instant::now();
        let ps = packets(9);
        for &i in &order {
            if keep[i] {
                if direct {
                    deliver(&mut a, &ps[i], now);
                } else {
                    a.push(&ps[i], now);
                }
            }
        }
        a.poll(now + Duration::from_secs(1));
        while let Some(f) = a.pop_frame() {
            if f.status.is_complete() {
                prop_assert_eq!(f.image(), &image(9)[..]);
            }
        }
    }
}

/// Receives `datagram` the way GigeStream does: into the direct slot when
/// there is one.
fn deliver(a: &mut Assembler, datagram: &[u8], now: Instant) {
    if let Some(slot) = a.direct_slot() {
        let n = datagram.len().min(slot.len());
        slot[..n].copy_from_slice(&datagram[..n]);
        a.commit_direct(n, now);
    } else {
        a.push(datagram, now);
    }
}

#[test]
fn direct_receive_assembles_the_same_frame_and_restores_overlapped_bytes() {
    let now = Instant::now();
    // In order.
    let mut a = assembler(true, 2);
    for p in packets(4) {
        deliver(&mut a, &p, now);
    }
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.image(), image(4));
    a.requeue(f);
    // Reordered, a stray timeout (nothing received) and a foreign packet
    // landing in the slot: the bytes around the slot survive.
    let mut ps = packets(5);
    ps.swap(2, 4);
    deliver(&mut a, &ps[0], now);
    deliver(&mut a, &ps[1], now);
    assert!(a.direct_slot().is_some());
    a.commit_direct(0, now);
    let mut foreign = Vec::new();
    gvsp::encode_payload(
        &GvspHeader {
            status: 0,
            block_id: 99,
            packet_id: 2,
            extended_ids: false,
        },
        &[0xAA; DATA],
        &mut foreign,
    );
    deliver(&mut a, &foreign, now);
    for p in &ps[2..] {
        deliver(&mut a, p, now);
    }
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.image(), image(5));
    assert_eq!(a.stats().stray_transfers, 1);
}

#[test]
fn direct_receive_counts_an_oversized_datagram_as_wrong_size() {
    let now = Instant::now();
    let mut a = assembler(false, 2);
    let ps = packets(6);
    deliver(&mut a, &ps[0], now);
    deliver(&mut a, &ps[1], now);
    let mut big = Vec::new();
    gvsp::encode_payload(
        &GvspHeader {
            status: 0,
            block_id: 6,
            packet_id: 2,
            extended_ids: false,
        },
        &[0x55; DATA + 20],
        &mut big,
    );
    deliver(&mut a, &big, now);
    assert_eq!(a.counters().wrong_size, 1);
    for p in &ps[2..] {
        deliver(&mut a, p, now);
    }
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.image(), image(6));
}
