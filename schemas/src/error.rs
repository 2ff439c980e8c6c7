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

/// `message` after what it is about, `subject` (a field, a device, a
/// bus), named once: a message that already starts with it (`field: ...`
/// or `` `field`: ... ``) is kept as it is. Every layer that adds what an
/// error is about goes through this, so none names it twice.
pub fn name_once(subject: &str, message: &str) -> String {
    if subject.is_empty() || message_names(subject, message) {
        message.to_owned()
    } else {
        format!("{subject}: {message}")
    }
}

/// `message` without its leading `subject: ` (or `` `subject`: ``), for a
/// layer that names the subject its own way (the CLI names a flag).
pub fn without_subject<'a>(subject: &str, message: &'a str) -> &'a str {
    let plain = message
        .strip_prefix(subject)
        .and_then(|rest| rest.strip_prefix(": "));
    let quoted = message
        .strip_prefix('`')
        .and_then(|m| m.strip_prefix(subject))
        .and_then(|rest| rest.strip_prefix("`: "));
    plain.or(quoted).unwrap_or(message)
}

fn message_names(subject: &str, message: &str) -> bool {
    without_subject(subject, message).len() != message.len()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_subject_is_named_once() {
        let m = "`photosensitivity_acknowledged`: fully-lit frames would flash at 30 Hz";
        assert_eq!(name_once("photosensitivity_acknowledged", m), m);
        assert_eq!(
            name_once("bus 4", "bus 4: controller 22 did not answer"),
            "bus 4: controller 22 did not answer"
        );
        assert_eq!(
            name_once("bus 4", "controller 22 did not answer"),
            "bus 4: controller 22 did not answer"
        );
        // A longer name that starts with the subject is another subject.
        assert_eq!(name_once("bus 4", "bus 42: x"), "bus 4: bus 42: x");
        assert_eq!(name_once("fps", "fps_max: x"), "fps: fps_max: x");
        assert_eq!(name_once("", "x"), "x");
    }

    #[test]
    fn the_subject_comes_off_for_a_layer_that_names_it_its_own_way() {
        assert_eq!(
            without_subject("pattern.k", "`pattern.k`: 0 lights"),
            "0 lights"
        );
        assert_eq!(without_subject("led", "led: bus 4: x"), "bus 4: x");
        assert_eq!(without_subject("led", "leds: x"), "leds: x");
        assert_eq!(without_subject("k", "`pattern.k`: x"), "`pattern.k`: x");
    }
}
