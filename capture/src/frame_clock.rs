//! The software-timed frame clock: a fallback trigger source when no sync
//! generator is present. A dedicated thread sleeps until shortly before each
//! frame's deadline, then spins to it, and counts the frames it could not
//! start on time.
//!
//! Deadlines come from the plan's integer `t_ns(frame)`, never from adding
//! periods, so lateness never accumulates.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Time as the frame clock sees it; the real one is [`MonotonicTime`].
pub trait Timebase: Send + 'static {
    /// Nanoseconds since the clock's start.
    fn now_ns(&self) -> u64;
    /// Sleeps for about `ns` (it may wake early or late).
    fn sleep_ns(&self, ns: u64);
    /// One step of a busy wait.
    fn spin(&self) {
        std::hint::spin_loop();
    }
}

/// The host's monotonic clock.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicTime {
    start: Instant,
}

impl MonotonicTime {
    pub fn new() -> Self {
        Self {
            start: Instant::now(),
        }
    }
}

impl Default for MonotonicTime {
    fn default() -> Self {
        Self::new()
    }
}

impl Timebase for MonotonicTime {
    fn now_ns(&self) -> u64 {
        self.start.elapsed().as_nanos() as u64
    }

    fn sleep_ns(&self, ns: u64) {
        std::thread::sleep(Duration::from_nanos(ns));
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameClockConfig {
    /// Sleep until this long before a deadline, then spin: OS sleeps
    /// overshoot by tens of microseconds or more.
    pub spin_ns: u64,
    /// A frame that fires later than this after its deadline is late.
    pub late_after_ns: u64,
}

impl Default for FrameClockConfig {
    fn default() -> Self {
        Self {
            spin_ns: 200_000,
            late_after_ns: 1_000_000,
        }
    }
}

/// One tick: the frame and how late it fired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    pub frame: u64,
    pub deadline_ns: u64,
    pub lateness_ns: u64,
}

#[derive(Debug, Default)]
struct Counters {
    fired: AtomicU64,
    late: AtomicU64,
}

/// A running frame clock. Ticks arrive on [`FrameClock::ticks`]; dropping
/// the clock stops it.
#[derive(Debug)]
pub struct FrameClock {
    ticks: Receiver<Tick>,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    thread: Option<JoinHandle<()>>,
}

impl FrameClock {
    /// Fires frames `0..frames` at `offset_ns + t_ns(frame)` on `time`.
    /// The tick channel holds `queue` ticks; a consumer that falls further
    /// behind makes frames late, and they are counted so.
    pub fn start<T: Timebase>(
        time: T,
        frames: u64,
        t_ns: impl Fn(u64) -> u64 + Send + 'static,
        offset_ns: u64,
        config: FrameClockConfig,
        queue: usize,
    ) -> Result<Self, String> {
        let (tx, ticks) = sync_channel(queue);
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(Counters::default());
        let thread = {
            let (stop, counters) = (Arc::clone(&stop), Arc::clone(&counters));
            std::thread::Builder::new()
                .name("frame-clock".into())
                .spawn(move || run(time, frames, t_ns, offset_ns, config, &tx, &stop, &counters))
                .map_err(|e| format!("cannot start the frame clock thread: {e}"))?
        };
        Ok(Self {
            ticks,
            stop,
            counters,
            thread: Some(thread),
        })
    }

    pub fn ticks(&self) -> &Receiver<Tick> {
        &self.ticks
    }

