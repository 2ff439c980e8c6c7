//! A node's camera files over HTTP: `GET` and `HEAD
//! /api/v1/takes/{take_id}/files/{*path}` with single byte ranges
//! (`docs/protocols/node-api.md`, "Camera files").
//!
//! The handler checks no token: the node wraps every route in the token
//! layer ([`crate::require_bearer`]), so no byte leaves without it.
//! Paths are confined to the take's directory: a plain take id, plain path
//! components (`lightstage_take::store::check_rel_path`), and the resolved
//! file must be a regular file inside the take directory after symlinks;
//! anything else is 404, whether or not it exists. The body is streamed a
//! chunk at a time from positioned reads on a blocking thread, so a 10 GB
//! frame file costs one chunk of memory per response.

use std::fs::File;
use std::io;
use std::os::unix::fs::FileExt;
use std::path::{Path as FsPath, PathBuf};
use std::sync::Arc;

use axum::Router;
use axum::body::{Body, Bytes};
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use lightstage_take::store::{check_rel_path, is_plain_name};

use crate::Failure;

/// Bytes read and sent at a time.
pub const FILE_CHUNK_BYTES: u64 = 256 << 10;

#[derive(Debug, Clone)]
struct FilesState {
    takes_root: Arc<PathBuf>,
}

/// The files route over the node's takes directory (`<data>/takes`).
pub fn files_router(takes_root: PathBuf) -> Router {
    Router::new()
        .route("/api/v1/takes/{take_id}/files/{*path}", get(serve_file))
        .with_state(FilesState {
            takes_root: Arc::new(takes_root),
        })
}

/// What a `Range` header asks of a file of `len` bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RangeRequest {
    /// No range, or a unit other than `bytes` (which must be ignored).
    Whole,
    /// Bytes `first..=last`, within the file.
    Bytes { first: u64, last: u64 },
    /// Nothing of the file matches (or the header is malformed, or asks
    /// for more than one range): 416.
    Unsatisfiable,
}

/// Parses `Range` against a file of `len` bytes (RFC 9110 section 14.1.2):
/// `bytes=a-b`, `bytes=a-` and `bytes=-n`. One range only: a list is
/// refused (416) rather than served as a multipart body or whole.
pub fn parse_range(value: &[u8], len: u64) -> RangeRequest {
    let Ok(text) = std::str::from_utf8(value) else {
        return RangeRequest::Unsatisfiable;
    };
    let Some((unit, spec)) = text.trim().split_once('=') else {
        return RangeRequest::Unsatisfiable;
    };
    if !unit.trim().eq_ignore_ascii_case("bytes") {
        return RangeRequest::Whole;
    }
    let spec = spec.trim();
    if spec.contains(',') {
        return RangeRequest::Unsatisfiable;
    }
    let Some((a, b)) = spec.split_once('-') else {
        return RangeRequest::Unsatisfiable;
    };
    let num = |s: &str| -> Option<u64> {
        (!s.is_empty() && s.bytes().all(|c| c.is_ascii_digit()))
            .then(|| s.parse().ok())
            .flatten()
    };
    let (a, b) = (a.trim(), b.trim());
    match (a.is_empty(), num(a), num(b)) {
        // bytes=-n: the last n bytes.
        (true, _, Some(n)) if n > 0 && len > 0 => RangeRequest::Bytes {
            first: len.saturating_sub(n),
            last: len - 1,
        },
        // bytes=a- and bytes=a-b.
        (false, Some(first), last) if b.is_empty() || last.is_some() => {
            let last = last.unwrap_or(u64::MAX);
            if first > last || first >= len {
                RangeRequest::Unsatisfiable
            } else {
                RangeRequest::Bytes {
                    first,
                    last: last.min(len - 1),
                }
            }
        }
        _ => RangeRequest::Unsatisfiable,
    }
}

fn not_found(take_id: &str, path: &str) -> Failure {
    Failure::new(
        StatusCode::NOT_FOUND,
        "not_found",
        format!("take {take_id:?} has no file {path:?}"),
    )
}

/// The file `path` of take `take_id` under `root`, if it is a regular file
/// inside the take's directory once every symlink is resolved.
fn resolve(root: &FsPath, take_id: &str, path: &str) -> Option<PathBuf> {
    if !is_plain_name(take_id) || check_rel_path(path).is_err() {
        return None;
    }
    let take_dir = root.join(take_id).canonicalize().ok()?;
    let file = take_dir.join(path).canonicalize().ok()?;
    (file.starts_with(&take_dir) && file.metadata().ok()?.is_file()).then_some(file)
}

