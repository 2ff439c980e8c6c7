//! Where a take's files are read from.
//!
//! One small interface, [`TakeStore`], for a take directory on local disk
//! ([`LocalStore`]), a capture node's part over its API (`remote::HttpStore`,
//! cargo feature `remote`) and, next, object storage. A file is named by its
//! path relative to the take directory (`take.json`, `cameras/3.raw`), and
//! is read by byte ranges, so that one reader serves frames from any of them
//! without holding a file in memory.

use std::fmt;
use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};

use crate::{TakeError, read_at_most};

/// Longest journal line a reader accepts: a step record of 140 cameras is
/// about 2.5 KB, one of 10,000 cameras about 200 KB.
pub const MAX_JOURNAL_LINE_BYTES: usize = 1 << 20;
/// Bytes a journal is read in at a time.
const JOURNAL_CHUNK_BYTES: usize = 1 << 20;
/// Longest relative path a store accepts.
pub const MAX_REL_PATH_BYTES: usize = 256;

/// A take's files, read by byte range.
pub trait TakeStore: Send + Sync + fmt::Debug {
    /// Where `rel` lives, for messages: a path or a URL.
    fn location(&self, rel: &str) -> String;

    /// The file's length in bytes; `None` when there is no such file.
    fn file_len(&self, rel: &str) -> Result<Option<u64>, TakeError>;

    /// Reads up to `out.len()` bytes at `offset` into `out` and returns how
    /// many it read: fewer only where the file ends (0 at or past its end).
    fn read_at(&self, rel: &str, offset: u64, out: &mut [u8]) -> Result<usize, TakeError>;

    /// The whole file, refused (before anything is allocated) when it is
    /// longer than `limit_bytes`.
    fn read_all(&self, rel: &str, limit_bytes: u64) -> Result<Vec<u8>, TakeError> {
        let len = self.file_len(rel)?.ok_or_else(|| TakeError::NotFound {
            location: self.location(rel),
        })?;
        let len = checked_len(&self.location(rel), len, limit_bytes)?;
        let mut out = vec![0u8; len];
        let n = self.read_at(rel, 0, &mut out)?;
        // A file that shrank while it was read is read as it now is.
        out.truncate(n);
        Ok(out)
    }
}

/// `len` as a buffer size, or `OutOfRange` naming the file and the limit.
pub(crate) fn checked_len(location: &str, len: u64, limit_bytes: u64) -> Result<usize, TakeError> {
    if len > limit_bytes {
        return Err(TakeError::OutOfRange {
            what: format!("{location}: file size"),
            found: format!("{len} bytes"),
            limit: format!("{limit_bytes} bytes"),
        });
    }
    usize::try_from(len).map_err(|_| TakeError::OutOfRange {
        what: format!("{location}: file size"),
        found: format!("{len} bytes"),
        limit: format!("{} bytes (the address space)", usize::MAX),
    })
}

