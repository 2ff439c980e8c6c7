//! The audit log: one JSON line ([`AuditRecord`]) per mutating request and
//! per token-management action, in `<data>/audit.jsonl` (`docs/security.md`).
//!
//! Lines are written by one thread, never an async worker: it takes every
//! record queued, appends them with one `write`, `fdatasync`s, and only then
//! lets their requests answer, so an answered request's record is on disk.
//! At [`ROTATE_BYTES`] the file is renamed to `audit.<N>.jsonl` (N counting
//! up, so a cursor stays valid across rotations) and the oldest beyond
//! [`KEEP_ROTATED`] are removed. A line torn by a crash mid-write is ended
//! with a newline when the log is next opened, and readers skip and count it.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::os::unix::fs::{FileExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use lightstage_schemas::{AuditPage, AuditRecord};
use tokio::sync::{mpsc, oneshot};

/// The current log's name inside the data directory.
pub const AUDIT_FILE: &str = "audit.jsonl";
/// The current log is rotated once it is this large.
pub const ROTATE_BYTES: u64 = 16 << 20;
/// Rotated logs kept (`audit.<N>.jsonl`, the newest N).
pub const KEEP_ROTATED: u32 = 8;
pub const DEFAULT_PAGE: usize = 100;
pub const MAX_PAGE: usize = 1000;
/// Longer lines are not records (a record is a few hundred bytes).
const MAX_LINE_BYTES: usize = 64 << 10;
/// Bytes one page may read, whatever the file holds.
const MAX_SCAN_BYTES: u64 = 8 << 20;
const CHUNK_BYTES: u64 = 64 << 10;
/// Records waiting for the writer; more wait in their requests.
const QUEUE: usize = 4096;
/// Records written with one `write` and one `fdatasync`.
const BATCH: usize = 256;

#[derive(Debug, thiserror::Error)]
pub enum AuditError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// The writer could not write or sync the record.
    #[error("the audit log {}: {message}", path.display())]
    Write { path: PathBuf, message: String },
    #[error("the audit log's writer has stopped")]
    Closed,
    #[error("cursor {cursor:?}: {why}")]
    Cursor { cursor: String, why: String },
}

/// Called with a line of text when the writer fails (the daemon logs it).
pub type Report = Arc<dyn Fn(String) + Send + Sync>;

struct Job {
    line: Vec<u8>,
    done: oneshot::Sender<Result<(), String>>,
}

/// The log of one daemon; cloning the `Arc` shares its writer thread, which
/// ends when the last one is dropped.
pub struct AuditLog {
    dir: PathBuf,
    tx: mpsc::Sender<Job>,
    report: Report,
}

impl std::fmt::Debug for AuditLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AuditLog").field("dir", &self.dir).finish()
    }
}

fn rotated_name(generation: u64) -> String {
    format!("audit.{generation}.jsonl")
}

/// The rotated logs' generations in `dir`, oldest first.
fn generations(dir: &Path) -> io::Result<Vec<u64>> {
    let mut out = Vec::new();
    for entry in fs::read_dir(dir)? {
        let name = entry?.file_name();
        let generation = name.to_str().and_then(|n| {
            n.strip_prefix("audit.")?
                .strip_suffix(".jsonl")?
                .parse()
                .ok()
        });
        if let Some(g) = generation {
            out.push(g);
        }
    }
    out.sort_unstable();
    Ok(out)
}

fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

/// Whether the file at `file`'s end stops mid-line (a torn write).
fn ends_torn(file: &File) -> io::Result<bool> {
    let len = file.metadata()?.len();
    if len == 0 {
        return Ok(false);
    }
    let mut last = [0u8];
    file.read_exact_at(&mut last, len - 1)?;
    Ok(last[0] != b'\n')
}

/// `dir/audit.jsonl` for appending (mode 0600 when created), a torn last
/// line ended first so that the next record starts a line of its own.
fn open_current(dir: &Path) -> io::Result<(File, u64)> {
    fs::create_dir_all(dir)?;
    let mut file = OpenOptions::new()
        .read(true)
        .append(true)
        .create(true)
        .mode(0o600)
        .open(dir.join(AUDIT_FILE))?;
    if ends_torn(&file)? {
        file.write_all(b"\n")?;
        file.sync_data()?;
    }
    sync_dir(dir)?;
    let len = file.metadata()?.len();
    Ok((file, len))
}

fn now_unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos().min(u128::from(u64::MAX)) as u64)
}

