//! Light-pattern schedules: from a dome and a session config to the steps of
//! a take.
//!
//! **Invariant:** this crate is pure. It does no I/O, reads no clock, and its
//! only randomness is a generator seeded from the session's `seed`, so a
//! plan is a function of (dome, config) alone.
//!
//! ```
//! use lightstage_patterns::Plan;
//! use lightstage_schemas::{DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength};
//!
//! let dome = DomeCalibration::simulated(&SimDomeSpec::default());
//! let mut config = SessionConfig::new(PatternSpec::new(PatternKind::Group, 5), TakeLength::Seconds(10.0));
//! config.photosensitivity_acknowledged = true; // 30 Hz fully-lit flashes
//! let plan = Plan::new(&dome, &config)?;
//! let summary = plan.summarize()?;
//! assert_eq!(summary.cycle_frames, 138); // 92 groups + 46 fully-lit frames
//! assert_eq!(summary.rank, 92);
//! let first = plan.steps().nth(1).unwrap();
//! assert_eq!(first.lights.len(), 5);
//! # Ok::<(), lightstage_patterns::PlanError>(())
//! ```

mod error;
mod geom;
mod layout;
mod plan;
pub mod preview;
mod rng;
mod stats;

pub use error::{LimitViolation, PlanError};
pub use geom::{direction_of, lon_lat, map_point};
pub use plan::{MIN_DMX_FPS, PHOTOSENSITIVE_BAND_HZ, PatternTable, Plan, Steps, t_ns};
pub use stats::STATISTICS_FRAMES;
