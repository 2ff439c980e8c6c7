//! The Goliath-style export of a take (`docs/export.md`).
//!
//! File names, JSON fields and CSV columns are contracts with Goliath's
//! loader (`ca_body/utils/dataloader.py`): it reads `K` and `T` transposed,
//! indexes `light_patterns` by list position, divides integer durations by
//! a hard-coded 5555 and opens `cam{ID}/{frame:06d}.{ext}` inside
//! `image/cam{ID}.zip`. Everything else we know (levels, light ids, black
//! level, white balance, missing images) is recorded beside it in fields
//! and files that loader ignores.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::io;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use lightstage_schemas::{
    Camera, CameraFrameStatus, DistortionModel, EventKind, EventRecord, PatternTableEntry,
    PixelFormat, StepKind, StepRecord, TakeManifest,
};
use lightstage_take::{FrameSlot, MultiPartTake, PartSources, TakeError};
use serde_json::{Value, json};

use crate::demosaic::{self, DemosaicError, Method};
use crate::dest::{ExportDest, LocalDest};
use crate::openexr::{self, OpenExrError, RgbImage};
use crate::zip::{ZipError, ZipWriter};

/// The divisor Goliath's loader hard-codes for `light_index_durations`.
pub const GOLIATH_FULL_DURATION: u32 = 5555;
/// Version of the export layout described in `docs/export.md`.
pub const EXPORT_FORMAT_VERSION: u32 = 1;
/// Full scale of the 8-bit sensors every supported pixel format has.
const FULL_SCALE_DN: f32 = 255.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    /// 8-bit PNG: DN above the black level, linear.
    Png8,
    /// 16-bit PNG: DN above the black level times 257 (255 DN to 65535).
    Png16,
    /// FLOAT OpenEXR, uncompressed: DN above the black level / 255, linear.
    Exr,
}

impl ImageFormat {
    pub fn extension(self) -> &'static str {
        match self {
            Self::Png8 | Self::Png16 => "png",
            Self::Exr => "exr",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DemosaicChoice {
    Bilinear,
    MalvarHeCutler,
    /// The mosaic as one channel, its pattern named in `capture_meta.json`.
    None,
}

/// Frames `start..end` (end exclusive); `end: None` runs to the last
/// journaled frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameRange {
    pub start: u64,
    pub end: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("frame range `{text}`: expected N, A..B, A..=B, A.. or ..B with integer frames and A < B")]
pub struct FrameRangeError {
    pub text: String,
}

impl FromStr for FrameRange {
    type Err = FrameRangeError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let err = || FrameRangeError {
            text: text.to_owned(),
        };
        let num = |s: &str| s.trim().parse::<u64>().map_err(|_| err());
        let range = if let Some((a, b)) = text.split_once("..=") {
            let start = if a.trim().is_empty() { 0 } else { num(a)? };
            Self {
                start,
                end: Some(num(b)?.checked_add(1).ok_or_else(err)?),
            }
        } else if let Some((a, b)) = text.split_once("..") {
            Self {
                start: if a.trim().is_empty() { 0 } else { num(a)? },
                end: if b.trim().is_empty() {
                    None
                } else {
                    Some(num(b)?)
                },
            }
        } else {
            let n = num(text)?;
            Self {
                start: n,
                end: Some(n.checked_add(1).ok_or_else(err)?),
            }
        };
        if range.end.is_some_and(|e| e <= range.start) {
            return Err(err());
        }
        Ok(range)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ExportOptions {
    /// Cameras to export, in this order; `None` exports every recorded one.
    pub cameras: Option<Vec<u32>>,
    pub frames: FrameRange,
    pub image: ImageFormat,
    pub demosaic: DemosaicChoice,
    /// Duration of a light at full level: intensity = duration / this.
    pub full_duration: u32,
    /// Segments whose frames form the `test` split. `None`: the last
    /// segment when the take has at least two, else no test frames.
    pub test_segments: Option<Vec<String>>,
    /// `lightstage <version>` of the exporting build.
    pub software_version: String,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self {
            cameras: None,
            frames: FrameRange::default(),
            image: ImageFormat::Png8,
            demosaic: DemosaicChoice::MalvarHeCutler,
            full_duration: GOLIATH_FULL_DURATION,
            test_segments: None,
            software_version: format!("lightstage-dataset {}", env!("CARGO_PKG_VERSION")),
        }
    }
}

/// Why an image of the export is absent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissingReason {
    /// No step record for the frame: the journal stops or has a gap.
    NotJournaled,
    /// The step record says no frame arrived from this camera.
    Missing,
    /// A frame arrived whose trigger counter belongs to another step.
    Mismatch,
    /// The frame index holds no record for this frame.
    NotWritten,
    /// The frame arrived incomplete.
    Incomplete,
    /// The camera's task failed on every attempt: it has no archive.
    TaskFailed,
}