/// The time to stamp a record with.
pub fn timestamp_ns() -> u64 {
    now_unix_ns()
}

fn encode(record: &AuditRecord) -> Vec<u8> {
    // An AuditRecord is plain strings and integers: it always serializes.
    let mut line = serde_json::to_vec(record).unwrap_or_default();
    line.push(b'\n');
    line
}

struct Writer {
    dir: PathBuf,
    file: File,
    size: u64,
    /// A write failed part-way: reopen (ending the torn line) first.
    dirty: bool,
    rotate_bytes: u64,
    keep: u32,
    report: Report,
}

impl Writer {
    fn write(&mut self, bytes: &[u8]) -> io::Result<()> {
        if self.dirty {
            let (file, size) = open_current(&self.dir)?;
            (self.file, self.size, self.dirty) = (file, size, false);
        }
        let result = self
            .file
            .write_all(bytes)
            .and_then(|()| self.file.sync_data());
        match result {
            Ok(()) => {
                self.size += bytes.len() as u64;
                Ok(())
            }
            Err(e) => {
                self.dirty = true;
                Err(e)
            }
        }
    }

    /// Renames the full log to the next generation, then removes the ones
    /// past `keep`: nothing is removed before its successor exists.
    fn rotate(&mut self) -> io::Result<()> {
        let generations = generations(&self.dir)?;
        let next = generations.last().map_or(1, |g| g + 1);
        fs::rename(self.dir.join(AUDIT_FILE), self.dir.join(rotated_name(next)))?;
        sync_dir(&self.dir)?;
        let (file, size) = open_current(&self.dir)?;
        (self.file, self.size) = (file, size);
        for g in generations {
            if g + u64::from(self.keep) <= next {
                fs::remove_file(self.dir.join(rotated_name(g)))?;
            }
        }
        Ok(())
    }

    fn run(mut self, mut rx: mpsc::Receiver<Job>) {
        while let Some(first) = rx.blocking_recv() {
            let mut batch = vec![first];
            while batch.len() < BATCH {
                match rx.try_recv() {
                    Ok(job) => batch.push(job),
                    Err(_) => break,
                }
            }
            let bytes: Vec<u8> = batch.iter().flat_map(|j| j.line.iter().copied()).collect();
            let result = self.write(&bytes).map_err(|e| e.to_string());
            if let Err(e) = &result {
                // The records are not lost: they go to the daemon's log.
                (self.report)(format!(
                    "audit log {}: {e}; the records: {}",
                    self.dir.join(AUDIT_FILE).display(),
                    String::from_utf8_lossy(&bytes).trim_end()
                ));
            }
            for job in batch {
                let _ = job.done.send(result.clone());
            }
            if self.size >= self.rotate_bytes
                && let Err(e) = self.rotate()
            {
                (self.report)(format!(
                    "audit log {}: rotation failed, still appending: {e}",
                    self.dir.display()
                ));
            }
        }
    }
}

