//! One pass over a plan: its statistics and its limit checks.

use std::collections::VecDeque;

use lightstage_schemas::{LimitsChecked, PlanSummary, StepKind};

use crate::error::{LimitViolation, PlanError};
use crate::geom::{Vec3, angle, mean_direction};
use crate::plan::Plan;
use crate::rng::Rng;

/// Numerical rank of a growing set of rows, by modified Gram-Schmidt with
/// one re-orthogonalisation pass ("twice is enough"), in f64.
#[derive(Debug)]
pub(crate) struct RankTracker {
    basis: Vec<Vec<f64>>,
    dim: usize,
    scratch: Vec<f64>,
}

/// A row whose remainder after projection is below this fraction of its
/// norm is taken as dependent.
const RANK_TOLERANCE: f64 = 1e-9;

impl RankTracker {
    pub(crate) fn new(dim: usize) -> Self {
        Self {
            basis: Vec::new(),
            dim,
            scratch: vec![0.0; dim],
        }
    }

    pub(crate) fn rank(&self) -> usize {
        self.basis.len()
    }

    pub(crate) fn is_full(&self) -> bool {
        self.basis.len() == self.dim
    }

    /// Adds the row that is `value` at `cols` and zero elsewhere.
    pub(crate) fn add_sparse(&mut self, cols: &[usize], value: f64) {
        if self.is_full() {
            return;
        }
        self.scratch.iter_mut().for_each(|x| *x = 0.0);
        for &c in cols {
            self.scratch[c] += value;
        }
        let norm0 = self.scratch.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm0 == 0.0 {
            return;
        }
        for _ in 0..2 {
            for b in &self.basis {
                let d: f64 = b.iter().zip(&self.scratch).map(|(x, y)| x * y).sum();
                for (s, x) in self.scratch.iter_mut().zip(b) {
                    *s -= d * x;
                }
            }
        }
        let norm = self.scratch.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > RANK_TOLERANCE * norm0 {
            self.basis
                .push(self.scratch.iter().map(|x| x / norm).collect());
        }
    }
}

/// Frames the statistics walk covers once the limits are proved by bounds:
/// under half a second of walking in a release build, so a 24-hour take at
/// 1000 fps (86.4 M frames) summarizes in bounded time. Shorter takes are
/// walked whole.
pub const STATISTICS_FRAMES: u64 = 1 << 19;

/// Relative slack on a bound computed from summed watts: a Random set sums
/// its lights in ascending order, the bound its `k` largest in descending
/// order, and two f64 sums of the same terms may differ in the last bits.
const BOUND_SLACK: f64 = 1e-12;

/// Worst cases over every frame of a take, in the walk's own units, so that
/// a bound within a limit means no walked frame can exceed it.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    /// No light's level exceeds its `max_level` in any frame.
    levels_ok: bool,
    frame_power_w: f64,
    /// Microwatt-frames summed over the heaviest rolling window.
    rolling_sum_uw: u128,
    /// Frames of a rolling window the busiest light can be on.
    on_frames: u64,
}

/// Integer microwatts, so that window sums never drift over long takes.
fn micro_watts(w: f64) -> u64 {
    (w * 1e6).round() as u64
}

/// A rolling window of the last `len` frames: their power and their lit
/// pattern lights, with per-light on-counts and a histogram of those counts
/// so that the busiest light is known without a scan.
#[derive(Debug)]
struct Window {
    len: usize,
    power_uw: VecDeque<u64>,
    power_sum_uw: u64,
    /// Pattern lights lit in each frame of the window (empty for fully lit).
    lit: VecDeque<Vec<usize>>,
    fully_lit_in_window: usize,
    fully_lit_flags: VecDeque<bool>,
    on_count: Vec<usize>,
    count_hist: Vec<usize>,
    busiest: usize,
    spare: Vec<Vec<usize>>,
}