async fn serve_file(
    State(state): State<FilesState>,
    method: Method,
    path: Result<Path<(String, String)>, PathRejection>,
    headers: HeaderMap,
) -> Result<Response, Failure> {
    let Ok(Path((take_id, rel))) = path else {
        return Err(Failure::new(
            StatusCode::NOT_FOUND,
            "not_found",
            "no such take file",
        ));
    };
    let root = state.takes_root.clone();
    let (id, r) = (take_id.clone(), rel.clone());
    let opened = tokio::task::spawn_blocking(move || {
        let file_path = resolve(&root, &id, &r)?;
        let file = File::open(file_path).ok()?;
        let len = file.metadata().ok()?.len();
        Some((file, len))
    })
    .await
    .map_err(|e| Failure::internal(format!("opening a take file: {e}")))?;
    let Some((file, len)) = opened else {
        return Err(not_found(&take_id, &rel));
    };
    let range = headers
        .get(header::RANGE)
        .map_or(RangeRequest::Whole, |v| parse_range(v.as_bytes(), len));
    let (status, first, count) = match range {
        RangeRequest::Whole => (StatusCode::OK, 0, len),
        RangeRequest::Bytes { first, last } => {
            (StatusCode::PARTIAL_CONTENT, first, last - first + 1)
        }
        RangeRequest::Unsatisfiable => {
            let mut response = Failure::new(
                StatusCode::RANGE_NOT_SATISFIABLE,
                "range_not_satisfiable",
                format!(
                    "the file is {len} bytes; one range of bytes=A-B, A- or -N that meets it is served"
                ),
            )
            .with_field("Range", Some(format!("one byte range within 0..{len}")))
            .into_response();
            if let Ok(v) = HeaderValue::from_str(&format!("bytes */{len}")) {
                response.headers_mut().insert(header::CONTENT_RANGE, v);
            }
            return Ok(response);
        }
    };
    let body = if method == Method::HEAD {
        Body::empty()
    } else {
        stream_body(file, first, count)
    };
    let mut response = (status, body).into_response();
    let h = response.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    h.insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
    h.insert(header::CONTENT_LENGTH, HeaderValue::from(count));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    if status == StatusCode::PARTIAL_CONTENT {
        let value = format!("bytes {first}-{}/{len}", first + count - 1);
        if let Ok(v) = HeaderValue::from_str(&value) {
            h.insert(header::CONTENT_RANGE, v);
        }
    }
    Ok(response)
}

/// `count` bytes of `file` from `first`, a chunk at a time; a file that
/// ends early ends the body with an error (the client sees it short).
fn stream_body(file: File, first: u64, count: u64) -> Body {
    let file = Arc::new(file);
    let stream = futures_util::stream::unfold((first, count), move |(at, left)| {
        let file = file.clone();
        async move {
            if left == 0 {
                return None;
            }
            let want = left.min(FILE_CHUNK_BYTES) as usize;
            let read = tokio::task::spawn_blocking(move || {
                let mut buf = vec![0u8; want];
                let mut done = 0;
                while done < want {
                    match file.read_at(&mut buf[done..], at + done as u64) {
                        Ok(0) => break,
                        Ok(n) => done += n,
                        Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(e),
                    }
                }
                buf.truncate(done);
                Ok(buf)
            })
            .await
            .unwrap_or_else(|e| Err(io::Error::other(e)));
            match read {
                Ok(buf) if !buf.is_empty() => {
                    let n = buf.len() as u64;
                    Some((Ok(Bytes::from(buf)), (at + n, left - n)))
                }
                Ok(_) => Some((
                    Err(io::Error::new(
                        io::ErrorKind::UnexpectedEof,
                        "the file ended early",
                    )),
                    (at, 0),
                )),
                Err(e) => Some((Err(e), (at, 0))),
            }
        }
    });
    Body::from_stream(stream)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_byte_ranges_follow_rfc_9110() {
        use RangeRequest::*;
        let r = |s: &str| parse_range(s.as_bytes(), 100);
        assert_eq!(r("bytes=0-9"), Bytes { first: 0, last: 9 });
        assert_eq!(
            r("bytes=90-"),
            Bytes {
                first: 90,
                last: 99
            }
        );
        assert_eq!(
            r("bytes=90-500"),
            Bytes {
                first: 90,
                last: 99
            }
        );
        assert_eq!(
            r("bytes=-10"),
            Bytes {
                first: 90,
                last: 99
            }
        );
        assert_eq!(r("bytes=-500"), Bytes { first: 0, last: 99 });
        assert_eq!(r("Bytes = 5-5"), Bytes { first: 5, last: 5 });
        assert_eq!(r("items=0-9"), Whole);
        for bad in [
            "bytes=100-",
            "bytes=100-200",
            "bytes=9-3",
            "bytes=-0",
            "bytes=0-1,5-6",
            "bytes=abc",
            "bytes=-",
            "bytes=+1-2",
            "bytes=1-x",
            "bytes",
            "bytes=99999999999999999999999-",
        ] {
            assert_eq!(r(bad), Unsatisfiable, "{bad}");
        }
        assert_eq!(parse_range(b"bytes=-1", 0), Unsatisfiable);
        assert_eq!(parse_range(b"bytes=0-", 0), Unsatisfiable);
    }

    #[test]
    fn only_regular_files_inside_the_take_resolve() {
        let root = tempfile::tempdir().unwrap();
        let take = root.path().join("t1");
        std::fs::create_dir_all(take.join("cameras")).unwrap();
        std::fs::write(take.join("take.json"), b"{}").unwrap();
        std::fs::write(take.join("cameras/3.raw"), b"px").unwrap();
        std::fs::write(root.path().join("secret"), b"s").unwrap();
        std::os::unix::fs::symlink(root.path().join("secret"), take.join("link")).unwrap();
        std::os::unix::fs::symlink(root.path(), take.join("up")).unwrap();
        assert!(resolve(root.path(), "t1", "take.json").is_some());
        assert!(resolve(root.path(), "t1", "cameras/3.raw").is_some());
        for (id, path) in [
            ("t1", "link"),
            ("t1", "up/secret"),
            ("t1", "../secret"),
            ("t1", "cameras"),
            ("t1", "absent"),
            ("..", "secret"),
            ("t1", "/etc/passwd"),
            ("t2", "take.json"),
        ] {
            assert!(resolve(root.path(), id, path).is_none(), "{id} {path}");
        }
    }
}
