//! The take's step journal: a step is journaled once every camera reported
//! it or moved past it, or once later triggers show it will not come.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use lightstage_schemas::{CameraFrameStatus, StepRecord, TimeSource};

use super::frames::FrameReport;
use lightstage_take::{TakeError, TakeWriter};

/// Step statuses collected until a step can be journaled.
pub(crate) struct PendingStep {
    cameras: BTreeMap<u32, CameraFrameStatus>,
}

/// Which unreported frames the journal may give up on: those of steps
/// below `below` whose camera has been silent for `silent_after`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Settle {
    pub(crate) below: u64,
    pub(crate) silent_after: Duration,
}

/// One camera's journaled frames, by status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tally {
    pub ok: u64,
    pub missing: u64,
    pub mismatched: u64,
}

impl Tally {
    fn add(&mut self, status: CameraFrameStatus) {
        match status {
            CameraFrameStatus::Ok => self.ok += 1,
            CameraFrameStatus::Missing => self.missing += 1,
            CameraFrameStatus::Mismatch => self.mismatched += 1,
        }
    }
}

pub(crate) struct Journal {
    pub(crate) cameras: Vec<u32>,
    /// Per camera, in the order of `cameras`: `total`, split up.
    pub(crate) tally: Vec<Tally>,
    /// The newest frame each camera reported: a camera's frames arrive in
    /// trigger order, so any older frame it has not reported never will.
    pub(crate) newest: BTreeMap<u32, u64>,
    /// When each camera last reported a frame, and any camera did: a
    /// camera that lags but still delivers is never given up on.
    pub(crate) heard: BTreeMap<u32, Instant>,
    started: Instant,
    pub(crate) last_any: Instant,
    pending: BTreeMap<u64, PendingStep>,
    pub(crate) next: u64,
    /// Camera-frames of journaled steps, by status: what the take holds,
    /// so that they always sum to the journaled steps times the cameras.
    pub(crate) total: Tally,
}

impl Journal {
    pub(crate) fn new(cameras: Vec<u32>) -> Self {
        Self {
            tally: vec![Tally::default(); cameras.len()],
            cameras,
            newest: BTreeMap::new(),
            heard: BTreeMap::new(),
            started: Instant::now(),
            last_any: Instant::now(),
            pending: BTreeMap::new(),
            next: 0,
            total: Tally::default(),
        }
    }

    pub(crate) fn report(&mut self, r: FrameReport) {
        let newest = self.newest.entry(r.camera).or_insert(r.frame);
        *newest = (*newest).max(r.frame);
        let now = Instant::now();
        self.heard.insert(r.camera, now);
        self.last_any = now;
        if r.frame < self.next {
            return; // already journaled as missing: the frame came too late
        }
        self.pending
            .entry(r.frame)
            .or_insert_with(|| PendingStep {
                cameras: BTreeMap::new(),
            })
            .cameras
            .insert(r.camera, r.status);
    }

    /// Journals every step in order whose cameras have all reported it or
    /// moved past it, or that is older than `settled_below` for the cameras
    /// silent for `silent_after` (they are not coming back for it).
    pub(crate) fn flush(
        &mut self,
        writer: &mut TakeWriter,
        plan_t_ns: impl Fn(u64) -> u64,
        patterns: &mut VecDeque<(u64, u32)>,
        trigger_t_ns: &BTreeMap<u64, (u64, TimeSource)>,
        settle: Settle,
        limit: u64,
    ) -> Result<(), TakeError> {
        let Settle {
            below: settled_below,
            silent_after,
        } = settle;
        while self.next < limit {
            let f = self.next;
            let reported = self.pending.get(&f).map(|p| &p.cameras);
            let settled = self.cameras.iter().all(|c| {
                reported.is_some_and(|r| r.contains_key(c))
                    || self.newest.get(c).is_some_and(|n| *n > f)
                    || (f < settled_below
                        && self.heard.get(c).unwrap_or(&self.started).elapsed() >= silent_after)
            });
            if !settled {
                break;
            }
            let got = self.pending.get(&f).map(|p| &p.cameras);
            let status_of = |c: &u32| {
                let status = got.and_then(|g| g.get(c)).copied();
                status.unwrap_or(CameraFrameStatus::Missing)
            };
            while patterns.front().is_some_and(|(pf, _)| *pf < f) {
                patterns.pop_front();
            }
            // A step's pattern is never guessed: one the walker has not
            // handed over yet waits (at the take's end, `journal_rest`
            // takes the patterns from the plan itself).
            let Some(pattern) = patterns.front().filter(|(pf, _)| *pf == f).map(|(_, p)| *p) else {
                break;
            };
            let (t_ns, t_source) = trigger_t_ns
                .get(&f)
                .copied()
                .unwrap_or_else(|| (plan_t_ns(f), TimeSource::Planned));
            // The compact form: only the cameras not ok, and their count.
            let statuses = self.cameras.iter().map(|c| (*c, status_of(c)));
            let mut record = StepRecord::compact(f, t_ns, pattern, statuses);
            record.t_source = Some(t_source);
            writer.append_step(&record)?;
            // Counted once the record is in the journal: a step whose line
            // could not be written is tried again, not counted again.
            for (tally, c) in self.tally.iter_mut().zip(&self.cameras) {
                let status = status_of(c);
                tally.add(status);
                self.total.add(status);
            }
            self.pending.remove(&f);
            self.next += 1;
        }
        Ok(())
    }
}
