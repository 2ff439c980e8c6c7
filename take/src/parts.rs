//! A take whose camera files are spread over parts (`docs/take-format.md`).
//!
//! The controller's take directory holds `take.json` (every camera of the
//! take), `steps.jsonl` (one record per triggered step, statuses of the
//! controller's own cameras), `events.jsonl`, `patterns.json` and
//! `parts.json` ([`TakeParts`]). Each capture node's part is an ordinary
//! take directory on the node with the same take id and its own cameras.
//! [`MultiPartTake`] reads all of them through [`TakeStore`]s as one take;
//! without `parts.json` it reads the directory as the one part it is.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use lightstage_schemas::{
    CameraFrameStatus, EventRecord, PartState, PatternTableEntry, StepRecord, TakeManifest,
    TakePart, TakeParts,
};

use lightstage_schemas::nodes::CONTROLLER_PART;

use crate::store::{
    LocalStore, TakeStore, for_each_journal_record, is_plain_name, read_exact_at, read_journal,
};
use crate::{
    FrameIndex, INDEX_RECORD_BYTES, PATTERN_TABLE_FILE, TakeError, camera_frame_bytes,
    parse_index_record, record_offset,
};

/// `parts.json`, beside the controller's `take.json`.
pub const PARTS_FILE: &str = "parts.json";
/// Largest `take.json` or `parts.json` a reader takes (a manifest with a
/// 140-camera, 460-light calibration is about 300 KB).
pub const MAX_DOCUMENT_BYTES: u64 = 16 << 20;
/// Largest `patterns.json` a reader takes: Random's table has an entry per
/// pattern frame, about 100 bytes each for 5 lights.
pub const MAX_PATTERN_TABLE_BYTES: u64 = 1 << 30;

/// Opens a node's part from its `url` in `parts.json` (the `remote`
/// feature's `HttpParts` does it over the node's API).
pub trait PartConnector: Send + Sync + fmt::Debug {
    fn connect(&self, take_id: &str, part: &TakePart) -> Result<Arc<dyn TakeStore>, TakeError>;
}

/// Where a multi-part take's node parts are read from.
#[derive(Debug, Clone, Default)]
pub struct PartSources {
    /// Parts on local disk, by part name: each the part's take directory
    /// (`--part NAME=DIR`, for a node's disk mounted or copied here). Wins
    /// over the part's `url`.
    pub local: BTreeMap<String, PathBuf>,
    /// Reaches the parts that have only a `url`; `None` reads local parts only.
    pub remote: Option<Arc<dyn PartConnector>>,
}

/// One part as the reader found it.
#[derive(Debug)]
pub struct Part {
    /// Its entry in `parts.json` (for a take without one, the controller's
    /// part holding every camera, `complete`).
    pub info: TakePart,
    /// The part's own `take.json`: its state says how the node left it
    /// (e.g. `interrupted` after a restart).
    pub manifest: TakeManifest,
    /// Where it was read from: a directory or the node's URL.
    pub source: String,
    store: Arc<dyn TakeStore>,
}

impl Part {
    pub fn store(&self) -> &Arc<dyn TakeStore> {
        &self.store
    }

    fn is_controller(&self) -> bool {
        self.info.name == CONTROLLER_PART
    }

    /// The part's own `events.jsonl` (on the node's clock).
    pub fn events(&self) -> Result<Vec<EventRecord>, TakeError> {
        read_journal(self.store.as_ref(), "events.jsonl")
    }
}

/// What one part's journal holds for its cameras.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PartJournal {
    /// One past the last frame the part journaled.
    pub frames_journaled: u64,
    /// Camera-frames its journal has `ok`, `missing` and `mismatch`.
    pub frames_ok: u64,
    pub frames_missing: u64,
    pub frames_mismatched: u64,
    /// Records for frames the controller's journal does not have (left out).
    pub records_ignored: u64,
}

/// The merged journal: each step with every camera of the take.
#[derive(Debug, Clone)]
pub struct MergedSteps {
    pub steps: Vec<StepRecord>,
    /// Per part, in the order of [`MultiPartTake::parts`].
    pub parts: Vec<PartJournal>,
}

