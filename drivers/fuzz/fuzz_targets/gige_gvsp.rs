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
    let mut rest = data.get(1..).unwrap_or(&[]);
    while let Some((&len, tail)) = rest.split_first() {
        let n = usize::from(len).min(tail.len());
        let (datagram, next) = tail.split_at(n);
        let _ = gvsp::decode(datagram);
        // Bit 1 of the first byte: receive in place, as GigeStream does.
        let direct = data.first().is_some_and(|b| b & 2 == 2);
        match a.direct_slot().filter(|_| direct) {
            Some(slot) => {
                let n = datagram.len().min(slot.len());
                slot[..n].copy_from_slice(&datagram[..n]);
                a.commit_direct(n, now);
            }
            None => a.push(datagram, now),
        }
        let _ = a.take_resends().count();
        while let Some(f) = a.pop_frame() {
            if f.status.is_complete() {
                assert_eq!(f.image().len(), f.image_len);
            }
            a.requeue(f);
        }
        rest = next;
    }
    a.poll(now + Duration::from_secs(1));
    while let Some(f) = a.pop_frame() {
        a.requeue(f);
    }
});
