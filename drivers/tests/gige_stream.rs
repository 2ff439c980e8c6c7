//! GVSP block assembly: holes, resends, reordering, malformed packets,
//! block id gaps and pool underruns, fed packet by packet.

use std::time::{Duration, Instant};

use lightstage_drivers::camera::{BufferPool, FrameStatus, StreamStats};
use lightstage_drivers::gige::gvsp::{self, GvspHeader, ImageLeader, Trailer};
use lightstage_drivers::gige::stream::{Assembler, AssemblerConfig, GvspCounters, ResendRequest};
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
    packets_with_ids(block, false)
}

/// The same with standard (16/24-bit) or extended (64/32-bit) ids.
fn packets_with_ids(block: u64, extended_ids: bool) -> Vec<Vec<u8>> {
    let h = |packet_id| GvspHeader {
        status: 0,
        block_id: block,
        packet_id,
        extended_ids,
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

/// Receives `datagrams` the way GigeStream does: through
/// `Assembler::receive`, at most `batch` per call, each datagram stored
/// into its slot as a scatter receive would.
fn deliver(a: &mut Assembler, datagrams: &[Vec<u8>], batch: usize, now: Instant) {
    let mut rest = datagrams;
    while !rest.is_empty() {
        let n = a
            .receive(
                |slots| {
                    let n = slots.len().min(rest.len()).min(batch);
                    for (slot, d) in slots.iter_mut().zip(&rest[..n]) {
                        slot.fill(d);
                    }
                    Ok::<_, ()>(n)
                },
                || now,
            )
            .unwrap();
        assert!(n > 0);
        rest = &rest[n..];
    }
}

type Outcome = (
    Vec<(FrameStatus, u64, Vec<u8>)>,
    StreamStats,
    GvspCounters,
    Vec<ResendRequest>,
);

/// What a run left: every frame (status, block, and the bytes of a
/// complete one: holes of an incomplete one hold whatever was there), the stream
/// statistics, the counters and the resend requests.
fn outcome(a: &mut Assembler) -> Outcome {
    let mut frames = Vec::new();
    while let Some(f) = a.pop_frame() {
        let bytes = if f.status.is_complete() {
            f.image().to_vec()
        } else {
            Vec::new()
        };
        frames.push((f.status, f.block_id, bytes));
        a.requeue(f);
    }
    let mut c = a.counters();
    c.in_place = 0;
    (frames, a.stats(), c, a.take_resends().collect())
}

proptest! {
    /// Whatever subset and order of packets arrives, a frame called
    /// complete carries exactly the sent bytes.
    #[test]
    fn complete_frames_are_always_correct(order in Just((0..7usize).collect::<Vec<_>>()).prop_shuffle(),
                                          keep in prop::collection::vec(any::<bool>(), 7),
                                          resend in any::<bool>(), batch in 0..5usize) {
        let mut a = assembler(resend, 2);
        let now = Instant::now();
        let ps = packets(9);
        let arrived: Vec<Vec<u8>> = order.iter().filter(|&&i| keep[i]).map(|&i| ps[i].clone()).collect();
        if batch == 0 {
            feed(&mut a, &arrived, now);
        } else {
            deliver(&mut a, &arrived, batch, now);
        }
        a.poll(now + Duration::from_secs(1));
        while let Some(f) = a.pop_frame() {
            if f.status.is_complete() {
                prop_assert_eq!(f.image(), &image(9)[..]);
            }
        }
    }

    /// Receiving in place, in batches, is only faster: the same frames,
    /// bytes, statistics, counters and resend requests as feeding every
    /// datagram to `push`, for two blocks with losses, reordering,
    /// duplicates and a foreign block's packet mixed in, with standard or
    /// extended ids.
    #[test]
    fn batched_receive_equals_push(order in Just((0..15usize).collect::<Vec<_>>()).prop_shuffle(),
                                   keep in prop::collection::vec(0..4u8, 15),
                                   resend in any::<bool>(), batch in 1..9usize,
                                   extended_ids in any::<bool>()) {
        let mut ps = packets_with_ids(4, extended_ids);
        ps.extend(packets_with_ids(5, extended_ids));
        let mut foreign = Vec::new();
        gvsp::encode_payload(
            &GvspHeader { status: 0, block_id: 77, packet_id: 2, extended_ids },
            &[0xAA; DATA],
            &mut foreign,
        );
        ps.push(foreign);
        // Mostly in order (the shuffle moves only some), some lost, some twice.
        let mut arrived = Vec::new();
        for i in 0..15 {
            let j = if keep[i] == 3 { order[i] } else { i };
            match keep[j] {
                0 => {}
                2 => { arrived.push(ps[j].clone()); arrived.push(ps[j].clone()); }
                _ => arrived.push(ps[j].clone()),
            }
        }
        let now = Instant::now();
        let mut pushed = assembler(resend, 3);
        feed(&mut pushed, &arrived, now);
        let mut batched = assembler(resend, 3);
        deliver(&mut batched, &arrived, batch, now);
        for a in [&mut pushed, &mut batched] {
            a.poll(now + Duration::from_secs(1));
        }
        prop_assert_eq!(outcome(&mut pushed), outcome(&mut batched));
    }
}

#[test]
fn batched_receive_lands_in_place_and_moves_out_what_missed_its_slot() {
    let now = Instant::now();
    // In order: every payload packet is received in place.
    let mut a = assembler(true, 2);
    deliver(&mut a, &packets(4), 8, now);
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.image(), image(4));
    assert_eq!(a.counters().in_place, 5);
    a.requeue(f);
    // Packets 3 and 2 swapped and a foreign block's packet 2 in the same
    // batch: they land in the slots of other packets and are moved out
    // before any of them is placed.
    let mut ps = packets(5);
    ps.swap(2, 3);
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
    ps.insert(2, foreign);
    deliver(&mut a, &ps[..1], 8, now);
    // Nothing arrived (a timeout) changes nothing.
    assert_eq!(a.receive(|_| Ok::<_, ()>(0), || now), Ok(0));
    deliver(&mut a, &ps[1..], 8, now);
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.image(), image(5));
    assert_eq!(a.stats().stray_transfers, 1);
    assert_eq!(a.counters().out_of_order, 1);
    // Of the second block, packet 1 was in its slot, then 2 and 3 missed
    // theirs, and packet 5 came in the next batch, in place again.
    assert_eq!(a.counters().in_place, 5 + 2);
}

