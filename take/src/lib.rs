//! A take on disk, written so that it is readable at every instant.
//!
//! Layout (see `docs/take-format.md`):
//! ```text
//! <root>/<take-id>/take.json          TakeManifest, replaced atomically
//! <root>/<take-id>/patterns.json      the plan's pattern table (PatternTableEntry list)
//! <root>/<take-id>/steps.jsonl        one StepRecord per line, append-only
//! <root>/<take-id>/events.jsonl       one EventRecord per line, append-only
//! <root>/<take-id>/cameras/<id>.raw   frame f at byte f * frame_bytes
//! <root>/<take-id>/cameras/<id>.idx   32-byte record of frame f at byte f * 32
//! <root>/<take-id>/parts.json         a multi-part take's parts (parts.rs)
//! ```
//!
//! Readers of a take in parts, local or on capture nodes, go through
//! [`store::TakeStore`] and [`parts::MultiPartTake`]; [`gather`] copies
//! such a take into one directory.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use lightstage_schemas::{EventRecord, PatternTableEntry, StepRecord, TakeManifest, TakeState};

pub mod gather;
pub mod parts;
#[cfg(feature = "remote")]
pub mod remote;
pub mod store;
#[cfg(feature = "tls")]
pub mod tls;
pub mod tombstone;
pub mod trust;

pub use parts::{MultiPartTake, PartConnector, PartSources, StoredCamera};
pub use store::{LocalStore, TakeStore};
pub use trust::TrustedNodes;

/// Free and total bytes of the file system holding `path`: free as `df`
/// reports "available", the blocks an unprivileged writer may still use.
pub fn disk_space(path: &Path) -> io::Result<(u64, u64)> {
    let stat = nix::sys::statvfs::statvfs(path).map_err(io::Error::from)?;
    Ok((
        stat.blocks_available() * stat.fragment_size(),
        stat.blocks() * stat.fragment_size(),
    ))
}

/// Free bytes of the file system holding `path` (see [`disk_space`]).
pub fn free_bytes(path: &Path) -> io::Result<u64> {
    Ok(disk_space(path)?.0)
}

/// File of the pattern table, beside `take.json`.
pub const PATTERN_TABLE_FILE: &str = "patterns.json";

/// Bytes of one frame index record.
pub const INDEX_RECORD_BYTES: u64 = 32;

/// Journal lines are flushed and fsynced at least this often.
pub const DEFAULT_SYNC_INTERVAL: Duration = Duration::from_millis(500);

#[derive(Debug, thiserror::Error)]
pub enum TakeError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: {message}")]
    Corrupt { path: PathBuf, message: String },
    #[error("camera {camera} is not recorded in this take")]
    UnknownCamera { camera: u32 },
    #[error(
        "{path}: this take has no pattern table (written by TakeWriter::write_pattern_table), so its light sets cannot be recovered"
    )]
    NoPatternTable { path: PathBuf },
    #[error("camera {camera}: frame of {got} bytes, the take's frames are {expected} bytes")]
    FrameSize {
        camera: u32,
        got: usize,
        expected: usize,
    },
    /// Arithmetic on a value read from a file would overflow, or a file
    /// is larger than a reader takes.
    #[error("{what}: {found} is beyond the limit {limit}")]
    OutOfRange {
        what: String,
        found: String,
        limit: String,
    },
    #[error("{location}: no such file")]
    NotFound { location: String },
    /// A path inside a take that is not plain names joined by `/`.
    #[error(
        "path {path:?} is not inside the take: plain names of [A-Za-z0-9._-] joined by `/`, none starting with a dot, at most 256 bytes"
    )]
    BadPath { path: String },
    /// A store that answered with an error (a node's API).
    #[error("{location}: {message}")]
    Remote { location: String, message: String },
    /// A node that does not answer at all: refused, unreachable, silent.
    #[error("{location}: the node does not answer: {message}")]
    Unreachable { location: String, message: String },
    /// A part of a multi-part take that cannot be read as `parts.json` says.
    #[error("part `{part}`: {message}")]
    Part { part: String, message: String },
    /// A part whose URL only the take names: the operator gave no node of
    /// that name at that URL ([`trust::TrustedNodes`]), so nothing is sent
    /// there, the token least of all.
    #[error(
        "part `{part}`: parts.json puts it at {url}, which is not a node this reader was given{}, so nothing was sent there (the token goes only to the operator's nodes); give the node with --node {part}=URL (or in the config file's [nodes] table, or in the devices.nodes of a --dome file), or a copy of its directory with --part {part}=DIR{}",
        untrusted_configured(.part, .configured),
        untrusted_local(.part, .recorded_dir)
    )]
    UntrustedNode {
        part: String,
        url: String,
        /// The node of that name the reader was given, and where, when its
        /// URL is another.
        configured: Option<(String, String)>,
        /// The part's recorded directory, when it is on this host.
        recorded_dir: Option<String>,
    },
    #[error(
        "the take is `{}`, not finished; gather copies a finished take",
        format!("{:?}", .state).to_lowercase()
    )]
    NotFinished { state: TakeState },
    #[error("--out {path}: the directory is not empty; gather into a new or empty directory")]
    OutNotEmpty { path: PathBuf },
    /// A tombstone: disk retention deleted the take's local files once it
    /// was verified in object storage, and only `take.json` is left.
    #[error(
        "take {take_id}: its local copy was deleted by disk retention after the take was verified at {location}; read it from there (e.g. `lightstage export {location} --out DIR`, or `lightstage take pull {location} --out DIR`)"
    )]
    Offloaded { take_id: String, location: String },
    /// A manifest written by a newer build than this one reads.
    #[error(
        "{path}: `schema_version` {found} is newer than this build reads (at most {supported})"
    )]
    NewerVersion {
        path: String,
        found: u32,
        supported: u32,
    },
}

/// Checks a `take.json` as read from `location`: a version this build
/// reads, and a calibration within its limits (it sizes every buffer a
/// reader allocates). A tombstone passes: see [`refuse_tombstone`].
pub fn check_manifest(manifest: &TakeManifest, location: &str) -> Result<(), TakeError> {
    if manifest.schema_version > lightstage_schemas::SCHEMA_VERSION {
        return Err(TakeError::NewerVersion {
            path: location.to_owned(),
            found: manifest.schema_version,
            supported: lightstage_schemas::SCHEMA_VERSION,
        });
    }
    manifest
        .calibration
        .validate()
        .map_err(|e| TakeError::Corrupt {
            path: location.into(),
            message: format!("calibration.{e}"),
        })
}

/// `Offloaded` for a tombstone, whose frames and journals are gone: the
/// readers of a take's contents refuse it, naming where the take is.
pub fn refuse_tombstone(manifest: &TakeManifest) -> Result<(), TakeError> {
    match manifest.location() {
        Some(location) => Err(TakeError::Offloaded {
            take_id: manifest.take_id.clone(),
            location: location.to_owned(),
        }),
        None => Ok(()),
    }
}

/// The manifest of the take at `dir`, checked ([`check_manifest`]); a
/// tombstone reads too (listings show it, with its `location`).
pub fn read_manifest(dir: &Path) -> Result<TakeManifest, TakeError> {
    let path = dir.join("take.json");
    let manifest: TakeManifest =
        lightstage_schemas::read_json_file(&path).map_err(|e| TakeError::Corrupt {
            path: path.clone(),
            message: e.to_string(),
        })?;
    check_manifest(&manifest, &path.display().to_string())?;
    Ok(manifest)
}

