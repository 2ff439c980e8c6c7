//! Every failure the API answers with: a status and an [`ApiError`] body.

use axum::Json;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use lightstage_schemas::{ApiError, DocumentError, ValidationError};

use crate::service::ServiceError;

/// A refused request, ready to become a response.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub status: StatusCode,
    pub body: ApiError,
    /// `Retry-After` of a 429, in seconds (1 unless set).
    pub retry_after_s: Option<u64>,
}

impl Failure {
    pub fn new(status: StatusCode, error: &str, message: impl Into<String>) -> Self {
        Self {
            status,
            body: ApiError {
                error: error.into(),
                field: None,
                limit: None,
                message: message.into(),
            },
            retry_after_s: None,
        }
    }

    pub fn with_field(mut self, field: impl Into<String>, limit: Option<String>) -> Self {
        self.body.field = Some(field.into());
        self.body.limit = limit;
        self
    }

    /// 400: the request is malformed (not JSON, a bad path or query value).
    pub fn bad_request(field: &str, limit: &str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "invalid", message).with_field(field, Some(limit.into()))
    }

    /// 422: well-formed, but a value does not fit its field.
    pub fn unprocessable(field: &str, limit: Option<String>, message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", message).with_field(field, limit)
    }

    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }

    pub fn too_large(limit_bytes: usize) -> Self {
        Self::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "too_large",
            format!("the request body is larger than {limit_bytes} bytes"),
        )
        .with_field("(body)", Some(format!("at most {limit_bytes} bytes")))
    }

    pub fn unauthorized(message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNAUTHORIZED, "unauthorized", message)
    }

    /// 403: the token is known but its scope is below `needed`.
    pub fn forbidden(needed: &str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::FORBIDDEN, "forbidden", message)
            .with_field("scope", Some(format!("a token of scope {needed} or above")))
    }

    /// 429: this address presented too many wrong tokens; it may try again
    /// in `retry_after_s`.
    pub fn locked_out(limit_per_min: u32, retry_after_s: u64) -> Self {
        let mut failure = Self::new(
            StatusCode::TOO_MANY_REQUESTS,
            "too_many_requests",
            format!(
                "{limit_per_min} wrong tokens from this address within a minute; no token is \
                 checked from it for {retry_after_s} s"
            ),
        )
        .with_field(
            "Authorization",
            Some(format!("fewer than {limit_per_min} wrong tokens a minute")),
        );
        failure.retry_after_s = Some(retry_after_s.max(1));
        failure
    }

    /// 429, with `Retry-After: 1`: over a rate limit of `per_s` a second.
    pub fn too_many_requests(what: &str, per_s: u32) -> Self {
        Self::new(
            StatusCode::TOO_MANY_REQUESTS,
            "too_many_requests",
            format!("more than {per_s} {what} a second; retry after 1 s"),
        )
        .with_field(what, Some(format!("at most {per_s} a second")))
    }
}

impl From<ValidationError> for Failure {
    fn from(e: ValidationError) -> Self {
        let message = e.to_string();
        Self::unprocessable(&e.field, Some(e.expected), message)
    }
}

impl From<ServiceError> for Failure {
    fn from(e: ServiceError) -> Self {
        let message = e.to_string();
        match e {
            ServiceError::Invalid { field, limit, .. } => {
                Self::unprocessable(&field, limit, message)
            }
            ServiceError::NotFound { .. } => Self::new(StatusCode::NOT_FOUND, "not_found", message),
            ServiceError::Conflict(_) => Self::new(StatusCode::CONFLICT, "conflict", message),
            ServiceError::InsufficientStorage(_) => Self::new(
                StatusCode::INSUFFICIENT_STORAGE,
                "insufficient_storage",
                message,
            ),
            ServiceError::Device { device, .. } => {
                Self::new(StatusCode::SERVICE_UNAVAILABLE, "device", message)
                    .with_field(device, None)
            }
            ServiceError::Internal(_) => Self::internal(message),
        }
    }
}

impl IntoResponse for Failure {
    fn into_response(self) -> Response {
        let status = self.status;
        let retry_after = self.retry_after_s.unwrap_or(1);
        let mut response = (status, Json(self.body)).into_response();
        if status == StatusCode::UNAUTHORIZED {
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        if status == StatusCode::TOO_MANY_REQUESTS {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(retry_after));
        }
        response
    }
}