/// A take read through its parts.
#[derive(Debug)]
pub struct MultiPartTake {
    /// The controller's manifest: `cameras` lists every camera of the take.
    pub manifest: TakeManifest,
    /// `parts.json` as written, when the take has one.
    pub parts_file: Option<TakeParts>,
    parts: Vec<Part>,
    controller: Arc<dyn TakeStore>,
    /// Camera id to its part's position in `parts`.
    camera_part: BTreeMap<u32, usize>,
}

fn read_doc<T: serde::de::DeserializeOwned>(
    store: &dyn TakeStore,
    rel: &str,
) -> Result<T, TakeError> {
    let bytes = store.read_all(rel, MAX_DOCUMENT_BYTES)?;
    let location = store.location(rel);
    let corrupt = |message: String| TakeError::Corrupt {
        path: location.clone().into(),
        message,
    };
    let text = std::str::from_utf8(&bytes).map_err(|e| corrupt(e.to_string()))?;
    lightstage_schemas::from_json_str(&location, text).map_err(|e| corrupt(e.to_string()))
}

/// Reads and checks a `take.json` (its calibration sizes every buffer);
/// a tombstone, whose files are gone, is `Offloaded`.
fn read_manifest(store: &dyn TakeStore) -> Result<TakeManifest, TakeError> {
    let manifest: TakeManifest = read_doc(store, "take.json")?;
    crate::check_manifest(&manifest, &store.location("take.json"))?;
    crate::refuse_tombstone(&manifest)?;
    Ok(manifest)
}

impl MultiPartTake {
    /// Opens the controller's take directory `dir`.
    pub fn open(dir: &Path, sources: &PartSources) -> Result<Self, TakeError> {
        Self::open_store(Arc::new(LocalStore::new(dir)), sources)
    }

    /// Opens a take whose controller directory is `controller`.
    pub fn open_store(
        controller: Arc<dyn TakeStore>,
        sources: &PartSources,
    ) -> Result<Self, TakeError> {
        let manifest = read_manifest(controller.as_ref())?;
        let parts_file: Option<TakeParts> = match controller.file_len(PARTS_FILE)? {
            Some(_) => Some(read_doc(controller.as_ref(), PARTS_FILE)?),
            None => None,
        };
        if let Some(name) = sources.local.keys().find(|name| {
            !parts_file
                .as_ref()
                .is_some_and(|p| p.parts.iter().any(|part| &part.name == *name))
        }) {
            return Err(TakeError::Part {
                part: name.clone(),
                message: "given with --part, but parts.json lists no such part".into(),
            });
        }
        let infos = match &parts_file {
            Some(file) => {
                check_parts(&manifest, file, &controller.location(PARTS_FILE))?;
                file.parts.clone()
            }
            None => vec![TakePart {
                name: CONTROLLER_PART.into(),
                url: None,
                dir: controller.location(""),
                cameras: manifest.cameras.clone(),
                state: PartState::Complete,
                reason: None,
                frames_captured: 0,
                frames_missing: 0,
                frames_mismatched: 0,
                lost_at_frame: None,
                lost_at_ns: None,
                clock_offset_ns: None,
                clock_rtt_ns: None,
            }],
        };
        let mut parts = Vec::with_capacity(infos.len());
        let mut camera_part = BTreeMap::new();
        for info in infos {
            let part = open_part(&controller, &manifest, info, sources)?;
            for &camera in &part.info.cameras {
                camera_part.insert(camera, parts.len());
            }
            parts.push(part);
        }
        Ok(Self {
            manifest,
            parts_file,
            parts,
            controller,
            camera_part,
        })
    }

    /// The parts, in `parts.json` order.
    pub fn parts(&self) -> &[Part] {
        &self.parts
    }

    /// The controller's directory.
    pub fn controller(&self) -> &Arc<dyn TakeStore> {
        &self.controller
    }

    /// The part holding `camera`.
    pub fn part_of(&self, camera: u32) -> Result<&Part, TakeError> {
        self.camera_part
            .get(&camera)
            .map(|&i| &self.parts[i])
            .ok_or(TakeError::UnknownCamera { camera })
    }

    /// A camera's frames and index, read from its part.
    pub fn camera(&self, camera: u32) -> Result<StoredCamera, TakeError> {
        let part = self.part_of(camera)?;
        Ok(StoredCamera {
            camera,
            frame_bytes: camera_frame_bytes(&self.manifest, camera)?,
            store: part.store.clone(),
            raw: format!("cameras/{camera}.raw"),
            idx: format!("cameras/{camera}.idx"),
        })
    }

