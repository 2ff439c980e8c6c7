//! A node's part read over its API (cargo feature `remote`).
//!
//! `GET {url}/api/v1/takes/{take_id}/files/{rel}` with
//! `Authorization: Bearer <token>` and `Range: bytes=a-b`, `HEAD` for a
//! length (`docs/protocols/node-api.md`, "Camera files"). HTTP/1.1
//! through ureq without its default features (no compression):
//! synchronous, so the reader needs no async runtime. An `https://` node
//! is read over TLS that accepts only its pinned certificate
//! (`crate::tls`); plain `http://` otherwise.

use std::fmt;
use std::io::Read;
use std::sync::Arc;
use std::time::Duration;

use lightstage_schemas::TakePart;
use ureq::Agent;
use ureq::http::{Response, StatusCode, header};

use crate::TakeError;
use crate::parts::PartConnector;
use crate::store::{TakeStore, check_rel_path, checked_len, is_plain_name};
use crate::trust::TrustedNodes;

/// How long a connection may take to open.
pub const CONNECT_TIMEOUT_MS: u64 = 5_000;
/// How long the node may take to answer a request (its headers).
pub const RESPONSE_TIMEOUT_MS: u64 = 30_000;
/// How long one answer's body may take: a frame, a 4 MiB copy chunk or a
/// document of at most 1 GiB (`MAX_PATTERN_TABLE_BYTES`) on the capture
/// network.
pub const BODY_TIMEOUT_MS: u64 = 120_000;
/// Bytes of an error body kept for the message.
const ERROR_BODY_BYTES: usize = 4096;

/// Opens node parts over their `url` with one token, only on the
/// operator's nodes.
#[derive(Clone)]
pub struct HttpParts {
    token: Option<String>,
    trusted: TrustedNodes,
}

impl fmt::Debug for HttpParts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HttpParts")
            .field("token", &self.token.as_ref().map(|_| "<set>"))
            .field("trusted", &self.trusted)
            .finish()
    }
}

impl HttpParts {
    /// `token` is the nodes' bearer token (`LIGHTSTAGE_TOKEN` for the CLI);
    /// `trusted` the only nodes it goes to. A part whose name and URL match
    /// none of them is refused ([`TakeError::UntrustedNode`]) before a
    /// connection is opened.
    pub fn new(token: Option<String>, trusted: TrustedNodes) -> Self {
        Self { token, trusted }
    }
}

impl PartConnector for HttpParts {
    fn connect(&self, take_id: &str, part: &TakePart) -> Result<Arc<dyn TakeStore>, TakeError> {
        let url = part.url.as_deref().ok_or_else(|| TakeError::Part {
            part: part.name.clone(),
            message: "parts.json gives no url".into(),
        })?;
        let Some(node) = self.trusted.check(&part.name, url) else {
            let dir = std::path::Path::new(&part.dir);
            return Err(TakeError::UntrustedNode {
                part: part.name.clone(),
                url: url.to_owned(),
                configured: self
                    .trusted
                    .get(&part.name)
                    .map(|t| (t.url.clone(), t.source.clone())),
                recorded_dir: (!part.dir.is_empty() && dir.join("take.json").is_file())
                    .then(|| part.dir.clone()),
            });
        };
        // The operator's node, not the take's URL: the same scheme, host
        // and port, and the only ones the token goes to.
        let url = node.origin.to_string();
        let pin = node.tls_sha256.map(|pin| (part.name.as_str(), pin));
        let store =
            HttpStore::with_pin(&url, take_id, self.token.as_deref(), pin).map_err(|message| {
                TakeError::Part {
                    part: part.name.clone(),
                    message,
                }
            })?;
        Ok(Arc::new(store))
    }
}

/// One part's files on a node.
pub struct HttpStore {
    /// `{url}/api/v1/takes/{take_id}/files/`
    base: String,
    auth: Option<String>,
    agent: Agent,
}

impl fmt::Debug for HttpStore {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HttpStore")
            .field("base", &self.base)
            .field("auth", &self.auth.as_ref().map(|_| "<set>"))
            .finish_non_exhaustive()
    }
}

impl HttpStore {
    /// A store for take `take_id` on the node at `url` (`http://host:port`).
    pub fn new(url: &str, take_id: &str, token: Option<&str>) -> Result<Self, String> {
        Self::with_pin(url, take_id, token, None)
    }

