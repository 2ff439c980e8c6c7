//! From a dome and a session config to a lazy sequence of steps.

use std::collections::VecDeque;

use lightstage_schemas::{
    DomeCalibration, DomeLimits, PatternKind, PatternTableEntry, PlanStep, SessionConfig, StepKind,
};

use crate::error::PlanError;
use crate::geom::{Vec3, angle, direction_of, mean_direction};
use crate::layout::{group_layout, light_strata};
use crate::rng::Rng;

/// Fully-lit flash rates in this band need an explicit acknowledgement.
pub const PHOTOSENSITIVE_BAND_HZ: (f64, f64) = (3.0, 60.0);

/// What one pattern frame lights.
#[derive(Debug, Clone)]
enum Members {
    /// Member `i` is light `i`.
    Olat,
    /// Member `i` is group `i`, fixed for the dome.
    Groups(Vec<Vec<usize>>),
    /// Members are sets of `k` lights drawn anew each cycle.
    Random { k: usize },
}

/// A validated plan. Iterate it with [`Plan::steps`]; nothing is generated
/// until then, and every pass over it yields the same steps.
#[derive(Debug, Clone)]
pub struct Plan {
    config: SessionConfig,
    pub(crate) limits: DomeLimits,
    /// The session's light ids, ascending; a light's index is its position here.
    light_ids: Vec<u32>,
    pub(crate) dirs: Vec<Vec3>,
    pub(crate) watts: Vec<f64>,
    pub(crate) max_level: Vec<f32>,
    members: Members,
    /// Lights of each stratum.
    light_strata: Vec<Vec<usize>>,
    /// Members of each stratum, for OLAT and Group (Random draws per cycle).
    member_strata: Vec<Vec<usize>>,
    /// Unit mean direction of each stratum's lights.
    stratum_centroids: Vec<Vec3>,
    pub(crate) frames: u64,
    pub(crate) fps_mhz: u64,
    pub(crate) warnings: Vec<String>,
    all_lights: Vec<usize>,
}