    /// The merged journal (see [`MultiPartTake::merge_steps`]).
    pub fn steps(&self) -> Result<Vec<StepRecord>, TakeError> {
        Ok(self.merge_steps()?.steps)
    }

    /// One record per step of the controller's journal, in frame order,
    /// whose `cameras` has every camera of the take: the controller's own
    /// from its record, each node's from that node's record of the same
    /// frame, and `missing` for every camera of a part whose journal has no
    /// record of that frame (it was lost, or stopped early). A part's
    /// record of a frame the controller did not journal is left out
    /// (counted in `records_ignored`): the controller says what fired.
    pub fn merge_steps(&self) -> Result<MergedSteps, TakeError> {
        let mut steps: BTreeMap<u64, StepRecord> = BTreeMap::new();
        let own: Vec<u32> = self
            .parts
            .iter()
            .find(|p| p.is_controller())
            .map(|p| p.info.cameras.clone())
            .unwrap_or_default();
        for_each_journal_record(
            self.controller.as_ref(),
            "steps.jsonl",
            |mut s: StepRecord| {
                s.expand(&own)
                    .map_err(|m| corrupt_steps(self.controller.as_ref(), m))?;
                steps.insert(s.frame, s);
                Ok(())
            },
        )?;
        let mut journals = vec![PartJournal::default(); self.parts.len()];
        for (part, journal) in self.parts.iter().zip(&mut journals) {
            let cameras = &part.info.cameras;
            if part.is_controller() {
                journal.frames_journaled =
                    steps.keys().next_back().map_or(0, |f| f.saturating_add(1));
            } else {
                for step in steps.values_mut() {
                    for &camera in cameras {
                        step.cameras.insert(camera, CameraFrameStatus::Missing);
                    }
                }
                for_each_journal_record(
                    part.store.as_ref(),
                    "steps.jsonl",
                    |mut r: StepRecord| {
                        r.expand(cameras)
                            .map_err(|m| corrupt_steps(part.store.as_ref(), m))?;
                        journal.frames_journaled =
                            journal.frames_journaled.max(r.frame.saturating_add(1));
                        let Some(step) = steps.get_mut(&r.frame) else {
                            journal.records_ignored += 1;
                            return Ok(());
                        };
                        for &camera in cameras {
                            let status = r
                                .cameras
                                .get(&camera)
                                .copied()
                                .unwrap_or(CameraFrameStatus::Missing);
                            step.cameras.insert(camera, status);
                        }
                        Ok(())
                    },
                )?;
            }
            for step in steps.values() {
                for camera in cameras {
                    match step.cameras.get(camera) {
                        Some(CameraFrameStatus::Ok) => journal.frames_ok += 1,
                        Some(CameraFrameStatus::Mismatch) => journal.frames_mismatched += 1,
                        Some(CameraFrameStatus::Missing) | None => journal.frames_missing += 1,
                    }
                }
            }
        }
        Ok(MergedSteps {
            steps: steps.into_values().collect(),
            parts: journals,
        })
    }

    /// The controller's `events.jsonl`; a node's own are [`Part::events`].
    pub fn events(&self) -> Result<Vec<EventRecord>, TakeError> {
        read_journal(self.controller.as_ref(), "events.jsonl")
    }

    /// The pattern table of the controller's `patterns.json`.
    pub fn pattern_table(&self) -> Result<Vec<PatternTableEntry>, TakeError> {
        let store = self.controller.as_ref();
        if store.file_len(PATTERN_TABLE_FILE)?.is_none() {
            return Err(TakeError::NoPatternTable {
                path: store.location(PATTERN_TABLE_FILE).into(),
            });
        }
        let bytes = store.read_all(PATTERN_TABLE_FILE, MAX_PATTERN_TABLE_BYTES)?;
        serde_json::from_slice(&bytes).map_err(|e| TakeError::Corrupt {
            path: store.location(PATTERN_TABLE_FILE).into(),
            message: e.to_string(),
        })
    }
}