impl MissingReason {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::NotJournaled => "not_journaled",
            Self::Missing => "missing",
            Self::Mismatch => "mismatch",
            Self::NotWritten => "not_written",
            Self::Incomplete => "incomplete",
            Self::TaskFailed => "task_failed",
        }
    }

    /// The reason named `name` by [`MissingReason::as_str`].
    pub fn parse(name: &str) -> Option<Self> {
        [
            Self::NotJournaled,
            Self::Missing,
            Self::Mismatch,
            Self::NotWritten,
            Self::Incomplete,
            Self::TaskFailed,
        ]
        .into_iter()
        .find(|r| r.as_str() == name)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MissingImage {
    pub frame: u64,
    pub camera: u32,
    pub reason: MissingReason,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ExportSummary {
    /// Frames exported (with a step record), first and last.
    pub frames: u64,
    pub first_frame: Option<u64>,
    pub last_frame: Option<u64>,
    pub cameras: Vec<u32>,
    /// Images written across all camera archives.
    pub images: u64,
    pub missing: Vec<MissingImage>,
    pub test_frames: u64,
    /// Things the export worked around, e.g. a segment end without a start.
    pub warnings: Vec<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Take(#[from] TakeError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("--out {location}: the directory is not empty; export into a new or empty directory")]
    OutNotEmpty { location: String },
    #[error("{location}: {message}")]
    Dest { location: String, message: String },
    #[error("{location}: task marker: {message}")]
    Marker { location: String, message: String },
    #[error("camera {camera} is not one of the export's cameras {cameras}")]
    NotExported { camera: u32, cameras: String },
    #[error(
        "finish: the tasks of cameras {cameras} have not completed (no marker under .tasks/); run them, or name them failed"
    )]
    Unfinished { cameras: String },
    #[error("{location}: the export is finished already")]
    AlreadyFinished { location: String },
    #[error("--cameras: camera {camera} is not recorded in this take; recorded: {recorded}")]
    UnknownCamera { camera: u32, recorded: String },
    #[error("take.json: camera {camera} is recorded but not in the take's calibration")]
    UncalibratedCamera { camera: u32 },
    #[error("steps.jsonl: frame {frame} is beyond the take's planned frames (0..{planned})")]
    JournalFrame { frame: u64, planned: u64 },
    #[error("--cameras: the list is empty")]
    NoCameras,
    #[error("--frames {start}..{end}: the take journaled frames 0..{journaled}")]
    FrameRange {
        start: u64,
        end: u64,
        journaled: u64,
    },
    #[error("full_duration: {0} is out of range; allowed 1..=2147483647")]
    FullDuration(u32),
    #[error(
        "patterns.json: entry at position {position} has index {index}; the table must list indices 0, 1, 2, ... in order"
    )]
    PatternOrder { position: usize, index: u32 },
    #[error("patterns.json: entry 0 is {kind:?}; pattern 0 must be fully lit")]
    FirstNotFullyLit { kind: StepKind },
    #[error("patterns.json[{pattern}]: {lights} lights but {levels} levels")]
    PatternLengths {
        pattern: u32,
        lights: usize,
        levels: usize,
    },
    #[error("patterns.json[{pattern}].lights: light {light} is not in the calibration")]
    UnknownLight { pattern: u32, light: u32 },
    #[error("patterns.json[{pattern}].levels: {level} is out of range; allowed 0..=1")]
    Level { pattern: u32, level: f32 },
    #[error(
        "steps.jsonl frame {frame}: pattern {pattern} is not in the pattern table (0..{table})"
    )]
    UnknownPattern {
        frame: u64,
        pattern: u32,
        table: usize,
    },
    #[error("--test-segments: segment `{name}` is not in the take; its segments: {known}")]
    UnknownSegment { name: String, known: String },
    #[error("camera {camera}: {source}")]
    Demosaic {
        camera: u32,
        #[source]
        source: DemosaicError,
    },
    #[error("camera {camera} frame {frame}: PNG: {message}")]
    Png {
        camera: u32,
        frame: u64,
        message: String,
    },
    #[error("camera {camera} frame {frame}: {source}")]
    Exr {
        camera: u32,
        frame: u64,
        #[source]
        source: OpenExrError,
    },
    #[error("{location}: {source}")]
    Zip {
        location: String,
        #[source]
        source: ZipError,
    },
}

/// A named span of frames, `start..end`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SegmentSpan {
    pub name: String,
    pub start: u64,
    pub end: u64,
}

/// The take's segments: its `segment_start`/`segment_end` marks when it
/// has any, else the segments planned in its config. An end mark's frame
/// is exclusive, as a planned segment's `end_frame` is; a start never
/// closed runs to the end of the journal. An event without a frame falls
/// in the last step triggered at or before its time.
pub fn segments(
    manifest: &TakeManifest,
    steps: &[StepRecord],
    events: &[EventRecord],
    warnings: &mut Vec<String>,
) -> Vec<SegmentSpan> {
    let journal_end = steps
        .iter()
        .map(|s| s.frame.saturating_add(1))
        .max()
        .unwrap_or(0);
    let frame_of = |e: &EventRecord| {
        e.frame.unwrap_or_else(|| {
            steps
                .iter()
                .filter(|s| s.t_ns <= e.t_ns)
                .map(|s| s.frame)
                .max()
                .unwrap_or(0)
        })
    };
    let mut open: BTreeMap<String, u64> = BTreeMap::new();
    let mut spans = Vec::new();
    let mut marked = false;
    for e in events {
        match &e.kind {
            EventKind::SegmentStart { name } => {
                marked = true;
                if let Some(start) = open.insert(name.clone(), frame_of(e)) {
                    warnings.push(format!(
                        "segment `{name}` started again at frame {} before it ended; the start at frame {start} is dropped",
                        frame_of(e)
                    ));
                }
            }
            EventKind::SegmentEnd { name } => {
                marked = true;
                match open.remove(name) {
                    Some(start) => spans.push(SegmentSpan {
                        name: name.clone(),
                        start,
                        end: frame_of(e).max(start),
                    }),
                    None => warnings.push(format!(
                        "segment `{name}` ended at frame {} without a start; ignored",
                        frame_of(e)
                    )),
                }
            }
            _ => {}
        }
    }
    for (name, start) in open {
        spans.push(SegmentSpan {
            name,
            start,
            end: journal_end.max(start),
        });
    }
    if !marked {
        spans = manifest
            .config
            .segments
            .iter()
            .map(|s| SegmentSpan {
                name: s.name.clone(),
                start: s.start_frame,
                end: s.end_frame,
            })
            .collect();
    }
    spans.sort_by(|a, b| (a.start, a.end, &a.name).cmp(&(b.start, b.end, &b.name)));
    spans
}

