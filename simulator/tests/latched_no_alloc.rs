//! Once its window is full, the latched log records an edge without
//! allocating: each edge reuses the buffers of the one it pushes out.
//!
//! Allocations that live for the log's whole window, made at every edge
//! between the pipeline's short-lived ones, fragmented the allocator's
//! arenas: a ten-minute soak's RSS grew by 3 MB while its live heap stayed
//! flat (issue 18). A counting global allocator (the only unsafe code here,
//! allowed for this test alone) counts the recording thread's allocations.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use lightstage_simulator::latched::{LatchedChannel, LatchedLog};

struct Counting;

thread_local! {
    /// Allocations made by this thread while counting; other threads (the
    /// test harness's) do not count.
    static ALLOCATIONS: Cell<Option<u64>> = const { Cell::new(None) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|a| {
            if let Some(n) = a.get() {
                a.set(Some(n + 1));
            }
        });
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const BUSES: u16 = 8;
/// Lights numbered from `bus * LIGHT_STRIDE`.
const LIGHT_STRIDE: u32 = 64;

/// Buses differ in size, as on the dome (60 and 55 lights): a buffer
/// reused for a larger bus than its last must not grow past its need.
fn channels_on(bus: u16) -> u8 {
    if bus < BUSES / 2 { 60 } else { 55 }
}

/// Bus `bus`'s channels at edge `t`: one lit light a bus, moving each edge.
fn channels(t: u64, bus: u16) -> impl Iterator<Item = LatchedChannel> {
    let n = channels_on(bus);
    (0..n).map(move |ch| LatchedChannel {
        light: Some(u32::from(bus) * LIGHT_STRIDE + u32::from(ch)),
        bus,
        address: ch / 4,
        channel: ch % 4,
        level: if u64::from(ch) == t % u64::from(n) {
            40_000
        } else {
            0
        },
    })
}

fn record_edge(log: &LatchedLog, t: u64) {
    for bus in 0..BUSES {
        log.record_bus(t, bus, channels(t, bus), std::iter::empty());
    }
}

/// Allocations this thread makes while `f` runs.
fn allocations_in(f: impl FnOnce()) -> u64 {
    ALLOCATIONS.with(|a| a.set(Some(0)));
    f();
    ALLOCATIONS.with(|a| a.replace(None)).unwrap_or(0)
}

#[test]
fn a_full_log_records_edges_without_allocating() {
    let log = LatchedLog::new();
    log.set_expected_buses(usize::from(BUSES));
    let window = 256u64;
    log.set_capacity(window as usize);
    // Fill the window, and a few edges more so the spares have their sizes.
    for t in 0..window + 4 {
        record_edge(&log, t);
    }
    let steady = allocations_in(|| {
        for t in window + 4..12 * window {
            record_edge(&log, t);
        }
    });
    assert_eq!(steady, 0, "allocations over 2,812 edges of 8 buses");
    // It still records what was latched: the newest edge, every bus.
    let last = 12 * window - 1;
    let lit = log.lit_codes_if_latched(last).expect("every bus latched");
    let want: Vec<(u32, u16)> = (0..BUSES)
        .map(|bus| {
            let ch = (last % u64::from(channels_on(bus))) as u32;
            (u32::from(bus) * LIGHT_STRIDE + ch, 40_000)
        })
        .collect();
    assert_eq!(lit, want);
    assert_eq!(log.trigger_count(), window as usize);
    assert_eq!(log.dropped_edges(), 11 * window);
}

#[test]
fn the_counter_sees_allocations() {
    // The check above means something only if the counter counts.
    let n = allocations_in(|| drop(std::hint::black_box(vec![0u8; 64])));
    assert_eq!(n, 1);
}
