//! Extreme lengths: a 24-hour take at 1000 fps plans and summarizes in
//! bounded work, its times stay exact, and the limit bounds that make that
//! possible are never below what a walk of every frame finds.

use lightstage_patterns::{Plan, PlanError, STATISTICS_FRAMES};
use lightstage_schemas::{
    DomeCalibration, DomeLimits, LimitsChecked, PatternKind, PatternSpec, SessionConfig,
    SimDomeSpec, TakeLength,
};
use proptest::prelude::*;

const DAY_S: f64 = 86_400.0;

fn dome(lights: u32) -> DomeCalibration {
    DomeCalibration::simulated(&SimDomeSpec {
        lights,
        cameras: 2,
        ..SimDomeSpec::default()
    })
}

/// The session `lightstage plan --dome sim --seconds 86400 --fps 1000` makes.
fn day_at_1000_fps(kind: PatternKind, k: u32) -> SessionConfig {
    let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Seconds(DAY_S));
    cfg.fps = 1000.0;
    cfg.exposure_us = cfg.exposure_us.min(1000);
    cfg.photosensitivity_acknowledged = true;
    cfg
}

#[test]
fn a_day_at_1000_fps_is_proved_by_bounds_and_walks_a_bounded_prefix() {
    let d = DomeCalibration::simulated(&SimDomeSpec::default());
    for (kind, k) in [
        (PatternKind::Group, 5),
        (PatternKind::Random, 5),
        (PatternKind::Olat, 1),
    ] {
        let plan = Plan::new(&d, &day_at_1000_fps(kind, k)).unwrap();
        let s = plan.summarize().unwrap();
        assert_eq!(s.frames, 86_400_000, "{kind:?}");
        assert_eq!(s.limits_checked, LimitsChecked::Bound, "{kind:?}");
        // The walk stopped at the cap: it counts the steps it took.
        assert_eq!(s.statistics_frames, STATISTICS_FRAMES, "{kind:?}");
        assert!(STATISTICS_FRAMES < s.frames / 100);
        // Closed-form fields are the whole take's, not the prefix's.
        let pattern_frames = s.frames - s.frames.div_ceil(u64::from(s.fully_lit_every));
        assert_eq!(
            s.cycles_complete,
            pattern_frames / u64::from(s.patterns_per_cycle)
        );
        assert!((s.duration_s - DAY_S).abs() < 1e-6);
        // The prefix's walked maxima sit under the take's proven bounds,
        // and those under the limits.
        let limits = DomeLimits::default();
        assert!(s.peak_power_w <= s.bound_peak_power_w);
        assert!(s.max_rolling_power_w <= s.bound_rolling_power_w);
        assert!(s.max_led_duty <= s.bound_led_duty);
        assert!(s.bound_peak_power_w <= limits.max_frame_power_w);
        assert!(s.bound_rolling_power_w <= limits.max_rolling_power_w);
        assert!(s.bound_led_duty <= limits.max_led_duty);
        // Every light is still used in the prefix.
        assert!(s.light_use_min > 0, "{kind:?}");
    }
}

#[test]
fn a_short_take_is_walked_whole() {
    let d = dome(60);
    let mut cfg = SessionConfig::new(
        PatternSpec::new(PatternKind::Random, 5),
        TakeLength::Frames(5_000),
    );
    cfg.photosensitivity_acknowledged = true;
    let s = Plan::new(&d, &cfg).unwrap().summarize().unwrap();
    assert_eq!(s.limits_checked, LimitsChecked::Bound);
    assert_eq!(s.statistics_frames, s.frames);
    let uses: u64 = s.light_uses.values().sum();
    let pattern_frames = s.frames - s.frames.div_ceil(u64::from(s.fully_lit_every));
    assert_eq!(uses, pattern_frames * 5, "every pattern frame was walked");
}