impl Plan {
    /// Validates the config against the dome and lays out strata and groups.
    pub fn new(dome: &DomeCalibration, config: &SessionConfig) -> Result<Self, PlanError> {
        config.validate()?;
        dome.validate().map_err(PlanError::Dome)?;
        // Before any per-frame (or per-light) work, so that an absurd length
        // costs nothing.
        check_take_length(config, &config.effective_limits(&dome.limits))?;
        let mut light_ids: Vec<u32> = match &config.lights {
            Some(ids) => ids.clone(),
            None => dome.lights.iter().map(|l| l.id).collect(),
        };
        light_ids.sort_unstable();
        let (first, last) = dome
            .lights
            .iter()
            .fold((u32::MAX, 0), |(a, b), l| (a.min(l.id), b.max(l.id)));
        let lights: Vec<_> = light_ids
            .iter()
            .map(|&id| {
                dome.light(id).ok_or(PlanError::UnknownLight {
                    id,
                    count: dome.lights.len(),
                    first,
                    last,
                })
            })
            .collect::<Result<_, _>>()?;
        check_outputs(dome, &lights, config.fps_millihertz())?;
        if let Some(cams) = &config.cameras
            && let Some(&id) = cams.iter().find(|&&id| dome.camera(id).is_none())
        {
            return Err(PlanError::UnknownCamera {
                id,
                count: dome.cameras.len(),
            });
        }
        let n = lights.len();
        let spec = &config.pattern;
        if (spec.strata as usize) > n {
            return Err(PlanError::FewerLightsThanStrata {
                strata: spec.strata,
                lights: n,
            });
        }
        let k = spec.lights_per_frame() as usize;
        if k == 0 || k > n {
            return Err(PlanError::PatternSize {
                k: spec.k,
                lights: n,
            });
        }
        let dirs: Vec<Vec3> = lights
            .iter()
            .map(|l| direction_of(l.position_mm, l.normal))
            .collect();

        let mut warnings = Vec::new();
        let fully_lit_every = config.fully_lit_every;
        let fps_mhz = config.fps_millihertz();
        let flash_hz = flash_hz(fps_mhz, fully_lit_every);
        let (lo, hi) = PHOTOSENSITIVE_BAND_HZ;
        if (lo..=hi).contains(&flash_hz) {
            if !config.photosensitivity_acknowledged {
                return Err(PlanError::Photosensitivity { flash_hz });
            }
            warnings.push(format!(
                "fully-lit frames flash at {flash_hz} Hz, inside the {lo}-{hi} Hz photosensitive band (acknowledged)"
            ));
        }

        let strata = spec.strata as usize;
        let light_strata = light_strata(&dirs, strata);
        let (members, member_strata, light_strata) = match spec.kind {
            PatternKind::Olat => (Members::Olat, light_strata.clone(), light_strata),
            PatternKind::Random => (Members::Random { k }, Vec::new(), light_strata),
            PatternKind::Group => {
                let layout = group_layout(&dirs, k, strata);
                if layout.strata.len() < strata {
                    warnings.push(format!(
                        "only {} groups of {k}: using {} strata instead of {strata}",
                        layout.groups.len(),
                        layout.strata.len()
                    ));
                }
                let cells: Vec<Vec<usize>> = layout
                    .strata
                    .iter()
                    .map(|gs| {
                        let mut ls: Vec<usize> =
                            gs.iter().flat_map(|&g| layout.groups[g].clone()).collect();
                        ls.sort_unstable();
                        ls.dedup();
                        ls
                    })
                    .collect();
                (Members::Groups(layout.groups), layout.strata, cells)
            }
        };
        let centroids: Vec<Vec3> = light_strata
            .iter()
            .map(|cell| mean_direction(cell.iter().map(|&i| dirs[i])).unwrap_or(dirs[cell[0]]))
            .collect();

        let plan = Self {
            limits: config.effective_limits(&dome.limits),
            watts: lights.iter().map(|l| f64::from(l.watts_at_full)).collect(),
            max_level: lights.iter().map(|l| l.max_level).collect(),
            light_ids,
            dirs,
            members,
            light_strata,
            member_strata,
            stratum_centroids: centroids,
            frames: config.frame_count(),
            fps_mhz,
            warnings,
            all_lights: (0..n).collect(),
            config: config.clone(),
        };
        // Step times must fit u64 nanoseconds (584 years).
        if u128::from(plan.frames) * 1_000_000_000_000 / u128::from(fps_mhz) > u128::from(u64::MAX)
        {
            return Err(PlanError::TooLong {
                frames: plan.frames,
            });
        }
        let patterns = plan.pattern_frame_count();
        if matches!(plan.members, Members::Random { .. }) && patterns >= u64::from(u32::MAX) - 1 {
            return Err(PlanError::TooLong {
                frames: plan.frames,
            });
        }
        Ok(plan)
    }

    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    /// The session's light ids, ascending.
    pub fn light_ids(&self) -> &[u32] {
        &self.light_ids
    }

    /// Unit direction of each session light, from the dome centre.
    pub fn light_directions(&self) -> &[[f64; 3]] {
        &self.dirs
    }

    /// Light indexes of each stratum.
    pub fn strata(&self) -> &[Vec<usize>] {
        &self.light_strata
    }

    /// Light indexes of each group, for Group patterns.
    pub fn groups(&self) -> Option<&[Vec<usize>]> {
        match &self.members {
            Members::Groups(g) => Some(g),
            _ => None,
        }
    }

    /// Frames in the take.
    pub fn frame_count(&self) -> u64 {
        self.frames
    }

    /// Pattern frames in one cycle: every light, group or set once.
    pub fn patterns_per_cycle(&self) -> usize {
        match &self.members {
            Members::Olat => self.light_ids.len(),
            Members::Groups(g) => g.len(),
            Members::Random { k } => self.light_ids.len().div_ceil(*k),
        }
    }

    /// Distinct pattern indexes for a fixed table (OLAT, Group); `None` for
    /// Random, whose table grows with the take.
    pub(crate) fn fixed_pattern_count(&self) -> Option<usize> {
        match &self.members {
            Members::Random { .. } => None,
            _ => Some(self.patterns_per_cycle()),
        }
    }

