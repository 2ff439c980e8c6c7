//! The schedule's promises, checked over many seeds, domes and patterns.

use std::collections::{BTreeSet, HashMap};

use lightstage_patterns::{LimitViolation, Plan, PlanError};
use lightstage_schemas::{
    DomeCalibration, DomeLimits, PatternKind, PatternSpec, PlanStep, SessionConfig, SimDomeSpec,
    StepKind, TakeLength,
};
use proptest::prelude::*;

fn dome(lights: u32) -> DomeCalibration {
    DomeCalibration::simulated(&SimDomeSpec {
        lights,
        cameras: 2,
        ..SimDomeSpec::default()
    })
}

fn config(kind: PatternKind, k: u32, frames: u64) -> SessionConfig {
    let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Frames(frames));
    cfg.photosensitivity_acknowledged = true;
    cfg
}

fn pattern_steps(plan: &Plan) -> Vec<PlanStep> {
    plan.steps()
        .filter(|s| s.kind == StepKind::Pattern)
        .collect()
}

/// Checks every promise that holds for any dome, pattern and seed.
fn check_cycles(plan: &Plan) {
    let per_cycle = plan.patterns_per_cycle();
    let table = plan.pattern_table();
    let steps = pattern_steps(plan);
    let n = plan.light_ids().len();
    let mut uses: HashMap<u32, u64> = plan.light_ids().iter().map(|&id| (id, 0)).collect();
    let kind = plan.config().pattern.kind;
    for (c, cycle) in steps.chunks(per_cycle).enumerate() {
        for s in cycle {
            assert_eq!(
                table[s.pattern as usize].lights, s.lights,
                "step and table agree"
            );
            for id in &s.lights {
                *uses.get_mut(id).expect("only session lights are lit") += 1;
            }
        }
        if cycle.len() < per_cycle {
            break;
        }
        match kind {
            PatternKind::Olat | PatternKind::Group => {
                // Every light or group exactly once per cycle.
                let seen: BTreeSet<u32> = cycle.iter().map(|s| s.pattern).collect();
                assert_eq!(seen.len(), per_cycle, "cycle {c} repeats a pattern");
                assert_eq!(seen, (1..=per_cycle as u32).collect(), "cycle {c}");
            }
            PatternKind::Random => {
                let lit: BTreeSet<u32> = cycle.iter().flat_map(|s| s.lights.clone()).collect();
                assert_eq!(lit.len(), n, "cycle {c} misses a light");
            }
        }
        if kind != PatternKind::Group {
            // Use counts differ by at most one after each whole cycle.
            let (lo, hi) = (uses.values().min().unwrap(), uses.values().max().unwrap());
            assert!(hi - lo <= 1, "cycle {c}: uses {lo}..{hi}");
        }
    }
    for s in &steps {
        let k = plan.config().pattern.lights_per_frame() as usize;
        assert_eq!(s.lights.len(), k);
        assert!(
            s.lights.windows(2).all(|w| w[0] < w[1]),
            "distinct, ascending lights"
        );
    }
}

/// While another stratum still has unused members in the cycle, two
/// consecutive pattern frames never come from the same stratum.
fn check_strata_alternate(plan: &Plan) {
    let table = plan.pattern_table();
    let steps = pattern_steps(plan);
    let per_cycle = plan.patterns_per_cycle();
    for cycle in steps.chunks(per_cycle) {
        let stratum = |s: &PlanStep| table[s.pattern as usize].stratum.unwrap();
        let mut left: HashMap<u32, usize> = HashMap::new();
        for s in cycle {
            *left.entry(stratum(s)).or_default() += 1;
        }
        if cycle.len() < per_cycle {
            // A partial last cycle: its remaining counts are unknown.
            left.clear();
        }
        for (i, s) in cycle.iter().enumerate() {
            let here = stratum(s);
            if i > 0 && stratum(&cycle[i - 1]) == here && !left.is_empty() {
                let others: usize = left
                    .iter()
                    .filter(|(k, _)| **k != here)
                    .map(|(_, v)| v)
                    .sum();
                assert_eq!(
                    others, 0,
                    "frame {}: stratum {here} twice while others had members",
                    s.frame
                );
            }
            if let Some(v) = left.get_mut(&here) {
                *v -= 1;
            }
        }
    }
    // Across a cycle boundary every stratum is full again.
    let strata: BTreeSet<Option<u32>> = table[1..].iter().map(|e| e.stratum).collect();
    if strata.len() < 2 {
        return;
    }
    for pair in steps.chunks(per_cycle).collect::<Vec<_>>().windows(2) {
        let (a, b) = (pair[0].last().unwrap(), &pair[1][0]);
        assert_ne!(
            table[a.pattern as usize].stratum, table[b.pattern as usize].stratum,
            "frames {} and {}",
            a.frame, b.frame
        );
    }
}

