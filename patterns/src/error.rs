//! Why a plan was refused.

use lightstage_schemas::ValidationError;

/// A limit a planned frame would break.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LimitViolation {
    #[error("light {light} at level {level} exceeds its max_level {max}")]
    Level { light: u32, level: f32, max: f32 },
    #[error("frame power {watts:.1} W exceeds max_frame_power_w {max} W")]
    FramePower { watts: f64, max: f64 },
    #[error("average power {watts:.1} W over {window_ms} ms exceeds max_rolling_power_w {max} W")]
    RollingPower {
        watts: f64,
        max: f64,
        window_ms: f64,
    },
    #[error("light {light} is on {duty:.3} of {window_ms} ms, more than max_led_duty {max}")]
    LedDuty {
        light: u32,
        duty: f64,
        max: f64,
        window_ms: f64,
    },
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("session config: {0}")]
    Config(#[from] ValidationError),
    #[error("dome calibration: {0}")]
    Dome(ValidationError),
    #[error(
        "`lights`: light id {id} is not in the dome, whose {count} light ids are {first}..={last}"
    )]
    UnknownLight {
        id: u32,
        count: usize,
        first: u32,
        last: u32,
    },
    #[error("`cameras`: camera id {id} is not in the dome, which has {count} cameras")]
    UnknownCamera { id: u32, count: usize },
    #[error(
        "`pattern.k`: {k} lights per frame is out of range; allowed 1..={lights} (the session's light count)"
    )]
    PatternSize { k: u32, lights: usize },
    #[error(
        "`pattern.strata`: {strata} strata need at least {strata} lights, but the session has {lights}"
    )]
    FewerLightsThanStrata { strata: u32, lights: usize },
    #[error(
        "`photosensitivity_acknowledged`: fully-lit frames would flash at {flash_hz} Hz, inside the 3-60 Hz photosensitive band; set it to true to accept"
    )]
    Photosensitivity { flash_hz: f64 },
    #[error(
        "`fps`: {fps_hz} frames a second is faster than devices.led_outputs[{output}] ({url}) takes: its max_refresh_hz is {max_hz}"
    )]
    OutputRefresh {
        output: usize,
        url: String,
        fps_hz: f64,
        max_hz: f64,
    },
    #[error(
        "`fps`: {fps_hz} frames a second is slower than devices.led_outputs[{output}] ({url}) allows: at least {min_hz}, as its keep-alives ride on frames and receivers drop a silent source after 2.5 s"
    )]
    OutputKeepAlive {
        output: usize,
        url: String,
        fps_hz: f64,
        min_hz: f64,
    },
    #[error("frame {frame}: {violation}")]
    Limit {
        frame: u64,
        violation: LimitViolation,
    },
    #[error(
        "`duration`: {frames} frames at {fps} fps last {duration_s} s, longer than the limit `limits.max_take_ns` = {max_ns} ns ({max_h} h, inclusive)"
    )]
    TakeTooLong {
        frames: u64,
        fps: f64,
        duration_s: f64,
        max_ns: u64,
        max_h: f64,
    },
    #[error(
        "`duration`: {frames} frames is too long: step times or pattern indexes would overflow"
    )]
    TooLong { frames: u64 },
}

impl PlanError {
    /// The field of the session config (or, for `Dome`, of the
    /// calibration) the refusal is about, as the API names it; `None` for
    /// a frame's limit, which no one field sets.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Config(e) | Self::Dome(e) => Some(&e.field),
            Self::UnknownLight { .. } => Some("lights"),
            Self::UnknownCamera { .. } => Some("cameras"),
            Self::PatternSize { .. } => Some("pattern.k"),
            Self::FewerLightsThanStrata { .. } => Some("pattern.strata"),
            Self::Photosensitivity { .. } => Some("photosensitivity_acknowledged"),
            Self::OutputRefresh { .. } | Self::OutputKeepAlive { .. } => Some("fps"),
            Self::TakeTooLong { .. } | Self::TooLong { .. } => Some("duration"),
            Self::Limit { .. } => None,
        }
    }

    /// The limit the refusal states on its own, beside the message.
    pub fn limit(&self) -> Option<String> {
        match self {
            Self::TakeTooLong { max_ns, max_h, .. } => Some(format!(
                "at most limits.max_take_ns = {max_ns} ns ({max_h} h), inclusive"
            )),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every refusal's message names the field `field()` gives, in
    /// backticks, once.
    #[test]
    fn each_refusal_names_its_field_in_its_message() {
        let refusals = [
            PlanError::Config(ValidationError::new("fps", "a number", 0)),
            PlanError::UnknownLight {
                id: 9,
                count: 2,
                first: 0,
                last: 1,
            },
            PlanError::UnknownCamera { id: 9, count: 2 },
            PlanError::PatternSize { k: 0, lights: 5 },
            PlanError::FewerLightsThanStrata {
                strata: 8,
                lights: 5,
            },
            PlanError::Photosensitivity { flash_hz: 30.0 },
            PlanError::OutputRefresh {
                output: 0,
                url: "u".into(),
                fps_hz: 90.0,
                max_hz: 44.0,
            },
            PlanError::OutputKeepAlive {
                output: 0,
                url: "u".into(),
                fps_hz: 0.1,
                min_hz: 1.0,
            },
            PlanError::TakeTooLong {
                frames: 1,
                fps: 1.0,
                duration_s: 1.0,
                max_ns: 1,
                max_h: 1.0,
            },
            PlanError::TooLong { frames: 1 },
        ];
        for e in refusals {
            let field = e.field().expect("a field");
            let message = e.to_string();
            assert_eq!(
                message.matches(&format!("`{field}`")).count(),
                1,
                "{message}"
            );
        }
        let limit = PlanError::Limit {
            frame: 3,
            violation: LimitViolation::FramePower {
                watts: 9.0,
                max: 1.0,
            },
        };
        assert_eq!(limit.field(), None);
    }
}