impl Window {
    fn new(len: usize, lights: usize) -> Self {
        let mut count_hist = vec![0; len + 2];
        count_hist[0] = lights;
        Self {
            len,
            power_uw: VecDeque::with_capacity(len + 1),
            power_sum_uw: 0,
            lit: VecDeque::with_capacity(len + 1),
            fully_lit_in_window: 0,
            fully_lit_flags: VecDeque::with_capacity(len + 1),
            on_count: vec![0; lights],
            count_hist,
            busiest: 0,
            spare: Vec::new(),
        }
    }

    fn bump(&mut self, light: usize, up: bool) {
        let c = self.on_count[light];
        self.count_hist[c] -= 1;
        let c = if up { c + 1 } else { c - 1 };
        self.on_count[light] = c;
        self.count_hist[c] += 1;
        if up {
            self.busiest = self.busiest.max(c);
        } else {
            while self.busiest > 0 && self.count_hist[self.busiest] == 0 {
                self.busiest -= 1;
            }
        }
    }

    fn push(&mut self, power_uw: u64, fully_lit: bool, pattern_lights: &[usize]) {
        if self.power_uw.len() == self.len {
            self.power_sum_uw -= self.power_uw.pop_front().expect("full window");
            if self.fully_lit_flags.pop_front().expect("full window") {
                self.fully_lit_in_window -= 1;
            }
            let mut old = self.lit.pop_front().expect("full window");
            for &l in &old {
                self.bump(l, false);
            }
            old.clear();
            self.spare.push(old);
        }
        self.power_uw.push_back(power_uw);
        self.power_sum_uw += power_uw;
        self.fully_lit_flags.push_back(fully_lit);
        self.fully_lit_in_window += usize::from(fully_lit);
        let mut entry = self.spare.pop().unwrap_or_default();
        entry.extend_from_slice(pattern_lights);
        for &l in pattern_lights {
            self.bump(l, true);
        }
        self.lit.push_back(entry);
    }

    /// Frames in the window the busiest light is on.
    fn busiest_on_frames(&self) -> usize {
        self.fully_lit_in_window + self.busiest
    }
}

/// Pattern-frame centroids kept for Random's baseline: a uniform sample of
/// this many frames bounds both memory and the final pair sum.
const BASELINE_SAMPLE: usize = 1024;

/// The mean angle between the light centroids of two distinct pattern frames
/// drawn at random from the plan. Exact for fixed tables (OLAT, Group), from
/// each pattern's centroid and use count; Random's table grows with the take,
/// so it keeps a uniform sample of pattern frames (reservoir sampling with its
/// own seeded generator, so the plan's draws are untouched).
#[derive(Debug)]
struct PairBaseline {
    /// Centroid and uses of each pattern index (fixed tables only).
    by_pattern: Vec<(Option<Vec3>, u64)>,
    sample: Vec<Vec3>,
    sampled_frames: u64,
    rng: Rng,
}

impl PairBaseline {
    fn new(fixed_patterns: Option<usize>, seed: u64) -> Self {
        Self {
            by_pattern: vec![(None, 0); fixed_patterns.map_or(0, |p| p + 1)],
            sample: Vec::new(),
            sampled_frames: 0,
            rng: Rng::new(seed ^ 0x5eed_ba5e_11e5_0001),
        }
    }

    fn add(&mut self, pattern: usize, centroid: Vec3) {
        if let Some(entry) = self.by_pattern.get_mut(pattern) {
            *entry = (Some(centroid), entry.1 + 1);
            return;
        }
        self.sampled_frames += 1;
        if self.sample.len() < BASELINE_SAMPLE {
            self.sample.push(centroid);
        } else {
            let j = self.rng.below(self.sampled_frames as usize);
            if j < BASELINE_SAMPLE {
                self.sample[j] = centroid;
            }
        }
    }