#[test]
fn batched_receive_counts_oversized_and_truncated_payloads_as_wrong_size() {
    let now = Instant::now();
    let mut a = assembler(false, 2);
    let ps = packets(6);
    let big = |extra: usize| {
        let mut p = Vec::new();
        gvsp::encode_payload(
            &GvspHeader {
                status: 0,
                block_id: 6,
                packet_id: 2,
                extended_ids: false,
            },
            &vec![0x55; DATA + extra],
            &mut p,
        );
        p
    };
    // 20 bytes over spill into the slot's tail; 1000 over do not fit at all.
    let arrived = [ps[0].clone(), ps[1].clone(), big(20), big(1000)];
    deliver(&mut a, &arrived, 8, now);
    assert_eq!(a.counters().wrong_size, 2);
    deliver(&mut a, &ps[2..], 8, now);
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.image(), image(6));
}

#[test]
fn udp_recv_scatter_takes_a_batch_in_one_call_and_flags_truncation() {
    use lightstage_drivers::gige::{DatagramTransport, ScatterSlot, UdpTransport};
    use std::net::{Ipv4Addr, UdpSocket};

    let sender = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    let mut rx = UdpTransport::bind(Ipv4Addr::LOCALHOST, sender.local_addr().unwrap()).unwrap();
    let dest = rx.local_addr().unwrap();
    let datagrams: [&[u8]; 3] = [b"0123456789", b"abc", b"ABCDEFGHIJKLMNOPQRSTUVWXYZ"];
    for d in datagrams {
        sender.send_to(d, dest).unwrap();
    }
    let mut heads = [[0u8; 4]; 4];
    let mut bodies = [[0u8; 4]; 4];
    let mut tails = [[0u8; 4]; 4];
    let mut got = Vec::new();
    // Loopback queues all three before the first call; read until all came.
    while got.len() < 3 {
        let mut slots: Vec<ScatterSlot<'_>> = heads
            .iter_mut()
            .zip(bodies.iter_mut())
            .zip(tails.iter_mut())
            .map(|((h, b), t)| ScatterSlot::new(h, b, t))
            .collect();
        let n = rx.recv_scatter(&mut slots, 1000).unwrap();
        assert!(n > 0);
        for s in &slots[..n] {
            let mut bytes = s.head.to_vec();
            bytes.extend_from_slice(s.body);
            bytes.extend_from_slice(s.tail);
            bytes.truncate(s.len);
            got.push((bytes, s.truncated));
        }
    }
    assert_eq!(
        got,
        vec![
            (b"0123456789".to_vec(), false),
            (b"abc".to_vec(), false),
            (b"ABCDEFGHIJKL".to_vec(), true),
        ]
    );
    let mut h = [0u8; 4];
    let mut slots = [ScatterSlot::new(&mut h, &mut [], &mut [])];
    assert_eq!(
        rx.recv_scatter(&mut slots, 1).unwrap(),
        0,
        "nothing sent: timeout"
    );
}

#[test]
fn extended_id_payloads_are_received_in_place_too() {
    let now = Instant::now();
    let mut a = assembler(false, 2);
    deliver(&mut a, &packets_with_ids(0x1_0000_0001, true), 8, now);
    let f = a.pop_frame().unwrap();
    assert_eq!(f.status, FrameStatus::Complete);
    assert_eq!(f.block_id, 0x1_0000_0001);
    assert_eq!(f.image(), image(0x1_0000_0001));
    assert_eq!(a.counters().in_place, 5);
}