    /// Frames of one cycle, fully-lit frames included.
    pub fn cycle_frames(&self) -> u64 {
        let p = self.patterns_per_cycle() as u64;
        match self.config.fully_lit_every {
            0 => p,
            every => p + p.div_ceil(u64::from(every) - 1),
        }
    }

    pub fn flash_hz(&self) -> f64 {
        flash_hz(self.fps_mhz, self.config.fully_lit_every)
    }

    pub fn is_fully_lit(&self, frame: u64) -> bool {
        let every = u64::from(self.config.fully_lit_every);
        every != 0 && frame.is_multiple_of(every)
    }

    /// Electrical watts at full level of the heaviest pattern frame the
    /// family can draw: OLAT's largest light, Group's largest group (summed
    /// in the order a step sums it, so the figure is the step's own), and
    /// for Random the `k` largest lights (every Random set has exactly `k`
    /// lights, the short one padded: `Steps::draw_random_sets`).
    pub(crate) fn worst_pattern_watts(&self) -> f64 {
        let max = |it: &mut dyn Iterator<Item = f64>| it.fold(0.0, f64::max);
        match &self.members {
            Members::Olat => max(&mut self.watts.iter().copied()),
            Members::Groups(groups) => max(&mut groups
                .iter()
                .map(|g| g.iter().map(|&i| self.watts[i]).sum::<f64>())),
            Members::Random { k } => {
                let mut w = self.watts.clone();
                w.sort_unstable_by(|a, b| b.total_cmp(a));
                w[..*k].iter().sum()
            }
        }
    }

    /// Most pattern frames of one cycle any light is lit in: once for OLAT;
    /// for Group the number of groups holding it (a remainder group borrows
    /// lights); for Random twice when `k` does not divide the lights (the
    /// short set's padding lights also have a regular set), else once.
    pub(crate) fn max_lit_per_cycle(&self) -> u64 {
        match &self.members {
            Members::Olat => 1,
            Members::Groups(groups) => {
                let mut count = vec![0u64; self.light_ids.len()];
                groups.iter().flatten().for_each(|&i| count[i] += 1);
                count.into_iter().max().unwrap_or(0)
            }
            Members::Random { k } => 1 + u64::from(!self.light_ids.len().is_multiple_of(*k)),
        }
    }

    pub(crate) fn pattern_frame_count(&self) -> u64 {
        match u64::from(self.config.fully_lit_every) {
            0 => self.frames,
            every => self.frames - self.frames.div_ceil(every),
        }
    }

    /// Trigger time of `frame`: exact integer nanoseconds from the frame index.
    pub fn t_ns(&self, frame: u64) -> u64 {
        t_ns(frame, self.fps_mhz)
    }

    /// The steps of the take, generated lazily.
    pub fn steps(&self) -> Steps<'_> {
        Steps::new(self)
    }

    /// The pattern table: index 0 is fully lit, then one entry per distinct
    /// pattern. OLAT and Group tables are fixed; a Random table grows with
    /// the take, since each cycle draws new sets. Collects
    /// [`Self::pattern_table_iter`]; prefer that for long Random takes.
    pub fn pattern_table(&self) -> Vec<PatternTableEntry> {
        self.pattern_table_iter().collect()
    }

    /// The pattern table lazily, one entry at a time, so that writing a long
    /// Random take's table holds O(1) entries (Random's entries come from a
    /// pass over the plan's steps).
    pub fn pattern_table_iter(&self) -> PatternTable<'_> {
        let mut stratum_of = vec![None; self.fixed_pattern_count().unwrap_or(0)];
        for (s, members) in self.member_strata.iter().enumerate() {
            for &m in members {
                stratum_of[m] = Some(s as u32);
            }
        }
        PatternTable {
            plan: self,
            next: 0,
            stratum_of,
            steps: matches!(self.members, Members::Random { .. }).then(|| self.steps()),
        }
    }
}

