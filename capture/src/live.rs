//! What the console sees of a running take: every camera's counters and
//! condition, the write rate, and the steps just walked (so that the frame
//! just triggered can name its lights). The control thread publishes them
//! with each progress tick; nothing here is on a camera's per-frame path.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lightstage_schemas::{CameraCondition, CameraCounters, NodeCameraProgress, StepKind};

use super::journal::Journal;

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A step as the plan walker walked it: its lit lights at one level.
#[derive(Debug, Clone, PartialEq)]
pub struct RecentStep {
    pub frame: u64,
    pub kind: StepKind,
    pub pattern: u32,
    pub lights: Arc<[u32]>,
    pub level: f32,
}

/// The last steps the plan walker walked. The walker runs ahead of the
/// trigger by at most its channels' capacity, so a ring a little larger
/// holds the frame just triggered.
#[derive(Debug, Default)]
pub struct StepRing {
    steps: Mutex<VecDeque<RecentStep>>,
    capacity: AtomicU64,
}

impl StepRing {
    /// Empties the ring and bounds it to `capacity` steps.
    pub(crate) fn reset(&self, capacity: usize) {
        let mut steps = lock(&self.steps);
        steps.clear();
        steps.shrink_to(capacity);
        self.capacity.store(capacity as u64, Ordering::Relaxed);
    }

    pub(crate) fn push(&self, step: RecentStep) {
        let capacity = self.capacity.load(Ordering::Relaxed) as usize;
        if capacity == 0 {
            return;
        }
        let mut steps = lock(&self.steps);
        while steps.len() >= capacity {
            steps.pop_front();
        }
        steps.push_back(step);
    }

    /// The step of `frame`, if it is still in the ring.
    pub fn get(&self, frame: u64) -> Option<RecentStep> {
        let steps = lock(&self.steps);
        let first = steps.front()?.frame;
        let k = usize::try_from(frame.checked_sub(first)?).ok()?;
        steps.get(k).filter(|s| s.frame == frame).cloned()
    }
}

/// The live view of one run.
#[derive(Debug, Default)]
pub struct Live {
    /// Triggers fired so far (the frame just triggered is one less).
    pub(crate) triggered: AtomicU64,
    pub(crate) steps: Arc<StepRing>,
    cameras: Mutex<Vec<CameraCounters>>,
    /// The session's fully-lit cadence, for the dome view.
    pub(crate) fully_lit_every: AtomicU64,
}

impl Live {
    pub fn triggered(&self) -> u64 {
        self.triggered.load(Ordering::Relaxed)
    }
    pub fn fully_lit_every(&self) -> u32 {
        u32::try_from(self.fully_lit_every.load(Ordering::Relaxed)).unwrap_or(u32::MAX)
    }
    pub fn step(&self, frame: u64) -> Option<RecentStep> {
        self.steps.get(frame)
    }
    /// Every camera's counters as last published.
    pub fn cameras(&self) -> Vec<CameraCounters> {
        lock(&self.cameras).clone()
    }
    pub(crate) fn publish_cameras(&self, cameras: Vec<CameraCounters>) {
        *lock(&self.cameras) = cameras;
    }
}

/// Bytes per second over about the last second, from cumulative samples.
#[derive(Debug, Default)]
pub(crate) struct RateWindow {
    samples: VecDeque<(Instant, u64)>,
}

/// The span the write rate is measured over.
pub(crate) const RATE_WINDOW: Duration = Duration::from_secs(1);

impl RateWindow {
    /// Adds the cumulative `bytes` at `now`; the rate since the oldest
    /// sample still inside the window (0 until two samples span time).
    pub(crate) fn sample(&mut self, now: Instant, bytes: u64) -> f64 {
        self.samples.push_back((now, bytes));
        while self.samples.len() > 2
            && self
                .samples
                .get(1)
                .is_some_and(|(t, _)| now.duration_since(*t) >= RATE_WINDOW)
        {
            self.samples.pop_front();
        }
        let (t0, b0) = self.samples[0];
        let dt = now.duration_since(t0).as_secs_f64();
        if dt <= 0.0 {
            return 0.0;
        }
        bytes.saturating_sub(b0) as f64 / dt
    }
}

/// What decides a camera's condition while the take captures.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Thresholds {
    /// Frames triggered so far.
    pub(crate) triggered: u64,
    /// Behind by more than this many frames is `behind` (a second's worth).
    pub(crate) behind_frames: u64,
    /// Silent this long while frames are due is `stalled`.
    pub(crate) stalled_after: Duration,
    /// The take has ended: the counters are final.
    pub(crate) ended: bool,
}

fn condition(
    t: Thresholds,
    last_frame: Option<u64>,
    age: Option<Duration>,
    incomplete: bool,
) -> CameraCondition {
    if t.ended {
        return if incomplete {
            CameraCondition::Incomplete
        } else {
            CameraCondition::Ok
        };
    }
    let Some(last) = last_frame else {
        return CameraCondition::Waiting;
    };
    let behind = t.triggered.saturating_sub(last + 1);
    if behind > 0 && age.is_some_and(|a| a >= t.stalled_after) {
        CameraCondition::Stalled
    } else if behind > t.behind_frames {
        CameraCondition::Behind
    } else {
        CameraCondition::Ok
    }
}

