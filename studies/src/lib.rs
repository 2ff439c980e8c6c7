//! Studies and reports on the simulated dome, and the docs' figure tables.
//!
//! [`pattern_study`] asks which pattern family to capture a moving face
//! with; [`report`] holds the other reports (env-map resolution, pattern
//! family, relight cost) and the simulated OLAT basis they start from;
//! [`figures`] splices generated tables into the markdown between
//! `<!-- figures:NAME begin/end -->` markers and turns the benches'
//! `BENCH_JSON` lines into tables. `lightstage report` is the command
//! over them.
//!
//! **Invariant:** nothing here knows the capture pipeline or the API: the
//! studies see a calibration, the simulator's renderer and the dataset
//! tools.

mod error;
pub mod figures;
pub mod pattern_study;
pub mod report;

pub use error::{StudyError, StudyResult};
