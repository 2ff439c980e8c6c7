//! A long stream from a lazy `StepSource` holds only a bounded window of
//! steps on the host, and the controllers still latch every step.

mod led_support;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use lightstage_drivers::led::protocol::{Entry, StepLevels};
use lightstage_drivers::led::{
    BusConfig, LedError, RigUpload, SourceJob, StepSource, StreamConfig,
};
use lightstage_schemas::{DomeCalibration, SimDomeSpec};
use lightstage_simulator::led_board::{BoardConfig, SimLedDome};
use lightstage_simulator::trigger::{TriggerEdge, TriggerLine};

/// Steps `0..total`, step `i` lighting controller `1 + i % n` at a level
/// that encodes `i`; records how far ahead of the fired edges it was asked.
struct Lazy {
    total: u64,
    next: u64,
    controllers: u8,
    fired: Arc<AtomicU64>,
    max_ahead: Arc<AtomicU64>,
}

fn level_of(i: u64) -> u16 {
    1 + (i % 60_000) as u16
}

impl StepSource for Lazy {
    fn total(&self) -> u64 {
        self.total
    }
    fn next_step(&mut self) -> Result<StepLevels, LedError> {
        let i = self.next;
        self.next += 1;
        let ahead = i.saturating_sub(self.fired.load(Ordering::SeqCst));
        self.max_ahead.fetch_max(ahead, Ordering::SeqCst);
        Ok(StepLevels::Sparse(vec![Entry {
            address: 1 + (i % u64::from(self.controllers)) as u8,
            channel: 0,
            level: level_of(i),
        }]))
    }
}

#[test]
fn a_long_lazy_stream_stays_a_ring_ahead_and_latches_every_step() {
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 32,
        cameras: 0,
        ..SimDomeSpec::default()
    });
    let line = TriggerLine::new();
    let sim = SimLedDome::start(&dome, &line, |_| BoardConfig::default()).unwrap();
    let board = &sim.boards[0];
    let mut bus = led_support::open(board, 3_000_000);
    bus.set_config(BusConfig {
        reply_timeout_ms: 500,
        retries: 3,
    });
    let addresses: Vec<u8> = {
        let mut a: Vec<u8> = dome
            .lights
            .iter()
            .filter(|l| l.bus == board.bus())
            .map(|l| l.address as u8)
            .collect();
        a.sort_unstable();
        a.dedup();
        a
    };
    let found = bus.discover(addresses.iter().copied()).unwrap();
    let ring = found.iter().map(|(_, id)| id.ring_capacity).min().unwrap();
    let total = u64::from(ring) * 12;
    let fired = Arc::new(AtomicU64::new(0));
    let max_ahead = Arc::new(AtomicU64::new(0));
    let source = Lazy {
        total,
        next: 0,
        controllers: addresses.len() as u8,
        fired: Arc::clone(&fired),
        max_ahead: Arc::clone(&max_ahead),
    };
    let upload = RigUpload::start_sources(
        vec![SourceJob {
            bus,
            addresses: addresses.clone(),
            steps: Box::new(source),
            ring_capacity: ring,
        }],
        StreamConfig::default(),
    );
    for step in 0..total {
        upload.wait_ready(step, led_support::WAIT).unwrap();
        line.fire(TriggerEdge {
            index: step,
            device_time_ns: step * led_support::PERIOD_NS,
        });
        fired.store(step + 1, Ordering::SeqCst);
    }
    let results = upload.join().unwrap();
    assert!(results.iter().all(|(_, r)| r.is_ok()));
    // Never more than a ring plus one LOAD batch ahead of the edges.
    let ahead = max_ahead.load(Ordering::SeqCst);
    assert!(
        ahead <= u64::from(ring) + StreamConfig::default().batch_steps as u64,
        "asked {ahead} steps ahead with a {ring}-step ring"
    );
    // Every step latched as produced.
    for i in (0..total).step_by(97) {
        let lit = sim.log.levels_at(i);
        let on: Vec<_> = lit.iter().filter(|c| c.level > 0).collect();
        assert_eq!(on.len(), 1, "step {i}");
        assert_eq!(on[0].level, level_of(i), "step {i}");
        assert_eq!(on[0].address, 1 + (i % addresses.len() as u64) as u8);
    }
}