impl AuditLog {
    /// Opens `dir/audit.jsonl` and starts the writer thread.
    pub fn open(
        dir: &Path,
        rotate_bytes: u64,
        keep: u32,
        report: Report,
    ) -> Result<Arc<Self>, AuditError> {
        let (file, size) = open_current(dir).map_err(|source| AuditError::Io {
            path: dir.join(AUDIT_FILE),
            source,
        })?;
        let writer = Writer {
            dir: dir.to_owned(),
            file,
            size,
            dirty: false,
            rotate_bytes: rotate_bytes.max(1),
            keep: keep.max(1),
            report: report.clone(),
        };
        let (tx, rx) = mpsc::channel(QUEUE);
        std::thread::Builder::new()
            .name("audit".into())
            .spawn(move || writer.run(rx))
            .map_err(|source| AuditError::Io {
                path: dir.join(AUDIT_FILE),
                source,
            })?;
        Ok(Arc::new(Self {
            dir: dir.to_owned(),
            tx,
            report,
        }))
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Appends `record`; returns once it is on disk. A record that cannot
    /// be written is reported (the writer reports its own failures).
    pub async fn append(&self, record: &AuditRecord) -> Result<(), AuditError> {
        let line = encode(record);
        let closed = |line: &[u8]| {
            (self.report)(format!(
                "audit log {}: the writer has stopped; the record: {}",
                self.dir.display(),
                String::from_utf8_lossy(line).trim_end()
            ));
            AuditError::Closed
        };
        let (done, wait) = oneshot::channel();
        let job = Job {
            line: line.clone(),
            done,
        };
        self.tx.send(job).await.map_err(|_| closed(&line))?;
        wait.await
            .map_err(|_| closed(&line))?
            .map_err(|message| AuditError::Write {
                path: self.dir.join(AUDIT_FILE),
                message,
            })
    }
}

/// Appends one record from another process (`lightstage token add`): one
/// `write` with `O_APPEND`, so it never interleaves with the daemon's, then
/// `fdatasync`. The daemon alone rotates.
pub fn append_blocking(dir: &Path, record: &AuditRecord) -> Result<(), AuditError> {
    let path = dir.join(AUDIT_FILE);
    let io_error = |source| AuditError::Io {
        path: path.clone(),
        source,
    };
    fs::create_dir_all(dir).map_err(io_error)?;
    let mut file = OpenOptions::new()
        .read(true)
        .append(true)
        .create(true)
        .mode(0o600)
        .open(&path)
        .map_err(io_error)?;
    let mut line = Vec::new();
    // A torn line from a crash: start ours on a line of its own (an empty
    // line, should the daemon end it at the same time, is ignored).
    if ends_torn(&file).map_err(io_error)? {
        line.push(b'\n');
    }
    line.extend(encode(record));
    file.write_all(&line)
        .and_then(|()| file.sync_data())
        .and_then(|()| sync_dir(dir))
        .map_err(io_error)
}

/// Where a page starts: before byte `offset` of generation `generation`.
fn parse_cursor(text: &str) -> Option<(u64, u64)> {
    let (g, o) = text.split_once('.')?;
    Some((g.parse().ok()?, o.parse().ok()?))
}

/// A page being filled, newest first.
struct Page {
    page: AuditPage,
    want: usize,
    scanned: u64,
}

impl Page {
    /// Takes one line; true when the page is full.
    fn line(&mut self, line: &[u8], oversized: bool) -> bool {
        if line.iter().all(u8::is_ascii_whitespace) && !oversized {
            return false;
        }
        match serde_json::from_slice::<AuditRecord>(line) {
            Ok(record) if !oversized => self.page.records.push(record),
            _ => self.page.skipped_lines += 1,
        }
        self.page.records.len() >= self.want || self.scanned >= MAX_SCAN_BYTES
    }
}

/// Reads `path` backwards from `end`, line by line, into `page`. Returns
/// the offset of the last line taken when the page filled up, else `None`
/// (the file's start was reached).
fn scan_back(path: &Path, end: u64, page: &mut Page) -> io::Result<Option<u64>> {
    let mut file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
    };
    let mut pos = end.min(file.metadata()?.len());
    // The end of a line whose start is in an earlier chunk.
    let mut tail: Vec<u8> = Vec::new();
    let mut oversized = false;
    while pos > 0 {
        let start = pos.saturating_sub(CHUNK_BYTES);
        let mut buf = vec![0u8; (pos - start) as usize];
        file.seek(SeekFrom::Start(start))?;
        file.read_exact(&mut buf)?;
        page.scanned += buf.len() as u64;
        let mut right = buf.len();
        while let Some(nl) = buf[..right].iter().rposition(|b| *b == b'\n') {
            let mut line = buf[nl + 1..right].to_vec();
            line.extend_from_slice(&tail);
            let line_start = start + nl as u64 + 1;
            if page.line(&line, oversized) {
                return Ok(Some(line_start));
            }
            (tail, oversized) = (Vec::new(), false);
            right = nl;
        }
        if !oversized {
            if tail.len() + right > MAX_LINE_BYTES {
                (tail, oversized) = (Vec::new(), true);
            } else {
                let mut joined = buf[..right].to_vec();
                joined.extend_from_slice(&tail);
                tail = joined;
            }
        }
        pos = start;
    }
    if page.line(&tail, oversized) {
        return Ok(Some(0));
    }
    Ok(None)
}

fn len_of(path: &Path) -> io::Result<u64> {
    match fs::metadata(path) {
        Ok(m) => Ok(m.len()),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(0),
        Err(e) => Err(e),
    }
}