/// `(frame, prev_fully_lit, next_fully_lit, t)` for each frame: the
/// nearest fully-lit frames at or before and at or after it, and the
/// interpolation weight `t = (frame - prev) / (next - prev)` (0 on a
/// fully-lit frame). With a fully-lit frame on one side only, both are
/// that frame and `t` is 0; with none at all, both are -1.
pub fn fully_lit_neighbors(frames: &[u64], fully_lit: &BTreeSet<u64>) -> Vec<(u64, i64, i64, f64)> {
    frames
        .iter()
        .map(|&f| {
            let prev = fully_lit.range(..=f).next_back().copied();
            let next = fully_lit.range(f..).next().copied();
            match (prev, next) {
                (Some(p), Some(n)) if n > p => {
                    (f, p as i64, n as i64, (f - p) as f64 / (n - p) as f64)
                }
                (Some(p), _) | (None, Some(p)) => (f, p as i64, p as i64, 0.0),
                (None, None) => (f, -1, -1, 0.0),
            }
        })
        .collect()
}

/// Goliath's `K`: our K with the principal point moved from the
/// pixel-centre-at-(0.5, 0.5) convention to integer pixel centres, then
/// transposed (its loader reads `np.array(K).T`).
pub fn goliath_k(camera: &Camera) -> [[f64; 3]; 3] {
    let mut k = camera.k;
    k[0][2] -= 0.5;
    k[1][2] -= 0.5;
    std::array::from_fn(|i| std::array::from_fn(|j| k[j][i]))
}

/// Goliath's `T`: world-to-camera in mm, transposed (its loader reads
/// `np.array(T).T[:3, :4]`).
pub fn goliath_t(camera: &Camera) -> [[f64; 4]; 4] {
    let m = camera.camera_from_world;
    std::array::from_fn(|i| std::array::from_fn(|j| m[j][i]))
}

/// The integer duration Goliath reads for a level: `round(level * full)`.
pub fn duration_of(level: f32, full_duration: u32) -> i64 {
    (f64::from(level) * f64::from(full_duration)).round() as i64
}

fn check_table(
    table: &[PatternTableEntry],
    light_index: &BTreeMap<u32, usize>,
) -> Result<(), ExportError> {
    for (position, e) in table.iter().enumerate() {
        if e.index as usize != position {
            return Err(ExportError::PatternOrder {
                position,
                index: e.index,
            });
        }
        if e.lights.len() != e.levels.len() {
            return Err(ExportError::PatternLengths {
                pattern: e.index,
                lights: e.lights.len(),
                levels: e.levels.len(),
            });
        }
        if let Some(&light) = e.lights.iter().find(|l| !light_index.contains_key(l)) {
            return Err(ExportError::UnknownLight {
                pattern: e.index,
                light,
            });
        }
        if let Some(&level) = e.levels.iter().find(|l| !(0.0..=1.0).contains(*l)) {
            return Err(ExportError::Level {
                pattern: e.index,
                level,
            });
        }
    }
    match table.first() {
        Some(e) if e.kind != StepKind::FullyLit => {
            Err(ExportError::FirstNotFullyLit { kind: e.kind })
        }
        _ => Ok(()),
    }
}

fn kind_name(kind: StepKind) -> &'static str {
    match kind {
        StepKind::FullyLit => "fully_lit",
        StepKind::Pattern => "pattern",
    }
}

fn write_json(dest: &dyn ExportDest, rel: &str, value: &Value) -> Result<(), ExportError> {
    let mut text = serde_json::to_string_pretty(value).expect("a JSON value serializes");
    text.push('\n');
    dest.write(rel, text.as_bytes())
}

/// Why an image is absent, from the step record first, then the index.
fn missing_reason(step: &StepRecord, camera: u32, slot: FrameSlot) -> Option<MissingReason> {
    match step.cameras.get(&camera) {
        Some(CameraFrameStatus::Missing) => return Some(MissingReason::Missing),
        Some(CameraFrameStatus::Mismatch) => return Some(MissingReason::Mismatch),
        _ => {}
    }
    match slot {
        FrameSlot::Ok => None,
        FrameSlot::NotWritten => Some(MissingReason::NotWritten),
        FrameSlot::Incomplete => Some(MissingReason::Incomplete),
        FrameSlot::Mismatch => Some(MissingReason::Mismatch),
    }
}

/// One decoded image: 1 or 3 channels of DN above the black level.
struct Decoded {
    channels: usize,
    samples: Vec<f32>,
}

fn decode_raw(camera: &Camera, raw: &[u8], choice: DemosaicChoice) -> Result<Decoded, ExportError> {
    let black = camera.black_level_dn as f32;
    let (w, h) = (camera.width as usize, camera.height as usize);
    let linear: Vec<f32> = raw
        .iter()
        .map(|&v| (f32::from(v) - black).max(0.0))
        .collect();
    let bayer = camera.pixel_format.bayer_cell().is_some();
    let method = match choice {
        DemosaicChoice::Bilinear => Some(Method::Bilinear),
        DemosaicChoice::MalvarHeCutler => Some(Method::MalvarHeCutler),
        DemosaicChoice::None => None,
    };
    Ok(match (camera.pixel_format, bayer, method) {
        (PixelFormat::RGB8, _, _) => Decoded {
            channels: 3,
            samples: linear,
        },
        (_, true, Some(method)) => {
            let rgb = demosaic::demosaic(&linear, w, h, camera.pixel_format, method).map_err(
                |source| ExportError::Demosaic {
                    camera: camera.id,
                    source,
                },
            )?;
            Decoded {
                channels: 3,
                // Malvar-He-Cutler overshoots at edges; light is never negative.
                samples: rgb.into_iter().flatten().map(|v| v.max(0.0)).collect(),
            }
        }
        _ => Decoded {
            channels: 1,
            samples: linear,
        },
    })
}