#[test]
fn a_limit_the_bounds_cannot_prove_is_walked_over_every_frame() {
    // A duty limit under the bound but over every walked window cannot
    // be proved by bounds: the take is walked whole, and passes.
    let d = dome(60);
    let mut cfg = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(20_000),
    );
    cfg.photosensitivity_acknowledged = true;
    let loose = Plan::new(&d, &cfg).unwrap().summarize().unwrap();
    // A duty limit between the walked maximum and the bound.
    assert!(loose.max_led_duty < loose.bound_led_duty);
    let limits = DomeLimits {
        max_led_duty: (loose.max_led_duty + loose.bound_led_duty) / 2.0,
        ..DomeLimits::default()
    };
    cfg.limits = Some(limits);
    let s = Plan::new(&d, &cfg).unwrap().summarize().unwrap();
    assert_eq!(s.limits_checked, LimitsChecked::Walk);
    assert_eq!(s.statistics_frames, s.frames);
}

#[test]
fn the_last_frame_of_a_day_at_1000_fps_has_exact_integer_time() {
    let plan = Plan::new(
        &DomeCalibration::simulated(&SimDomeSpec::default()),
        &day_at_1000_fps(PatternKind::Group, 5),
    )
    .unwrap();
    assert_eq!(plan.frame_count(), 86_400_000);
    assert_eq!(plan.t_ns(86_399_999), 86_399_999_000_000);
}

/// `frame * 1e9 / fps` in u128, fps in millihertz: written out here, apart
/// from the crate's own.
fn exact_t_ns(frame: u64, fps_mhz: u64) -> u64 {
    u64::try_from(u128::from(frame) * 1_000_000_000_000 / u128::from(fps_mhz)).unwrap()
}

#[test]
fn a_day_at_29_97_fps_keeps_exact_times_where_f64_would_not() {
    let d = dome(20);
    let mut cfg = SessionConfig::new(
        PatternSpec::new(PatternKind::Olat, 1),
        TakeLength::Seconds(DAY_S),
    );
    cfg.fps = 29.97;
    cfg.pattern.strata = 4;
    cfg.photosensitivity_acknowledged = true;
    // Exactly the default longest take: 86 400 s x 29.970 Hz frames.
    let plan = Plan::new(&d, &cfg).unwrap();
    let frames = plan.frame_count();
    assert_eq!(frames, 2_589_408);
    let mhz = cfg.fps_millihertz();
    assert_eq!(mhz, 29_970);
    let mut f64_wrong = 0;
    for frame in frames - 1000..frames {
        let exact = exact_t_ns(frame, mhz);
        assert_eq!(plan.t_ns(frame), exact, "frame {frame}");
        if (frame as f64 / cfg.fps * 1e9) as u64 != exact {
            f64_wrong += 1;
        }
    }
    // Otherwise the comparison above would mean nothing.
    assert!(f64_wrong > 0, "f64 agrees on every late frame");
    assert_eq!(plan.t_ns(frames - 1), 86_399_966_633_299);
    // The steps carry the same time: walk to the last one (OLAT on 20
    // lights walks a day at 29.97 fps in seconds).
    let last = plan.steps().last().unwrap();
    assert_eq!(last.frame, frames - 1);
    assert_eq!(last.t_ns, exact_t_ns(frames - 1, mhz));
}

/// A small random session and limits loose enough never to trip.
fn session(
    kind: PatternKind,
    k: u32,
    strata: u32,
    fps: f64,
    fully_lit_every: u32,
    exposure_frac: f64,
    frames: u64,
) -> SessionConfig {
    let k = if kind == PatternKind::Olat { 1 } else { k };
    let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Frames(frames));
    cfg.pattern.strata = strata;
    cfg.fps = fps;
    cfg.fully_lit_every = fully_lit_every;
    cfg.exposure_us = ((1e6 / fps * exposure_frac) as u32).max(1);
    cfg.photosensitivity_acknowledged = true;
    cfg
}