/// `parts.json` against the manifest: its take id, plain and unique part
/// names, the controller's part without a URL, and every camera of the
/// take in exactly one part.
fn check_parts(manifest: &TakeManifest, file: &TakeParts, location: &str) -> Result<(), TakeError> {
    let corrupt = |message: String| TakeError::Corrupt {
        path: location.into(),
        message,
    };
    if file.take_id != manifest.take_id {
        return Err(corrupt(format!(
            "take_id: {:?}, the manifest's is {:?}",
            file.take_id, manifest.take_id
        )));
    }
    let recorded: BTreeSet<u32> = manifest.cameras.iter().copied().collect();
    let mut names = BTreeSet::new();
    let mut owner: BTreeMap<u32, &str> = BTreeMap::new();
    for (i, part) in file.parts.iter().enumerate() {
        let controller = part.name == CONTROLLER_PART;
        if !(controller || lightstage_schemas::nodes::valid_node_name(&part.name)) {
            return Err(corrupt(format!(
                "parts[{i}].name: {:?} is neither `controller` nor a node name (1 to 64 of [A-Za-z0-9_-], starting alphanumeric)",
                part.name
            )));
        }
        if !names.insert(part.name.as_str()) {
            return Err(corrupt(format!(
                "parts[{i}].name: {:?} is listed twice",
                part.name
            )));
        }
        if controller && part.url.is_some() {
            return Err(corrupt(format!(
                "parts[{i}].url: the controller's part is in the controller's directory and has no url"
            )));
        }
        for &camera in &part.cameras {
            if !recorded.contains(&camera) {
                return Err(corrupt(format!(
                    "parts[{i}].cameras: camera {camera} is not in take.json's cameras"
                )));
            }
            if let Some(other) = owner.insert(camera, &part.name) {
                return Err(corrupt(format!(
                    "parts[{i}].cameras: camera {camera} is also in part `{other}`"
                )));
            }
        }
    }
    if let Some(camera) = recorded.iter().find(|c| !owner.contains_key(c)) {
        return Err(corrupt(format!("camera {camera} is in no part")));
    }
    Ok(())
}

/// A stopped node's part, read from the directory it recorded in
/// `parts.json` when that is on this host (a local directory needs no
/// token; the take id and cameras are checked as for any part); otherwise
/// the error names the node, its URL and the remedy.
fn recorded_dir(
    info: &TakePart,
    unanswered: &str,
) -> Result<(Arc<dyn TakeStore>, TakeManifest), TakeError> {
    let part_err = |message: String| TakeError::Part {
        part: info.name.clone(),
        message,
    };
    let dir = Path::new(&info.dir);
    if !info.dir.is_empty() && dir.join("take.json").is_file() {
        let store: Arc<dyn TakeStore> = Arc::new(LocalStore::new(dir));
        let manifest = read_manifest(store.as_ref()).map_err(|e| part_err(e.to_string()))?;
        return Ok((store, manifest));
    }
    Err(part_err(format!(
        "the node at {} does not answer ({unanswered}), and the directory it recorded, {}, is not on this host: copy or mount it here and give it with --part {}=DIR",
        info.url.as_deref().unwrap_or_default(),
        info.dir,
        info.name
    )))
}

fn open_part(
    controller: &Arc<dyn TakeStore>,
    manifest: &TakeManifest,
    info: TakePart,
    sources: &PartSources,
) -> Result<Part, TakeError> {
    let part_err = |message: String| TakeError::Part {
        part: info.name.clone(),
        message,
    };
    let store: Arc<dyn TakeStore> = if info.name == CONTROLLER_PART {
        controller.clone()
    } else if let Some(dir) = sources.local.get(&info.name) {
        Arc::new(LocalStore::new(dir))
    } else if info.url.is_none() {
        return Err(part_err(format!(
            "parts.json gives no url; give its directory with --part {}=DIR",
            info.name
        )));
    } else if let Some(remote) = &sources.remote {
        remote.connect(&manifest.take_id, &info)?
    } else {
        return Err(part_err(format!(
            "it is on {}; this reader reads local parts only: give its directory with --part {}=DIR",
            info.url.as_deref().unwrap_or_default(),
            info.name
        )));
    };
    let (store, part_manifest) = if info.name == CONTROLLER_PART {
        (store, manifest.clone())
    } else {
        match read_manifest(store.as_ref()) {
            Ok(m) => (store, m),
            Err(TakeError::Unreachable { message, .. }) => recorded_dir(&info, &message)?,
            Err(e) => return Err(part_err(e.to_string())),
        }
    };
    let source = store.location("");
    if part_manifest.take_id != manifest.take_id {
        return Err(part_err(format!(
            "{source}: take_id {:?}, the controller's is {:?}",
            part_manifest.take_id, manifest.take_id
        )));
    }
    for &camera in &info.cameras {
        if !part_manifest.cameras.contains(&camera) {
            return Err(part_err(format!(
                "{source}: camera {camera} is not in the part's take.json"
            )));
        }
        let ours = camera_frame_bytes(manifest, camera)?;
        let theirs = camera_frame_bytes(&part_manifest, camera)?;
        if ours != theirs {
            return Err(part_err(format!(
                "{source}: camera {camera} has {theirs}-byte frames, the controller's calibration {ours}"
            )));
        }
    }
    Ok(Part {
        info,
        manifest: part_manifest,
        source,
        store,
    })
}