/// The lazy pattern table of a [`Plan`]; see [`Plan::pattern_table_iter`].
#[derive(Debug)]
pub struct PatternTable<'a> {
    plan: &'a Plan,
    /// Index of the next fixed entry (0 is fully lit).
    next: usize,
    /// Stratum of each fixed member.
    stratum_of: Vec<Option<u32>>,
    /// Random only: the pass its entries come from.
    steps: Option<Steps<'a>>,
}

impl PatternTable<'_> {
    fn entry(&self, index: u32, stratum: Option<u32>, lights: &[usize]) -> PatternTableEntry {
        let level = self.plan.config.pattern_level;
        PatternTableEntry {
            index,
            kind: StepKind::Pattern,
            stratum,
            lights: lights.iter().map(|&i| self.plan.light_ids[i]).collect(),
            levels: vec![level; lights.len()],
        }
    }
}

impl Iterator for PatternTable<'_> {
    type Item = PatternTableEntry;

    fn next(&mut self) -> Option<PatternTableEntry> {
        let plan = self.plan;
        let i = self.next;
        self.next += 1;
        if i == 0 {
            return Some(PatternTableEntry {
                index: 0,
                kind: StepKind::FullyLit,
                stratum: None,
                lights: plan.light_ids.clone(),
                levels: vec![plan.config.fully_lit_level; plan.light_ids.len()],
            });
        }
        let member = i - 1;
        match &plan.members {
            Members::Olat => (member < plan.light_ids.len())
                .then(|| self.entry(i as u32, self.stratum_of[member], &[member])),
            Members::Groups(groups) => groups
                .get(member)
                .map(|ls| self.entry(i as u32, self.stratum_of[member], ls)),
            Members::Random { .. } => {
                let steps = self.steps.as_mut()?;
                let step = loop {
                    let step = steps.advance()?;
                    if step.kind == StepKind::Pattern {
                        break step;
                    }
                };
                let stratum = step.stratum.map(|s| s as u32);
                let steps = self.steps.as_ref().expect("Random has a pass");
                Some(self.entry(step.pattern, stratum, steps.lit()))
            }
        }
    }
}

/// Refuses a take whose `frames / fps` exceeds `max_take_ns` (inclusive),
/// in exact integer arithmetic.
fn check_take_length(config: &SessionConfig, limits: &DomeLimits) -> Result<(), PlanError> {
    let frames = config.frame_count();
    let fps_mhz = config.fps_millihertz();
    if u128::from(frames) * 1_000_000_000_000
        <= u128::from(limits.max_take_ns) * u128::from(fps_mhz)
    {
        return Ok(());
    }
    let fps = fps_mhz as f64 / 1000.0;
    Err(PlanError::TakeTooLong {
        frames,
        fps,
        duration_s: frames as f64 / fps,
        max_ns: limits.max_take_ns,
        max_h: limits.max_take_ns as f64 / 3.6e12,
    })
}

pub(crate) fn flash_hz(fps_mhz: u64, fully_lit_every: u32) -> f64 {
    match fully_lit_every {
        0 => 0.0,
        every => fps_mhz as f64 / 1000.0 / f64::from(every),
    }
}

/// `frame * 1e9 / fps` in integer arithmetic, with fps in millihertz.
pub fn t_ns(frame: u64, fps_mhz: u64) -> u64 {
    (u128::from(frame) * 1_000_000_000_000 / u128::from(fps_mhz)) as u64
}

/// A step as the iterator holds it, before it is turned into ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct RawStep {
    pub(crate) frame: u64,
    pub(crate) kind: StepKind,
    pub(crate) pattern: u32,
    pub(crate) stratum: Option<usize>,
}

/// The lazy step sequence of a [`Plan`].
#[derive(Debug, Clone)]
pub struct Steps<'a> {
    plan: &'a Plan,
    frame: u64,
    rng: Rng,
    /// Stratum of the previous pattern frame.
    last_stratum: Option<usize>,
    /// Light centroids of the most recent pattern frames, newest last.
    recent_centroids: VecDeque<Vec3>,
    /// Members of each stratum not yet used in this cycle.
    remaining: Vec<Vec<usize>>,
    cycle: u64,
    pattern_frames: u64,
    /// This cycle's random sets (Random only).
    random_sets: Vec<Vec<usize>>,
    /// Pattern uses per light so far, to balance Random's padding.
    random_uses: Vec<u64>,
    lit: Vec<usize>,
    candidates: Vec<usize>,
}

