//! A planned take: one step per camera trigger, and the plan's statistics.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// What a frame is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StepKind {
    /// Every light of the session lit, for face tracking.
    FullyLit,
    /// One pattern of the family being cycled.
    Pattern,
}

/// One frame of a plan: when it fires and which lights it lights.
///
/// `pattern` indexes the pattern table; 0 is the fully-lit pattern.
/// `lights` and `levels` have the same length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlanStep {
    pub frame: u64,
    /// Trigger time from the take's first trigger.
    pub t_ns: u64,
    pub kind: StepKind,
    pub pattern: u32,
    pub lights: Vec<u32>,
    pub levels: Vec<f32>,
}

/// One entry of the pattern table, in the spirit of Goliath's
/// `light_pattern_metadata.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PatternTableEntry {
    pub index: u32,
    pub kind: StepKind,
    /// Stratum (spatial cell) the pattern was drawn from; absent for fully lit.
    pub stratum: Option<u32>,
    pub lights: Vec<u32>,
    pub levels: Vec<f32>,
}

/// The statistics of a whole plan, computed in one pass over its steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlanSummary {
    /// `olat`, `random5`, `group10`, ...
    pub pattern: String,
    pub seed: u64,
    pub frames: u64,
    pub fps: f64,
    pub duration_s: f64,
    pub fully_lit_every: u32,
    /// Frames in one pattern cycle, fully-lit frames included.
    pub cycle_frames: u64,
    pub cycle_s: f64,
    /// Pattern frames in one cycle: lights for OLAT, groups or sets otherwise.
    pub patterns_per_cycle: u32,
    /// Whole cycles completed within the take.
    pub cycles_complete: u64,
    pub lights: u32,
    pub strata: u32,
    /// Lights in each stratum, in stratum order.
    pub stratum_sizes: Vec<u32>,
    /// Numerical rank of the frame x light matrix of pattern frames.
    pub rank: u32,
    /// Fewest and most pattern frames any light of the session is lit in.
    pub light_use_min: u64,
    pub light_use_max: u64,
    /// Pattern frames each light of the session is lit in, by light id.
    pub light_uses: BTreeMap<u32, u64>,
    /// Mean angle, seen from the dome centre, between the light centroids
    /// of consecutive pattern frames.
    pub mean_consecutive_angle_deg: f64,
    /// Mean angle between the light centroids of two distinct pattern frames
    /// drawn at random from the plan: the baseline a random order gives.
    #[serde(default)]
    pub mean_random_pair_angle_deg: f64,
    /// `mean_consecutive_angle_deg / mean_random_pair_angle_deg`: how much
    /// further apart consecutive pattern frames are than random ones.
    #[serde(default)]
    pub consecutive_spread_ratio: f64,
    /// Pattern frames that came from the same stratum as the one before.
    pub same_stratum_repeats: u64,
    /// Rate of the fully-lit flashes; 0 when there are none.
    pub flash_hz: f64,
    /// Highest instantaneous power of any frame.
    pub peak_power_w: f64,
    /// Average electrical power over the whole take.
    pub mean_power_w: f64,
    /// Highest average power over any rolling window.
    pub max_rolling_power_w: f64,
    /// Highest fraction of a rolling window any LED was on.
    pub max_led_duty: f64,
    pub warnings: Vec<String>,
    /// Frames the statistics were walked over: the first
    /// `statistics_frames` of the take. Equal to `frames` unless the limits
    /// were proved by bounds (`limits_checked` is `bound`) and the take is
    /// longer than the walk's cap, so a short take's statistics are the
    /// whole take's. Walked fields: `rank`, `light_use_min`,
    /// `light_use_max`, `light_uses`, the angle fields,
    /// `same_stratum_repeats`, `peak_power_w`, `mean_power_w`,
    /// `max_rolling_power_w` and `max_led_duty`. The others (`frames`,
    /// `duration_s`, `cycle_frames`, `patterns_per_cycle`,
    /// `cycles_complete`, `flash_hz`, strata) are the whole take's. 0 in
    /// summaries written before this field, which walked every frame.
    #[serde(default)]
    pub statistics_frames: u64,
    /// How the limits were checked for the whole take.
    #[serde(default)]
    pub limits_checked: LimitsChecked,
    /// Worst-case instantaneous power of any frame of the take, from the
    /// family's heaviest frame; at least `peak_power_w`.
    #[serde(default)]
    pub bound_peak_power_w: f64,
    /// Worst-case average power over any rolling window of the take; at
    /// least `max_rolling_power_w`.
    #[serde(default)]
    pub bound_rolling_power_w: f64,
    /// Worst-case fraction of any rolling window an LED is on; at least
    /// `max_led_duty`.
    #[serde(default)]
    pub bound_led_duty: f64,
}

/// How a plan's limits were shown to hold for every frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LimitsChecked {
    /// Worst-case bounds (`bound_*`) are within every limit, so no frame
    /// can break one: proved without walking the take.
    Bound,
    /// A bound exceeded a limit (or the summary predates bounds), so every
    /// frame was walked and checked.
    #[default]
    Walk,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A summary as `lightstage plan` printed it before the bound fields
    /// (light uses cut to two lights): it still reads, as a walked one.
    #[test]
    fn a_summary_from_before_the_bounds_reads_as_walked() {
        let old = r#"{"pattern": "group5", "seed": 0, "frames": 360000, "fps": 1000.0, "duration_s": 360.0, "fully_lit_every": 3, "cycle_frames": 138, "cycle_s": 0.138, "patterns_per_cycle": 92, "cycles_complete": 2608, "lights": 460, "strata": 8, "stratum_sizes": [60, 60, 60, 60, 55, 55, 55, 55], "rank": 92, "light_use_min": 2608, "light_use_max": 2609, "light_uses": {"0": 2608, "1": 2609}, "mean_consecutive_angle_deg": 135.95433728654723, "mean_random_pair_angle_deg": 89.34193715016448, "consecutive_spread_ratio": 1.5217303499703323, "same_stratum_repeats": 0, "flash_hz": 333.3333333333333, "peak_power_w": 345.0, "mean_power_w": 125.0, "max_rolling_power_w": 125.22, "max_led_duty": 0.343, "warnings": []}"#;
        let s: PlanSummary = serde_json::from_str(old).unwrap();
        assert_eq!(s.frames, 360_000);
        assert_eq!(s.max_led_duty, 0.343);
        assert_eq!(s.statistics_frames, 0);
        assert_eq!(s.limits_checked, LimitsChecked::Walk);
        assert_eq!(s.bound_led_duty, 0.0);
        // And the new fields round-trip under their names.
        let mut v = serde_json::to_value(&s).unwrap();
        assert_eq!(v["limits_checked"], "walk");
        v["limits_checked"] = "bound".into();
        v["statistics_frames"] = 524_288.into();
        let back: PlanSummary = serde_json::from_value(v).unwrap();
        assert_eq!(back.limits_checked, LimitsChecked::Bound);
        assert_eq!(back.statistics_frames, 524_288);
    }
}
