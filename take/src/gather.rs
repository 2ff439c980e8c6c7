//! `lightstage take gather`: a multi-part take copied into one ordinary
//! local take (`docs/take-format.md`, "Gathering a take").

use std::fs::File;
use std::io::Write;
use std::path::Path;

use lightstage_schemas::{
    CameraFrameStatus, EventRecord, FpsSource, PartState, TakeOutcome, TakeState,
};
use serde::Serialize;

use crate::parts::{MultiPartTake, Part, StoredCamera};
use crate::store::{TakeStore, for_each_journal_record};
use crate::{
    CameraFile, FrameSlot, PATTERN_TABLE_FILE, TakeError, TakeWriter, io_at, write_atomic,
};

/// The gather's summary, beside the gathered take's `take.json`.
pub const GATHERED_FILE: &str = "gathered.json";
/// Where a node part's own `take.json` and `events.jsonl` are kept.
pub const PARTS_DIR: &str = "parts";
/// Bytes copied at a time when a file is copied whole.
const COPY_CHUNK_BYTES: usize = 4 << 20;
/// Index records read at a time (128 KiB).
const INDEX_BATCH_RECORDS: usize = 4096;

/// What `gather` did, per part and in total (printed as JSON).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GatherSummary {
    /// The gathered take's directory.
    pub take: String,
    pub take_id: String,
    /// The controller's final state, which the gathered take keeps.
    pub state: TakeState,
    pub reason: Option<String>,
    pub cameras: usize,
    pub frames_journaled: u64,
    /// Camera-frames of the merged journal.
    pub frames_captured: u64,
    pub frames_missing: u64,
    pub frames_mismatched: u64,
    /// Frames copied (every frame a part's index holds, spoiled ones too)
    /// and their pixel bytes.
    pub frames_copied: u64,
    pub bytes_copied: u64,
    pub parts: Vec<GatheredPart>,
}

/// One part in the summary: what the controller's `parts.json` says and
/// what the part's own `take.json` says, which differ for a node that was
/// lost and restarted (`lost` against `interrupted`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GatheredPart {
    pub name: String,
    /// Where it was read from: a directory or the node's URL.
    pub source: String,
    pub cameras: Vec<u32>,
    /// From `parts.json`.
    pub state: PartState,
    pub reason: Option<String>,
    pub lost_at_frame: Option<u64>,
    pub lost_at_ns: Option<u64>,
    /// From the part's own `take.json`.
    pub part_state: TakeState,
    pub part_reason: Option<String>,
    /// One past the last frame the part's journal holds.
    pub frames_journaled: u64,
    /// The part's cameras' camera-frames in the merged journal.
    pub frames_captured: u64,
    pub frames_missing: u64,
    pub frames_mismatched: u64,
    pub frames_copied: u64,
}

/// Copies every part of `take` into `out` (absent or empty) as one
/// ordinary take: `take.json` (the controller's, every camera, its final
/// state, the counts of the merged journal), the merged `steps.jsonl`,
/// the controller's `events.jsonl`, `patterns.json`, every camera's frame
/// file and index, each node part's own `take.json` and `events.jsonl`
/// under `parts/<name>/`, and `gathered.json`. Memory is one frame and one
/// copy chunk at a time. Until it finishes the gathered take says
/// `interrupted`.
pub fn gather(take: &MultiPartTake, out: &Path) -> Result<GatherSummary, TakeError> {
    if !take.manifest.state.is_final() {
        return Err(TakeError::NotFinished {
            state: take.manifest.state,
        });
    }
    if out.exists() {
        let mut entries = std::fs::read_dir(out).map_err(io_at(out))?;
        if entries.next().is_some() {
            return Err(TakeError::OutNotEmpty {
                path: out.to_owned(),
            });
        }
    }
    let merged = take.merge_steps()?;
    let mut manifest = take.manifest.clone();
    manifest.state = TakeState::Interrupted;
    manifest.reason = Some("take gather did not finish".into());
    manifest.frames_journaled = 0;
    let mut writer = TakeWriter::create_in(out, manifest)?;
    let controller = take.controller().as_ref();

    if controller.file_len(PATTERN_TABLE_FILE)?.is_some() {
        copy_file(
            controller,
            PATTERN_TABLE_FILE,
            &out.join(PATTERN_TABLE_FILE),
        )?;
    }
    for_each_journal_record(controller, "events.jsonl", |e: EventRecord| {
        writer.append_event(&e)
    })?;
    for step in &merged.steps {
        writer.append_step(step)?;
    }

    let mut parts = Vec::new();
    let mut frame = Vec::new();
    let (mut frames_copied, mut bytes_copied) = (0u64, 0u64);
    for (part, journal) in take.parts().iter().zip(&merged.parts) {
        if part.info.name != lightstage_schemas::nodes::CONTROLLER_PART {
            keep_part_files(part, out)?;
        }
        let mut part_frames = 0;
        for &camera in &part.info.cameras {
            let src = take.camera(camera)?;
            let (n, bytes) = copy_camera(
                &src,
                writer.camera(camera)?,
                take.manifest.frames_planned,
                &mut frame,
            )?;
            part_frames += n;
            bytes_copied += bytes;
        }
        frames_copied += part_frames;
        parts.push(GatheredPart {
            name: part.info.name.clone(),
            source: part.source.clone(),
            cameras: part.info.cameras.clone(),
            state: part.info.state,
            reason: part.info.reason.clone(),
            lost_at_frame: part.info.lost_at_frame,
            lost_at_ns: part.info.lost_at_ns,
            part_state: part.manifest.state,
            part_reason: part.manifest.reason.clone(),
            frames_journaled: journal.frames_journaled,
            frames_captured: journal.frames_ok,
            frames_missing: journal.frames_missing,
            frames_mismatched: journal.frames_mismatched,
            frames_copied: part_frames,
        });
    }

    let count = |want: CameraFrameStatus| {
        merged
            .steps
            .iter()
            .flat_map(|s| s.cameras.values())
            .filter(|s| **s == want)
            .count() as u64
    };
    let base = take.manifest.outcome.clone();
    let outcome = TakeOutcome {
        frames_triggered: base
            .as_ref()
            .map_or(merged.steps.len() as u64, |o| o.frames_triggered),
        frames_captured: count(CameraFrameStatus::Ok),
        frames_missing: count(CameraFrameStatus::Missing),
        frames_mismatched: count(CameraFrameStatus::Mismatch),
        late_frames: base.as_ref().map_or(0, |o| o.late_frames),
        bytes_written: bytes_copied,
        fps_achieved: base.as_ref().map_or(0.0, |o| o.fps_achieved),
        fps_source: base.as_ref().map_or(FpsSource::None, |o| o.fps_source),
        ingest_cpu_ns: base.as_ref().and_then(|o| o.ingest_cpu_ns),
        fps_reason: base.as_ref().and_then(|o| o.fps_reason.clone()),
        clock_sample_errors: base.as_ref().map_or(0, |o| o.clock_sample_errors),
        bus_bytes_per_step: base.as_ref().map_or(0.0, |o| o.bus_bytes_per_step),
    };
    let summary = GatherSummary {
        take: out.display().to_string(),
        take_id: take.manifest.take_id.clone(),
        state: take.manifest.state,
        reason: take.manifest.reason.clone(),
        cameras: take.manifest.cameras.len(),
        frames_journaled: writer.manifest().frames_journaled,
        frames_captured: outcome.frames_captured,
        frames_missing: outcome.frames_missing,
        frames_mismatched: outcome.frames_mismatched,
        frames_copied,
        bytes_copied,
        parts,
    };
    let text = serde_json::to_vec_pretty(&summary).map_err(|e| TakeError::Corrupt {
        path: out.join(GATHERED_FILE),
        message: e.to_string(),
    })?;
    write_atomic(&out.join(GATHERED_FILE), &text)?;
    writer.set_outcome(outcome);
    writer.set_state(take.manifest.state, take.manifest.reason.clone())?;
    Ok(summary)
}

