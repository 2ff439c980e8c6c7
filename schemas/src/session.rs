//! What a session script asks for.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::dome::DomeLimits;
use crate::error::ValidationError;

/// Highest frame rate a session may ask for.
pub const MAX_FPS: f64 = 10_000.0;

/// Which family of light patterns a take cycles through.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PatternKind {
    /// One light per pattern frame.
    Olat,
    /// `k` spatially unstructured lights per pattern frame.
    Random,
    /// One spatially compact group of `k` lights per pattern frame.
    Group,
}

/// The pattern family and its parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PatternSpec {
    pub kind: PatternKind,
    /// Lights per pattern frame for `random` and `group`; ignored by `olat`.
    #[serde(default = "default_k")]
    pub k: u32,
    /// Spatial cells the lights are stratified into.
    #[serde(default = "default_strata")]
    pub strata: u32,
    /// How many of the most recent pattern frames the next cell is chosen to
    /// be furthest from: the previous frame first, older ones breaking ties.
    #[serde(default = "default_history")]
    pub history: u32,
}

fn default_k() -> u32 {
    5
}
fn default_strata() -> u32 {
    8
}
fn default_history() -> u32 {
    3
}

impl PatternSpec {
    pub fn new(kind: PatternKind, k: u32) -> Self {
        Self {
            kind,
            k,
            strata: default_strata(),
            history: default_history(),
        }
    }

    /// Lights lit by one pattern frame.
    pub fn lights_per_frame(&self) -> u32 {
        match self.kind {
            PatternKind::Olat => 1,
            PatternKind::Random | PatternKind::Group => self.k,
        }
    }

    /// A short name: `olat`, `random5`, `group10`.
    pub fn name(&self) -> String {
        match self.kind {
            PatternKind::Olat => "olat".into(),
            PatternKind::Random => format!("random{}", self.k),
            PatternKind::Group => format!("group{}", self.k),
        }
    }
}

/// How long a take runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum TakeLength {
    Frames(u64),
    Seconds(f64),
}

/// A named span of a take planned ahead, e.g. `{"name": "sentence-12", ...}`.
/// `end_frame` is exclusive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    pub name: String,
    pub start_frame: u64,
    pub end_frame: u64,
}

/// A session script's request for one take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    pub pattern: PatternSpec,
    #[serde(default)]
    pub seed: u64,
    /// Camera trigger rate, frames per second, in (0, 10000]. It is kept to
    /// the nearest millihertz.
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// Every this many frames, starting at frame 0, all of the session's
    /// lights are lit for face tracking. 0 means never; 1 is refused because
    /// it leaves no pattern frames.
    #[serde(default = "default_fully_lit_every")]
    pub fully_lit_every: u32,
    /// Level of each light in a fully-lit frame, a fraction of full drive.
    #[serde(default = "default_fully_lit_level")]
    pub fully_lit_level: f32,
    /// Level of each lit light in a pattern frame.
    #[serde(default = "default_pattern_level")]
    pub pattern_level: f32,
    /// Camera exposure, which is also how long the LEDs are on per frame.
    #[serde(default = "default_exposure_us")]
    pub exposure_us: u32,
    #[serde(default)]
    pub gain_db: f32,
    pub duration: TakeLength,
    /// Camera ids to record; absent means every camera of the dome.
    #[serde(default)]
    pub cameras: Option<Vec<u32>>,
    /// Light ids to use; absent means every light of the dome.
    #[serde(default)]
    pub lights: Option<Vec<u32>>,
    #[serde(default)]
    pub segments: Vec<Segment>,
    /// Limits tighter than the dome's own. A looser value than the dome's is
    /// ignored: the dome's hardware limit always holds.
    #[serde(default)]
    pub limits: Option<DomeLimits>,
    /// Set to true to accept a fully-lit flash rate between 3 and 60 Hz,
    /// the photosensitive-epilepsy band. Planning refuses it otherwise.
    #[serde(default)]
    pub photosensitivity_acknowledged: bool,
}

fn default_fps() -> f64 {
    90.0
}
fn default_fully_lit_every() -> u32 {
    3
}
fn default_fully_lit_level() -> f32 {
    0.25
}
fn default_pattern_level() -> f32 {
    1.0
}
fn default_exposure_us() -> u32 {
    2500
}

impl SessionConfig {
    /// A config with every default and the given pattern and length.
    pub fn new(pattern: PatternSpec, duration: TakeLength) -> Self {
        Self {
            pattern,
            seed: 0,
            fps: default_fps(),
            fully_lit_every: default_fully_lit_every(),
            fully_lit_level: default_fully_lit_level(),
            pattern_level: default_pattern_level(),
            exposure_us: default_exposure_us(),
            gain_db: 0.0,
            duration,
            cameras: None,
            lights: None,
            segments: Vec::new(),
            limits: None,
            photosensitivity_acknowledged: false,
        }
    }

    /// The frame rate in millihertz, the exact form plans compute time from.
    pub fn fps_millihertz(&self) -> u64 {
        (self.fps * 1000.0).round() as u64
    }