/// One camera's frame file and index in whatever store holds them.
#[derive(Debug, Clone)]
pub struct StoredCamera {
    camera: u32,
    frame_bytes: u64,
    store: Arc<dyn TakeStore>,
    raw: String,
    idx: String,
}

impl StoredCamera {
    pub fn camera(&self) -> u32 {
        self.camera
    }

    pub fn frame_bytes(&self) -> u64 {
        self.frame_bytes
    }

    /// The index record of `frame`; `NotWritten` past the end or in a hole.
    pub fn index(&self, frame: u64) -> Result<FrameIndex, TakeError> {
        let mut b = [0u8; INDEX_RECORD_BYTES as usize];
        let at = record_offset(self.camera, frame, INDEX_RECORD_BYTES)?;
        let n = self.store.read_at(&self.idx, at, &mut b)?;
        parse_index_record(frame, &b[..n]).map_err(|message| TakeError::Corrupt {
            path: self.store.location(&self.idx).into(),
            message,
        })
    }

    /// Index records `first..first + out.len()/32` at once, into `out`
    /// (one ranged read); returns how many records the file holds there.
    pub fn index_records(
        &self,
        first: u64,
        buf: &mut [u8],
        out: &mut Vec<FrameIndex>,
    ) -> Result<usize, TakeError> {
        out.clear();
        let at = record_offset(self.camera, first, INDEX_RECORD_BYTES)?;
        let n = self.store.read_at(&self.idx, at, buf)?;
        for (k, chunk) in buf[..n].chunks(INDEX_RECORD_BYTES as usize).enumerate() {
            let frame = first + k as u64;
            let record =
                parse_index_record(frame, chunk).map_err(|message| TakeError::Corrupt {
                    path: self.store.location(&self.idx).into(),
                    message,
                })?;
            out.push(record);
        }
        Ok(out.len())
    }

    /// Records in the index file (its length over 32).
    pub fn index_len(&self) -> Result<u64, TakeError> {
        Ok(self.store.file_len(&self.idx)?.unwrap_or(0) / INDEX_RECORD_BYTES)
    }

    /// Reads the pixels of `frame` into `out` (`frame_bytes` long).
    pub fn read_frame(&self, frame: u64, out: &mut [u8]) -> Result<(), TakeError> {
        if out.len() as u64 != self.frame_bytes {
            return Err(TakeError::FrameSize {
                camera: self.camera,
                got: out.len(),
                expected: self.frame_bytes as usize,
            });
        }
        let at = record_offset(self.camera, frame, self.frame_bytes)?;
        read_exact_at(self.store.as_ref(), &self.raw, at, out)
    }
}

/// Checks a `--part NAME=DIR` argument and splits it.
pub fn parse_part_arg(text: &str) -> Result<(String, PathBuf), String> {
    let (name, dir) = text
        .split_once('=')
        .ok_or_else(|| format!("--part {text:?}: expected NAME=DIR"))?;
    if !(lightstage_schemas::nodes::valid_node_name(name) && is_plain_name(name)) {
        return Err(format!(
            "--part {text:?}: {name:?} is not a node name (1 to 64 of [A-Za-z0-9_-], starting alphanumeric)"
        ));
    }
    if dir.is_empty() {
        return Err(format!("--part {text:?}: the directory is empty"));
    }
    Ok((name.to_owned(), PathBuf::from(dir)))
}