impl<'a> Steps<'a> {
    fn new(plan: &'a Plan) -> Self {
        let strata = plan.light_strata.len();
        Self {
            plan,
            frame: 0,
            rng: Rng::new(plan.config.seed),
            last_stratum: None,
            recent_centroids: VecDeque::with_capacity(plan.config.pattern.history as usize + 1),
            remaining: vec![Vec::new(); strata],
            cycle: 0,
            pattern_frames: 0,
            random_sets: Vec::new(),
            random_uses: vec![0; plan.light_ids.len()],
            lit: Vec::new(),
            candidates: Vec::with_capacity(strata),
        }
    }

    /// Light indexes of the step last returned by [`Self::advance`].
    pub(crate) fn lit(&self) -> &[usize] {
        &self.lit
    }

    /// Next step, with its lights left in [`Self::lit`]. Allocation-free in
    /// the steady state.
    pub(crate) fn advance(&mut self) -> Option<RawStep> {
        let frame = self.frame;
        if frame >= self.plan.frames {
            return None;
        }
        self.frame += 1;
        if self.plan.is_fully_lit(frame) {
            self.lit.clear();
            self.lit.extend_from_slice(&self.plan.all_lights);
            return Some(RawStep {
                frame,
                kind: StepKind::FullyLit,
                pattern: 0,
                stratum: None,
            });
        }
        if self.remaining.iter().all(Vec::is_empty) {
            self.start_cycle();
        }
        let stratum = self.choose_stratum();
        let cell = &mut self.remaining[stratum];
        let member = cell.swap_remove(self.rng.below(cell.len()));
        self.last_stratum = Some(stratum);
        self.lit.clear();
        let pattern = match &self.plan.members {
            Members::Olat => {
                self.lit.push(member);
                member as u32 + 1
            }
            Members::Groups(groups) => {
                self.lit.extend_from_slice(&groups[member]);
                member as u32 + 1
            }
            Members::Random { .. } => {
                // Each set is lit once, so numbering patterns by first use
                // keeps the table dense.
                self.lit.extend_from_slice(&self.random_sets[member]);
                (1 + self.pattern_frames) as u32
            }
        };
        self.pattern_frames += 1;
        let dirs = &self.plan.dirs;
        if let Some(c) = mean_direction(self.lit.iter().map(|&i| dirs[i])) {
            self.recent_centroids.push_back(c);
            if self.recent_centroids.len() > self.plan.config.pattern.history as usize {
                self.recent_centroids.pop_front();
            }
        }
        Some(RawStep {
            frame,
            kind: StepKind::Pattern,
            pattern,
            stratum: Some(stratum),
        })
    }

    fn start_cycle(&mut self) {
        self.cycle += 1;
        match &self.plan.members {
            Members::Olat | Members::Groups(_) => {
                for (cell, members) in self.remaining.iter_mut().zip(&self.plan.member_strata) {
                    cell.clone_from(members);
                }
            }
            Members::Random { k } => {
                let k = *k;
                self.draw_random_sets(k);
            }
        }
    }