    /// Mean angle in radians over pairs of distinct frames; 0 with fewer than two.
    fn mean_rad(&self) -> f64 {
        let weighted: Vec<(Vec3, f64)> = self
            .by_pattern
            .iter()
            .filter_map(|&(c, n)| Some((c?, n as f64)))
            .chain(self.sample.iter().map(|&c| (c, 1.0)))
            .collect();
        let frames: f64 = weighted.iter().map(|w| w.1).sum();
        if frames < 2.0 {
            return 0.0;
        }
        let mut sum = 0.0;
        for (i, &(a, na)) in weighted.iter().enumerate() {
            for &(b, nb) in &weighted[i + 1..] {
                sum += 2.0 * na * nb * angle(a, b);
            }
        }
        sum / (frames * (frames - 1.0))
    }
}

impl Plan {
    /// Worst-case bounds of the take, in O(lights + groups) without a walk.
    ///
    /// In any `w`-frame window (`w` the rolling window, at most the take)
    /// at most `ceil(w / fully_lit_every)` frames are fully lit; every other
    /// frame is a pattern frame no heavier than the family's heaviest. A
    /// cycle has `P` pattern frames and lights each light at most `m` times
    /// (`Plan::max_lit_per_cycle`); `w` consecutive pattern frames touch at
    /// most `ceil(w / P) + 1` cycles, so a light is on in at most the
    /// fully-lit frames plus `m (ceil(w / P) + 1)` of them, and never more
    /// than `w`.
    fn bounds(&self, window_frames: u64) -> Bounds {
        let cfg = self.config();
        let every = u64::from(cfg.fully_lit_every);
        let w = window_frames.min(self.frames);
        let has_fully = every != 0 && self.frames > 0;
        let has_pattern = self.pattern_frame_count() > 0;
        let fully_in_window = if every == 0 { 0 } else { w.div_ceil(every) };
        let fully_w = f64::from(cfg.fully_lit_level) * self.watts.iter().sum::<f64>();
        let pattern_w = if has_pattern {
            f64::from(cfg.pattern_level) * self.worst_pattern_watts() * (1.0 + BOUND_SLACK)
        } else {
            0.0
        };
        let over = |level: f32| self.max_level.iter().any(|&m| level > m);
        let levels_ok =
            !(has_fully && over(cfg.fully_lit_level) || has_pattern && over(cfg.pattern_level));
        let pattern_slots = w.saturating_sub(fully_in_window);
        let rolling_sum_uw = u128::from(fully_in_window)
            * u128::from(micro_watts(fully_w.max(pattern_w)))
            + u128::from(pattern_slots) * u128::from(micro_watts(pattern_w));
        let per_cycle = self.patterns_per_cycle() as u64;
        let pattern_on = if has_pattern {
            w.min(self.max_lit_per_cycle() * (w.div_ceil(per_cycle) + 1))
        } else {
            0
        };
        Bounds {
            levels_ok,
            frame_power_w: if has_fully { fully_w } else { 0.0 }.max(pattern_w),
            rolling_sum_uw,
            on_frames: w.min(fully_in_window + pattern_on),
        }
    }