fn kind_strategy() -> impl Strategy<Value = PatternKind> {
    prop_oneof![
        Just(PatternKind::Olat),
        Just(PatternKind::Random),
        Just(PatternKind::Group)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn every_cycle_covers_every_member_once(
        lights in 16u32..200, kind in kind_strategy(), k in 1u32..12, strata in 1u32..9,
        seed in any::<u64>(), every in prop_oneof![Just(0u32), 2u32..5],
    ) {
        let mut cfg = config(kind, k, 0);
        cfg.pattern.strata = strata;
        cfg.seed = seed;
        cfg.fully_lit_every = every;
        let d = dome(lights);
        let probe = Plan::new(&d, &{ let mut c = cfg.clone(); c.duration = TakeLength::Frames(1); c }).unwrap();
        // Three and a bit cycles.
        cfg.duration = TakeLength::Frames(probe.cycle_frames() * 3 + 5);
        let plan = Plan::new(&d, &cfg).unwrap();
        check_cycles(&plan);
        check_strata_alternate(&plan);
    }

    #[test]
    fn plans_are_deterministic_per_seed(seed in any::<u64>(), kind in kind_strategy()) {
        let d = dome(120);
        let mut cfg = config(kind, 5, 200);
        cfg.seed = seed;
        let a: Vec<PlanStep> = Plan::new(&d, &cfg).unwrap().steps().collect();
        let b: Vec<PlanStep> = Plan::new(&d, &cfg).unwrap().steps().collect();
        prop_assert_eq!(&a, &b);
        cfg.seed = seed.wrapping_add(1);
        let c: Vec<PlanStep> = Plan::new(&d, &cfg).unwrap().steps().collect();
        prop_assert_ne!(a, c, "another seed gives another order");
    }
}

#[test]
fn ranks_match_the_paper() {
    let d = dome(460);
    for (kind, k, rank) in [
        (PatternKind::Olat, 1, 460),
        (PatternKind::Group, 5, 92),
        (PatternKind::Group, 10, 46),
        // New random sets each cycle: full rank after a few cycles.
        (PatternKind::Random, 5, 460),
    ] {
        let s = Plan::new(&d, &config(kind, k, 3000))
            .unwrap()
            .summarize()
            .unwrap();
        assert_eq!(s.rank, rank, "{kind:?} {k}");
        assert_eq!(s.lights, 460);
        assert_eq!(s.same_stratum_repeats, 0);
    }
}

#[test]
fn cycle_frames_count_fully_lit_frames() {
    let d = dome(460);
    let s = Plan::new(&d, &config(PatternKind::Group, 5, 1000))
        .unwrap()
        .summarize()
        .unwrap();
    assert_eq!((s.patterns_per_cycle, s.cycle_frames), (92, 138));
    assert!((s.cycle_s - 138.0 / 90.0).abs() < 1e-12);
    let s = Plan::new(&d, &config(PatternKind::Olat, 1, 1000))
        .unwrap()
        .summarize()
        .unwrap();
    assert_eq!(s.cycle_frames, 690);
    let mut cfg = config(PatternKind::Group, 10, 100);
    cfg.fully_lit_every = 0;
    assert_eq!(
        Plan::new(&d, &cfg)
            .unwrap()
            .summarize()
            .unwrap()
            .cycle_frames,
        46
    );
}

#[test]
fn fully_lit_frames_light_the_whole_subset_every_third_frame() {
    let d = dome(460);
    let mut cfg = config(PatternKind::Group, 5, 40);
    cfg.lights = Some((100..300).collect());
    let plan = Plan::new(&d, &cfg).unwrap();
    for s in plan.steps() {
        let fully = s.frame % 3 == 0;
        assert_eq!(s.kind == StepKind::FullyLit, fully, "frame {}", s.frame);
        assert_eq!(s.pattern == 0, fully);
        if fully {
            assert_eq!(s.lights, (100..300).collect::<Vec<u32>>());
            assert!(s.levels.iter().all(|&l| l == cfg.fully_lit_level));
        } else {
            assert!(s.lights.iter().all(|id| (100..300).contains(id)));
        }
    }
}

#[test]
fn time_is_exact_integer_nanoseconds_after_a_day_at_1000_fps() {
    let d = dome(20);
    let frames = 24 * 3600 * 1000;
    let mut cfg = config(PatternKind::Olat, 1, frames);
    cfg.pattern.strata = 4;
    cfg.fps = 1000.0;
    cfg.exposure_us = 500;
    let plan = Plan::new(&d, &cfg).unwrap();
    assert_eq!(plan.frame_count(), frames);
    assert_eq!(plan.t_ns(frames - 1), (frames - 1) * 1_000_000);
    assert_eq!(plan.t_ns(frames), 86_400_000_000_000);
    // 90 fps: 1e9/90 is not an integer; frame times are floors of the exact value.
    // 24 h at 1000 fps is exactly the default longest take (inclusive); the
    // same frame count at 90 fps needs a dome that allows longer ones.
    cfg.fps = 90.0;
    cfg.exposure_us = 2500;
    let mut long = d.clone();
    long.limits.max_take_ns = u64::MAX;
    let plan = Plan::new(&long, &cfg).unwrap();
    assert_eq!(plan.t_ns(90), 1_000_000_000);
    assert_eq!(plan.t_ns(1), 11_111_111);
    assert_eq!(plan.t_ns(90 * 86_400), 86_400_000_000_000);
    let last: Vec<u64> = plan.steps().take(4).map(|s| s.t_ns).collect();
    assert_eq!(last, vec![0, 11_111_111, 22_222_222, 33_333_333]);
}

#[test]
fn flash_rates_in_the_photosensitive_band_need_an_acknowledgement() {
    let d = dome(100);
    let mut cfg = config(PatternKind::Olat, 1, 90);
    cfg.photosensitivity_acknowledged = false;
    match Plan::new(&d, &cfg).unwrap_err() {
        PlanError::Photosensitivity { flash_hz } => assert_eq!(flash_hz, 30.0),
        other => panic!("{other:?}"),
    }
    cfg.photosensitivity_acknowledged = true;
    let s = Plan::new(&d, &cfg).unwrap().summarize().unwrap();
    assert_eq!(s.flash_hz, 30.0);
    assert!(
        s.warnings.iter().any(|w| w.contains("30 Hz")),
        "{:?}",
        s.warnings
    );
    // 300 fps with every 3rd frame: 100 Hz, outside the band.
    cfg.photosensitivity_acknowledged = false;
    cfg.fps = 300.0;
    cfg.exposure_us = 1000;
    assert_eq!(
        Plan::new(&d, &cfg).unwrap().summarize().unwrap().flash_hz,
        100.0
    );
    // No fully-lit frames: no flashes.
    cfg.fps = 90.0;
    cfg.fully_lit_every = 0;
    assert_eq!(
        Plan::new(&d, &cfg).unwrap().summarize().unwrap().flash_hz,
        0.0
    );
}

fn limit_error(cfg: &SessionConfig, d: &DomeCalibration) -> (u64, LimitViolation) {
    match Plan::new(d, cfg).unwrap().summarize().unwrap_err() {
        PlanError::Limit { frame, violation } => (frame, violation),
        other => panic!("expected a limit error, got {other:?}"),
    }
}

#[test]
fn limits_are_typed_errors_naming_frame_and_limit() {
    let d = dome(460);
    let base = config(PatternKind::Group, 5, 900);
    let tight = |f: &dyn Fn(&mut DomeLimits)| {
        let mut cfg = base.clone();
        let mut limits = DomeLimits::default();
        f(&mut limits);
        cfg.limits = Some(limits);
        cfg
    };

    // Fully lit: 460 x 3 W x 0.25 = 345 W, at frame 0.
    let (frame, v) = limit_error(&tight(&|l| l.max_frame_power_w = 300.0), &d);
    assert_eq!(frame, 0);
    assert!(
        matches!(v, LimitViolation::FramePower { watts, max } if (watts - 345.0).abs() < 1e-9 && max == 300.0)
    );
    assert!(v.to_string().contains("max_frame_power_w"));

    // Rolling: 345 W for 2.5 ms of every 33.3 ms is ~26 W; a 20 W limit
    // trips once the window has filled enough.
    let (frame, v) = limit_error(&tight(&|l| l.max_rolling_power_w = 20.0), &d);
    assert!(frame > 0 && frame < 90, "frame {frame}");
    assert!(matches!(v, LimitViolation::RollingPower { .. }));
    assert!(v.to_string().contains("max_rolling_power_w"));

    // Duty: every light is on in each fully-lit frame, 30 x 2.5 ms of each second.
    let (_, v) = limit_error(&tight(&|l| l.max_led_duty = 0.05), &d);
    assert!(matches!(v, LimitViolation::LedDuty { duty, .. } if duty > 0.05));

    // A level over a light's max_level: named light, first frame that lights it.
    let mut d2 = d.clone();
    d2.lights[17].max_level = 0.5;
    let (frame, v) = limit_error(&base, &d2);
    assert!(frame % 3 != 0, "pattern level 1.0 trips on a pattern frame");
    assert_eq!(
        v,
        LimitViolation::Level {
            light: 17,
            level: 1.0,
            max: 0.5
        }
    );
    let lit_17 = Plan::new(&d2, &base)
        .unwrap()
        .steps()
        .find(|s| s.lights.contains(&17) && s.kind == StepKind::Pattern);
    assert_eq!(lit_17.unwrap().frame, frame);

    // A session limit looser than the dome's does not loosen it.
    let mut d3 = d.clone();
    d3.limits.max_frame_power_w = 100.0;
    let loose = tight(&|l| l.max_frame_power_w = 10_000.0);
    assert_eq!(limit_error(&loose, &d3).0, 0);
}

#[test]
fn statistics_report_power_and_use() {
    let d = dome(460);
    let s = Plan::new(&d, &config(PatternKind::Group, 5, 900))
        .unwrap()
        .summarize()
        .unwrap();
    assert_eq!(s.peak_power_w, 345.0);
    // Per 3 frames: 345 W + 2 x 15 W, each on for 2.5 ms of 33.33 ms.
    let expected = (345.0 + 30.0) * 2.5e-3 / (3.0 / 90.0);
    assert!(
        (s.mean_power_w - expected).abs() < 1e-6,
        "{} vs {expected}",
        s.mean_power_w
    );
    assert_eq!(s.frames, 900);
    assert_eq!(s.light_use_max - s.light_use_min, 1.min(s.light_use_max));
    // Per-light counts, by id, agree with the steps.
    let plan = Plan::new(&d, &config(PatternKind::Group, 5, 900)).unwrap();
    let mut counted = std::collections::BTreeMap::new();
    for step in pattern_steps(&plan) {
        for id in step.lights {
            *counted.entry(id).or_insert(0u64) += 1;
        }
    }
    assert_eq!(s.light_uses.len(), 460);
    assert_eq!(s.light_uses, counted);
}

#[test]
fn furthest_group_sampling_spreads_consecutive_frames() {
    // The mean angle between consecutive frames beats the mean angle
    // between two lights drawn at random, which random cell order would give.
    let d = dome(460);
    let plan = Plan::new(&d, &config(PatternKind::Olat, 1, 3000)).unwrap();
    let dirs = plan.light_directions();
    let mut sum = 0.0;
    let mut count = 0;
    for a in dirs {
        for b in dirs {
            let dot: f64 = (0..3).map(|i| a[i] * b[i]).sum();
            sum += dot.clamp(-1.0, 1.0).acos().to_degrees();
            count += 1;
        }
    }
    let baseline = sum / count as f64;
    let s = plan.summarize().unwrap();
    assert!(
        s.mean_consecutive_angle_deg > baseline + 5.0,
        "{} vs random {baseline}",
        s.mean_consecutive_angle_deg
    );
}

/// Unit mean direction of a frame's lights.
fn frame_centroid(plan: &Plan, lights: &[u32]) -> [f64; 3] {
    let dirs = plan.light_directions();
    let mut c = [0.0; 3];
    for id in lights {
        let d = dirs[plan.light_ids().binary_search(id).unwrap()];
        (0..3).for_each(|i| c[i] += d[i]);
    }
    let n = c.iter().map(|x| x * x).sum::<f64>().sqrt();
    c.map(|x| x / n)
}

fn angle_between(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dot: f64 = (0..3).map(|i| a[i] * b[i]).sum();
    dot.clamp(-1.0, 1.0).acos()
}

#[test]
fn consecutive_frames_are_at_least_1_35_times_further_apart_than_random_pairs() {
    // Issue 11, section 6: mean angle between the light centroids of
    // consecutive pattern frames over the mean angle between two distinct
    // pattern frames drawn at random, on the default dome, over ten cycles.
    let d = DomeCalibration::simulated(&SimDomeSpec::default());
    for (kind, k) in [
        (PatternKind::Olat, 1),
        (PatternKind::Group, 5),
        (PatternKind::Group, 10),
    ] {
        let probe = Plan::new(&d, &config(kind, k, 1)).unwrap();
        let plan = Plan::new(&d, &config(kind, k, probe.cycle_frames() * 10)).unwrap();
        let steps = pattern_steps(&plan);
        let centroids: Vec<[f64; 3]> = steps
            .iter()
            .map(|s| frame_centroid(&plan, &s.lights))
            .collect();
        let consecutive = centroids
            .windows(2)
            .map(|w| angle_between(w[0], w[1]))
            .sum::<f64>()
            / (centroids.len() - 1) as f64;
        // Fixed tables: pairs of frames by pattern, weighted by use counts.
        let mut uses: HashMap<u32, (f64, [f64; 3])> = HashMap::new();
        for (s, &c) in steps.iter().zip(&centroids) {
            uses.entry(s.pattern).or_insert((0.0, c)).0 += 1.0;
        }
        let uses: Vec<(f64, [f64; 3])> = uses.into_values().collect();
        let n = centroids.len() as f64;
        let pair_sum: f64 = uses
            .iter()
            .flat_map(|&(na, a)| {
                uses.iter()
                    .map(move |&(nb, b)| na * nb * angle_between(a, b))
            })
            .sum();
        let random_pair = pair_sum / (n * (n - 1.0));
        let ratio = consecutive / random_pair;
        assert!(ratio >= 1.35, "{kind:?} {k}: ratio {ratio}");
        let s = plan.summarize().unwrap();
        assert!(
            (s.consecutive_spread_ratio - ratio).abs() < 1e-6,
            "{kind:?} {k}: summary {} vs {ratio}",
            s.consecutive_spread_ratio
        );
        assert_eq!(s.same_stratum_repeats, 0, "{kind:?} {k}");
    }
}

#[test]
fn planning_refuses_bad_sessions_with_named_fields() {
    let d = dome(460);
    let mut cfg = config(PatternKind::Olat, 1, 10);
    cfg.lights = Some(vec![1, 2, 999]);
    assert!(matches!(
        Plan::new(&d, &cfg),
        Err(PlanError::UnknownLight { id: 999, .. })
    ));
    cfg.lights = Some(vec![1, 2, 3]);
    assert!(matches!(
        Plan::new(&d, &cfg),
        Err(PlanError::FewerLightsThanStrata {
            strata: 8,
            lights: 3
        })
    ));
    let mut cfg = config(PatternKind::Group, 461, 10);
    assert!(matches!(
        Plan::new(&d, &cfg),
        Err(PlanError::PatternSize {
            k: 461,
            lights: 460
        })
    ));
    cfg.pattern.k = 0;
    assert!(matches!(Plan::new(&d, &cfg), Err(PlanError::Config(e)) if e.field == "pattern.k"));
    let mut cfg = config(PatternKind::Olat, 1, 10);
    cfg.cameras = Some(vec![0, 7]);
    assert!(matches!(
        Plan::new(&d, &cfg),
        Err(PlanError::UnknownCamera { id: 7, .. })
    ));
}

#[test]
fn absurdly_long_takes_are_refused_not_wrapped() {
    // With the longest limit a dome can set (u64::MAX ns, 584 years), step
    // times that would not fit u64 nanoseconds are over the limit.
    let mut d = dome(20);
    d.limits.max_take_ns = u64::MAX;
    let mut cfg = config(PatternKind::Olat, 1, u64::MAX / 2);
    cfg.pattern.strata = 4;
    cfg.fps = 1.0;
    cfg.exposure_us = 1000;
    assert!(matches!(
        Plan::new(&d, &cfg),
        Err(PlanError::TakeTooLong { .. })
    ));
    // Random numbers its patterns by first use, so they must fit a u32.
    let mut cfg = config(PatternKind::Random, 5, 1 << 33);
    cfg.pattern.strata = 4;
    cfg.fps = 10_000.0;
    cfg.exposure_us = 50;
    assert!(matches!(
        Plan::new(&d, &cfg),
        Err(PlanError::TooLong { .. })
    ));
}

#[test]
fn takes_longer_than_the_maximum_are_refused_before_any_per_frame_work() {
    let d = dome(460);
    // The default maximum is 24 h, inclusive: 7,776,000 frames at 90 fps
    // plan (without walking them), one more frame does not.
    let day = config(PatternKind::Group, 5, 90 * 86_400);
    assert_eq!(Plan::new(&d, &day).unwrap().frame_count(), 7_776_000);
    let over = config(PatternKind::Group, 5, 90 * 86_400 + 1);
    match Plan::new(&d, &over).unwrap_err() {
        e @ PlanError::TakeTooLong { max_ns, .. } => {
            assert_eq!(max_ns, 86_400_000_000_000);
            let text = e.to_string();
            assert!(text.starts_with("`duration`"), "{text}");
            assert!(
                text.contains("max_take_ns") && text.contains("24 h"),
                "{text}"
            );
        }
        other => panic!("{other:?}"),
    }
    // Absurd lengths, in frames or in seconds, are refused the same way.
    for length in [
        TakeLength::Frames(1_000_000_000_000),
        TakeLength::Seconds(1e10),
    ] {
        let mut cfg = config(PatternKind::Olat, 1, 1);
        cfg.duration = length;
        assert!(matches!(
            Plan::new(&d, &cfg),
            Err(PlanError::TakeTooLong { .. })
        ));
    }
    // A session can tighten the maximum: 1 s allows exactly 90 frames.
    let mut cfg = config(PatternKind::Olat, 1, 90);
    cfg.limits = Some(DomeLimits {
        max_take_ns: 1_000_000_000,
        ..DomeLimits::default()
    });
    assert!(Plan::new(&d, &cfg).is_ok());
    cfg.duration = TakeLength::Frames(91);
    assert!(matches!(
        Plan::new(&d, &cfg),
        Err(PlanError::TakeTooLong {
            max_ns: 1_000_000_000,
            frames: 91,
            ..
        })
    ));
    // A maximum of zero is refused as a value.
    let mut bad = d.clone();
    bad.limits.max_take_ns = 0;
    assert!(
        matches!(Plan::new(&bad, &cfg), Err(PlanError::Dome(e)) if e.field == "limits.max_take_ns")
    );
}

#[test]
fn group_remainder_borrows_neighbours_and_keeps_exactly_k() {
    // 460 = 65 x 7 + 5: 66 groups, the last borrowing 2 lights.
    let d = dome(460);
    let plan = Plan::new(&d, &config(PatternKind::Group, 7, 10)).unwrap();
    let groups = plan.groups().unwrap();
    assert_eq!(groups.len(), 66);
    assert!(groups.iter().all(|g| g.len() == 7));
    let mut count = vec![0; 460];
    for g in groups {
        for &i in g {
            count[i] += 1;
        }
    }
    assert_eq!(count.iter().filter(|&&c| c == 2).count(), 2);
    assert!(count.iter().all(|&c| c >= 1));
}