/// Parses a request body into `T`: 400 when it is not JSON at all, 422
/// naming the JSON path when it is JSON that does not fit `T`.
pub fn parse_json<T: serde::de::DeserializeOwned>(body: &[u8], what: &str) -> Result<T, Failure> {
    let text = std::str::from_utf8(body).map_err(|e| {
        Failure::bad_request(
            "(body)",
            "a UTF-8 JSON document",
            format!("the body is not UTF-8: {e}"),
        )
    })?;
    if let Err(e) = serde_json::from_str::<serde::de::IgnoredAny>(text) {
        return Err(Failure::bad_request(
            "(body)",
            "a JSON document",
            format!("the body is not JSON: {e}"),
        ));
    }
    let mut parsed = lightstage_schemas::from_json_str::<T>(what, text);
    // JSON Schema counts `3.0` as an integer, serde does not: read the body
    // again with integral numbers written as integers.
    if let Err(DocumentError::Parse { message, .. }) = &parsed
        && message.starts_with("invalid type: floating point")
        && let Some(text) = integral_floats_as_integers(text)
    {
        parsed = lightstage_schemas::from_json_str::<T>(what, &text);
    }
    match parsed {
        Ok(value) => Ok(value),
        Err(DocumentError::Parse { field, message, .. }) => {
            let (field, limit) = blame(&field, &message);
            let message = lightstage_schemas::name_once(
                &format!("`{field}`"),
                &without_serde_name(&field, &message),
            );
            Err(Failure::unprocessable(&field, limit, message))
        }
        Err(other) => Err(Failure::internal(other.to_string())),
    }
}

/// `text` with every number that has no fractional part and fits an `i64`
/// or `u64` written as an integer (`1804.0` as `1804`), or `None` when
/// there is none. Float fields read integers as well, so only fields that
/// want an integer see a difference.
fn integral_floats_as_integers(text: &str) -> Option<String> {
    fn visit(v: &mut serde_json::Value, changed: &mut bool) {
        match v {
            serde_json::Value::Number(n) if n.is_f64() => {
                let Some(f) = n.as_f64() else { return };
                // 2^64 is exactly representable; anything at or past it is not a u64.
                if f.fract() == 0.0 && f >= i64::MIN as f64 && f < 18_446_744_073_709_551_616.0 {
                    *v = if f < 0.0 {
                        serde_json::Value::from(f as i64)
                    } else {
                        serde_json::Value::from(f as u64)
                    };
                    *changed = true;
                }
            }
            serde_json::Value::Array(items) => items.iter_mut().for_each(|i| visit(i, changed)),
            serde_json::Value::Object(map) => map.values_mut().for_each(|i| visit(i, changed)),
            _ => {}
        }
    }
    let mut value: serde_json::Value = serde_json::from_str(text).ok()?;
    let mut changed = false;
    visit(&mut value, &mut changed);
    changed.then(|| value.to_string())
}

/// serde's "unknown field `x`" and "missing field `x`" without the name,
/// which the answer puts first: the message says its field once.
fn without_serde_name(field: &str, message: &str) -> String {
    let leaf = field.rsplit('.').next().unwrap_or(field);
    for kind in ["unknown field", "missing field"] {
        if let Some(rest) = message.strip_prefix(&format!("{kind} `{leaf}`")) {
            return format!("{kind}{rest}");
        }
    }
    message.to_owned()
}