    /// A store on the node at `url`: `http://`, or `https://` with `pin`
    /// (the node's name and the SHA-256 of its certificate), the only
    /// certificate accepted.
    pub fn with_pin(
        url: &str,
        take_id: &str,
        token: Option<&str>,
        pin: Option<(&str, [u8; lightstage_schemas::nodes::TLS_SHA256_BYTES])>,
    ) -> Result<Self, String> {
        let url = url.trim_end_matches('/');
        let https = url.starts_with("https://");
        if !https && !url.starts_with("http://") {
            return Err(format!("url {url:?}: a node URL is http:// or https://"));
        }
        if https && pin.is_none() {
            return Err(format!(
                "url {url:?}: an https:// node is read only with its certificate pinned \
                 (tls_sha256 of --node, [nodes] or the dome file)"
            ));
        }
        if !https && pin.is_some() {
            return Err(format!(
                "url {url:?}: a pinned node is read over https://, not plain HTTP"
            ));
        }
        url.parse::<ureq::http::Uri>()
            .map_err(|e| format!("url {url:?}: {e}"))?;
        if !is_plain_name(take_id) {
            return Err(format!("take id {take_id:?} is not a plain name"));
        }
        if let Some(t) = token
            && !t.bytes().all(|b| b.is_ascii_graphic())
        {
            return Err("the token is not visible ASCII (what a header carries)".into());
        }
        let ms = |v| Some(Duration::from_millis(v));
        let config = Agent::config_builder()
            // Statuses are answers to read, not transport errors.
            .http_status_as_error(false)
            .timeout_connect(ms(CONNECT_TIMEOUT_MS))
            .timeout_recv_response(ms(RESPONSE_TIMEOUT_MS))
            .timeout_recv_body(ms(BODY_TIMEOUT_MS))
            .build();
        let agent = match pin {
            Some((node, pin)) => crate::tls::pinned_agent(node, pin, config)?,
            None => config.new_agent(),
        };
        Ok(Self {
            base: format!("{url}/api/v1/takes/{take_id}/files/"),
            auth: token.map(|t| format!("Bearer {t}")),
            agent,
        })
    }

    fn url(&self, rel: &str) -> String {
        format!("{}{rel}", self.base)
    }

    fn remote(&self, rel: &str, message: impl Into<String>) -> TakeError {
        TakeError::Remote {
            location: self.url(rel),
            message: message.into(),
        }
    }

    /// Sends one request and returns the answer with its body unread.
    fn send(
        &self,
        head: bool,
        rel: &str,
        range: Option<(u64, u64)>,
    ) -> Result<Response<ureq::Body>, TakeError> {
        check_rel_path(rel)?;
        let url = self.url(rel);
        let result = if head {
            let mut request = self.agent.head(&url);
            if let Some(auth) = &self.auth {
                request = request.header(header::AUTHORIZATION, auth);
            }
            request.call()
        } else {
            let mut request = self.agent.get(&url);
            if let Some(auth) = &self.auth {
                request = request.header(header::AUTHORIZATION, auth);
            }
            if let Some((first, last)) = range {
                request = request.header(header::RANGE, format!("bytes={first}-{last}"));
            }
            request.call()
        };
        result.map_err(|e| match crate::tls::pin_mismatch(&e) {
            // Not "unreachable": the node answered with another
            // certificate, which must stop the read, never send it to the
            // part's recorded directory instead.
            Some(mismatch) => self.remote(rel, mismatch.to_string()),
            None => TakeError::Unreachable {
                location: self.url(rel),
                message: e.to_string(),
            },
        })
    }

    /// Reads the body into `out`: at most `out.len()` bytes, or an error.
    fn body_into(
        &self,
        rel: &str,
        response: &mut Response<ureq::Body>,
        out: &mut [u8],
    ) -> Result<usize, TakeError> {
        let failed = |e: std::io::Error| self.remote(rel, format!("the body failed: {e}"));
        let mut reader = response.body_mut().as_reader();
        let mut n = 0;
        while n < out.len() {
            match reader.read(&mut out[n..]) {
                Ok(0) => return Ok(n),
                Ok(k) => n += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(failed(e)),
            }
        }
        let mut extra = [0u8; 1];
        match reader.read(&mut extra) {
            Ok(0) => Ok(n),
            Ok(_) => Err(self.remote(
                rel,
                format!("the node sent more than the {} bytes asked for", out.len()),
            )),
            Err(e) => Err(failed(e)),
        }
    }

