//! A node's part read over its API (cargo feature `remote`).
//!
//! `GET {url}/api/v1/takes/{take_id}/files/{rel}` with
//! `Authorization: Bearer <token>` and `Range: bytes=a-b`, `HEAD` for a
//! length (`docs/protocols/node-api.md`, "Camera files"). Plain HTTP/1.1
//! through hyper's client (already in the daemon's tree through axum) on a
//! small current-thread tokio runtime, so the reader stays synchronous.
//! Do not call it from async code: run it on a blocking thread.

use std::fmt;
use std::sync::Arc;
use std::time::Duration;

use http_body_util::{BodyExt, Empty};
use hyper::body::{Bytes, Incoming};
use hyper::{Method, Request, Response, StatusCode, header};
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;
use lightstage_schemas::TakePart;

use crate::TakeError;
use crate::parts::PartConnector;
use crate::store::{TakeStore, check_rel_path, checked_len, is_plain_name};

/// How long a request may wait for the node's answer, and then for each
/// piece of its body, before it fails.
pub const DEFAULT_IDLE_TIMEOUT_MS: u64 = 30_000;
/// Bytes of an error body kept for the message.
const ERROR_BODY_BYTES: usize = 4096;

/// Opens node parts over their `url` with one token.
#[derive(Clone)]
pub struct HttpParts {
    token: Option<String>,
    idle_timeout: Duration,
}

impl fmt::Debug for HttpParts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HttpParts")
            .field("token", &self.token.as_ref().map(|_| "<set>"))
            .field("idle_timeout", &self.idle_timeout)
            .finish()
    }
}

impl HttpParts {
    /// `token` is the nodes' bearer token (`LIGHTSTAGE_TOKEN` for the CLI).
    pub fn new(token: Option<String>) -> Self {
        Self {
            token,
            idle_timeout: Duration::from_millis(DEFAULT_IDLE_TIMEOUT_MS),
        }
    }
}

impl PartConnector for HttpParts {
    fn connect(&self, take_id: &str, part: &TakePart) -> Result<Arc<dyn TakeStore>, TakeError> {
        let url = part.url.as_deref().ok_or_else(|| TakeError::Part {
            part: part.name.clone(),
            message: "parts.json gives no url".into(),
        })?;
        let store = HttpStore::new(url, take_id, self.token.as_deref(), self.idle_timeout)
            .map_err(|message| TakeError::Part {
                part: part.name.clone(),
                message,
            })?;
        Ok(Arc::new(store))
    }
}