/// A node part's own `take.json` and `events.jsonl`, kept under
/// `parts/<name>/` (their times are on the node's clock).
fn keep_part_files(part: &Part, out: &Path) -> Result<(), TakeError> {
    let dir = out.join(PARTS_DIR).join(&part.info.name);
    std::fs::create_dir_all(&dir).map_err(io_at(&dir))?;
    let store = part.store().as_ref();
    for rel in ["take.json", "events.jsonl"] {
        if store.file_len(rel)?.is_some() {
            copy_file(store, rel, &dir.join(rel))?;
        }
    }
    Ok(())
}

/// Copies `rel` from `store` to `to`, a chunk at a time.
fn copy_file(store: &dyn TakeStore, rel: &str, to: &Path) -> Result<(), TakeError> {
    let mut file = File::create(to).map_err(io_at(to))?;
    let mut chunk = vec![0u8; COPY_CHUNK_BYTES];
    let mut offset = 0u64;
    loop {
        let n = store.read_at(rel, offset, &mut chunk)?;
        if n == 0 {
            break;
        }
        file.write_all(&chunk[..n]).map_err(io_at(to))?;
        offset += n as u64;
    }
    file.sync_all().map_err(io_at(to))
}

/// Copies every frame `src`'s index holds (ok, incomplete or mismatch)
/// with its index record; holes stay holes. Returns frames and bytes.
fn copy_camera(
    src: &StoredCamera,
    dst: &CameraFile,
    frames_planned: u64,
    frame: &mut Vec<u8>,
) -> Result<(u64, u64), TakeError> {
    let records = src.index_len()?;
    if records > frames_planned {
        return Err(TakeError::OutOfRange {
            what: format!("camera {} index records", src.camera()),
            found: records.to_string(),
            limit: format!("{frames_planned} (the take's planned frames)"),
        });
    }
    let bytes = usize::try_from(src.frame_bytes()).map_err(|_| TakeError::OutOfRange {
        what: format!("camera {} frame bytes", src.camera()),
        found: src.frame_bytes().to_string(),
        limit: usize::MAX.to_string(),
    })?;
    frame.resize(bytes, 0);
    let mut idx_buf = vec![0u8; INDEX_BATCH_RECORDS * crate::INDEX_RECORD_BYTES as usize];
    let mut entries = Vec::with_capacity(INDEX_BATCH_RECORDS);
    let (mut copied, mut first) = (0u64, 0u64);
    while first < records {
        let n = src.index_records(first, &mut idx_buf, &mut entries)?;
        if n == 0 {
            break;
        }
        for (k, entry) in entries.iter().enumerate() {
            let at = first + k as u64;
            if entry.slot == FrameSlot::NotWritten {
                continue;
            }
            if entry.frame != at {
                return Err(TakeError::Corrupt {
                    path: format!("camera {} index", src.camera()).into(),
                    message: format!("the record at frame {at} says frame {}", entry.frame),
                });
            }
            src.read_frame(at, frame)?;
            dst.write_frame(entry, frame)?;
            copied += 1;
        }
        first += n as u64;
    }
    Ok((copied, copied * src.frame_bytes()))
}