    /// The error for an answer that is not what was asked for, with the
    /// message of the node's `ApiError` body when it has one.
    fn refused(&self, rel: &str, mut response: Response<ureq::Body>) -> TakeError {
        let status = response.status();
        if status == StatusCode::NOT_FOUND {
            return TakeError::NotFound {
                location: self.url(rel),
            };
        }
        let mut buf = Vec::new();
        let _ = response
            .body_mut()
            .as_reader()
            .take(ERROR_BODY_BYTES as u64)
            .read_to_end(&mut buf);
        let detail = serde_json::from_slice::<lightstage_schemas::ApiError>(&buf)
            .map(|e| e.message)
            .unwrap_or_else(|_| String::from_utf8_lossy(&buf).into_owned());
        let hint = if status == StatusCode::UNAUTHORIZED {
            " (the node's token goes in LIGHTSTAGE_TOKEN)"
        } else {
            ""
        };
        self.remote(rel, format!("HTTP {status}{hint}: {detail}"))
    }

    fn content_length(&self, rel: &str, response: &Response<ureq::Body>) -> Result<u64, TakeError> {
        response
            .headers()
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| self.remote(rel, "the answer has no Content-Length"))
    }
}

/// The first byte of `Content-Range: bytes a-b/len`.
fn content_range_start(response: &Response<ureq::Body>) -> Option<u64> {
    let value = response
        .headers()
        .get(header::CONTENT_RANGE)?
        .to_str()
        .ok()?;
    let range = value.strip_prefix("bytes ")?;
    range.split_once('-')?.0.parse().ok()
}

impl TakeStore for HttpStore {
    fn location(&self, rel: &str) -> String {
        self.url(rel)
    }

    fn file_len(&self, rel: &str) -> Result<Option<u64>, TakeError> {
        let response = self.send(true, rel, None)?;
        match response.status() {
            StatusCode::OK => self.content_length(rel, &response).map(Some),
            StatusCode::NOT_FOUND => Ok(None),
            _ => Err(self.refused(rel, response)),
        }
    }

    fn read_at(&self, rel: &str, offset: u64, out: &mut [u8]) -> Result<usize, TakeError> {
        if out.is_empty() {
            return Ok(0);
        }
        let last =
            offset
                .checked_add(out.len() as u64 - 1)
                .ok_or_else(|| TakeError::OutOfRange {
                    what: format!("{}: range start", self.url(rel)),
                    found: offset.to_string(),
                    limit: u64::MAX.to_string(),
                })?;
        let mut response = self.send(false, rel, Some((offset, last)))?;
        match response.status() {
            StatusCode::PARTIAL_CONTENT => {
                if content_range_start(&response) != Some(offset) {
                    return Err(self.remote(
                        rel,
                        format!("the answer's Content-Range does not start at {offset}"),
                    ));
                }
                self.body_into(rel, &mut response, out)
            }
            // Past the end of the file.
            StatusCode::RANGE_NOT_SATISFIABLE => Ok(0),
            StatusCode::OK => Err(self.remote(
                rel,
                "the node answered 200 to a range request; it must serve ranges",
            )),
            _ => Err(self.refused(rel, response)),
        }
    }

    fn read_all(&self, rel: &str, limit_bytes: u64) -> Result<Vec<u8>, TakeError> {
        let mut response = self.send(false, rel, None)?;
        if response.status() != StatusCode::OK {
            return Err(self.refused(rel, response));
        }
        let len = self.content_length(rel, &response)?;
        let len = checked_len(&self.url(rel), len, limit_bytes)?;
        let mut out = vec![0u8; len];
        let n = self.body_into(rel, &mut response, &mut out)?;
        if n != len {
            return Err(self.remote(rel, format!("the body ended after {n} of its {len} bytes")));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_plain_http_urls_and_plain_take_ids_make_a_store() {
        let err = HttpStore::new("https://10.0.0.1:8470", "t", None).unwrap_err();
        assert!(err.contains("pinned"), "{err}");
        assert!(HttpStore::new("ftp://10.0.0.1:8470", "t", None).is_err());
        assert!(
            HttpStore::with_pin("http://10.0.0.1:8470", "t", None, Some(("n", [0; 32]))).is_err()
        );
        HttpStore::with_pin("https://10.0.0.1:8470", "t", None, Some(("n", [0; 32]))).unwrap();
        assert!(HttpStore::new("http://127.0.0.1:1", "../t", None).is_err());
        assert!(HttpStore::new("http://127.0.0.1:1", "t", Some("a\nb")).is_err());
        let store = HttpStore::new("http://127.0.0.1:1/", "t", Some("secret-token")).unwrap();
        assert_eq!(
            store.location("cameras/3.raw"),
            "http://127.0.0.1:1/api/v1/takes/t/files/cameras/3.raw"
        );
        assert!(!format!("{store:?}").contains("secret-token"));
        // Paths outside the take never become a request.
        assert!(matches!(
            store.file_len("../take.json"),
            Err(TakeError::BadPath { .. })
        ));
    }
}