fn encode_png(
    camera: &Camera,
    frame: u64,
    image: &Decoded,
    sixteen: bool,
) -> Result<Vec<u8>, ExportError> {
    let png_err = |e: png::EncodingError| ExportError::Png {
        camera: camera.id,
        frame,
        message: e.to_string(),
    };
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, camera.width, camera.height);
    // fdeflate: several times faster than the default for a little size.
    enc.set_compression(png::Compression::Fast);
    enc.set_color(if image.channels == 3 {
        png::ColorType::Rgb
    } else {
        png::ColorType::Grayscale
    });
    let data: Vec<u8> = if sixteen {
        enc.set_depth(png::BitDepth::Sixteen);
        image
            .samples
            .iter()
            .flat_map(|v| ((v * 257.0).round().clamp(0.0, 65535.0) as u16).to_be_bytes())
            .collect()
    } else {
        enc.set_depth(png::BitDepth::Eight);
        image
            .samples
            .iter()
            .map(|v| v.round().clamp(0.0, 255.0) as u8)
            .collect()
    };
    let mut writer = enc.write_header().map_err(png_err)?;
    writer.write_image_data(&data).map_err(png_err)?;
    writer.finish().map_err(png_err)?;
    Ok(out)
}

fn encode_exr(camera: &Camera, frame: u64, image: &Decoded) -> Result<Vec<u8>, ExportError> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let scaled = image.samples.iter().map(|v| v / FULL_SCALE_DN);
    let result = if image.channels == 3 {
        let flat: Vec<f32> = scaled.collect();
        // Uncompressed: ZIP saves about a quarter on noisy float samples
        // and costs some 20 s a full frame.
        openexr::encode_rgb_uncompressed(&RgbImage {
            width: w,
            height: h,
            pixels: flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        })
    } else {
        openexr::encode_y_uncompressed(&scaled.collect::<Vec<_>>(), w, h)
    };
    result.map_err(|source| ExportError::Exr {
        camera: camera.id,
        frame,
        source,
    })
}

/// Exports the take in `take_dir` into `out_dir` (absent or empty),
/// reading a multi-part take's parts from local disk only (see
/// [`export_goliath_take`] for parts on nodes).
pub fn export_goliath(
    take_dir: &Path,
    out_dir: &Path,
    options: &ExportOptions,
) -> Result<ExportSummary, ExportError> {
    let take = MultiPartTake::open(take_dir, &PartSources::default())?;
    export_goliath_take(&take, out_dir, options)
}

/// Exports `take` (one directory, or a multi-part take read through its
/// parts) into `out_dir` (absent or empty). A camera of a part whose
/// journal ends early is `missing` in the merged steps, so each of its
/// frames is a row of `missing_frames.csv`. `capture_meta.json` is
/// written last: an export without it is unfinished.
pub fn export_goliath_take(
    take: &MultiPartTake,
    out_dir: &Path,
    options: &ExportOptions,
) -> Result<ExportSummary, ExportError> {
    export_goliath_to(take, &LocalDest::new(out_dir), options)
}

/// [`export_goliath_take`] into any destination, one camera after the
/// other, through the same stages an executor runs as separate tasks
/// ([`prepare_export`], [`PreparedExport::run_camera_task`],
/// [`PreparedExport::finish`]), so the bytes are the same either way.
pub fn export_goliath_to(
    take: &MultiPartTake,
    dest: &dyn ExportDest,
    options: &ExportOptions,
) -> Result<ExportSummary, ExportError> {
    let prepared = prepare_export(take, options)?;
    check_dest_empty(dest)?;
    for &camera in prepared.cameras() {
        prepared.run_camera_task(dest, camera)?;
    }
    prepared
        .finish(dest, &[])?
        .ok_or_else(|| ExportError::AlreadyFinished {
            location: dest.location(CAPTURE_META),
        })
}

/// The file whose presence marks an export finished; written last.
pub const CAPTURE_META: &str = "capture_meta.json";
/// Where the tasks leave their markers (removed by the finish step).
pub const TASKS_DIR: &str = ".tasks/";

/// A camera task's done marker: its archive is complete.
pub fn done_marker(camera: u32) -> String {
    format!("{TASKS_DIR}cam{camera}.json")
}

/// Which of `cameras` have left their done marker, in their order (one
/// listing of [`TASKS_DIR`]).
pub fn cameras_done(dest: &dyn ExportDest, cameras: &[u32]) -> Result<Vec<bool>, ExportError> {
    let listed: BTreeSet<String> = dest.list(TASKS_DIR)?.into_iter().collect();
    Ok(cameras
        .iter()
        .map(|&c| listed.contains(&done_marker(c)))
        .collect())
}

/// A camera task's progress marker, rewritten as it runs.
pub fn progress_marker(camera: u32) -> String {
    format!("{TASKS_DIR}cam{camera}.progress.json")
}

/// What a finished camera task leaves for the finish step.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CameraTaskMarker {
    pub camera: u32,
    /// Images in its `image/cam{ID}.zip`.
    pub images: u64,
    /// `(frame, reason)` of every absent image, in frame order.
    pub missing: Vec<(u64, String)>,
}

/// A running camera task: who runs it and how far it got, for the
/// executor's progress report and for finding a task's process.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TaskProgress {
    pub camera: u32,
    pub pid: u32,
    pub frames_done: u64,
    pub frames: u64,
}

/// The longest a progress marker may be.
const PROGRESS_MARKER_LIMIT_BYTES: u64 = 4096;
/// A progress marker is rewritten at most this often (and after the first frame).
const PROGRESS_EVERY: std::time::Duration = std::time::Duration::from_millis(500);

/// Refuses a destination that holds anything: an export never merges.
pub fn check_dest_empty(dest: &dyn ExportDest) -> Result<(), ExportError> {
    if dest.is_empty()? {
        Ok(())
    } else {
        Err(ExportError::OutNotEmpty {
            location: dest.location(""),
        })
    }
}

/// Reads a task's progress marker, `None` when there is none.
pub fn read_progress(
    dest: &dyn ExportDest,
    camera: u32,
) -> Result<Option<TaskProgress>, ExportError> {
    let rel = progress_marker(camera);
    match dest.read(&rel, PROGRESS_MARKER_LIMIT_BYTES)? {
        None => Ok(None),
        Some(bytes) => serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|e| ExportError::Marker {
                location: dest.location(&rel),
                message: e.to_string(),
            }),
    }
}