/// This host's cameras, from the journal.
pub(crate) fn local_counters(journal: &Journal, t: Thresholds) -> Vec<CameraCounters> {
    journal
        .cameras
        .iter()
        .zip(&journal.tally)
        .map(|(camera, tally)| {
            let last_frame = journal.newest.get(camera).copied();
            let age = journal.heard.get(camera).map(Instant::elapsed);
            CameraCounters {
                camera: *camera,
                node: None,
                frames_captured: tally.ok,
                frames_missing: tally.missing,
                frames_mismatched: tally.mismatched,
                last_frame,
                last_frame_age_ms: age.map(|a| u64::try_from(a.as_millis()).unwrap_or(u64::MAX)),
                condition: condition(t, last_frame, age, tally.missing + tally.mismatched > 0),
            }
        })
        .collect()
}

/// A capture node's cameras as it last reported them.
#[derive(Debug, Clone)]
pub(crate) struct NodeCameras {
    pub(crate) node: String,
    pub(crate) cameras: Vec<u32>,
    /// `None`: the node has not answered yet.
    pub(crate) progress: Option<Vec<NodeCameraProgress>>,
    pub(crate) lost: bool,
}

/// A capture node's cameras. Their age is the node's, which the controller
/// does not know, so a silent node camera is `behind`, not `stalled`;
/// a lost node's cameras are `stalled` until the take ends.
pub(crate) fn node_counters(n: &NodeCameras, t: Thresholds) -> Vec<CameraCounters> {
    n.cameras
        .iter()
        .map(|camera| {
            let p = n
                .progress
                .as_ref()
                .and_then(|p| p.iter().find(|c| c.camera == *camera));
            let condition = match p {
                _ if n.lost && !t.ended => CameraCondition::Stalled,
                None if !t.ended => CameraCondition::Unknown,
                // Ended without a report: no frame counted missing.
                None => condition(t, None, None, false),
                Some(p) => condition(
                    t,
                    p.last_frame,
                    None,
                    p.frames_missing + p.frames_mismatched > 0,
                ),
            };
            CameraCounters {
                camera: *camera,
                node: Some(n.node.clone()),
                frames_captured: p.map_or(0, |p| p.frames_captured),
                frames_missing: p.map_or(0, |p| p.frames_missing),
                frames_mismatched: p.map_or(0, |p| p.frames_mismatched),
                last_frame: p.and_then(|p| p.last_frame),
                last_frame_age_ms: None,
                condition,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(frame: u64) -> RecentStep {
        RecentStep {
            frame,
            kind: StepKind::Pattern,
            pattern: 1,
            lights: Arc::from(vec![frame as u32]),
            level: 1.0,
        }
    }

    #[test]
    fn the_ring_keeps_the_newest_steps_and_finds_them_by_frame() {
        let ring = StepRing::default();
        ring.push(step(0));
        assert_eq!(ring.get(0), None, "an unset ring keeps nothing");
        ring.reset(4);
        for f in 0..10 {
            ring.push(step(f));
        }
        assert_eq!(ring.get(5), None);
        assert_eq!(ring.get(6).map(|s| s.frame), Some(6));
        assert_eq!(ring.get(9).map(|s| s.lights[0]), Some(9));
        assert_eq!(ring.get(10), None);
        assert_eq!(ring.get(u64::MAX), None);
    }

    #[test]
    fn the_rate_is_over_the_last_second_of_samples() {
        let mut w = RateWindow::default();
        let t0 = Instant::now();
        assert_eq!(w.sample(t0, 0), 0.0);
        let ms = |n| t0 + Duration::from_millis(n);
        assert!((w.sample(ms(500), 500) - 1000.0).abs() < 1e-9);
        // A burst then silence: after a second without writes the rate is 0.
        w.sample(ms(1000), 10_000);
        for n in 1..=12 {
            w.sample(ms(1000 + n * 250), 10_000);
        }
        assert_eq!(w.sample(ms(4250), 10_000), 0.0);
        assert!(w.samples.len() <= 6, "{} samples kept", w.samples.len());
    }

    #[test]
    fn conditions_follow_the_trigger() {
        let t = Thresholds {
            triggered: 200,
            behind_frames: 90,
            stalled_after: Duration::from_millis(500),
            ended: false,
        };
        let fresh = Some(Duration::from_millis(5));
        let old = Some(Duration::from_secs(2));
        assert_eq!(condition(t, None, None, false), CameraCondition::Waiting);
        assert_eq!(condition(t, Some(199), fresh, false), CameraCondition::Ok);
        assert_eq!(condition(t, Some(199), old, false), CameraCondition::Ok);
        assert_eq!(condition(t, Some(150), fresh, true), CameraCondition::Ok);
        assert_eq!(
            condition(t, Some(100), fresh, false),
            CameraCondition::Behind
        );
        assert_eq!(
            condition(t, Some(150), old, false),
            CameraCondition::Stalled
        );
        let ended = Thresholds { ended: true, ..t };
        assert_eq!(condition(ended, Some(199), old, false), CameraCondition::Ok);
        assert_eq!(
            condition(ended, None, None, true),
            CameraCondition::Incomplete
        );
    }
}
