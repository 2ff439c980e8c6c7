//! The GVSP decoder and the block assembler on arbitrary datagrams: the
//! input is split into datagrams by a length byte; no panic, and a frame
//! called complete has every image byte accounted for.
#![no_main]

use std::time::{Duration, Instant};

use libfuzzer_sys::fuzz_target;
use lightstage_drivers::camera::BufferPool;
use lightstage_drivers::gige::gvsp;
use lightstage_drivers::gige::stream::{Assembler, AssemblerConfig};

fuzz_target!(|data: &[u8]| {
    let mut a = Assembler::new(
        AssemblerConfig {
            packet_data_len: 64,
            resend: data.first().is_some_and(|b| b & 1 == 1),
            resend_timeout_ms: 10,
            block_timeout_ms: 20,
        },
        BufferPool::new(2, 4096),
    );
    let now = Instant::now();
    // Bits 1..=3 of the first byte: receive in batches of that many
    // through `Assembler::receive` (in place, as GigeStream does); 0: push.
    let batch = usize::from(data.first().map_or(0, |b| (b >> 1) & 7));
    let mut datagrams = Vec::new();
    let mut rest = data.get(1..).unwrap_or(&[]);
    while let Some((&len, tail)) = rest.split_first() {
        let n = usize::from(len).min(tail.len());
        let (datagram, next) = tail.split_at(n);
        let _ = gvsp::decode(datagram);
        datagrams.push(datagram);
        rest = next;
    }
    let mut queue = &datagrams[..];
    while !queue.is_empty() {
        let taken = if batch == 0 {
            a.push(queue[0], now);
            1
        } else {
            let got = a.receive(
                |slots| {
                    let n = slots.len().min(queue.len()).min(batch);
                    for (slot, d) in slots.iter_mut().zip(&queue[..n]) {
                        slot.fill(d);
                    }
                    Ok::<_, ()>(n)
                },
                || now,
            );
            got.unwrap_or(0).max(1)
        };
        queue = &queue[taken.min(queue.len())..];
        let _ = a.take_resends().count();
        while let Some(f) = a.pop_frame() {
            if f.status.is_complete() {
                assert_eq!(f.image().len(), f.image_len);
            }
            a.requeue(f);
        }
    }
    a.poll(now + Duration::from_secs(1));
    while let Some(f) = a.pop_frame() {
        a.requeue(f);
    }
});