/// Everything the camera tasks and the finish step share, computed from
/// the take and the options alone: no output is read or written, so every
/// task of an executor computes the same.
#[derive(Debug)]
pub struct PreparedExport<'a> {
    take: &'a MultiPartTake,
    options: &'a ExportOptions,
    table: Vec<PatternTableEntry>,
    light_index: BTreeMap<u32, usize>,
    cameras: Vec<u32>,
    steps_by_frame: BTreeMap<u64, StepRecord>,
    start: u64,
    end: u64,
    journaled: u64,
    frames: Vec<u64>,
    spans: Vec<SegmentSpan>,
    test_names: BTreeSet<String>,
    warnings: Vec<String>,
}

/// The checks and the shared tables of an export: cameras, frames, steps,
/// segments and the pattern table, each refused with a typed error.
pub fn prepare_export<'a>(
    take: &'a MultiPartTake,
    options: &'a ExportOptions,
) -> Result<PreparedExport<'a>, ExportError> {
    if options.full_duration == 0 || options.full_duration > i32::MAX as u32 {
        return Err(ExportError::FullDuration(options.full_duration));
    }
    let manifest = &take.manifest;
    let dome = &manifest.calibration;
    let table = take.pattern_table()?;
    let light_index: BTreeMap<u32, usize> = dome
        .lights
        .iter()
        .enumerate()
        .map(|(i, l)| (l.id, i))
        .collect();
    check_table(&table, &light_index)?;
    let cameras = export_cameras(manifest, options)?;

    let mut steps_by_frame: BTreeMap<u64, StepRecord> = BTreeMap::new();
    for s in take.steps()? {
        steps_by_frame.insert(s.frame, s);
    }
    // A journal line past the plan would make every frame up to it a
    // missing row: refuse it instead of walking there.
    if let Some(&frame) = steps_by_frame.keys().next_back()
        && frame >= manifest.frames_planned
    {
        return Err(ExportError::JournalFrame {
            frame,
            planned: manifest.frames_planned,
        });
    }
    let journaled = steps_by_frame.keys().next_back().map_or(0, |f| f + 1);
    let start = options.frames.start;
    let end = options.frames.end.unwrap_or(journaled);
    if end > journaled || start >= end {
        return Err(ExportError::FrameRange {
            start,
            end,
            journaled,
        });
    }
    for s in steps_by_frame.range(start..end).map(|(_, s)| s) {
        if s.pattern as usize >= table.len() {
            return Err(ExportError::UnknownPattern {
                frame: s.frame,
                pattern: s.pattern,
                table: table.len(),
            });
        }
    }
    let frames: Vec<u64> = steps_by_frame.range(start..end).map(|(&f, _)| f).collect();

    let mut warnings = Vec::new();
    let steps: Vec<StepRecord> = steps_by_frame.values().cloned().collect();
    let spans = segments(manifest, &steps, &take.events()?, &mut warnings);
    let test_names = test_segment_names(&spans, options)?;
    Ok(PreparedExport {
        take,
        options,
        table,
        light_index,
        cameras,
        steps_by_frame,
        start,
        end,
        journaled,
        frames,
        spans,
        test_names,
        warnings,
    })
}

fn export_cameras(
    manifest: &TakeManifest,
    options: &ExportOptions,
) -> Result<Vec<u32>, ExportError> {
    let cameras: Vec<u32> = match &options.cameras {
        None => manifest.cameras.clone(),
        Some(list) if list.is_empty() => return Err(ExportError::NoCameras),
        Some(list) => {
            if let Some(&camera) = list.iter().find(|c| !manifest.cameras.contains(c)) {
                return Err(ExportError::UnknownCamera {
                    camera,
                    recorded: format!("{:?}", manifest.cameras),
                });
            }
            list.clone()
        }
    };
    if let Some(&camera) = cameras
        .iter()
        .find(|&&c| manifest.calibration.camera(c).is_none())
    {
        return Err(ExportError::UncalibratedCamera { camera });
    }
    Ok(cameras)
}

fn test_segment_names(
    spans: &[SegmentSpan],
    options: &ExportOptions,
) -> Result<BTreeSet<String>, ExportError> {
    Ok(match &options.test_segments {
        Some(names) => {
            for name in names {
                if !spans.iter().any(|s| &s.name == name) {
                    return Err(ExportError::UnknownSegment {
                        name: name.clone(),
                        known: spans
                            .iter()
                            .map(|s| s.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", "),
                    });
                }
            }
            names.iter().cloned().collect()
        }
        None if spans.len() >= 2 => spans.last().map(|s| s.name.clone()).into_iter().collect(),
        None => BTreeSet::new(),
    })
}

/// What a camera task did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraTaskOutcome {
    pub marker: CameraTaskMarker,
    /// The task had run to completion before (its marker was there).
    pub already_done: bool,
}