    /// Checks each value against its range, independent of any dome.
    pub fn validate(&self) -> Result<(), ValidationError> {
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= MAX_FPS)
            || self.fps_millihertz() == 0
        {
            return Err(ValidationError::new(
                "fps",
                format!("a number in (0, {MAX_FPS}]"),
                self.fps,
            ));
        }
        if self.fully_lit_every == 1 {
            return Err(ValidationError::new(
                "fully_lit_every",
                "0 (never) or an integer >= 2 (1 leaves no pattern frames)",
                1,
            ));
        }
        let p = &self.pattern;
        if p.kind != PatternKind::Olat && p.k == 0 {
            return Err(ValidationError::new("pattern.k", "an integer >= 1", 0));
        }
        if p.strata == 0 {
            return Err(ValidationError::new("pattern.strata", "an integer >= 1", 0));
        }
        if p.history == 0 {
            return Err(ValidationError::new(
                "pattern.history",
                "an integer >= 1",
                0,
            ));
        }
        for (name, level) in [
            ("fully_lit_level", self.fully_lit_level),
            ("pattern_level", self.pattern_level),
        ] {
            if !(level.is_finite() && (0.0..=1.0).contains(&level)) {
                return Err(ValidationError::new(name, "a fraction in [0, 1]", level));
            }
        }
        let period_us = 1e6 / self.fps;
        if self.exposure_us == 0 || f64::from(self.exposure_us) > period_us {
            return Err(ValidationError::new(
                "exposure_us",
                format!(
                    "an integer in [1, {}] (the frame period at {} fps)",
                    period_us.floor(),
                    self.fps
                ),
                self.exposure_us,
            ));
        }
        if !(self.gain_db.is_finite() && (0.0..=48.0).contains(&self.gain_db)) {
            return Err(ValidationError::new(
                "gain_db",
                "a number in [0, 48]",
                self.gain_db,
            ));
        }
        match self.duration {
            TakeLength::Frames(0) => {
                return Err(ValidationError::new(
                    "duration.frames",
                    "an integer >= 1",
                    0,
                ));
            }
            TakeLength::Seconds(s) if !(s.is_finite() && s > 0.0) || self.frame_count() == 0 => {
                return Err(ValidationError::new(
                    "duration.seconds",
                    format!("a number >= one frame period ({} s)", 1.0 / self.fps),
                    s,
                ));
            }
            _ => {}
        }
        for (list, name) in [(&self.cameras, "cameras"), (&self.lights, "lights")] {
            if let Some(ids) = list {
                if ids.is_empty() {
                    return Err(ValidationError::new(
                        name,
                        "at least one id, or the field left out",
                        "an empty list",
                    ));
                }
                let mut seen = std::collections::HashSet::new();
                if let Some(dup) = ids.iter().find(|id| !seen.insert(**id)) {
                    return Err(ValidationError::new(
                        name,
                        "ids without repeats",
                        format!("{dup} twice"),
                    ));
                }
            }
        }
        let frames = self.frame_count();
        for (i, s) in self.segments.iter().enumerate() {
            if s.name.is_empty() {
                return Err(ValidationError::new(
                    format!("segments[{i}].name"),
                    "a non-empty name",
                    "\"\"",
                ));
            }
            if !(s.start_frame < s.end_frame && s.end_frame <= frames) {
                return Err(ValidationError::new(
                    format!("segments[{i}].end_frame"),
                    format!("start_frame < end_frame <= {frames} (the take's frames)"),
                    format!("{}..{}", s.start_frame, s.end_frame),
                ));
            }
        }
        if let Some(limits) = &self.limits {
            limits.validate("limits")?;
        }
        Ok(())
    }

    /// Frames in the take: `seconds` is rounded down to whole frames.
    pub fn frame_count(&self) -> u64 {
        match self.duration {
            TakeLength::Frames(n) => n,
            TakeLength::Seconds(s) => {
                let mhz = self.fps_millihertz() as f64;
                // A tiny epsilon so that 10 s at 90 fps is 900 frames, not 899.
                ((s * mhz / 1000.0) + 1e-9).floor().max(0.0) as u64
            }
        }
    }

    /// The limits in force: the tighter of the dome's and the session's.
    pub fn effective_limits(&self, dome: &DomeLimits) -> DomeLimits {
        match &self.limits {
            None => dome.clone(),
            Some(s) => DomeLimits {
                max_frame_power_w: s.max_frame_power_w.min(dome.max_frame_power_w),
                max_rolling_power_w: s.max_rolling_power_w.min(dome.max_rolling_power_w),
                // The average over a shorter window peaks higher, so the
                // shorter window is the stricter test.
                rolling_window_ns: s.rolling_window_ns.min(dome.rolling_window_ns),
                max_led_duty: s.max_led_duty.min(dome.max_led_duty),
                max_take_ns: s.max_take_ns.min(dome.max_take_ns),
            },
        }
    }
}