    /// Draws this cycle's Random sets: every light once, in `ceil(n/k)` sets
    /// of `k`, each set's lights taken from different strata where possible
    /// (so a set is spread over the dome). The set's first light anchors it
    /// to a stratum for the cell schedule. With `n = q k + r`, the short
    /// set is padded with the `k - r` least-used lights so far, so use counts
    /// differ by at most one after every cycle.
    fn draw_random_sets(&mut self, k: usize) {
        let n = self.plan.light_ids.len();
        let set_count = n.div_ceil(k);
        let rem = n % k;
        // With a remainder, set 0 is the short one: `rem` lights plus the
        // `k - rem` least-used lights so far as padding, chosen first so that
        // none of them is also among its regular lights.
        let mut is_padding = vec![false; n];
        let mut padding = Vec::new();
        if rem != 0 {
            let mut order: Vec<usize> = (0..n).collect();
            self.rng.shuffle(&mut order);
            order.sort_by_key(|&i| self.random_uses[i]);
            padding.extend_from_slice(&order[..k - rem]);
            padding.iter().for_each(|&i| is_padding[i] = true);
        }
        let mut pools: Vec<Vec<usize>> = self.plan.light_strata.clone();
        for pool in &mut pools {
            self.rng.shuffle(pool);
        }
        let strata = pools.len();
        self.random_sets.clear();
        for cell in &mut self.remaining {
            cell.clear();
        }
        let takes = |pool: &[usize], short: bool| pool.iter().any(|&l| !(short && is_padding[l]));
        let take = |pool: &mut Vec<usize>, short: bool| {
            let at = pool.iter().rposition(|&l| !(short && is_padding[l]))?;
            Some(pool.swap_remove(at))
        };
        // Anchors first, dealt round the strata in a random order, so every
        // stratum anchors a near-equal number of sets.
        let mut deal: Vec<usize> = (0..strata).collect();
        self.rng.shuffle(&mut deal);
        let mut anchors = Vec::with_capacity(set_count);
        let mut turn = 0;
        while anchors.len() < set_count {
            let s = deal[turn % strata];
            turn += 1;
            let short = rem != 0 && anchors.is_empty();
            if let Some(light) = take(&mut pools[s], short) {
                anchors.push((s, light));
            }
        }
        let mut used = vec![false; strata];
        for (j, &(anchor, light)) in anchors.iter().enumerate() {
            let short = rem != 0 && j == 0;
            let size = if short { rem } else { k };
            used.iter_mut().for_each(|u| *u = false);
            used[anchor] = true;
            let mut set = Vec::with_capacity(k);
            set.push(light);
            // The other lights from strata not yet in the set, fullest first.
            for _ in 1..size {
                let fresh = (0..strata).any(|s| !used[s] && takes(&pools[s], short));
                let open = |s: usize| takes(&pools[s], short) && (!fresh || !used[s]);
                let best = (0..strata)
                    .filter(|&s| open(s))
                    .map(|s| pools[s].len())
                    .max()
                    .expect("lights remain for every slot");
                self.candidates.clear();
                self.candidates
                    .extend((0..strata).filter(|&s| open(s) && pools[s].len() == best));
                let s = self.candidates[self.rng.below(self.candidates.len())];
                set.push(take(&mut pools[s], short).expect("an open pool"));
                used[s] = true;
            }
            if short {
                set.extend_from_slice(&padding);
            }
            set.sort_unstable();
            for &i in &set {
                self.random_uses[i] += 1;
            }
            self.remaining[anchor].push(self.random_sets.len());
            self.random_sets.push(set);
        }
    }