/// A `steps.jsonl` line whose compact form does not fit its part's cameras.
fn corrupt_steps(store: &dyn TakeStore, message: String) -> TakeError {
    TakeError::Corrupt {
        path: store.location("steps.jsonl").into(),
        message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_patterns::Plan;
    use lightstage_schemas::{
        DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength,
        TakeState,
    };

    fn manifest() -> TakeManifest {
        let mut dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 40,
            cameras: 4,
            ..SimDomeSpec::default()
        });
        for c in &mut dome.cameras {
            (c.width, c.height) = (8, 6);
        }
        let mut config = SessionConfig::new(
            PatternSpec::new(PatternKind::Group, 5),
            TakeLength::Frames(6),
        );
        config.photosensitivity_acknowledged = true;
        TakeManifest {
            schema_version: lightstage_schemas::SCHEMA_VERSION,
            take_id: "t".into(),
            state: TakeState::Complete,
            reason: None,
            created_unix_ns: 0,
            updated_unix_ns: 0,
            software_version: "test".into(),
            plan: Plan::new(&dome, &config).unwrap().summarize().unwrap(),
            config,
            calibration: dome,
            cameras: vec![0, 1, 2, 3],
            frames_planned: 6,
            frames_journaled: 0,
            trigger: None,
            outcome: None,
            tombstone: None,
        }
    }

    fn part(name: &str, url: Option<&str>, cameras: &[u32]) -> TakePart {
        TakePart {
            name: name.into(),
            url: url.map(str::to_owned),
            dir: "/d".into(),
            cameras: cameras.to_vec(),
            state: PartState::Complete,
            reason: None,
            frames_captured: 0,
            frames_missing: 0,
            frames_mismatched: 0,
            lost_at_frame: None,
            lost_at_ns: None,
            clock_offset_ns: None,
            clock_rtt_ns: None,
        }
    }

    #[test]
    fn parts_json_must_put_every_camera_in_exactly_one_part() {
        let m = manifest();
        let file = |parts| TakeParts {
            schema_version: 2,
            take_id: "t".into(),
            parts,
        };
        let url = Some("http://127.0.0.1:1");
        check_parts(
            &m,
            &file(vec![
                part(CONTROLLER_PART, None, &[0]),
                part("n1", url, &[1, 2, 3]),
            ]),
            "p",
        )
        .unwrap();
        for (parts, says) in [
            (
                vec![
                    part(CONTROLLER_PART, None, &[0, 1]),
                    part("n1", url, &[1, 2, 3]),
                ],
                "camera 1 is also in part `controller`",
            ),
            (vec![part("n1", url, &[0, 1, 2])], "camera 3 is in no part"),
            (
                vec![part("n1", url, &[0, 1, 2, 3, 9])],
                "camera 9 is not in take.json",
            ),
            (
                vec![part("n1", url, &[0, 1]), part("n1", url, &[2, 3])],
                "parts[1].name: \"n1\" is listed twice",
            ),
            (
                vec![part(CONTROLLER_PART, url, &[0, 1, 2, 3])],
                "parts[0].url",
            ),
            (vec![part("../n1", url, &[0, 1, 2, 3])], "parts[0].name"),
        ] {
            let err = check_parts(&m, &file(parts), "p").unwrap_err().to_string();
            assert!(err.contains(says), "{err} lacks {says}");
        }
        let mut other = file(vec![part("n1", url, &[0, 1, 2, 3])]);
        other.take_id = "u".into();
        let err = check_parts(&m, &other, "p").unwrap_err().to_string();
        assert!(err.contains("take_id"), "{err}");
    }

    #[test]
    fn part_arguments_are_a_node_name_and_a_directory() {
        assert_eq!(
            parse_part_arg("n-1=/mnt/n1/takes/t").unwrap(),
            ("n-1".to_owned(), PathBuf::from("/mnt/n1/takes/t"))
        );
        for bad in ["n1", "=/x", "n1=", "controller=/x", "../x=/y", "a b=/x"] {
            assert!(parse_part_arg(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_take_that_is_not_finished_is_not_gathered() {
        let root = tempfile::tempdir().unwrap();
        let mut m = manifest();
        m.state = TakeState::Planned;
        let writer = crate::TakeWriter::create(root.path(), m).unwrap();
        let take = MultiPartTake::open(writer.dir(), &PartSources::default()).unwrap();
        assert!(matches!(
            crate::gather::gather(&take, &root.path().join("out")),
            Err(TakeError::NotFinished {
                state: TakeState::Planned
            })
        ));
        assert!(!root.path().join("out").exists());
    }
}