    /// Checks every limit and returns the plan's statistics.
    ///
    /// The limits are first bounded from the family's worst frames
    /// (`Plan::bounds`); when every bound is within its limit no frame can
    /// break one, and the statistics are walked over the first
    /// [`STATISTICS_FRAMES`] frames only (`limits_checked: bound`).
    /// Otherwise every frame is walked and checked, and the first frame that
    /// breaks a limit is an error naming it (`limits_checked: walk`).
    pub fn summarize(&self) -> Result<PlanSummary, PlanError> {
        let cfg = self.config();
        let n = self.light_ids().len();
        let exposure_ns = u128::from(cfg.exposure_us) * 1000;
        let mhz = u128::from(self.fps_mhz);
        // Frames in the rolling window, at least one.
        let window_frames =
            ((u128::from(self.limits.rolling_window_ns) * mhz / 1_000_000_000_000) as usize).max(1);
        let window_ns = window_frames as f64 * 1e12 / mhz as f64;
        let window_ms = window_ns / 1e6;
        // Energy over the window / window time, for power in microwatts.
        let avg_w = |sum_uw: u64| sum_uw as f64 * 1e-6 * exposure_ns as f64 / window_ns;
        let duty_of = |on_frames: usize| on_frames as f64 * exposure_ns as f64 / window_ns;

        let fully_lit_level = f64::from(cfg.fully_lit_level);
        let pattern_level = f64::from(cfg.pattern_level);
        let fully_lit_power = fully_lit_level * self.watts.iter().sum::<f64>();
        let fully_lit_over_max = (0..n).find(|&i| cfg.fully_lit_level > self.max_level[i]);

        let bounds = self.bounds(window_frames as u64);
        let bound_rolling = bounds.rolling_sum_uw as f64 * 1e-6 * exposure_ns as f64 / window_ns;
        let bound_duty = duty_of(bounds.on_frames as usize);
        let proved = bounds.levels_ok
            && bounds.frame_power_w <= self.limits.max_frame_power_w
            && bound_rolling <= self.limits.max_rolling_power_w
            && bound_duty <= self.limits.max_led_duty;
        let walk_frames = if proved {
            self.frames.min(STATISTICS_FRAMES)
        } else {
            self.frames
        };
        let mut walked = 0u64;

        let mut uses = vec![0u64; n];
        let mut rank = RankTracker::new(n);
        // Random numbers its patterns by first use, so only fixed tables can
        // repeat one; sized once, so the pass holds no per-frame state.
        let mut seen_pattern = vec![false; self.fixed_pattern_count().map_or(0, |p| p + 1)];
        let mut prev_centroid: Option<Vec3> = None;
        let mut baseline = PairBaseline::new(self.fixed_pattern_count(), cfg.seed);
        let (mut angle_sum, mut angle_count) = (0.0f64, 0u64);
        let mut prev_stratum = None;
        let mut same_stratum_repeats = 0u64;
        let mut peak_power: f64 = 0.0;
        let mut energy_uw_frames: u128 = 0;
        let mut max_rolling: f64 = 0.0;
        let mut max_duty: f64 = 0.0;
        let mut window = Window::new(window_frames, n);

        let limit = |frame, violation| PlanError::Limit { frame, violation };
        let mut steps = self.steps();
        while walked < walk_frames {
            let Some(step) = steps.advance() else { break };
            walked += 1;
            let lit = steps.lit();
            let power = match step.kind {
                StepKind::FullyLit => {
                    if let Some(i) = fully_lit_over_max {
                        return Err(limit(
                            step.frame,
                            LimitViolation::Level {
                                light: self.light_ids()[i],
                                level: cfg.fully_lit_level,
                                max: self.max_level[i],
                            },
                        ));
                    }
                    fully_lit_power
                }
                StepKind::Pattern => {
                    if let Some(&i) = lit.iter().find(|&&i| cfg.pattern_level > self.max_level[i]) {
                        return Err(limit(
                            step.frame,
                            LimitViolation::Level {
                                light: self.light_ids()[i],
                                level: cfg.pattern_level,
                                max: self.max_level[i],
                            },
                        ));
                    }
                    for &i in lit {
                        uses[i] += 1;
                    }
                    let p = step.pattern as usize;
                    if !rank.is_full() {
                        let new = seen_pattern
                            .get_mut(p)
                            .is_none_or(|seen| !std::mem::replace(seen, true));
                        if new {
                            rank.add_sparse(lit, pattern_level);
                        }
                    }
                    if let Some(c) = mean_direction(lit.iter().map(|&i| self.dirs[i])) {
                        if let Some(prev) = prev_centroid {
                            angle_sum += angle(prev, c);
                            angle_count += 1;
                        }
                        prev_centroid = Some(c);
                        baseline.add(p, c);
                    }
                    if step.stratum == prev_stratum {
                        same_stratum_repeats += 1;
                    }
                    prev_stratum = step.stratum;
                    pattern_level * lit.iter().map(|&i| self.watts[i]).sum::<f64>()
                }
            };
            if power > self.limits.max_frame_power_w {
                return Err(limit(
                    step.frame,
                    LimitViolation::FramePower {
                        watts: power,
                        max: self.limits.max_frame_power_w,
                    },
                ));
            }
            peak_power = peak_power.max(power);
            let power_uw = micro_watts(power);
            energy_uw_frames += u128::from(power_uw);
            let fully = step.kind == StepKind::FullyLit;
            window.push(power_uw, fully, if fully { &[] } else { lit });
            let rolling = avg_w(window.power_sum_uw);
            if rolling > self.limits.max_rolling_power_w {
                return Err(limit(
                    step.frame,
                    LimitViolation::RollingPower {
                        watts: rolling,
                        max: self.limits.max_rolling_power_w,
                        window_ms,
                    },
                ));
            }
            max_rolling = max_rolling.max(rolling);
            let duty = duty_of(window.busiest_on_frames());
            if duty > self.limits.max_led_duty {
                let busiest = (0..n)
                    .max_by_key(|&i| window.on_count[i])
                    .expect("at least one light");
                return Err(limit(
                    step.frame,
                    LimitViolation::LedDuty {
                        light: self.light_ids()[busiest],
                        duty,
                        max: self.limits.max_led_duty,
                        window_ms,
                    },
                ));
            }
            max_duty = max_duty.max(duty);
        }

        let frames = self.frames;
        let fps = self.fps_mhz as f64 / 1000.0;
        let per_cycle = self.patterns_per_cycle() as u64;
        let cycle_frames = self.cycle_frames();
        let consecutive_rad = if angle_count == 0 {
            0.0
        } else {
            angle_sum / angle_count as f64
        };
        let random_pair_rad = baseline.mean_rad();
        Ok(PlanSummary {
            pattern: cfg.pattern.name(),
            seed: cfg.seed,
            frames,
            fps,
            duration_s: frames as f64 / fps,
            fully_lit_every: cfg.fully_lit_every,
            cycle_frames,
            cycle_s: cycle_frames as f64 / fps,
            patterns_per_cycle: per_cycle as u32,
            cycles_complete: self.pattern_frame_count() / per_cycle,
            lights: n as u32,
            strata: self.strata().len() as u32,
            stratum_sizes: self.strata().iter().map(|s| s.len() as u32).collect(),
            rank: rank.rank() as u32,
            light_use_min: uses.iter().copied().min().unwrap_or(0),
            light_use_max: uses.iter().copied().max().unwrap_or(0),
            light_uses: self
                .light_ids()
                .iter()
                .copied()
                .zip(uses.iter().copied())
                .collect(),
            mean_consecutive_angle_deg: consecutive_rad.to_degrees(),
            mean_random_pair_angle_deg: random_pair_rad.to_degrees(),
            consecutive_spread_ratio: if random_pair_rad > 0.0 {
                consecutive_rad / random_pair_rad
            } else {
                0.0
            },
            same_stratum_repeats,
            flash_hz: self.flash_hz(),
            peak_power_w: peak_power,
            mean_power_w: energy_uw_frames as f64 * 1e-6 * exposure_ns as f64 * mhz as f64
                / 1e12
                / walked as f64,
            max_rolling_power_w: max_rolling,
            max_led_duty: max_duty,
            warnings: self.warnings.clone(),
            statistics_frames: walked,
            limits_checked: if proved {
                LimitsChecked::Bound
            } else {
                LimitsChecked::Walk
            },
            bound_peak_power_w: bounds.frame_power_w,
            bound_rolling_power_w: bound_rolling,
            bound_led_duty: bound_duty,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_of_dependent_rows() {
        let mut r = RankTracker::new(4);
        r.add_sparse(&[0, 1], 1.0);
        r.add_sparse(&[2, 3], 1.0);
        r.add_sparse(&[0, 1, 2, 3], 0.5);
        assert_eq!(r.rank(), 2);
        r.add_sparse(&[0], 1.0);
        r.add_sparse(&[2], 1.0);
        assert_eq!(r.rank(), 4);
        assert!(r.is_full());
    }

    #[test]
    fn zero_rows_add_nothing() {
        let mut r = RankTracker::new(3);
        r.add_sparse(&[0, 1], 0.0);
        assert_eq!(r.rank(), 0);
    }
}