fn untrusted_configured(part: &str, configured: &Option<(String, String)>) -> String {
    match configured {
        Some((url, source)) => format!(" (its node `{part}` is at {url}, from {source})"),
        None => String::new(),
    }
}

fn untrusted_local(part: &str, dir: &Option<String>) -> String {
    match dir {
        Some(dir) => format!(" (its recorded directory is on this host: --part {part}={dir})"),
        None => String::new(),
    }
}

fn io_at(path: &Path) -> impl FnOnce(io::Error) -> TakeError + '_ {
    move |source| TakeError::Io {
        path: path.to_owned(),
        source,
    }
}

pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Writes `bytes` to `path` atomically: a temporary file, fsync, rename,
/// fsync of the directory. A reader sees the old file or the new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TakeError> {
    let tmp = path.with_extension("json.tmp");
    let mut file = File::create(&tmp).map_err(io_at(&tmp))?;
    file.write_all(bytes).map_err(io_at(&tmp))?;
    file.sync_all().map_err(io_at(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_at(path))?;
    if let Some(dir) = path.parent() {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(io_at(dir))?;
    }
    Ok(())
}

/// Status byte of an index record. A hole in the index reads as
/// `NotWritten`, so a frame that never arrived needs no write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum FrameSlot {
    NotWritten = 0,
    Ok = 1,
    Incomplete = 2,
    Mismatch = 3,
}

impl FrameSlot {
    fn from_byte(b: u8) -> Option<Self> {
        [Self::NotWritten, Self::Ok, Self::Incomplete, Self::Mismatch]
            .into_iter()
            .find(|s| *s as u8 == b)
    }
}

/// One index record: where a frame came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameIndex {
    pub frame: u64,
    pub block_id: u64,
    pub device_timestamp_ns: u64,
    pub trigger_counter: Option<u32>,
    pub slot: FrameSlot,
}

impl FrameIndex {
    pub fn encode(&self) -> [u8; INDEX_RECORD_BYTES as usize] {
        let mut b = [0u8; INDEX_RECORD_BYTES as usize];
        b[0..8].copy_from_slice(&self.frame.to_le_bytes());
        b[8..16].copy_from_slice(&self.block_id.to_le_bytes());
        b[16..24].copy_from_slice(&self.device_timestamp_ns.to_le_bytes());
        b[24..28].copy_from_slice(&self.trigger_counter.unwrap_or(u32::MAX).to_le_bytes());
        b[28] = self.slot as u8;
        b
    }

    /// Decodes one record; `None` for an unknown status byte.
    pub fn decode(b: &[u8; INDEX_RECORD_BYTES as usize]) -> Option<Self> {
        let u64_at = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
        let trigger = u32::from_le_bytes(b[24..28].try_into().expect("4 bytes"));
        Some(Self {
            frame: u64_at(0),
            block_id: u64_at(8),
            device_timestamp_ns: u64_at(16),
            trigger_counter: (trigger != u32::MAX).then_some(trigger),
            slot: FrameSlot::from_byte(b[28])?,
        })
    }
}

/// What soak discards round to: a multiple of every block and page size
/// the takes' file systems use (4 KiB on ext4, XFS and tmpfs; 64 KiB pages
/// on some arm64 kernels).
const DISCARD_BLOCK_BYTES: u64 = 64 << 10;

/// One camera's frame file and index.
#[derive(Debug)]
pub struct CameraFile {
    camera: u32,
    frame_bytes: u64,
    raw: File,
    index: File,
    raw_path: PathBuf,
    /// Soak runs: each frame's pixels are dropped once written.
    discard: std::sync::atomic::AtomicBool,
}

impl CameraFile {
    fn open(dir: &Path, camera: u32, frame_bytes: u64, create: bool) -> Result<Self, TakeError> {
        let raw_path = dir.join(format!("{camera}.raw"));
        let idx_path = dir.join(format!("{camera}.idx"));
        let open = |p: &Path| {
            OpenOptions::new()
                .read(true)
                .write(create)
                .create(create)
                .truncate(false)
                .open(p)
        };
        Ok(Self {
            camera,
            frame_bytes,
            raw: open(&raw_path).map_err(io_at(&raw_path))?,
            index: open(&idx_path).map_err(io_at(&idx_path))?,
            raw_path,
            discard: std::sync::atomic::AtomicBool::new(false),
        })
    }

    /// From now on each frame's pixels are dropped once their write has
    /// returned (the file system's blocks freed by punching a hole; the
    /// index records stay): for soak runs longer than the disk holds.
    pub fn discard_frames(&self) {
        self.discard
            .store(true, std::sync::atomic::Ordering::Relaxed);
    }

    /// Frees the bytes at `at..at + len` when discarding (a hole reads as
    /// zeros), widened to whole blocks: a file system frees only blocks a
    /// hole covers entirely, and a frame at CI scale (2,688 bytes) covers
    /// none of its 4 KiB blocks alone, so punching exactly the frame freed
    /// nothing and a soak filled its disk (tmpfs: memory, OOM-killed at
    /// 700 s). The neighbours' bytes in the edge blocks go too; in a soak
    /// every frame's do.
    fn drop_written(&self, at: u64, len: u64) -> Result<(), TakeError> {
        if !self.discard.load(std::sync::atomic::Ordering::Relaxed) || len == 0 {
            return Ok(());
        }
        use nix::fcntl::{FallocateFlags, fallocate};
        let block = DISCARD_BLOCK_BYTES;
        let start = at / block * block;
        let end = (at + len).div_ceil(block) * block;
        let flags = FallocateFlags::FALLOC_FL_PUNCH_HOLE | FallocateFlags::FALLOC_FL_KEEP_SIZE;
        fallocate(&self.raw, flags, start as i64, (end - start) as i64)
            .map_err(|e| io_at(&self.raw_path)(std::io::Error::from(e)))
    }

    pub fn camera(&self) -> u32 {
        self.camera
    }

    /// Bytes of one raw frame.
    pub fn frame_bytes(&self) -> u64 {
        self.frame_bytes
    }

    fn offset(&self, frame: u64, record_bytes: u64) -> Result<u64, TakeError> {
        record_offset(self.camera, frame, record_bytes)
    }

    /// Writes frame `entry.frame` in place: one positioned write, no copy.
    /// A frame shorter than the take's frames (a short payload) is padded
    /// with zeros in the same write.
    pub fn write_frame(&self, entry: &FrameIndex, pixels: &[u8]) -> Result<(), TakeError> {
        if pixels.len() as u64 != self.frame_bytes {
            return self.write_frames(std::slice::from_ref(entry), &[pixels]);
        }
        let at = self.offset(entry.frame, self.frame_bytes)?;
        let record_at = self.offset(entry.frame, INDEX_RECORD_BYTES)?;
        self.raw
            .write_all_at(pixels, at)
            .map_err(io_at(&self.raw_path))?;
        self.drop_written(at, self.frame_bytes)?;
        // The index record goes after the pixels, so a record never points
        // at a frame that is not there.
        self.index
            .write_all_at(&entry.encode(), record_at)
            .map_err(io_at(&self.raw_path))
    }