/// A page of at most `limit` records, newest first, from `cursor` (a
/// previous page's `next_cursor`) or from the newest record.
pub fn read_page(dir: &Path, cursor: Option<&str>, limit: usize) -> Result<AuditPage, AuditError> {
    let io_error = |source| AuditError::Io {
        path: dir.join(AUDIT_FILE),
        source,
    };
    let rotated = generations(dir).map_err(io_error)?;
    // The current file's generation is the one it gets when rotated.
    let current = rotated.last().map_or(1, |g| g + 1);
    let path_of = |g: u64| {
        if g == current {
            dir.join(AUDIT_FILE)
        } else {
            dir.join(rotated_name(g))
        }
    };
    let (mut generation, mut end) = match cursor {
        None => (current, len_of(&path_of(current)).map_err(io_error)?),
        Some(text) => {
            let bad = |why: &str| AuditError::Cursor {
                cursor: text.chars().take(64).collect(),
                why: why.into(),
            };
            let (g, o) = parse_cursor(text).ok_or_else(|| bad("not a cursor this log gave"))?;
            // "Older than a point after the newest record" is every record;
            // older than a file rotated away is none that is kept.
            if g > current {
                (current, len_of(&path_of(current)).map_err(io_error)?)
            } else {
                (g, o)
            }
        }
    };
    let mut page = Page {
        page: AuditPage {
            records: Vec::new(),
            next_cursor: None,
            skipped_lines: 0,
        },
        want: limit.clamp(1, MAX_PAGE),
        scanned: 0,
    };
    loop {
        if let Some(offset) = scan_back(&path_of(generation), end, &mut page).map_err(io_error)? {
            page.page.next_cursor = Some(format!("{generation}.{offset}"));
            return Ok(page.page);
        }
        match rotated.iter().rev().find(|g| **g < generation) {
            Some(&older) => {
                generation = older;
                end = len_of(&path_of(older)).map_err(io_error)?;
            }
            None => return Ok(page.page),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(i: u64) -> AuditRecord {
        AuditRecord {
            ts_unix_ns: i,
            token: Some("alice".into()),
            scope: Some(lightstage_schemas::Scope::Operator),
            method: "POST".into(),
            route: "/api/v1/takes/{take_id}/start".into(),
            take_id: Some(format!("take-{i}")),
            status: 200,
            peer: Some("127.0.0.1".into()),
            subject: None,
            subject_scope: None,
            user: None,
        }
    }

    fn quiet() -> Report {
        Arc::new(|_| {})
    }

    fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap()
    }

    fn all(dir: &Path) -> (Vec<u64>, u64) {
        let (mut ids, mut skipped, mut cursor) = (Vec::new(), 0, None);
        loop {
            let page = read_page(dir, cursor.as_deref(), 7).unwrap();
            ids.extend(page.records.iter().map(|r| r.ts_unix_ns));
            skipped += page.skipped_lines;
            match page.next_cursor {
                Some(c) => cursor = Some(c),
                None => return (ids, skipped),
            }
        }
    }

    #[test]
    fn records_page_newest_first_across_rotations_and_the_oldest_go() {
        let dir = tempfile::tempdir().unwrap();
        // About 200 bytes a record: a rotation every few records.
        let log = AuditLog::open(dir.path(), 1000, 3, quiet()).unwrap();
        runtime().block_on(async {
            for i in 0..40 {
                log.append(&record(i)).await.unwrap();
            }
        });
        drop(log);
        let rotated = generations(dir.path()).unwrap();
        assert_eq!(rotated.len(), 3, "{rotated:?}");
        let (ids, skipped) = all(dir.path());
        assert_eq!(skipped, 0);
        let newest_first: Vec<u64> = (0..40).rev().take(ids.len()).collect();
        assert_eq!(ids, newest_first, "contiguous, newest first");
        assert!(ids.len() >= 15, "{} kept", ids.len());
        let mode = {
            use std::os::unix::fs::PermissionsExt;
            fs::metadata(dir.path().join(AUDIT_FILE))
                .unwrap()
                .permissions()
                .mode()
                & 0o777
        };
        assert_eq!(mode, 0o600);
    }

    #[test]
    fn a_cursor_stays_valid_when_the_log_rotates_under_it() {
        let dir = tempfile::tempdir().unwrap();
        let log = AuditLog::open(dir.path(), 1000, 100, quiet()).unwrap();
        let rt = runtime();
        rt.block_on(async {
            for i in 0..3 {
                log.append(&record(i)).await.unwrap();
            }
        });
        let first = read_page(dir.path(), None, 2).unwrap();
        let ids: Vec<u64> = first.records.iter().map(|r| r.ts_unix_ns).collect();
        assert_eq!(ids, [2, 1]);
        rt.block_on(async {
            for i in 3..20 {
                log.append(&record(i)).await.unwrap();
            }
        });
        let next = read_page(dir.path(), first.next_cursor.as_deref(), 2).unwrap();
        assert_eq!(next.records[0].ts_unix_ns, 0);
        assert_eq!(next.next_cursor, None);
        for bad in ["x", "1", "1.x", ".3"] {
            let err = read_page(dir.path(), Some(bad), 2).unwrap_err();
            assert!(matches!(err, AuditError::Cursor { .. }), "{bad}: {err}");
        }
        // A well-formed cursor always reads: past the newest record it
        // starts there, before the oldest kept it finds none, and an offset
        // past a file's end is its end.
        let newest = read_page(dir.path(), Some("99.0"), 2).unwrap();
        assert_eq!(newest.records[0].ts_unix_ns, 19);
        let none = read_page(dir.path(), Some("0.0"), 2).unwrap();
        assert!(none.records.is_empty() && none.next_cursor.is_none());
        let clamped = read_page(
            dir.path(),
            Some(&format!("{}.99999999", generations(dir.path()).unwrap()[0])),
            1,
        )
        .unwrap();
        assert_eq!(clamped.records.len(), 1);
    }

    #[test]
    fn a_torn_last_line_is_skipped_counted_and_ended_before_the_next_record() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(AUDIT_FILE);
        let mut text = encode(&record(1));
        text.extend(&encode(&record(2))[..30]);
        fs::write(&path, &text).unwrap();
        let page = read_page(dir.path(), None, 10).unwrap();
        assert_eq!((page.records.len(), page.skipped_lines), (1, 1));
        // The next writer ends the torn line first.
        let log = AuditLog::open(dir.path(), ROTATE_BYTES, KEEP_ROTATED, quiet()).unwrap();
        runtime().block_on(log.append(&record(3))).unwrap();
        append_blocking(dir.path(), &record(4)).unwrap();
        let page = read_page(dir.path(), None, 10).unwrap();
        let ids: Vec<u64> = page.records.iter().map(|r| r.ts_unix_ns).collect();
        assert_eq!((ids, page.skipped_lines), (vec![4, 3, 1], 1));
    }

    #[test]
    fn garbage_and_huge_lines_are_skipped_without_reading_unbounded() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(AUDIT_FILE);
        let mut text = encode(&record(1));
        text.extend(vec![b'x'; 3 * MAX_LINE_BYTES]);
        text.extend(b"\n\n{not json}\n");
        text.extend(encode(&record(2)));
        fs::write(&path, &text).unwrap();
        let page = read_page(dir.path(), None, 10).unwrap();
        let ids: Vec<u64> = page.records.iter().map(|r| r.ts_unix_ns).collect();
        assert_eq!((ids, page.skipped_lines), (vec![2, 1], 2));
        assert!(read_page(dir.path(), None, 0).unwrap().records.len() == 1);
        let empty = tempfile::tempdir().unwrap();
        let page = read_page(empty.path(), None, 10).unwrap();
        assert!(page.records.is_empty() && page.next_cursor.is_none());
    }

    #[test]
    fn a_failed_write_is_reported_and_not_acknowledged() {
        let dir = tempfile::tempdir().unwrap();
        // Every write to /dev/full fails with ENOSPC: a full disk.
        std::os::unix::fs::symlink("/dev/full", dir.path().join(AUDIT_FILE)).unwrap();
        let reported = Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = reported.clone();
        let log = AuditLog::open(
            dir.path(),
            ROTATE_BYTES,
            KEEP_ROTATED,
            Arc::new(move |m| sink.lock().unwrap().push(m)),
        )
        .unwrap();
        let rt = runtime();
        for i in 0..2 {
            let err = rt.block_on(log.append(&record(i))).unwrap_err();
            assert!(matches!(err, AuditError::Write { .. }), "{err}");
        }
        let reported = reported.lock().unwrap();
        assert_eq!(reported.len(), 2);
        // The record is in the report, so the daemon's log keeps it.
        assert!(
            reported[0].contains("\"take_id\":\"take-0\""),
            "{}",
            reported[0]
        );
    }

    #[test]
    fn a_log_that_cannot_be_opened_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        fs::create_dir(dir.path().join(AUDIT_FILE)).unwrap();
        let err = AuditLog::open(dir.path(), ROTATE_BYTES, KEEP_ROTATED, quiet()).unwrap_err();
        assert!(err.to_string().contains(AUDIT_FILE), "{err}");
    }
}