/// Whether `name` is a plain file or directory name: 1 to 128 characters
/// of `[A-Za-z0-9._-]`, not starting with a dot (so never `.` or `..`).
/// Take ids and part names follow the same rule.
pub fn is_plain_name(name: &str) -> bool {
    (1..=128).contains(&name.len())
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// Checks a path relative to a take directory: plain names joined by `/`
/// (no empty, `.` or `..` component, nothing absolute), at most
/// [`MAX_REL_PATH_BYTES`] long. This is what confines a store, and the
/// node's file server, to the take's directory.
pub fn check_rel_path(rel: &str) -> Result<(), TakeError> {
    if rel.len() <= MAX_REL_PATH_BYTES && rel.split('/').all(is_plain_name) {
        Ok(())
    } else {
        Err(TakeError::BadPath {
            path: rel.chars().take(MAX_REL_PATH_BYTES).collect(),
        })
    }
}

/// A take directory on local disk.
#[derive(Debug, Clone)]
pub struct LocalStore {
    dir: PathBuf,
}

impl LocalStore {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path(&self, rel: &str) -> Result<PathBuf, TakeError> {
        check_rel_path(rel)?;
        Ok(self.dir.join(rel))
    }
}

impl TakeStore for LocalStore {
    fn location(&self, rel: &str) -> String {
        self.dir.join(rel).display().to_string()
    }

    fn file_len(&self, rel: &str) -> Result<Option<u64>, TakeError> {
        let path = self.path(rel)?;
        match std::fs::metadata(&path) {
            Ok(m) => Ok(Some(m.len())),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(TakeError::Io { path, source }),
        }
    }

    fn read_at(&self, rel: &str, offset: u64, out: &mut [u8]) -> Result<usize, TakeError> {
        let path = self.path(rel)?;
        let io_err = |source| TakeError::Io {
            path: path.clone(),
            source,
        };
        let file = File::open(&path).map_err(io_err)?;
        read_at_most(&file, out, offset).map_err(io_err)
    }
}

/// Reads `out.len()` bytes at `offset`, or names the file and where it ended.
pub(crate) fn read_exact_at(
    store: &dyn TakeStore,
    rel: &str,
    offset: u64,
    out: &mut [u8],
) -> Result<(), TakeError> {
    let n = store.read_at(rel, offset, out)?;
    if n == out.len() {
        Ok(())
    } else {
        Err(TakeError::Corrupt {
            path: store.location(rel).into(),
            message: format!(
                "{} bytes wanted at byte {offset}, the file ends {n} bytes later",
                out.len()
            ),
        })
    }
}

/// Calls `each` with every complete record of a journal (`steps.jsonl`,
/// `events.jsonl`) in `store`, reading it a chunk at a time: memory is one
/// chunk and one line, whatever the journal's length. A last line without
/// its newline (cut by a crash, or still being written) is left out and
/// blank lines are skipped, as [`crate::parse_journal`] does; a line longer
/// than [`MAX_JOURNAL_LINE_BYTES`] is an error.
pub fn for_each_journal_record<T: serde::de::DeserializeOwned>(
    store: &dyn TakeStore,
    rel: &str,
    mut each: impl FnMut(T) -> Result<(), TakeError>,
) -> Result<(), TakeError> {
    let corrupt = |message: String| TakeError::Corrupt {
        path: store.location(rel).into(),
        message,
    };
    let mut chunk = vec![0u8; JOURNAL_CHUNK_BYTES];
    let mut line: Vec<u8> = Vec::new();
    let mut offset = 0u64;
    let mut line_no = 0u64;
    loop {
        let n = store.read_at(rel, offset, &mut chunk)?;
        if n == 0 {
            return Ok(());
        }
        offset += n as u64;
        let mut rest = &chunk[..n];
        while let Some(end) = rest.iter().position(|b| *b == b'\n') {
            line.extend_from_slice(&rest[..end]);
            rest = &rest[end + 1..];
            line_no += 1;
            if line.len() > MAX_JOURNAL_LINE_BYTES {
                return Err(line_too_long(store, rel, line_no));
            }
            if !line.is_empty() {
                let record = serde_json::from_slice(&line)
                    .map_err(|e| corrupt(format!("line {line_no}: {e}")))?;
                each(record)?;
            }
            line.clear();
        }
        line.extend_from_slice(rest);
        if line.len() > MAX_JOURNAL_LINE_BYTES {
            return Err(line_too_long(store, rel, line_no + 1));
        }
    }
}

fn line_too_long(store: &dyn TakeStore, rel: &str, line_no: u64) -> TakeError {
    TakeError::OutOfRange {
        what: format!("{} line {line_no}", store.location(rel)),
        found: format!("more than {MAX_JOURNAL_LINE_BYTES} bytes"),
        limit: format!("{MAX_JOURNAL_LINE_BYTES} bytes"),
    }
}

/// Every complete record of a journal in `store` (see
/// [`for_each_journal_record`]).
pub fn read_journal<T: serde::de::DeserializeOwned>(
    store: &dyn TakeStore,
    rel: &str,
) -> Result<Vec<T>, TakeError> {
    let mut out = Vec::new();
    for_each_journal_record(store, rel, |r| {
        out.push(r);
        Ok(())
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_paths_stay_inside_the_take() {
        for good in ["take.json", "cameras/3.raw", "a-b_c.d"] {
            check_rel_path(good).unwrap();
        }
        for bad in [
            "",
            "/etc/passwd",
            "..",
            "../x",
            "cameras/../../x",
            "cameras//3.raw",
            "./take.json",
            ".reserve",
            "a b",
            "cameras\\3.raw",
            &"x/".repeat(200),
        ] {
            assert!(
                matches!(check_rel_path(bad), Err(TakeError::BadPath { .. })),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn a_journal_is_read_in_chunks_with_its_torn_line_left_out() {
        let dir = tempfile::tempdir().unwrap();
        // Lines that straddle the 1 MiB chunk boundary.
        let mut text = String::new();
        let mut expected = Vec::new();
        let mut i = 0u64;
        while text.len() < 3 * JOURNAL_CHUNK_BYTES {
            let pad = "x".repeat((i as usize * 7919) % 5000);
            text.push_str(&format!("{{\"i\":{i},\"pad\":\"{pad}\"}}\n"));
            if i.is_multiple_of(10) {
                text.push('\n');
            }
            expected.push(i);
            i += 1;
        }
        text.push_str("{\"i\":99999,\"pa");
        std::fs::write(dir.path().join("j.jsonl"), &text).unwrap();
        let store = LocalStore::new(dir.path());
        let got: Vec<serde_json::Value> = read_journal(&store, "j.jsonl").unwrap();
        let got: Vec<u64> = got.iter().map(|v| v["i"].as_u64().unwrap()).collect();
        assert_eq!(got, expected);
        // The same bytes through the in-memory parser.
        let parsed: Vec<serde_json::Value> = crate::parse_journal(text.as_bytes()).unwrap();
        assert_eq!(parsed.len(), got.len());
    }

    #[test]
    fn an_overlong_journal_line_and_an_oversized_document_are_refused_by_limit() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("j.jsonl"),
            vec![b'x'; MAX_JOURNAL_LINE_BYTES + 10],
        )
        .unwrap();
        let store = LocalStore::new(dir.path());
        let err = read_journal::<serde_json::Value>(&store, "j.jsonl").unwrap_err();
        assert!(matches!(err, TakeError::OutOfRange { .. }), "{err}");
        assert!(err.to_string().contains("line 1"), "{err}");
        let err = store.read_all("j.jsonl", 1000).unwrap_err();
        assert!(err.to_string().contains("1000 bytes"), "{err}");
        assert!(matches!(
            store.read_all("absent.json", 1000),
            Err(TakeError::NotFound { .. })
        ));
        assert_eq!(store.file_len("absent.json").unwrap(), None);
    }
}