    /// Writes consecutive frames `entries[0].frame ..` in place with one
    /// vectored write for the pixels and one for the index records (the
    /// ingest path batches a camera's frames this way when it falls
    /// behind, to spend fewer system calls per frame). No copy is made: a
    /// short frame is followed in the same write by slices of a static
    /// zero block up to the frame size.
    pub fn write_frames(&self, entries: &[FrameIndex], pixels: &[&[u8]]) -> Result<(), TakeError> {
        let Some(first) = entries.first() else {
            return Ok(());
        };
        let mut slices: Vec<std::io::IoSlice<'_>> = Vec::with_capacity(pixels.len());
        for (k, (e, p)) in entries.iter().zip(pixels).enumerate() {
            if p.len() as u64 > self.frame_bytes {
                return Err(TakeError::FrameSize {
                    camera: self.camera,
                    got: p.len(),
                    expected: self.frame_bytes as usize,
                });
            }
            if Some(e.frame) != first.frame.checked_add(k as u64) {
                return Err(TakeError::Corrupt {
                    path: self.raw_path.clone(),
                    message: format!("frames to write are not consecutive at {}", e.frame),
                });
            }
            slices.push(std::io::IoSlice::new(p));
            let mut pad = self.frame_bytes as usize - p.len();
            while pad > 0 {
                let n = pad.min(ZEROS.len());
                slices.push(std::io::IoSlice::new(&ZEROS[..n]));
                pad -= n;
            }
        }
        let last = entries[entries.len() - 1].frame;
        self.offset(last, self.frame_bytes)?;
        self.offset(last, INDEX_RECORD_BYTES)?;
        let at = self.offset(first.frame, self.frame_bytes)?;
        write_all_vectored_at(&self.raw, &mut slices, at).map_err(io_at(&self.raw_path))?;
        self.drop_written(at, self.frame_bytes * entries.len() as u64)?;
        let records: Vec<u8> = entries.iter().flat_map(|e| e.encode()).collect();
        let record_at = self.offset(first.frame, INDEX_RECORD_BYTES)?;
        self.index
            .write_all_at(&records, record_at)
            .map_err(io_at(&self.raw_path))
    }

    /// The index record of `frame`; `NotWritten` past the end or in a hole.
    pub fn index(&self, frame: u64) -> Result<FrameIndex, TakeError> {
        let mut b = [0u8; INDEX_RECORD_BYTES as usize];
        let at = self.offset(frame, INDEX_RECORD_BYTES)?;
        let n = read_at_most(&self.index, &mut b, at).map_err(io_at(&self.raw_path))?;
        parse_index_record(frame, &b[..n]).map_err(|message| TakeError::Corrupt {
            path: self.raw_path.with_extension("idx"),
            message,
        })
    }

    /// Reads the pixels of `frame` into `out` (`frame_bytes` long).
    pub fn read_frame(&self, frame: u64, out: &mut [u8]) -> Result<(), TakeError> {
        let at = self.offset(frame, self.frame_bytes)?;
        self.raw
            .read_exact_at(out, at)
            .map_err(io_at(&self.raw_path))
    }

    pub fn sync(&self) -> Result<(), TakeError> {
        self.raw.sync_data().map_err(io_at(&self.raw_path))?;
        self.index.sync_data().map_err(io_at(&self.raw_path))
    }
}

/// Byte offset of `frame` in a file of `record_bytes`-long records, with
/// room for the whole record below `i64::MAX` (what `pwrite` takes).
pub(crate) fn record_offset(camera: u32, frame: u64, record_bytes: u64) -> Result<u64, TakeError> {
    frame
        .checked_add(1)
        .and_then(|n| n.checked_mul(record_bytes))
        .filter(|end| *end <= i64::MAX as u64)
        .map(|end| end - record_bytes)
        .ok_or_else(|| TakeError::OutOfRange {
            what: format!("camera {camera} frame"),
            found: frame.to_string(),
            limit: format!(
                "{} (frames of {record_bytes} bytes within a file of i64::MAX bytes)",
                (i64::MAX as u64 / record_bytes.max(1)).saturating_sub(1)
            ),
        })
}

/// The index record of `frame` from the bytes read at its offset (fewer
/// than 32 past the end of the file): `NotWritten` for a short read or a
/// hole, else the decoded record; an unknown status byte is an error.
pub fn parse_index_record(frame: u64, bytes: &[u8]) -> Result<FrameIndex, String> {
    let Ok(b) = <&[u8; INDEX_RECORD_BYTES as usize]>::try_from(bytes) else {
        return Ok(FrameIndex::not_written(frame));
    };
    if b[28] == FrameSlot::NotWritten as u8 {
        return Ok(FrameIndex::not_written(frame));
    }
    FrameIndex::decode(b).ok_or_else(|| format!("frame {frame}: unknown status byte {}", b[28]))
}

impl FrameIndex {
    fn not_written(frame: u64) -> Self {
        Self {
            frame,
            block_id: 0,
            device_timestamp_ns: 0,
            trigger_counter: None,
            slot: FrameSlot::NotWritten,
        }
    }
}