/// One part's files on a node.
pub struct HttpStore {
    /// `{url}/api/v1/takes/{take_id}/files/`
    base: String,
    auth: Option<header::HeaderValue>,
    idle_timeout: Duration,
    runtime: tokio::runtime::Runtime,
    client: Client<HttpConnector, Empty<Bytes>>,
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
    /// A store for take `take_id` on the node at `url` (`http://host:port`;
    /// the nodes serve plain HTTP on the capture network).
    pub fn new(
        url: &str,
        take_id: &str,
        token: Option<&str>,
        idle_timeout: Duration,
    ) -> Result<Self, String> {
        let url = url.trim_end_matches('/');
        if !url.starts_with("http://") {
            return Err(format!(
                "url {url:?}: only http:// node URLs are read (the node API is plain HTTP)"
            ));
        }
        url.parse::<hyper::Uri>()
            .map_err(|e| format!("url {url:?}: {e}"))?;
        if !is_plain_name(take_id) {
            return Err(format!("take id {take_id:?} is not a plain name"));
        }
        let auth = token
            .map(|t| {
                header::HeaderValue::from_str(&format!("Bearer {t}"))
                    .map(|mut v| {
                        v.set_sensitive(true);
                        v
                    })
                    .map_err(|_| "the token is not a valid header value".to_owned())
            })
            .transpose()?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()
            .map_err(|e| format!("a runtime for the HTTP client: {e}"))?;
        let client = Client::builder(TokioExecutor::new()).build_http();
        Ok(Self {
            base: format!("{url}/api/v1/takes/{take_id}/files/"),
            auth,
            idle_timeout,
            runtime,
            client,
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

    /// Sends one request and waits for the answer's head.
    async fn send(
        &self,
        method: Method,
        rel: &str,
        range: Option<(u64, u64)>,
    ) -> Result<Response<Incoming>, TakeError> {
        check_rel_path(rel)?;
        let mut request = Request::builder().method(method).uri(self.url(rel));
        if let Some(auth) = &self.auth {
            request = request.header(header::AUTHORIZATION, auth.clone());
        }
        if let Some((first, last)) = range {
            request = request.header(header::RANGE, format!("bytes={first}-{last}"));
        }
        let request = request
            .body(Empty::new())
            .map_err(|e| self.remote(rel, e.to_string()))?;
        match tokio::time::timeout(self.idle_timeout, self.client.request(request)).await {
            Ok(Ok(response)) => Ok(response),
            Ok(Err(e)) => Err(self.remote(rel, format!("the request failed: {e}"))),
            Err(_) => Err(self.remote(
                rel,
                format!("no answer within {} ms", self.idle_timeout.as_millis()),
            )),
        }
    }

    /// Streams the body into `out` (at most `out.len()` bytes, or an error).
    async fn body_into(
        &self,
        rel: &str,
        body: &mut Incoming,
        out: &mut [u8],
    ) -> Result<usize, TakeError> {
        let mut n = 0;
        loop {
            let frame = match tokio::time::timeout(self.idle_timeout, body.frame()).await {
                Err(_) => {
                    return Err(self.remote(
                        rel,
                        format!(
                            "the body stalled for {} ms after {n} bytes",
                            self.idle_timeout.as_millis()
                        ),
                    ));
                }
                Ok(None) => return Ok(n),
                Ok(Some(frame)) => {
                    frame.map_err(|e| self.remote(rel, format!("the body failed: {e}")))?
                }
            };
            if let Ok(data) = frame.into_data() {
                let end = n + data.len();
                if end > out.len() {
                    return Err(self.remote(
                        rel,
                        format!("the node sent more than the {} bytes asked for", out.len()),
                    ));
                }
                out[n..end].copy_from_slice(&data);
                n = end;
            }
        }
    }

    /// The error for an answer that is not what was asked for, with the
    /// message of the node's `ApiError` body when it has one.
    async fn refused(&self, rel: &str, response: Response<Incoming>) -> TakeError {
        let status = response.status();
        if status == StatusCode::NOT_FOUND {
            return TakeError::NotFound {
                location: self.url(rel),
            };
        }
        let mut body = response.into_body();
        let mut buf = vec![0u8; ERROR_BODY_BYTES];
        let n = self.body_into(rel, &mut body, &mut buf).await.unwrap_or(0);
        let detail = serde_json::from_slice::<lightstage_schemas::ApiError>(&buf[..n])
            .map(|e| e.message)
            .unwrap_or_else(|_| String::from_utf8_lossy(&buf[..n]).into_owned());
        let hint = if status == StatusCode::UNAUTHORIZED {
            " (the node's token goes in LIGHTSTAGE_TOKEN)"
        } else {
            ""
        };
        self.remote(rel, format!("HTTP {status}{hint}: {detail}"))
    }

    fn content_length(&self, rel: &str, response: &Response<Incoming>) -> Result<u64, TakeError> {
        response
            .headers()
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| self.remote(rel, "the answer has no Content-Length"))
    }
}

/// The first byte of `Content-Range: bytes a-b/len`.
fn content_range_start(response: &Response<Incoming>) -> Option<u64> {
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
        self.runtime.block_on(async {
            let response = self.send(Method::HEAD, rel, None).await?;
            match response.status() {
                StatusCode::OK => self.content_length(rel, &response).map(Some),
                StatusCode::NOT_FOUND => Ok(None),
                _ => Err(self.refused(rel, response).await),
            }
        })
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
        self.runtime.block_on(async {
            let response = self.send(Method::GET, rel, Some((offset, last))).await?;
            match response.status() {
                StatusCode::PARTIAL_CONTENT => {
                    if content_range_start(&response) != Some(offset) {
                        return Err(self.remote(
                            rel,
                            format!("the answer's Content-Range does not start at {offset}"),
                        ));
                    }
                    let mut body = response.into_body();
                    self.body_into(rel, &mut body, out).await
                }
                // Past the end of the file.
                StatusCode::RANGE_NOT_SATISFIABLE => Ok(0),
                StatusCode::OK => Err(self.remote(
                    rel,
                    "the node answered 200 to a range request; it must serve ranges",
                )),
                _ => Err(self.refused(rel, response).await),
            }
        })
    }

    fn read_all(&self, rel: &str, limit_bytes: u64) -> Result<Vec<u8>, TakeError> {
        self.runtime.block_on(async {
            let response = self.send(Method::GET, rel, None).await?;
            if response.status() != StatusCode::OK {
                return Err(self.refused(rel, response).await);
            }
            let len = self.content_length(rel, &response)?;
            let len = checked_len(&self.url(rel), len, limit_bytes)?;
            let mut out = vec![0u8; len];
            let mut body = response.into_body();
            let n = self.body_into(rel, &mut body, &mut out).await?;
            if n != len {
                return Err(
                    self.remote(rel, format!("the body ended after {n} of its {len} bytes"))
                );
            }
            Ok(out)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_plain_http_urls_and_plain_take_ids_make_a_store() {
        let t = Duration::from_secs(1);
        let err = HttpStore::new("https://10.0.0.1:8470", "t", None, t).unwrap_err();
        assert!(err.contains("only http://"), "{err}");
        assert!(HttpStore::new("http://127.0.0.1:1", "../t", None, t).is_err());
        assert!(HttpStore::new("http://127.0.0.1:1", "t", Some("a\nb"), t).is_err());
        let store = HttpStore::new("http://127.0.0.1:1/", "t", Some("secret-token"), t).unwrap();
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
