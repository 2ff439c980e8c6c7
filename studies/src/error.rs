//! The studies' error: what failed, with its causes in the `source` chain
//! (the binary prints them joined by ": ").

use lightstage_dataset::align::AlignError;
use lightstage_dataset::demosaic::DemosaicError;
use lightstage_dataset::envmap::EnvMapOpError;
use lightstage_dataset::metrics::MetricError;
use lightstage_dataset::recon::ReconError;
use lightstage_dataset::relight::RelightError;
use lightstage_patterns::PlanError;
use lightstage_plot::PlotError;
use lightstage_simulator::render::RenderError;

/// Why a study, a report or a figure table could not be made.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// The input or an intermediate result is not what the study needs.
    #[error("{0}")]
    Invalid(String),
    /// `what` failed because of `source`.
    #[error("{what}")]
    Context {
        what: String,
        source: Box<StudyError>,
    },
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error(transparent)]
    Plan(#[from] PlanError),
    #[error(transparent)]
    Relight(#[from] RelightError),
    #[error(transparent)]
    Recon(#[from] ReconError),
    #[error(transparent)]
    Align(#[from] AlignError),
    #[error(transparent)]
    Demosaic(#[from] DemosaicError),
    #[error(transparent)]
    Metric(#[from] MetricError),
    #[error(transparent)]
    EnvMap(#[from] EnvMapOpError),
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Fmt(#[from] std::fmt::Error),
}

/// A study's result.
pub type StudyResult<T> = Result<T, StudyError>;

/// What failed, on an error or a missing value: the error becomes the
/// cause of a [`StudyError::Context`] naming `what`; a missing value an
/// [`StudyError::Invalid`] naming it.
pub(crate) trait Context<T> {
    fn context(self, what: &str) -> StudyResult<T>;
    fn with_context(self, what: impl FnOnce() -> String) -> StudyResult<T>;
}

impl<T, E: Into<StudyError>> Context<T> for Result<T, E> {
    fn context(self, what: &str) -> StudyResult<T> {
        self.with_context(|| what.to_owned())
    }

    fn with_context(self, what: impl FnOnce() -> String) -> StudyResult<T> {
        self.map_err(|e| StudyError::Context {
            what: what(),
            source: Box::new(e.into()),
        })
    }
}

impl<T> Context<T> for Option<T> {
    fn context(self, what: &str) -> StudyResult<T> {
        self.with_context(|| what.to_owned())
    }

    fn with_context(self, what: impl FnOnce() -> String) -> StudyResult<T> {
        self.ok_or_else(|| StudyError::Invalid(what()))
    }
}

/// Returns a [`StudyError::Invalid`] with the formatted message.
macro_rules! bail {
    ($($arg:tt)*) => {
        return Err($crate::StudyError::Invalid(format!($($arg)*)))
    };
}
pub(crate) use bail;