pub(crate) fn read_at_most(file: &File, buf: &mut [u8], offset: u64) -> io::Result<usize> {
    let mut done = 0;
    while done < buf.len() {
        match file.read_at(&mut buf[done..], offset + done as u64) {
            Ok(0) => break,
            Ok(n) => done += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(done)
}

/// Slices one `pwritev` takes (Linux's `IOV_MAX`).
const IOV_MAX: usize = 1024;

/// What short frames are padded with, by reference.
static ZEROS: [u8; 1 << 16] = [0; 1 << 16];

/// `pwritev` until every slice is written.
fn write_all_vectored_at(
    file: &File,
    mut slices: &mut [std::io::IoSlice<'_>],
    mut offset: u64,
) -> io::Result<()> {
    while !slices.is_empty() {
        let batch = slices.len().min(IOV_MAX);
        let n = nix::sys::uio::pwritev(file, &slices[..batch], offset as i64)
            .map_err(io::Error::from)?;
        if n == 0 {
            return Err(io::Error::new(
                io::ErrorKind::WriteZero,
                "pwritev wrote nothing",
            ));
        }
        offset += n as u64;
        std::io::IoSlice::advance_slices(&mut slices, n);
    }
    Ok(())
}

/// Bytes of one raw frame of `camera` as the manifest's calibration has it;
/// `None` when the camera is not calibrated or the product overflows.
pub fn frame_bytes(manifest: &TakeManifest, camera: u32) -> Option<u64> {
    camera_frame_bytes(manifest, camera).ok()
}

/// [`frame_bytes`] with the reason when there is none.
pub fn camera_frame_bytes(manifest: &TakeManifest, camera: u32) -> Result<u64, TakeError> {
    let c = manifest
        .calibration
        .camera(camera)
        .ok_or(TakeError::UnknownCamera { camera })?;
    u64::from(c.width)
        .checked_mul(u64::from(c.height))
        .and_then(|px| px.checked_mul(c.pixel_format.bytes_per_pixel() as u64))
        .ok_or_else(|| TakeError::OutOfRange {
            what: format!("camera {camera} width x height x bytes per pixel"),
            found: format!("{} x {}", c.width, c.height),
            limit: "u64".into(),
        })
}

/// An append-only JSON-lines journal: each line goes to the file as it is
/// appended, and the file is fsynced periodically.
///
/// `append` either takes the whole record or none of it: a record that
/// comes back `Err` was not appended, and the bytes buffered before it stay
/// queued, so a later `append` or `sync` (once space is free again) carries
/// on the byte stream exactly where the failed write left it. A full disk
/// therefore leaves at most one torn last line, never a duplicated one.
#[derive(Debug)]
struct Journal {
    path: PathBuf,
    file: File,
    /// Bytes appended but not yet written to `file`.
    pending: Vec<u8>,
    /// Whole lines written to `file`.
    lines_written: u64,
    last_sync: Instant,
    interval: Duration,
}

/// Lines queued behind failing writes (a full disk) beyond which `append`
/// must write them out before it takes another record, or refuse it.
const JOURNAL_FLUSH_BYTES: usize = 64 << 10;

impl Journal {
    fn open(path: PathBuf, interval: Duration) -> Result<Self, TakeError> {
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io_at(&path))?;
        Ok(Self {
            file,
            pending: Vec::new(),
            lines_written: 0,
            path,
            last_sync: Instant::now(),
            interval,
        })
    }

    fn append(&mut self, record: &impl serde::Serialize) -> Result<(), TakeError> {
        let mut line = serde_json::to_vec(record).map_err(|e| TakeError::Corrupt {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        line.push(b'\n');
        // Everything that can fail happens before the record is queued.
        if self.last_sync.elapsed() >= self.interval {
            self.sync()?;
        } else if self.pending.len() >= JOURNAL_FLUSH_BYTES {
            self.write_pending()?;
        }
        self.pending.extend_from_slice(&line);
        // Into the kernel at once, so a process that is killed (SIGKILL, the
        // OOM killer) keeps every line it appended; only the fsync waits for
        // the interval. A failed write leaves the bytes queued for the next
        // sync, which reports it.
        let _ = self.write_pending();
        Ok(())
    }

    /// Writes the queued bytes; on an error the unwritten rest stays queued.
    fn write_pending(&mut self) -> Result<(), TakeError> {
        let mut written = 0;
        let result = loop {
            if written == self.pending.len() {
                break Ok(());
            }
            match self.file.write(&self.pending[written..]) {
                Ok(0) => break Err(io::Error::from(io::ErrorKind::WriteZero)),
                Ok(n) => written += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => break Err(e),
            }
        };
        self.lines_written += self.pending[..written]
            .iter()
            .filter(|b| **b == b'\n')
            .count() as u64;
        self.pending.drain(..written);
        result.map_err(io_at(&self.path))
    }

    fn sync(&mut self) -> Result<(), TakeError> {
        self.write_pending()?;
        self.file.sync_data().map_err(io_at(&self.path))?;
        self.last_sync = Instant::now();
        Ok(())
    }
}

/// The one writer of a take.
#[derive(Debug)]
pub struct TakeWriter {
    dir: PathBuf,
    manifest: TakeManifest,
    steps: Journal,
    events: Journal,
    cameras: Vec<std::sync::Arc<CameraFile>>,
}

/// Bytes set aside at creation (`.reserve`) so that a take that fills the
/// disk can still record how it ended: [`TakeWriter::release_reserve`]
/// frees them for the final manifest. At least this much, and at least
/// twice the manifest (it is replaced through a temporary file).
pub const RESERVE_BYTES: usize = 1 << 20;

/// Bytes set aside (`.reserve-journal`) for the journal lines of frames
/// already written when the disk fills:
/// [`TakeWriter::release_journal_reserve`] frees them first, so the final
/// manifest's own reserve is still held while those lines go out.
pub const JOURNAL_RESERVE_BYTES: usize = 1 << 20;

const RESERVE_FILE: &str = ".reserve";
const JOURNAL_RESERVE_FILE: &str = ".reserve-journal";

impl TakeWriter {
    /// Creates `<root>/<manifest.take_id>/` with its manifest, empty
    /// journals and one frame file per recorded camera.
    pub fn create(root: &Path, manifest: TakeManifest) -> Result<Self, TakeError> {
        let local = manifest.cameras.clone();
        Self::create_for(root, manifest, &local)
    }

    /// As [`TakeWriter::create`], with frame files for the `local` cameras
    /// only: a multi-part take's controller records every camera in its
    /// manifest while the capture nodes hold the others' files.
    pub fn create_for(
        root: &Path,
        manifest: TakeManifest,
        local: &[u32],
    ) -> Result<Self, TakeError> {
        Self::create_in_for(&root.join(&manifest.take_id), manifest, local)
    }

    /// [`TakeWriter::create`] into `dir` itself rather than `<root>/<take_id>`
    /// (`take gather --out DIR`).
    pub fn create_in(dir: &Path, manifest: TakeManifest) -> Result<Self, TakeError> {
        let local = manifest.cameras.clone();
        Self::create_in_for(dir, manifest, &local)
    }

    fn create_in_for(dir: &Path, manifest: TakeManifest, local: &[u32]) -> Result<Self, TakeError> {
        let dir = dir.to_owned();
        let cam_dir = dir.join("cameras");
        std::fs::create_dir_all(&cam_dir).map_err(io_at(&cam_dir))?;
        let cameras = local
            .iter()
            .map(|&id| {
                let bytes = camera_frame_bytes(&manifest, id)?;
                CameraFile::open(&cam_dir, id, bytes, true).map(std::sync::Arc::new)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let writer = Self {
            steps: Journal::open(dir.join("steps.jsonl"), DEFAULT_SYNC_INTERVAL)?,
            events: Journal::open(dir.join("events.jsonl"), DEFAULT_SYNC_INTERVAL)?,
            dir,
            manifest,
            cameras,
        };
        let manifest_bytes = writer.write_manifest()?;
        let final_reserve = RESERVE_BYTES.max(2 * manifest_bytes + (64 << 10));
        for (name, bytes) in [
            (RESERVE_FILE, final_reserve),
            (JOURNAL_RESERVE_FILE, JOURNAL_RESERVE_BYTES),
        ] {
            let path = writer.dir.join(name);
            // Written out, not sparse, so the blocks are really held.
            std::fs::write(&path, vec![0u8; bytes]).map_err(io_at(&path))?;
        }
        Ok(writer)
    }

    /// Frees the bytes set aside for the journals' last lines. Idempotent.
    pub fn release_journal_reserve(&mut self) {
        let _ = std::fs::remove_file(self.dir.join(JOURNAL_RESERVE_FILE));
    }

    /// Frees every byte set aside at creation. Idempotent.
    pub fn release_reserve(&mut self) {
        self.release_journal_reserve();
        let _ = std::fs::remove_file(self.dir.join(RESERVE_FILE));
    }

    /// A handle on a camera's frame file that writer threads can share.
    pub fn camera_handle(&self, camera: u32) -> Result<std::sync::Arc<CameraFile>, TakeError> {
        self.cameras
            .iter()
            .find(|c| c.camera == camera)
            .cloned()
            .ok_or(TakeError::UnknownCamera { camera })
    }

    /// Soak runs only: every camera's pixels are dropped once written
    /// ([`CameraFile::discard_frames`]); the journal and index are kept.
    pub fn discard_frames(&self) {
        for c in &self.cameras {
            c.discard_frames();
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn manifest(&self) -> &TakeManifest {
        &self.manifest
    }

    /// Replaces `take.json`; returns its length.
    fn write_manifest(&self) -> Result<usize, TakeError> {
        let text = serde_json::to_vec_pretty(&self.manifest).map_err(|e| TakeError::Corrupt {
            path: self.dir.join("take.json"),
            message: e.to_string(),
        })?;
        write_atomic(&self.dir.join("take.json"), &text)?;
        Ok(text.len())
    }

    /// Moves the take to `state`. Journals and frames are made durable
    /// first, so the manifest never claims more than the disk holds.
    ///
    /// A final state is recorded even when the journals cannot all be
    /// written (a full disk): the take's reserve makes room for them and the
    /// manifest, and if the journals still fail, `frames_journaled` counts
    /// only the step lines that reached the file.
    pub fn set_state(&mut self, state: TakeState, reason: Option<String>) -> Result<(), TakeError> {
        if let Err(e) = self.sync() {
            if !state.is_final() {
                return Err(e);
            }
            self.release_reserve();
            if self.sync().is_err() {
                self.manifest.frames_journaled = self.steps.lines_written;
            }
        }
        self.manifest.state = state;
        self.manifest.reason = reason;
        self.manifest.updated_unix_ns = unix_now_ns();
        self.write_manifest()?;
        if state.is_final() {
            self.release_reserve();
        }
        Ok(())
    }

    /// Records how the take's frames are triggered (written with the next state).
    pub fn set_trigger(&mut self, trigger: Option<lightstage_schemas::TriggerKind>) {
        self.manifest.trigger = trigger;
    }

    /// Records what the run measured (written with the next state).
    pub fn set_outcome(&mut self, outcome: lightstage_schemas::TakeOutcome) {
        self.manifest.outcome = Some(outcome);
    }

    /// Writes `patterns.json`: the plan's pattern table, whose `index` is the
    /// `pattern` of every step record. Written once, before the first
    /// trigger, so a reader can recover each frame's light set and levels.
    pub fn write_pattern_table(&self, table: &[PatternTableEntry]) -> Result<(), TakeError> {
        self.write_pattern_table_entries(table)
    }

    /// Writes `patterns.json` from entries produced one at a time (e.g.
    /// `Plan::pattern_table_iter`), holding one entry at a time whatever the
    /// table's length: each is serialized and dropped before the next is
    /// drawn. The file is the same JSON array, one entry per line, written
    /// to a temporary file and renamed into place.
    pub fn write_pattern_table_entries<I>(&self, entries: I) -> Result<(), TakeError>
    where
        I: IntoIterator,
        I::Item: std::borrow::Borrow<PatternTableEntry>,
    {
        use std::borrow::Borrow;
        let path = self.dir.join(PATTERN_TABLE_FILE);
        let tmp = path.with_extension("json.tmp");
        let file = File::create(&tmp).map_err(io_at(&tmp))?;
        let mut out = io::BufWriter::new(file);
        let corrupt = |e: serde_json::Error| TakeError::Corrupt {
            path: path.clone(),
            message: e.to_string(),
        };
        out.write_all(b"[").map_err(io_at(&tmp))?;
        for (i, entry) in entries.into_iter().enumerate() {
            out.write_all(if i == 0 { b"\n" } else { b",\n" })
                .map_err(io_at(&tmp))?;
            serde_json::to_writer(&mut out, entry.borrow()).map_err(corrupt)?;
        }
        out.write_all(b"\n]\n").map_err(io_at(&tmp))?;
        let file = out.into_inner().map_err(|e| io_at(&tmp)(e.into_error()))?;
        file.sync_all().map_err(io_at(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io_at(&path))?;
        File::open(&self.dir)
            .and_then(|d| d.sync_all())
            .map_err(io_at(&self.dir))
    }

    pub fn camera(&self, camera: u32) -> Result<&CameraFile, TakeError> {
        self.cameras
            .iter()
            .find(|c| c.camera == camera)
            .map(|c| &**c)
            .ok_or(TakeError::UnknownCamera { camera })
    }

    pub fn append_step(&mut self, record: &StepRecord) -> Result<(), TakeError> {
        self.steps.append(record)?;
        let end = record.frame.saturating_add(1);
        self.manifest.frames_journaled = self.manifest.frames_journaled.max(end);
        Ok(())
    }

    pub fn append_event(&mut self, record: &EventRecord) -> Result<(), TakeError> {
        self.events.append(record)
    }

    /// Flushes and fsyncs the journals and the frame files.
    pub fn sync(&mut self) -> Result<(), TakeError> {
        self.steps.sync()?;
        self.events.sync()?;
        self.cameras.iter().try_for_each(|c| c.sync())
    }
}

/// A take opened for reading.
#[derive(Debug)]
pub struct TakeReader {
    pub dir: PathBuf,
    pub manifest: TakeManifest,
}

impl TakeReader {
    /// Opens the take at `dir`; a tombstone is `Offloaded` (its files are
    /// gone), which [`read_manifest`] reads.
    pub fn open(dir: &Path) -> Result<Self, TakeError> {
        let manifest = read_manifest(dir)?;
        refuse_tombstone(&manifest)?;
        Ok(Self {
            dir: dir.to_owned(),
            manifest,
        })
    }

    pub fn camera(&self, camera: u32) -> Result<CameraFile, TakeError> {
        if !self.manifest.cameras.contains(&camera) {
            return Err(TakeError::UnknownCamera { camera });
        }
        let bytes = camera_frame_bytes(&self.manifest, camera)?;
        CameraFile::open(&self.dir.join("cameras"), camera, bytes, false)
    }

    /// Complete journal lines; a line cut short by a crash is left out.
    /// Each lists every camera the journal covers, whichever form the take
    /// wrote (schema version 4 on, a line lists only the cameras not `ok`).
    pub fn steps(&self) -> Result<Vec<StepRecord>, TakeError> {
        let path = self.dir.join("steps.jsonl");
        let mut steps: Vec<StepRecord> = read_jsonl(&path)?;
        let cameras = self.journal_cameras();
        for s in &mut steps {
            s.expand(&cameras).map_err(|message| TakeError::Corrupt {
                path: path.clone(),
                message,
            })?;
        }
        Ok(steps)
    }

    /// The cameras the journal covers: those of the manifest whose frames
    /// are in this directory (a controller's own, when nodes hold others).
    pub fn journal_cameras(&self) -> Vec<u32> {
        let dir = self.dir.join("cameras");
        self.manifest
            .cameras
            .iter()
            .copied()
            .filter(|c| dir.join(format!("{c}.idx")).exists())
            .collect()
    }

    pub fn events(&self) -> Result<Vec<EventRecord>, TakeError> {
        read_jsonl(&self.dir.join("events.jsonl"))
    }

    /// The pattern table of `patterns.json`; `NoPatternTable` when the
    /// take has none.
    pub fn pattern_table(&self) -> Result<Vec<PatternTableEntry>, TakeError> {
        let path = self.dir.join(PATTERN_TABLE_FILE);
        if !path.exists() {
            return Err(TakeError::NoPatternTable { path });
        }
        lightstage_schemas::read_json_file(&path).map_err(|e| TakeError::Corrupt {
            path: path.clone(),
            message: e.to_string(),
        })
    }
}

fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>, TakeError> {
    let bytes = std::fs::read(path).map_err(io_at(path))?;
    parse_journal(&bytes).map_err(|message| TakeError::Corrupt {
        path: path.to_owned(),
        message,
    })
}

/// The complete lines of a journal (`steps.jsonl`, `events.jsonl`), each
/// one record; a last line without its newline (cut by a crash) is left
/// out and blank lines are skipped. Errors name the line.
pub fn parse_journal<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<Vec<T>, String> {
    let complete = match bytes.iter().rposition(|b| *b == b'\n') {
        Some(end) => &bytes[..end],
        None => &[],
    };
    complete
        .split(|b| *b == b'\n')
        .enumerate()
        .filter(|(_, line)| !line.is_empty())
        .map(|(i, line)| serde_json::from_slice(line).map_err(|e| format!("line {}: {e}", i + 1)))
        .collect()
}

/// At start-up: every take under `root` still `armed` or `capturing` was
/// cut off by a dead daemon. Marks it `interrupted`, counts the complete
/// journal lines, and touches no frame. Returns the ids it marked.
pub fn mark_interrupted(root: &Path) -> Result<Vec<String>, TakeError> {
    let mut marked = Vec::new();
    let entries = match std::fs::read_dir(root) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(marked),
        Err(e) => {
            return Err(TakeError::Io {
                path: root.to_owned(),
                source: e,
            });
        }
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    for dir in dirs {
        let Ok(mut take) = TakeReader::open(&dir) else {
            continue;
        };
        let was = take.manifest.state;
        if !matches!(was, TakeState::Armed | TakeState::Capturing) {
            continue;
        }
        let journaled = take
            .steps()?
            .iter()
            .map(|s| s.frame.saturating_add(1))
            .max()
            .unwrap_or(0);
        take.manifest.state = TakeState::Interrupted;
        take.manifest.reason = Some(format!(
            "the daemon stopped while the take was {}; {journaled} frames were journaled",
            serde_json::to_value(was)
                .ok()
                .and_then(|v| v.as_str().map(str::to_owned))
                .unwrap_or_default()
        ));
        take.manifest.frames_journaled = journaled;
        take.manifest.updated_unix_ns = unix_now_ns();
        let text = serde_json::to_vec_pretty(&take.manifest).map_err(|e| TakeError::Corrupt {
            path: dir.join("take.json"),
            message: e.to_string(),
        })?;
        write_atomic(&dir.join("take.json"), &text)?;
        marked.push(take.manifest.take_id.clone());
    }
    Ok(marked)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use lightstage_patterns::Plan;
    use lightstage_schemas::{
        CameraFrameStatus, DomeCalibration, EventKind, PatternKind, PatternSpec, SessionConfig,
        SimDomeSpec, TakeLength,
    };

    pub(crate) fn manifest(take_id: &str) -> TakeManifest {
        let mut dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 40,
            cameras: 3,
            ..SimDomeSpec::default()
        });
        for c in &mut dome.cameras {
            (c.width, c.height) = (8, 6);
        }
        let mut config = SessionConfig::new(
            PatternSpec::new(PatternKind::Group, 5),
            TakeLength::Frames(30),
        );
        config.photosensitivity_acknowledged = true;
        let plan = Plan::new(&dome, &config).unwrap().summarize().unwrap();
        TakeManifest {
            schema_version: lightstage_schemas::SCHEMA_VERSION,
            take_id: take_id.into(),
            state: TakeState::Planned,
            reason: None,
            created_unix_ns: unix_now_ns(),
            updated_unix_ns: unix_now_ns(),
            software_version: "test".into(),
            config,
            plan,
            calibration: dome,
            cameras: vec![0, 2],
            frames_planned: 30,
            frames_journaled: 0,
            trigger: None,
            outcome: None,
            tombstone: None,
        }
    }

    fn pixels(frame: u64) -> Vec<u8> {
        (0..48)
            .map(|i| (frame as u8).wrapping_mul(7).wrapping_add(i))
            .collect()
    }

    /// Bytes the file system holds for `path` (not its length).
    fn allocated_bytes(path: &Path) -> u64 {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata(path).unwrap().blocks() * 512
    }

    #[test]
    fn a_soak_frees_the_blocks_of_frames_smaller_than_a_block() {
        let frames = 3000u64;
        let written = |discard: bool| {
            let root = tempfile::tempdir().unwrap();
            let writer = TakeWriter::create(root.path(), manifest("t0")).unwrap();
            if discard {
                writer.discard_frames();
            }
            let cam = writer.camera(2).unwrap();
            for frame in 0..frames {
                let entry = FrameIndex {
                    frame,
                    block_id: frame,
                    device_timestamp_ns: 0,
                    trigger_counter: None,
                    slot: FrameSlot::Ok,
                };
                cam.write_frame(&entry, &pixels(frame)).unwrap();
            }
            let index_records = std::fs::metadata(cam.raw_path.with_extension("idx"))
                .unwrap()
                .len()
                / INDEX_RECORD_BYTES;
            (allocated_bytes(&cam.raw_path), index_records)
        };
        let (kept, _) = written(false);
        assert!(kept >= frames * 48, "{kept} bytes held without discarding");
        // 48-byte frames: no hole of one frame's size covers a block.
        let (held, records) = written(true);
        assert!(
            held < DISCARD_BLOCK_BYTES,
            "{held} bytes still held after discarding {frames} frames"
        );
        assert_eq!(records, frames, "the index is kept");
    }

    #[test]
    fn frame_numbers_whose_offsets_overflow_are_errors_not_panics() {
        let root = tempfile::tempdir().unwrap();
        let writer = TakeWriter::create(root.path(), manifest("t0")).unwrap();
        let cam = writer.camera(2).unwrap();
        for frame in [u64::MAX, u64::MAX / 48, i64::MAX as u64 / 32] {
            let entry = FrameIndex {
                frame,
                block_id: 0,
                device_timestamp_ns: 0,
                trigger_counter: None,
                slot: FrameSlot::Ok,
            };
            let out_of_range = |r: Result<(), TakeError>| match r {
                Err(e @ TakeError::OutOfRange { .. }) => {
                    assert!(e.to_string().contains("camera 2 frame"), "{e}");
                }
                other => panic!("frame {frame}: {other:?}"),
            };
            out_of_range(cam.write_frame(&entry, &pixels(0)));
            out_of_range(cam.write_frames(&[entry], &[&pixels(0)]));
            out_of_range(cam.read_frame(frame, &mut [0; 48]));
            out_of_range(cam.index(frame).map(|_| ()));
        }
        let mut writer = writer;
        writer
            .append_step(&StepRecord {
                frame: u64::MAX,
                t_ns: 0,
                pattern: 0,
                cameras: BTreeMap::new(),
                ok: None,
                t_source: None,
            })
            .unwrap();
        assert_eq!(writer.manifest().frames_journaled, u64::MAX);
        writer.set_state(TakeState::Capturing, None).unwrap();
        // Start-up recovery counts that journal without overflowing.
        assert_eq!(mark_interrupted(root.path()).unwrap(), vec!["t0"]);
    }

    #[test]
    fn a_calibration_whose_frames_overflow_or_exceed_the_limits_is_refused() {
        let mut m = manifest("t9");
        m.calibration.cameras[2].width = u32::MAX;
        m.calibration.cameras[2].height = u32::MAX;
        m.calibration.cameras[2].pixel_format = lightstage_schemas::PixelFormat::RGB8;
        assert_eq!(frame_bytes(&m, 2), None);
        match camera_frame_bytes(&m, 2) {
            Err(e @ TakeError::OutOfRange { .. }) => {
                assert!(e.to_string().contains("width x height"), "{e}");
            }
            other => panic!("{other:?}"),
        }
        let root = tempfile::tempdir().unwrap();
        assert!(matches!(
            TakeWriter::create(root.path(), m.clone()),
            Err(TakeError::OutOfRange { .. })
        ));
        // A take.json edited to such a calibration is refused on reading,
        // naming the field and the limit.
        TakeWriter::create(root.path(), manifest("t9")).unwrap();
        let path = root.path().join("t9/take.json");
        write_atomic(&path, &serde_json::to_vec(&m).unwrap()).unwrap();
        match TakeReader::open(&root.path().join("t9")) {
            Err(e @ TakeError::Corrupt { .. }) => {
                let text = e.to_string();
                assert!(text.contains("calibration.`cameras[2].width`"), "{text}");
                assert!(text.contains("1..=16384"), "{text}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn frames_land_at_their_frame_offset_and_holes_read_as_not_written() {
        let root = tempfile::tempdir().unwrap();
        let writer = TakeWriter::create(root.path(), manifest("t1")).unwrap();
        let cam = writer.camera(2).unwrap();
        for frame in [0u64, 1, 5] {
            let entry = FrameIndex {
                frame,
                block_id: frame + 100,
                device_timestamp_ns: frame * 11_111_111,
                trigger_counter: Some(frame as u32),
                slot: FrameSlot::Ok,
            };
            cam.write_frame(&entry, &pixels(frame)).unwrap();
        }
        assert!(matches!(
            cam.write_frame(&cam.index(0).unwrap(), &[0; 49]),
            Err(TakeError::FrameSize { .. })
        ));
        let reader = TakeReader::open(&root.path().join("t1")).unwrap();
        let cam = reader.camera(2).unwrap();
        let mut out = vec![0; 48];
        cam.read_frame(5, &mut out).unwrap();
        assert_eq!(out, pixels(5));
        assert_eq!(cam.index(5).unwrap().block_id, 105);
        assert_eq!(cam.index(5).unwrap().trigger_counter, Some(5));
        assert_eq!(cam.index(3).unwrap().slot, FrameSlot::NotWritten);
        assert_eq!(cam.index(99).unwrap().slot, FrameSlot::NotWritten);
        assert!(matches!(
            reader.camera(1),
            Err(TakeError::UnknownCamera { camera: 1 })
        ));
    }

    #[test]
    fn a_batch_of_consecutive_frames_lands_like_single_writes() {
        let root = tempfile::tempdir().unwrap();
        let writer = TakeWriter::create(root.path(), manifest("t4")).unwrap();
        let cam = writer.camera(2).unwrap();
        let entries: Vec<FrameIndex> = (3..7u64)
            .map(|frame| FrameIndex {
                frame,
                block_id: frame,
                device_timestamp_ns: frame,
                trigger_counter: Some(frame as u32),
                slot: FrameSlot::Ok,
            })
            .collect();
        let data: Vec<Vec<u8>> = (3..7u64).map(pixels).collect();
        let slices: Vec<&[u8]> = data.iter().map(Vec::as_slice).collect();
        cam.write_frames(&entries, &slices).unwrap();
        let mut out = vec![0; 48];
        for f in 3..7u64 {
            cam.read_frame(f, &mut out).unwrap();
            assert_eq!(out, pixels(f));
            assert_eq!(cam.index(f).unwrap().trigger_counter, Some(f as u32));
        }
        assert_eq!(cam.index(2).unwrap().slot, FrameSlot::NotWritten);
        // Not consecutive, or the wrong size: refused, nothing written.
        let gap = [entries[0], entries[2]];
        assert!(cam.write_frames(&gap, &slices[..2]).is_err());
        assert!(matches!(
            cam.write_frames(&entries[..1], &[&[0u8; 49][..]]),
            Err(TakeError::FrameSize { .. })
        ));
        // A take's reserve is held until it is final.
        assert!(root.path().join("t4/.reserve").exists());
    }

    /// An entry that counts how many of its kind are alive.
    struct Tracked {
        entry: PatternTableEntry,
        alive: std::rc::Rc<std::cell::Cell<(usize, usize)>>,
    }

    impl Tracked {
        fn new(
            entry: PatternTableEntry,
            alive: &std::rc::Rc<std::cell::Cell<(usize, usize)>>,
        ) -> Self {
            let (now, most) = alive.get();
            alive.set((now + 1, most.max(now + 1)));
            Self {
                entry,
                alive: alive.clone(),
            }
        }
    }

    impl Drop for Tracked {
        fn drop(&mut self) {
            let (now, most) = self.alive.get();
            self.alive.set((now - 1, most));
        }
    }

    impl std::borrow::Borrow<PatternTableEntry> for Tracked {
        fn borrow(&self) -> &PatternTableEntry {
            &self.entry
        }
    }

    #[test]
    fn a_long_random_pattern_table_is_written_holding_one_entry_at_a_time() {
        // Random's table has one entry per pattern frame: 40,000 here.
        let root = tempfile::tempdir().unwrap();
        let mut m = manifest("t5");
        m.config = SessionConfig::new(
            PatternSpec::new(PatternKind::Random, 5),
            TakeLength::Frames(60_000),
        );
        m.config.photosensitivity_acknowledged = true;
        let plan = Plan::new(&m.calibration, &m.config).unwrap();
        let writer = TakeWriter::create(root.path(), m.clone()).unwrap();
        let alive = std::rc::Rc::new(std::cell::Cell::new((0, 0)));
        writer
            .write_pattern_table_entries(plan.pattern_table_iter().map(|e| Tracked::new(e, &alive)))
            .unwrap();
        assert_eq!(alive.get(), (0, 1), "entries alive now, most alive at once");
        let read = TakeReader::open(writer.dir())
            .unwrap()
            .pattern_table()
            .unwrap();
        assert_eq!(read.len(), 1 + 40_000);
        assert_eq!(read, plan.pattern_table());
    }

    #[test]
    fn short_frames_are_padded_with_zeros_in_the_write_itself() {
        // 2 MiB frames: an empty one needs 32 zero slices, so 40 of them
        // take more slices than one pwritev accepts.
        let dir = tempfile::tempdir().unwrap();
        let frame_bytes = 2u64 << 20;
        let cam = CameraFile::open(dir.path(), 9, frame_bytes, true).unwrap();
        let entry = |frame| FrameIndex {
            frame,
            block_id: frame,
            device_timestamp_ns: 0,
            trigger_counter: None,
            slot: FrameSlot::Incomplete,
        };
        let junk = vec![0xAB; frame_bytes as usize];
        cam.write_frame(&entry(0), &junk).unwrap();
        // Frame 0 again, shorter: what it had beyond the new bytes is zeroed.
        cam.write_frame(&entry(0), &[7; 1000]).unwrap();
        let entries: Vec<FrameIndex> = (1..41).map(entry).collect();
        let short: Vec<Vec<u8>> = (1..41u8).map(|f| vec![f; usize::from(f) * 3]).collect();
        let slices: Vec<&[u8]> = short.iter().map(Vec::as_slice).collect();
        cam.write_frames(&entries, &slices).unwrap();
        let mut out = vec![0xFF; frame_bytes as usize];
        cam.read_frame(0, &mut out).unwrap();
        assert!(out[..1000].iter().all(|b| *b == 7));
        assert!(out[1000..].iter().all(|b| *b == 0));
        for f in 1..41u8 {
            cam.read_frame(u64::from(f), &mut out).unwrap();
            let n = usize::from(f) * 3;
            assert!(out[..n].iter().all(|b| *b == f), "frame {f}");
            assert!(out[n..].iter().all(|b| *b == 0), "frame {f}");
        }
    }

    #[test]
    fn the_pattern_table_round_trips_and_its_absence_is_a_typed_error() {
        let root = tempfile::tempdir().unwrap();
        let m = manifest("t3");
        let dome = m.calibration.clone();
        let config = m.config.clone();
        let writer = TakeWriter::create(root.path(), m).unwrap();
        let reader = TakeReader::open(writer.dir()).unwrap();
        assert!(matches!(
            reader.pattern_table(),
            Err(TakeError::NoPatternTable { .. })
        ));
        let table = Plan::new(&dome, &config).unwrap().pattern_table();
        writer.write_pattern_table(&table).unwrap();
        let read = reader.pattern_table().unwrap();
        assert_eq!(read, table);
        // Group-5 over 40 lights: fully lit plus 8 groups.
        assert_eq!(read.len(), 9);
        assert_eq!(read[0].lights.len(), 40);
    }

    #[test]
    fn compact_and_full_step_lines_read_the_same_and_a_wrong_ok_count_is_corrupt() {
        let root = tempfile::tempdir().unwrap();
        let statuses = |frame: u64| {
            // The test manifest's cameras.
            [0u32, 2].map(|c| {
                let s = match (frame + u64::from(c)) % 5 {
                    0 => CameraFrameStatus::Missing,
                    1 => CameraFrameStatus::Mismatch,
                    _ => CameraFrameStatus::Ok,
                };
                (c, s)
            })
        };
        let mut read = Vec::new();
        let mut bytes = Vec::new();
        for (id, version, compact) in [
            ("old", 3, false),
            ("new", lightstage_schemas::SCHEMA_VERSION, true),
        ] {
            let mut m = manifest(id);
            m.schema_version = version;
            let mut writer = TakeWriter::create(root.path(), m).unwrap();
            for frame in 0..20 {
                let record = if compact {
                    StepRecord::compact(frame, frame * 7, 0, statuses(frame))
                } else {
                    StepRecord {
                        frame,
                        t_ns: frame * 7,
                        pattern: 0,
                        cameras: statuses(frame).into_iter().collect(),
                        ok: None,
                        t_source: None,
                    }
                };
                writer.append_step(&record).unwrap();
            }
            writer.sync().unwrap();
            let path = writer.dir().join("steps.jsonl");
            bytes.push(std::fs::metadata(&path).unwrap().len());
            read.push(TakeReader::open(writer.dir()).unwrap().steps().unwrap());
        }
        assert_eq!(read[0], read[1], "the two forms read as one");
        assert_eq!(read[1][3].cameras.len(), 2);
        assert!(
            bytes[1] < bytes[0],
            "compact {} < full {}",
            bytes[1],
            bytes[0]
        );
        // A compact line whose count does not fit the take's cameras.
        let dir = root.path().join("new");
        let mut line = serde_json::to_string(&StepRecord::compact(20, 0, 0, statuses(3))).unwrap();
        line = line.replace("\"ok\":1", "\"ok\":2");
        std::fs::OpenOptions::new()
            .append(true)
            .open(dir.join("steps.jsonl"))
            .and_then(|mut f| std::io::Write::write_all(&mut f, format!("{line}\n").as_bytes()))
            .unwrap();
        let err = TakeReader::open(&dir).unwrap().steps().unwrap_err();
        assert!(err.to_string().contains("frame 20: `ok` counts 2"), "{err}");
    }

    #[test]
    fn an_appended_line_is_in_the_file_before_the_sync_interval() {
        // What a SIGKILLed process leaves: the bytes the kernel has. The
        // fsync may wait; the write may not.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("steps.jsonl");
        let mut journal = Journal::open(path.clone(), Duration::from_secs(3600)).unwrap();
        for frame in 0..3u64 {
            journal
                .append(&serde_json::json!({ "frame": frame }))
                .unwrap();
            let text = std::fs::read_to_string(&path).unwrap();
            assert_eq!(text.lines().count() as u64, frame + 1, "{text:?}");
        }
        assert!(journal.pending.is_empty());
    }

    #[test]
    fn journals_survive_a_torn_last_line_and_state_changes_are_atomic() {
        let root = tempfile::tempdir().unwrap();
        let mut writer = TakeWriter::create(root.path(), manifest("t2")).unwrap();
        writer.set_state(TakeState::Capturing, None).unwrap();
        for frame in 0..4 {
            let cameras =
                BTreeMap::from([(0, CameraFrameStatus::Ok), (2, CameraFrameStatus::Missing)]);
            writer
                .append_step(&StepRecord {
                    frame,
                    t_ns: frame * 11_111_111,
                    pattern: 0,
                    cameras,
                    ok: None,
                    t_source: None,
                })
                .unwrap();
        }
        writer
            .append_event(&EventRecord {
                t_ns: 5,
                frame: Some(1),
                kind: EventKind::SegmentStart {
                    name: "sentence-12".into(),
                },
            })
            .unwrap();
        writer.sync().unwrap();
        // A crash mid-line: the torn line is not a record.
        let steps_path = writer.dir().join("steps.jsonl");
        let mut f = OpenOptions::new().append(true).open(&steps_path).unwrap();
        f.write_all(b"{\"frame\":4,\"t_").unwrap();
        let reader = TakeReader::open(writer.dir()).unwrap();
        assert_eq!(reader.manifest.state, TakeState::Capturing);
        assert_eq!(reader.steps().unwrap().len(), 4);
        assert_eq!(reader.events().unwrap().len(), 1);
        assert!(!writer.dir().join("take.json.tmp").exists());
    }

    #[test]
    fn start_up_marks_armed_and_capturing_takes_interrupted_and_keeps_frames() {
        let root = tempfile::tempdir().unwrap();
        let mut live = TakeWriter::create(root.path(), manifest("live")).unwrap();
        live.set_state(TakeState::Capturing, None).unwrap();
        let entry = FrameIndex {
            frame: 2,
            block_id: 1,
            device_timestamp_ns: 0,
            trigger_counter: Some(2),
            slot: FrameSlot::Ok,
        };
        live.camera(0)
            .unwrap()
            .write_frame(&entry, &pixels(2))
            .unwrap();
        for frame in 0..3 {
            live.append_step(&StepRecord {
                frame,
                t_ns: 0,
                pattern: 0,
                cameras: BTreeMap::new(),
                ok: None,
                t_source: None,
            })
            .unwrap();
        }
        live.sync().unwrap();
        let mut done = TakeWriter::create(root.path(), manifest("done")).unwrap();
        done.set_state(TakeState::Complete, None).unwrap();
        let mut armed = TakeWriter::create(root.path(), manifest("armed")).unwrap();
        armed.set_state(TakeState::Armed, None).unwrap();
        drop((live, done, armed));

        let marked = mark_interrupted(root.path()).unwrap();
        assert_eq!(marked, vec!["armed".to_owned(), "live".to_owned()]);
        let live = TakeReader::open(&root.path().join("live")).unwrap();
        assert_eq!(live.manifest.state, TakeState::Interrupted);
        assert_eq!(live.manifest.frames_journaled, 3);
        assert!(
            live.manifest
                .reason
                .as_deref()
                .unwrap()
                .contains("capturing")
        );
        let mut out = vec![0; 48];
        live.camera(0).unwrap().read_frame(2, &mut out).unwrap();
        assert_eq!(out, pixels(2));
        assert_eq!(
            TakeReader::open(&root.path().join("done"))
                .unwrap()
                .manifest
                .state,
            TakeState::Complete
        );
        // A second start finds nothing left to mark.
        assert!(mark_interrupted(root.path()).unwrap().is_empty());
        assert!(
            mark_interrupted(&root.path().join("absent"))
                .unwrap()
                .is_empty()
        );
    }
}