impl PreparedExport<'_> {
    /// The exported cameras, in task order: task `i` is camera `cameras()[i]`.
    pub fn cameras(&self) -> &[u32] {
        &self.cameras
    }

    /// Frames with a step record that the export covers.
    pub fn frames(&self) -> &[u64] {
        &self.frames
    }

    /// A camera task's marker, `None` while the task has not completed.
    pub fn task_marker(
        &self,
        dest: &dyn ExportDest,
        camera: u32,
    ) -> Result<Option<CameraTaskMarker>, ExportError> {
        let rel = done_marker(camera);
        // A marker holds at most one row per exported frame.
        let limit_bytes = 256 + 64 * self.frames.len() as u64;
        let Some(bytes) = dest.read(&rel, limit_bytes)? else {
            return Ok(None);
        };
        let marker: CameraTaskMarker =
            serde_json::from_slice(&bytes).map_err(|e| ExportError::Marker {
                location: dest.location(&rel),
                message: e.to_string(),
            })?;
        if marker.camera != camera {
            return Err(ExportError::Marker {
                location: dest.location(&rel),
                message: format!("holds camera {}, expected {camera}", marker.camera),
            });
        }
        Ok(Some(marker))
    }

    /// Camera `camera`'s task: writes `image/cam{ID}.zip` (streamed, one
    /// frame in memory), then its done marker. Idempotent: a task whose
    /// marker is there returns it without writing; a task killed before
    /// its marker is run again from the start, its unfinished archive
    /// overwritten.
    pub fn run_camera_task(
        &self,
        dest: &dyn ExportDest,
        camera: u32,
    ) -> Result<CameraTaskOutcome, ExportError> {
        if !self.cameras.contains(&camera) {
            return Err(ExportError::NotExported {
                camera,
                cameras: format!("{:?}", self.cameras),
            });
        }
        if let Some(marker) = self.task_marker(dest, camera)? {
            return Ok(CameraTaskOutcome {
                marker,
                already_done: true,
            });
        }
        let marker = self.write_camera_archive(dest, camera)?;
        let text = serde_json::to_string(&marker).expect("a marker serializes");
        dest.write(&done_marker(camera), text.as_bytes())?;
        dest.remove(&progress_marker(camera))?;
        Ok(CameraTaskOutcome {
            marker,
            already_done: false,
        })
    }

    fn write_progress(
        &self,
        dest: &dyn ExportDest,
        camera: u32,
        frames_done: u64,
    ) -> Result<(), ExportError> {
        let progress = TaskProgress {
            camera,
            pid: std::process::id(),
            frames_done,
            frames: self.frames.len() as u64,
        };
        let text = serde_json::to_string(&progress).expect("progress serializes");
        dest.write(&progress_marker(camera), text.as_bytes())
    }

    fn write_camera_archive(
        &self,
        dest: &dyn ExportDest,
        id: u32,
    ) -> Result<CameraTaskMarker, ExportError> {
        let manifest = &self.take.manifest;
        let Some(camera) = manifest.calibration.camera(id) else {
            return Err(TakeError::UnknownCamera { camera: id }.into());
        };
        let file = self.take.camera(id)?;
        let bytes = usize::try_from(lightstage_take::camera_frame_bytes(manifest, id)?)
            .map_err(|_| TakeError::UnknownCamera { camera: id })?;
        let mut raw = vec![0u8; bytes];
        let rel = format!("image/cam{id}.zip");
        let zip_err = |source| ExportError::Zip {
            location: dest.location(&rel),
            source,
        };
        self.write_progress(dest, id, 0)?;
        let mut last_progress = std::time::Instant::now();
        let mut zip = ZipWriter::streamed(dest.create(&rel)?);
        let ext = self.options.image.extension();
        let mut marker = CameraTaskMarker {
            camera: id,
            images: 0,
            missing: Vec::new(),
        };
        for (done, &f) in self.frames.iter().enumerate() {
            if done == 1 || last_progress.elapsed() >= PROGRESS_EVERY {
                self.write_progress(dest, id, done as u64)?;
                last_progress = std::time::Instant::now();
            }
            let slot = file.index(f)?.slot;
            if let Some(reason) = missing_reason(&self.steps_by_frame[&f], id, slot) {
                marker.missing.push((f, reason.as_str().to_owned()));
                continue;
            }
            file.read_frame(f, &mut raw)?;
            let decoded = decode_raw(camera, &raw, self.options.demosaic)?;
            let encoded = match self.options.image {
                ImageFormat::Png8 => encode_png(camera, f, &decoded, false)?,
                ImageFormat::Png16 => encode_png(camera, f, &decoded, true)?,
                ImageFormat::Exr => encode_exr(camera, f, &decoded)?,
            };
            zip.add(&format!("cam{id}/{f:06}.{ext}"), &encoded)
                .map_err(zip_err)?;
            marker.images += 1;
        }
        zip.finish().map_err(zip_err)?.finish()?;
        Ok(marker)
    }

    /// The finish step: once every camera task is done (or, for the
    /// cameras in `failed`, given up on), writes the shared files,
    /// `missing_frames.csv` and `capture_meta.json` last, then removes the
    /// task markers. A failed camera has no archive and a `task_failed`
    /// row for each exported frame, and `capture_meta.json` lists it in
    /// `failed_cameras`; a camera in `failed` whose task did finish is
    /// exported as usual. `None`: the export was finished already (only
    /// leftover markers are removed).
    pub fn finish(
        &self,
        dest: &dyn ExportDest,
        failed: &[u32],
    ) -> Result<Option<ExportSummary>, ExportError> {
        if let Some(&camera) = failed.iter().find(|c| !self.cameras.contains(c)) {
            return Err(ExportError::NotExported {
                camera,
                cameras: format!("{:?}", self.cameras),
            });
        }
        if dest.read(CAPTURE_META, META_LIMIT_BYTES)?.is_some() {
            self.remove_markers(dest)?;
            return Ok(None);
        }
        let mut missing = Vec::new();
        for f in (self.start..self.end).filter(|f| !self.steps_by_frame.contains_key(f)) {
            missing.extend(self.cameras.iter().map(|&camera| MissingImage {
                frame: f,
                camera,
                reason: MissingReason::NotJournaled,
            }));
        }
        let mut images = 0u64;
        let mut unfinished = Vec::new();
        let mut failed_cameras = Vec::new();
        for &camera in &self.cameras {
            match self.task_marker(dest, camera)? {
                Some(marker) => {
                    images += marker.images;
                    for (frame, reason) in &marker.missing {
                        missing.push(MissingImage {
                            frame: *frame,
                            camera,
                            reason: MissingReason::parse(reason).ok_or_else(|| {
                                ExportError::Marker {
                                    location: dest.location(&done_marker(camera)),
                                    message: format!("unknown reason `{reason}`"),
                                }
                            })?,
                        });
                    }
                }
                None if failed.contains(&camera) => {
                    // Whatever a dead attempt left of its archive goes.
                    dest.remove(&format!("image/cam{camera}.zip"))?;
                    failed_cameras.push(camera);
                    missing.extend(self.frames.iter().map(|&frame| MissingImage {
                        frame,
                        camera,
                        reason: MissingReason::TaskFailed,
                    }));
                }
                None => unfinished.push(camera),
            }
        }
        if !unfinished.is_empty() {
            return Err(ExportError::Unfinished {
                cameras: format!("{unfinished:?}"),
            });
        }
        missing.sort_by_key(|m| (m.frame, m.camera));
        self.write_shared_files(dest)?;
        let mut miss_csv = String::from("frame,camera,reason\n");
        for m in &missing {
            let _ = writeln!(miss_csv, "{},{},{}", m.frame, m.camera, m.reason.as_str());
        }
        dest.write("missing_frames.csv", miss_csv.as_bytes())?;
        let test_frames = self.frames.iter().filter(|&&f| self.in_test(f)).count() as u64;
        self.write_capture_meta(dest, &missing, test_frames, &failed_cameras)?;
        self.remove_markers(dest)?;
        Ok(Some(ExportSummary {
            frames: self.frames.len() as u64,
            first_frame: self.frames.first().copied(),
            last_frame: self.frames.last().copied(),
            cameras: self.cameras.clone(),
            images,
            missing,
            test_frames,
            warnings: self.warnings.clone(),
        }))
    }

    fn remove_markers(&self, dest: &dyn ExportDest) -> Result<(), ExportError> {
        for rel in dest.list(TASKS_DIR)? {
            dest.remove(&rel)?;
        }
        Ok(())
    }

    fn in_test(&self, f: u64) -> bool {
        self.spans
            .iter()
            .any(|s| self.test_names.contains(&s.name) && (s.start..s.end).contains(&f))
    }

    /// `camera_calibration.json`, `lights/*` and the two frame lists.
    fn write_shared_files(&self, dest: &dyn ExportDest) -> Result<(), ExportError> {
        let manifest = &self.take.manifest;
        let dome = &manifest.calibration;
        let (table, light_index) = (&self.table, &self.light_index);
        let (frames, steps_by_frame, spans) = (&self.frames, &self.steps_by_frame, &self.spans);
        // camera_calibration.json
        let krt: Vec<Value> = self
            .cameras
            .iter()
            .filter_map(|&id| dome.camera(id))
            .map(|c| {
                let distortion = match c.distortion_model {
                    DistortionModel::None => vec![0.0; 5],
                    DistortionModel::RadialTangential => c.distortion.clone(),
                };
                json!({
                    "cameraId": c.id.to_string(),
                    "serial": c.serial,
                    "projectionModel": "Pinhole",
                    "distortionModel": "RadialAndTangential",
                    "K": goliath_k(c),
                    "distortion": distortion,
                    "T": goliath_t(c),
                    "width": c.width,
                    "height": c.height,
                })
            })
            .collect();
        write_json(dest, "camera_calibration.json", &json!({ "KRT": krt }))?;

        // lights/light_pattern_metadata.json
        let full = self.options.full_duration;
        let patterns: Vec<Value> = table
            .iter()
            .map(|e| {
                let durations: Vec<[i64; 2]> = e
                    .lights
                    .iter()
                    .zip(&e.levels)
                    .map(|(l, &level)| [light_index[l] as i64, duration_of(level, full)])
                    .collect();
                json!({
                    "index": e.index,
                    "kind": kind_name(e.kind),
                    "stratum": e.stratum,
                    "light_index_durations": durations,
                    "light_ids": e.lights,
                    "levels": e.levels,
                })
            })
            .collect();
        write_json(
            dest,
            "lights/light_pattern_metadata.json",
            &json!({
                "light_positions": dome.lights.iter().map(|l| l.position_mm).collect::<Vec<_>>(),
                "light_ids": dome.lights.iter().map(|l| l.id).collect::<Vec<_>>(),
                "light_positions_unit": "mm",
                "full_duration": full,
                "intensity": "duration / full_duration",
                "light_patterns": patterns,
            }),
        )?;

        // lights/light_pattern_per_frame.json and fully_lit_neighbors.csv
        let per_frame: Vec<[u64; 2]> = frames
            .iter()
            .map(|f| [*f, u64::from(steps_by_frame[f].pattern)])
            .collect();
        write_json(
            dest,
            "lights/light_pattern_per_frame.json",
            &json!(per_frame),
        )?;
        let fully_lit: BTreeSet<u64> = frames
            .iter()
            .copied()
            .filter(|f| table[steps_by_frame[f].pattern as usize].kind == StepKind::FullyLit)
            .collect();
        let mut csv = String::from("frame,prev_fully_lit,next_fully_lit,t\n");
        for (f, p, n, t) in fully_lit_neighbors(frames, &fully_lit) {
            let _ = writeln!(csv, "{f},{p},{n},{t}");
        }
        dest.write("lights/fully_lit_neighbors.csv", csv.as_bytes())?;

        // frame_splits_list.csv and frame_segments_list.csv
        let mut splits = String::from("frame,split\n");
        for &f in frames {
            let split = if self.in_test(f) { "test" } else { "train" };
            let _ = writeln!(splits, "{f},{split}");
        }
        dest.write("frame_splits_list.csv", splits.as_bytes())?;
        let mut seg_csv = String::from("frame,segment_name\n");
        for &f in frames {
            for s in spans.iter().filter(|s| (s.start..s.end).contains(&f)) {
                let _ = writeln!(seg_csv, "{f},{}", s.name);
            }
        }
        dest.write("frame_segments_list.csv", seg_csv.as_bytes())?;
        Ok(())
    }

    /// `capture_meta.json`, the last file of an export.
    fn write_capture_meta(
        &self,
        dest: &dyn ExportDest,
        missing: &[MissingImage],
        test_frames: u64,
        failed_cameras: &[u32],
    ) -> Result<(), ExportError> {
        let manifest = &self.take.manifest;
        let dome = &manifest.calibration;
        let (frames, spans, test_names) = (&self.frames, &self.spans, &self.test_names);
        let (journaled, warnings) = (self.journaled, &self.warnings);
        let full = self.options.full_duration;
        let ext = self.options.image.extension();
        let per_camera: BTreeMap<String, Value> = self
            .cameras
            .iter()
            .filter_map(|&id| dome.camera(id))
            .map(|c| {
                (
                    c.id.to_string(),
                    json!({
                        "pixel_format": c.pixel_format,
                        "black_level_dn": c.black_level_dn,
                        "white_balance": c.white_balance,
                    }),
                )
            })
            .collect();
        let (channels, demosaic_name) = match self.options.demosaic {
            DemosaicChoice::Bilinear => ("RGB", "bilinear"),
            DemosaicChoice::MalvarHeCutler => ("RGB", "malvar_he_cutler"),
            DemosaicChoice::None => ("Y: the raw mosaic for Bayer formats, RGB for RGB8", "none"),
        };
        let (bit_depth, value) = match self.options.image {
            ImageFormat::Png8 => (json!(8), "DN above the black level"),
            ImageFormat::Png16 => (json!(16), "(DN above the black level) x 257"),
            ImageFormat::Exr => (
                json!("float32, uncompressed"),
                "(DN above the black level) / 255",
            ),
        };
        let frames_with_missing: BTreeSet<u64> = missing.iter().map(|m| m.frame).collect();
        let mut meta = json!({
                "format": "goliath",
                "format_version": EXPORT_FORMAT_VERSION,
                "software_version": self.options.software_version,
                "take": {
                    "take_id": manifest.take_id,
                    "state": manifest.state,
                    "software_version": manifest.software_version,
                    "pattern": manifest.plan.pattern,
                    "seed": manifest.plan.seed,
                    "frames_planned": manifest.frames_planned,
                    "frames_journaled": journaled,
                },
                "fps": manifest.plan.fps,
                "frames": {
                    "first": frames.first(),
                    "last": frames.last(),
                    "count": frames.len(),
                    "test": test_frames,
                },
                "cameras": self.cameras.iter().map(u32::to_string).collect::<Vec<_>>(),
                "conventions": {
                    "axes": "right-handed; origin at the dome centre; +y up, +z out of the subject's face, +x the subject's left",
                    "units": "mm",
                    "extrinsics": "T is world-to-camera (x_cam = R x_world + t, mm); camera axes are OpenCV's: +x right, +y down, +z forward; stored transposed: np.array(T).T[:3, :4] is [R | t]",
                    "intrinsics": "K is stored transposed: np.array(K).T is [[fx, s, cx], [0, fy, cy], [0, 0, 1]]",
                    "pixel_centre": "integer: pixel (i, j) is centred at (i, j); the calibration's principal point (pixel (0, 0) centred at (0.5, 0.5)) is moved by -0.5",
                    "distortion": "OpenCV [k1, k2, p1, p2, k3]",
                    "latlong": "row 0 is +y; the centre column looks at +z; u = 0.75 is +x (docs/export.md)",
                },
                "image": {
                    "format": ext,
                    "bit_depth": bit_depth,
                    "channels": channels,
                    "demosaic": demosaic_name,
                    "value": value,
                    "transfer": "linear",
                    "black_level_subtracted": true,
                    "white_balance_applied": false,
                    "entry": format!("cam{{ID}}/{{frame:06d}}.{ext}"),
                },
                "camera_sensors": per_camera,
                "full_duration": full,
                "missing_frames": missing.len(),
                "frames_with_missing_images": frames_with_missing.len(),
                "missing_frames_file": "missing_frames.csv",
                "segments": spans.iter().map(|s| json!({"name": s.name, "start": s.start, "end": s.end})).collect::<Vec<_>>(),
                "test_segments": test_names,
                "warnings": warnings,
        });
        // Only when some task failed: a complete export's bytes stay as before.
        if !failed_cameras.is_empty() {
            meta["failed_cameras"] = json!(
                failed_cameras
                    .iter()
                    .map(u32::to_string)
                    .collect::<Vec<_>>()
            );
        }
        write_json(dest, CAPTURE_META, &meta)
    }
}

