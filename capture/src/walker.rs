//! The plan walker: one lazy pass over the plan that feeds the journal the
//! pattern of each frame and, on the controller, every LED bus its steps
//! through a bounded channel.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::thread::JoinHandle;

use lightstage_drivers::led::protocol::StepLevels;
use lightstage_drivers::led::{BusSplitter, LedError, StepSource};
use lightstage_patterns::Plan;
use lightstage_schemas::PlanStep;

use super::live::{RecentStep, StepRing};

type LevelsTx = SyncSender<Result<StepLevels, LedError>>;

/// The buses the walker feeds, in the order of `senders`, and the DMX
/// outputs' steps (whole: the outputs patch them into universes).
pub(crate) struct BusFeed {
    pub(crate) splitter: BusSplitter,
    pub(crate) bus_ids: Vec<u16>,
    pub(crate) senders: Vec<LevelsTx>,
    pub(crate) dmx: Option<SyncSender<PlanStep>>,
}

/// One bus's steps from the plan walker, through a bounded channel.
pub(crate) struct ChannelSteps {
    pub(crate) total: u64,
    pub(crate) rx: Receiver<Result<StepLevels, LedError>>,
    pub(crate) bus: u16,
}

impl StepSource for ChannelSteps {
    fn total(&self) -> u64 {
        self.total
    }
    fn next_step(&mut self) -> Result<StepLevels, LedError> {
        self.rx.recv().unwrap_or_else(|_| {
            Err(LedError::Stopped {
                bus: self.bus,
                message: "the plan walker stopped".into(),
            })
        })
    }
}

/// A running walker and the patterns it has walked but the journal has
/// not used yet.
pub(crate) struct Walker {
    thread: JoinHandle<()>,
    stop: Arc<AtomicBool>,
    patterns_rx: Receiver<(u64, u32)>,
    /// (frame, pattern) in frame order, at most `2 * window` of them.
    pub(crate) patterns: VecDeque<(u64, u32)>,
    window: usize,
}

impl Walker {
    /// Starts the walk; `window` bounds every channel (the patterns get
    /// four times as many slots as a bus).
    pub(crate) fn start(
        plan: Arc<Plan>,
        buses: Option<BusFeed>,
        window: usize,
        ring: Arc<StepRing>,
    ) -> Result<Self, String> {
        // Ahead of the trigger by at most the pattern channel and queue
        // and one bus channel: the ring holds the frame just triggered.
        ring.reset(window * 8 + 16);
        let (pattern_tx, patterns_rx) = mpsc::sync_channel::<(u64, u32)>(window * 4);
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("plan-walker".into())
                .spawn(move || walk(&plan, buses, &pattern_tx, &stop, &ring))
                .map_err(|e| format!("cannot start the plan walker thread: {e}"))?
        };
        Ok(Self {
            thread,
            stop,
            patterns_rx,
            patterns: VecDeque::new(),
            window,
        })
    }

    /// Tops up the pattern queue from the walker without waiting.
    pub(crate) fn refill(&mut self) {
        while self.patterns.len() < self.window * 2 {
            match self.patterns_rx.try_recv() {
                Ok(p) => self.patterns.push_back(p),
                Err(_) => break,
            }
        }
    }

    /// Stops the walk (a bus channel it is blocked on is closed by the
    /// bus threads ending) and waits for it.
    pub(crate) fn join(self) {
        self.stop.store(true, Ordering::Relaxed);
        drop(self.patterns_rx);
        let _ = self.thread.join();
    }
}

fn walk(
    plan: &Plan,
    buses: Option<BusFeed>,
    patterns: &SyncSender<(u64, u32)>,
    stop: &AtomicBool,
    ring: &StepRing,
) {
    let mut fully_lit: Option<Arc<[u32]>> = None;
    for (i, step) in plan.steps().enumerate() {
        if stop.load(Ordering::Relaxed) || patterns.send((step.frame, step.pattern)).is_err() {
            return;
        }
        ring.push(recent(&step, &mut fully_lit));
        let Some(feed) = &buses else { continue };
        if let Some(dmx) = &feed.dmx
            && dmx.send(step.clone()).is_err()
        {
            return;
        }
        match feed.splitter.split(i, &step) {
            Ok(per_bus) => {
                for (bus, levels) in per_bus {
                    let Some(k) = feed.bus_ids.iter().position(|b| *b == bus) else {
                        continue;
                    };
                    if feed.senders[k].send(Ok(levels)).is_err() {
                        return;
                    }
                }
            }
            Err(e) => {
                let message = e.to_string();
                for (s, bus) in feed.senders.iter().zip(&feed.bus_ids) {
                    let _ = s.send(Err(LedError::Stopped {
                        bus: *bus,
                        message: message.clone(),
                    }));
                }
                return;
            }
        }
    }
}

/// The step for the ring; every fully-lit step shares one light list.
fn recent(step: &lightstage_schemas::PlanStep, fully_lit: &mut Option<Arc<[u32]>>) -> RecentStep {
    let lights = match (step.kind, fully_lit.as_ref()) {
        (lightstage_schemas::StepKind::FullyLit, Some(l)) if **l == *step.lights => Arc::clone(l),
        (lightstage_schemas::StepKind::FullyLit, _) => {
            let l: Arc<[u32]> = Arc::from(step.lights.as_slice());
            *fully_lit = Some(Arc::clone(&l));
            l
        }
        _ => Arc::from(step.lights.as_slice()),
    };
    RecentStep {
        frame: step.frame,
        kind: step.kind,
        pattern: step.pattern,
        lights,
        level: step.levels.first().copied().unwrap_or(0.0),
    }
}