    /// Frames fired so far, and how many of them were late.
    pub fn counts(&self) -> (u64, u64) {
        (
            self.counters.fired.load(Ordering::Acquire),
            self.counters.late.load(Ordering::Acquire),
        )
    }
}

impl Drop for FrameClock {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        // Unblocks a send waiting on a full queue.
        while self.ticks.try_recv().is_ok() {}
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn run<T: Timebase>(
    time: T,
    frames: u64,
    t_ns: impl Fn(u64) -> u64,
    offset_ns: u64,
    config: FrameClockConfig,
    tx: &SyncSender<Tick>,
    stop: &AtomicBool,
    counters: &Counters,
) {
    for frame in 0..frames {
        let deadline_ns = offset_ns + t_ns(frame);
        loop {
            if stop.load(Ordering::Acquire) {
                return;
            }
            let now = time.now_ns();
            if now >= deadline_ns {
                break;
            }
            let left = deadline_ns - now;
            if left > config.spin_ns {
                // Wake at most every 50 ms to notice a stop.
                time.sleep_ns((left - config.spin_ns).min(50_000_000));
            } else {
                time.spin();
            }
        }
        let lateness_ns = time.now_ns() - deadline_ns;
        if lateness_ns > config.late_after_ns {
            counters.late.fetch_add(1, Ordering::AcqRel);
        }
        counters.fired.fetch_add(1, Ordering::AcqRel);
        if tx
            .send(Tick {
                frame,
                deadline_ns,
                lateness_ns,
            })
            .is_err()
        {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// Synthetic time: sleeping advances it by the request plus a scripted
    /// overshoot, spinning by one microsecond.
    #[derive(Debug, Clone)]
    struct ScriptedTime {
        now: Arc<AtomicU64>,
        overshoot_ns: Arc<Mutex<Vec<u64>>>,
    }

    impl Timebase for ScriptedTime {
        fn now_ns(&self) -> u64 {
            self.now.load(Ordering::SeqCst)
        }
        fn sleep_ns(&self, ns: u64) {
            let extra = self.overshoot_ns.lock().unwrap().pop().unwrap_or(0);
            self.now.fetch_add(ns + extra, Ordering::SeqCst);
        }
        fn spin(&self) {
            self.now.fetch_add(1_000, Ordering::SeqCst);
        }
    }

    fn scripted(overshoots: Vec<u64>) -> ScriptedTime {
        ScriptedTime {
            now: Arc::new(AtomicU64::new(0)),
            overshoot_ns: Arc::new(Mutex::new(overshoots)),
        }
    }

    #[test]
    fn every_frame_fires_in_order_at_or_after_its_deadline() {
        let clock = FrameClock::start(
            scripted(vec![]),
            90,
            |f| f * 1_000_000_000 / 90,
            0,
            FrameClockConfig::default(),
            128,
        )
        .unwrap();
        let ticks: Vec<Tick> = clock.ticks().iter().collect();
        assert_eq!(ticks.len(), 90);
        for (i, t) in ticks.iter().enumerate() {
            assert_eq!(t.frame, i as u64);
            assert_eq!(t.deadline_ns, i as u64 * 1_000_000_000 / 90);
            // Sleep to 200 us before, then 1 us spins: within a spin step.
            assert!(t.lateness_ns < 1_000, "frame {i} late by {}", t.lateness_ns);
        }
        assert_eq!(clock.counts(), (90, 0));
    }

    #[test]
    fn an_oversleep_past_the_deadline_is_counted_late_and_does_not_shift_later_frames() {
        // Pops from the end: the third sleep overshoots by 5 ms.
        let time = scripted(vec![0, 0, 0, 0, 0, 0, 0, 5_000_000, 0, 0]);
        let clock = FrameClock::start(
            time,
            10,
            |f| f * 10_000_000,
            0,
            FrameClockConfig::default(),
            16,
        )
        .unwrap();
        let ticks: Vec<Tick> = clock.ticks().iter().collect();
        assert_eq!(clock.counts(), (10, 1));
        let late: Vec<u64> = ticks
            .iter()
            .filter(|t| t.lateness_ns > 1_000_000)
            .map(|t| t.frame)
            .collect();
        assert_eq!(late.len(), 1);
        // Deadlines stay on the plan's grid after the late frame.
        assert!(ticks.iter().all(|t| t.deadline_ns == t.frame * 10_000_000));
    }

    #[test]
    fn dropping_the_clock_stops_its_thread() {
        let clock = FrameClock::start(
            MonotonicTime::new(),
            u64::MAX,
            |f| f * 1_000_000,
            0,
            FrameClockConfig::default(),
            1,
        )
        .unwrap();
        let first = clock.ticks().recv().unwrap();
        assert_eq!(first.frame, 0);
        drop(clock); // joins; a hang here fails the test by timeout
    }
}