fn kind_strategy() -> impl Strategy<Value = PatternKind> {
    prop_oneof![
        Just(PatternKind::Olat),
        Just(PatternKind::Group),
        Just(PatternKind::Random)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    /// Each bound is at least the exact walked maximum, and a set of
    /// limits every bound is within passes the walk of every frame.
    #[test]
    fn bounds_are_never_below_the_walked_maxima(
        kind in kind_strategy(),
        lights in 8u32..48,
        k in 2u32..7,
        strata in 1u32..5,
        fps in prop_oneof![Just(30.0), Just(90.0), Just(250.0), Just(1000.0)],
        fully_lit_every in prop_oneof![Just(0u32), 2u32..7],
        exposure_frac in 0.05f64..0.95,
        window_frames in 1u64..400,
        frames in 1u64..3000,
        seed in any::<u64>(),
        tighten in [0.8f64..1.2, 0.8f64..1.2, 0.8f64..1.2],
        watts in proptest::collection::vec(0.5f32..6.0, 48),
    ) {
        let mut d = dome(lights);
        // Unequal lights, so the heaviest set is a real choice.
        for (l, w) in d.lights.iter_mut().zip(&watts) {
            l.watts_at_full = *w;
        }
        d.limits.max_frame_power_w = 1e9;
        d.limits.max_rolling_power_w = 1e9;
        d.limits.max_led_duty = 1.0;
        d.limits.rolling_window_ns = window_frames * 1_000_000_000 / fps as u64;
        let mut cfg = session(kind, k, strata, fps, fully_lit_every, exposure_frac, frames);
        cfg.seed = seed;
        let Ok(plan) = Plan::new(&d, &cfg) else {
            // Sessions the planner refuses (a group size the strata cannot
            // hold) have nothing to bound.
            return Ok(());
        };
        let s = plan.summarize().unwrap();
        prop_assert_eq!(s.statistics_frames, s.frames, "short takes are walked whole");
        prop_assert!(s.peak_power_w <= s.bound_peak_power_w,
            "peak {} > bound {}", s.peak_power_w, s.bound_peak_power_w);
        prop_assert!(s.max_rolling_power_w <= s.bound_rolling_power_w,
            "rolling {} > bound {}", s.max_rolling_power_w, s.bound_rolling_power_w);
        prop_assert!(s.max_led_duty <= s.bound_led_duty,
            "duty {} > bound {}", s.max_led_duty, s.bound_led_duty);

        // Limits at `tighten[i]` x each bound: at or above every bound the
        // plan is proved; otherwise it is walked, and refused only if the
        // walk finds a frame over a limit.
        let mut limits = DomeLimits {
            max_frame_power_w: s.bound_peak_power_w * tighten[0],
            max_rolling_power_w: s.bound_rolling_power_w * tighten[1],
            max_led_duty: (s.bound_led_duty * tighten[2]).min(1.0),
            ..d.limits.clone()
        };
        if limits.max_frame_power_w <= 0.0 || limits.max_rolling_power_w <= 0.0
            || limits.max_led_duty <= 0.0
        {
            return Ok(());
        }
        let all_within = tighten[0] >= 1.0
            && tighten[1] >= 1.0
            && s.bound_led_duty <= limits.max_led_duty;
        limits.rolling_window_ns = d.limits.rolling_window_ns;
        let mut tight = d.clone();
        tight.limits = limits.clone();
        match Plan::new(&tight, &cfg).unwrap().summarize() {
            Ok(t) => {
                prop_assert_eq!(t.limits_checked == LimitsChecked::Bound, all_within);
                prop_assert!(t.peak_power_w <= limits.max_frame_power_w);
                prop_assert!(t.max_rolling_power_w <= limits.max_rolling_power_w);
                prop_assert!(t.max_led_duty <= limits.max_led_duty);
            }
            Err(PlanError::Limit { .. }) => {
                prop_assert!(!all_within, "bounds within the limits, yet the walk refused");
                // The walk refused because a walked maximum is over a limit.
                prop_assert!(s.peak_power_w > limits.max_frame_power_w
                    || s.max_rolling_power_w > limits.max_rolling_power_w
                    || s.max_led_duty > limits.max_led_duty);
            }
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }
}