/// The most `capture_meta.json` may be when it is checked for.
const META_LIMIT_BYTES: u64 = 64 << 20;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges_parse_and_bad_ones_are_refused() {
        let r = |s: &str| s.parse::<FrameRange>();
        assert_eq!(
            r("5").unwrap(),
            FrameRange {
                start: 5,
                end: Some(6)
            }
        );
        assert_eq!(
            r("2..9").unwrap(),
            FrameRange {
                start: 2,
                end: Some(9)
            }
        );
        assert_eq!(
            r("2..=9").unwrap(),
            FrameRange {
                start: 2,
                end: Some(10)
            }
        );
        assert_eq!(
            r("3..").unwrap(),
            FrameRange {
                start: 3,
                end: None
            }
        );
        assert_eq!(
            r("..4").unwrap(),
            FrameRange {
                start: 0,
                end: Some(4)
            }
        );
        for bad in ["", "a", "5..5", "9..2", "-1..3", "1..x"] {
            assert!(r(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn neighbours_interpolate_between_fully_lit_frames() {
        let fl: BTreeSet<u64> = [0, 3, 6].into();
        let rows = fully_lit_neighbors(&[0, 1, 2, 3, 7], &fl);
        assert_eq!(rows[0], (0, 0, 0, 0.0));
        assert_eq!(rows[1], (1, 0, 3, 1.0 / 3.0));
        assert_eq!(rows[2], (2, 0, 3, 2.0 / 3.0));
        assert_eq!(rows[3], (3, 3, 3, 0.0));
        // Past the last fully-lit frame: only one side.
        assert_eq!(rows[4], (7, 6, 6, 0.0));
        assert_eq!(
            fully_lit_neighbors(&[4], &BTreeSet::new()),
            vec![(4, -1, -1, 0.0)]
        );
    }

    #[test]
    fn durations_round_to_the_nearest_integer() {
        assert_eq!(duration_of(1.0, 5555), 5555);
        assert_eq!(duration_of(0.25, 5555), 1389); // 1388.75
        assert_eq!(duration_of(0.0, 5555), 0);
    }
}