    /// Furthest-group sampling: among strata with unused members (never the
    /// previous one while another has any; only those within one member of
    /// the fullest, so strata drain together; and only those that leave the
    /// cycle able to end without two frames from one stratum in a row), the
    /// one whose centroid is furthest in angle from the light centroid of the
    /// previous pattern frame; exact ties go to the one furthest from the
    /// older recent frames (`history` in all), then at random.
    fn choose_stratum(&mut self) -> usize {
        let last = self.last_stratum;
        let remaining = &self.remaining;
        let others = (0..remaining.len()).any(|s| Some(s) != last && !remaining[s].is_empty());
        let eligible = |s: usize| !(remaining[s].is_empty() || others && Some(s) == last);
        let fullest = remaining.iter().map(Vec::len).max().unwrap_or(0);
        self.candidates.clear();
        self.candidates.extend(
            (0..remaining.len()).filter(|&s| eligible(s) && remaining[s].len() + 1 >= fullest),
        );
        if self.candidates.is_empty() {
            // Only when strata started more than one member apart.
            self.candidates
                .extend((0..remaining.len()).filter(|&s| eligible(s)));
        }
        // Look ahead so the cycle can still end without a repeat: after
        // taking from `c`, no stratum may hold more than the others can
        // separate, and `c` itself (barred next) no more than the others hold.
        // For `d != c` that is `2 |d| <= total`, whatever `c` is, so the
        // strata breaking it are counted once: O(strata) per step, not
        // O(strata^2).
        let total: usize = remaining.iter().map(Vec::len).sum();
        let too_full = |d: usize| 2 * remaining[d].len() > total;
        let too_full_count = (0..remaining.len()).filter(|&d| too_full(d)).count();
        let can_finish = |c: usize| {
            let own = remaining[c].len() - 1;
            own <= total - 1 - own && too_full_count == usize::from(too_full(c))
        };
        if self.candidates.iter().any(|&c| can_finish(c)) {
            self.candidates.retain(|&c| can_finish(c));
        }
        let Some(&newest) = self.recent_centroids.back() else {
            return self.candidates[self.rng.below(self.candidates.len())];
        };
        // Furthest from the previous frame's own light centroid first (that
        // is what spreads consecutive frames; docs/patterns.md has the
        // figures), then, among exact ties, furthest from the older ones.
        let centroids = &self.plan.stratum_centroids;
        let older = self.recent_centroids.len() - 1;
        let from_older = |s: usize| {
            self.recent_centroids
                .iter()
                .take(older)
                .map(|&c| angle(c, centroids[s]))
                .fold(f64::INFINITY, f64::min)
        };
        let mut ties = std::mem::take(&mut self.candidates);
        keep_best(&mut ties, |s| angle(newest, centroids[s]));
        if ties.len() > 1 && older > 0 {
            keep_best(&mut ties, from_older);
        }
        let pick = ties[self.rng.below(ties.len())];
        self.candidates = ties;
        pick
    }
}

/// Keeps the candidates whose score is the highest, up to rounding.
fn keep_best(candidates: &mut Vec<usize>, score: impl Fn(usize) -> f64) {
    let best = candidates
        .iter()
        .map(|&s| score(s))
        .fold(f64::NEG_INFINITY, f64::max);
    candidates.retain(|&s| score(s) >= best - 1e-12);
}

/// The slowest frame rate a DMX output is played at. Its keep-alives ride
/// on frames, and E1.31 receivers drop a source after 2.5 s without a
/// packet (Art-Net nodes after 4 s): a frame a second leaves room for a
/// lost one.
pub const MIN_DMX_FPS: f64 = 1.0;

/// Refuses a frame rate above what a DMX output the session's lights use
/// takes (each frame may change every universe), or below its keep-alive.
fn check_outputs(
    dome: &DomeCalibration,
    lights: &[&lightstage_schemas::Light],
    fps_mhz: u64,
) -> Result<(), PlanError> {
    let Some(outputs) = dome.devices.as_ref().map(|d| &d.led_outputs) else {
        return Ok(());
    };
    let fps_hz = fps_mhz as f64 / 1000.0;
    for (k, o) in outputs.iter().enumerate() {
        let used = lights
            .iter()
            .any(|l| l.dmx.as_ref().is_some_and(|d| d.output as usize == k));
        if used && fps_hz < MIN_DMX_FPS {
            return Err(PlanError::OutputKeepAlive {
                output: k,
                url: o.url.clone(),
                fps_hz,
                min_hz: MIN_DMX_FPS,
            });
        }
        if used && fps_hz > o.max_refresh_hz {
            return Err(PlanError::OutputRefresh {
                output: k,
                url: o.url.clone(),
                fps_hz,
                max_hz: o.max_refresh_hz,
            });
        }
    }
    Ok(())
}

impl Iterator for Steps<'_> {
    type Item = PlanStep;

    fn next(&mut self) -> Option<PlanStep> {
        let raw = self.advance()?;
        let level = match raw.kind {
            StepKind::FullyLit => self.plan.config.fully_lit_level,
            StepKind::Pattern => self.plan.config.pattern_level,
        };
        Some(PlanStep {
            frame: raw.frame,
            t_ns: self.plan.t_ns(raw.frame),
            kind: raw.kind,
            pattern: raw.pattern,
            lights: self.lit.iter().map(|&i| self.plan.light_ids[i]).collect(),
            levels: vec![level; self.lit.len()],
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = (self.plan.frames - self.frame) as usize;
        (left, Some(left))
    }
}

impl ExactSizeIterator for Steps<'_> {}
