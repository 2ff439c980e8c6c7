//! Errors that name the document, the field and what was expected.

use std::fmt;

/// A semantic check on a parsed document failed.
///
/// `field` is a JSON path such as `lights[3].max_level`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{field}`: expected {expected}, found {found}")]
pub struct ValidationError {
    pub field: String,
    pub expected: String,
    pub found: String,
}

impl ValidationError {
    pub fn new(
        field: impl Into<String>,
        expected: impl Into<String>,
        found: impl fmt::Display,
    ) -> Self {
        Self {
            field: field.into(),
            expected: expected.into(),
            found: found.to_string(),
        }
    }
}

/// Reading a document failed.
#[derive(Debug, thiserror::Error)]
pub enum DocumentError {
    #[error("cannot read {document}")]
    Io {
        document: String,
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid JSON or does not fit the type.
    #[error("{document}: field `{field}` (line {line}, column {column}): {message}")]
    Parse {
        document: String,
        field: String,
        line: usize,
        column: usize,
        message: String,
    },
    /// The document parsed but a value is out of its allowed range.
    #[error("{document}: {error}")]
    Invalid {
        document: String,
        error: ValidationError,
    },
    #[error(
        "{document}: `schema_version` {found} is newer than this build reads (at most {supported})"
    )]
    UnsupportedVersion {
        document: String,
        found: u32,
        supported: u32,
    },
}

impl DocumentError {
    pub fn invalid(document: impl Into<String>, error: ValidationError) -> Self {
        Self::Invalid {
            document: document.into(),
            error,
        }
    }
}

/// Helpers for range checks that build a [`ValidationError`].
pub(crate) fn check_finite(field: &str, values: &[f64]) -> Result<(), ValidationError> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(ValidationError::new(field, "finite numbers", v)),
        None => Ok(()),
    }
}