/// The field and limit a serde message names. serde reports a missing field
/// at its parent's path, so the field's own name is appended.
fn blame(path: &str, message: &str) -> (String, Option<String>) {
    if let Some(rest) = message.strip_prefix("missing field `") {
        let name = rest.split('`').next().unwrap_or(rest);
        let field = if path == "(document)" {
            name.to_owned()
        } else {
            format!("{path}.{name}")
        };
        return (field, Some("required".into()));
    }
    let limit = message
        .split_once(", expected ")
        .map(|(_, expected)| expected.to_owned());
    (path.to_owned(), limit)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_schemas::SessionConfig;

    fn parse(text: &str) -> Failure {
        parse_json::<SessionConfig>(text.as_bytes(), "session").unwrap_err()
    }

    #[test]
    fn not_json_is_400() {
        let f = parse("{\"pattern\": ");
        assert_eq!(f.status, StatusCode::BAD_REQUEST);
        assert_eq!(f.body.field.as_deref(), Some("(body)"));
    }

    #[test]
    fn a_wrong_type_names_its_path_and_what_was_expected() {
        let f = parse(r#"{"pattern": {"kind": "group", "k": "five"}, "duration": {"seconds": 1}}"#);
        assert_eq!(f.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(f.body.field.as_deref(), Some("pattern.k"));
        assert_eq!(f.body.limit.as_deref(), Some("u32"));
    }

    #[test]
    fn integral_floats_are_integers_as_json_schema_says() {
        let c: SessionConfig = parse_json(
            br#"{"pattern": {"kind": "group", "k": 5.0}, "duration": {"frames": 3.0}, "seed": 1804.0, "fps": 90.0}"#,
            "session",
        )
        .unwrap();
        assert_eq!((c.pattern.k, c.seed, c.fps), (5, 1804, 90.0));
        assert_eq!(c.duration, lightstage_schemas::TakeLength::Frames(3));
        // A fraction is still not an integer, and the path is still named.
        let f = parse(r#"{"pattern": {"kind": "group", "k": 5.5}, "duration": {"frames": 3}}"#);
        assert_eq!(f.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(f.body.field.as_deref(), Some("pattern.k"));
        // Nor is one past the type's range.
        let f = parse(r#"{"pattern": {"kind": "olat"}, "duration": {"frames": 3}, "seed": 1e20}"#);
        assert_eq!(f.body.field.as_deref(), Some("seed"));
    }

    #[test]
    fn a_missing_field_is_named() {
        let f = parse(r#"{"pattern": {"kind": "olat"}}"#);
        assert_eq!(f.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(f.body.field.as_deref(), Some("duration"));
        assert_eq!(f.body.limit.as_deref(), Some("required"));
    }

    #[test]
    fn an_unknown_field_is_named_with_the_known_ones() {
        let f = parse(r#"{"pattern": {"kind": "olat"}, "duration": {"frames": 3}, "fsp": 90}"#);
        assert_eq!(f.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(f.body.field.as_deref(), Some("fsp"), "{f:?}");
        let limit = f.body.limit.unwrap();
        assert!(limit.contains("`fps`"), "{limit}");
    }

    #[test]
    fn service_errors_map_to_their_status() {
        let cases = [
            (
                ServiceError::Invalid {
                    field: "cameras[2]".into(),
                    limit: Some("a camera id of the dome".into()),
                    message: "no camera 999".into(),
                },
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid",
            ),
            (
                ServiceError::NotFound {
                    what: "take",
                    id: "x".into(),
                },
                StatusCode::NOT_FOUND,
                "not_found",
            ),
            (
                ServiceError::Conflict("busy".into()),
                StatusCode::CONFLICT,
                "conflict",
            ),
            (
                ServiceError::InsufficientStorage("full".into()),
                StatusCode::INSUFFICIENT_STORAGE,
                "insufficient_storage",
            ),
            (
                ServiceError::Device {
                    device: "led_bus 3".into(),
                    message: "silent".into(),
                },
                StatusCode::SERVICE_UNAVAILABLE,
                "device",
            ),
            (
                ServiceError::Internal("bug".into()),
                StatusCode::INTERNAL_SERVER_ERROR,
                "internal",
            ),
        ];
        for (error, status, code) in cases {
            let f = Failure::from(error.clone());
            assert_eq!(
                (f.status, f.body.error.as_str()),
                (status, code),
                "{error:?}"
            );
            assert_eq!(f.body.message, error.to_string());
        }
        let f = Failure::from(ServiceError::Invalid {
            field: "cameras[2]".into(),
            limit: Some("a camera id of the dome".into()),
            message: "no camera 999".into(),
        });
        assert_eq!(f.body.field.as_deref(), Some("cameras[2]"));
        assert_eq!(f.body.limit.as_deref(), Some("a camera id of the dome"));
    }
}
