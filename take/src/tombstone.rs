//! Tombstones: what disk retention leaves of a take whose local copy it
//! deleted once the take was verified in object storage
//! (`docs/take-format.md`, "Tombstones").
//!
//! A tombstone is the take's `take.json` alone, its state unchanged, with
//! a `tombstone` record naming the take's `location` (`s3://...`). The
//! manifest is replaced first and the other files deleted after, so a
//! crash between the two leaves a tombstone with files still to delete
//! ([`finish`] deletes them), never a take that claims files it lost.
//! Deciding that a take may go (the policy, the verification) is the
//! caller's: this module only writes the record and deletes.

use std::os::unix::fs::MetadataExt;
use std::path::Path;

use lightstage_schemas::TakeTombstone;

use crate::{TakeError, io_at, read_manifest, write_atomic};

/// The manifest's file, the one a tombstone keeps.
const MANIFEST: &str = "take.json";

/// Bytes the files under `dir` hold on disk (allocated blocks, so a
/// sparse frame file counts what it really uses); symbolic links are
/// counted as links, never followed.
pub fn disk_bytes(dir: &Path) -> Result<u64, TakeError> {
    let mut total = 0u64;
    for entry in std::fs::read_dir(dir).map_err(io_at(dir))? {
        let entry = entry.map_err(io_at(dir))?;
        let path = entry.path();
        let meta = std::fs::symlink_metadata(&path).map_err(io_at(&path))?;
        total = total.saturating_add(allocated(&meta));
        if meta.is_dir() {
            total = total.saturating_add(disk_bytes(&path)?);
        }
    }
    Ok(total)
}

fn allocated(meta: &std::fs::Metadata) -> u64 {
    // st_blocks counts 512-byte units whatever the file system's block size.
    meta.blocks().saturating_mul(512)
}

/// Turns the final take at `dir` into a tombstone: `take.json` gains
/// `record` (its `bytes_freed` set here, to what the other files hold)
/// and the latest schema version, then every other file and directory is
/// deleted. Returns the record written. A take that is not final, or is
/// a tombstone already, is refused and left as it is.
pub fn bury(dir: &Path, mut record: TakeTombstone) -> Result<TakeTombstone, TakeError> {
    let mut manifest = read_manifest(dir)?;
    crate::refuse_tombstone(&manifest)?;
    if !manifest.state.is_final() {
        return Err(TakeError::NotFinished {
            state: manifest.state,
        });
    }
    let manifest_path = dir.join(MANIFEST);
    let own = std::fs::symlink_metadata(&manifest_path).map_err(io_at(&manifest_path))?;
    record.bytes_freed = disk_bytes(dir)?.saturating_sub(allocated(&own));
    manifest.schema_version = manifest
        .schema_version
        .max(lightstage_schemas::SCHEMA_VERSION);
    manifest.updated_unix_ns = crate::unix_now_ns();
    manifest.tombstone = Some(record.clone());
    let text = serde_json::to_vec_pretty(&manifest).map_err(|e| TakeError::Corrupt {
        path: manifest_path.clone(),
        message: e.to_string(),
    })?;
    write_atomic(&manifest_path, &text)?;
    remove_all_but_manifest(dir)?;
    Ok(record)
}

/// Deletes what a tombstone at `dir` still holds besides `take.json` (a
/// deletion cut short by a crash); returns the bytes freed. A take that is
/// not a tombstone is refused, untouched.
pub fn finish(dir: &Path) -> Result<u64, TakeError> {
    let manifest = read_manifest(dir)?;
    if manifest.tombstone.is_none() {
        return Err(TakeError::Corrupt {
            path: dir.join(MANIFEST),
            message: "not a tombstone: its files are the take's, not leftovers".into(),
        });
    }
    remove_all_but_manifest(dir)
}

/// Whether `dir` holds anything but `take.json`.
pub fn has_leftovers(dir: &Path) -> Result<bool, TakeError> {
    for entry in std::fs::read_dir(dir).map_err(io_at(dir))? {
        if entry.map_err(io_at(dir))?.file_name() != MANIFEST {
            return Ok(true);
        }
    }
    Ok(false)
}

/// Removes every entry of `dir` but `take.json`; returns the bytes they
/// held. Links are removed, never followed.
fn remove_all_but_manifest(dir: &Path) -> Result<u64, TakeError> {
    let mut freed = 0u64;
    for entry in std::fs::read_dir(dir).map_err(io_at(dir))? {
        let entry = entry.map_err(io_at(dir))?;
        if entry.file_name() == MANIFEST {
            continue;
        }
        let path = entry.path();
        let meta = std::fs::symlink_metadata(&path).map_err(io_at(&path))?;
        freed = freed.saturating_add(allocated(&meta));
        if meta.is_dir() {
            freed = freed.saturating_add(disk_bytes(&path)?);
            std::fs::remove_dir_all(&path).map_err(io_at(&path))?;
        } else {
            std::fs::remove_file(&path).map_err(io_at(&path))?;
        }
    }
    // The deletions reach the disk with the directory.
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_at(dir))?;
    Ok(freed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{TakeReader, TakeWriter};
    use lightstage_schemas::{RetentionReason, TakeState};

    fn record() -> TakeTombstone {
        TakeTombstone {
            location: "s3://b/p/t1".into(),
            deleted_unix_ns: 7,
            reason: RetentionReason::Floor,
            policy: "floor=1G".into(),
            bytes_freed: 0,
            objects_verified: 9,
        }
    }

    fn take(root: &Path, state: TakeState) -> std::path::PathBuf {
        let mut m = crate::tests::manifest("t1");
        m.schema_version = 6;
        let mut w = TakeWriter::create(root, m).unwrap();
        let cam = w.camera(0).unwrap();
        let bytes = usize::try_from(cam.frame_bytes()).unwrap();
        let index = crate::FrameIndex {
            frame: 0,
            block_id: 1,
            device_timestamp_ns: 0,
            trigger_counter: Some(0),
            slot: crate::FrameSlot::Ok,
        };
        cam.write_frame(&index, &vec![7u8; bytes]).unwrap();
        w.set_state(state, None).unwrap();
        w.dir().to_owned()
    }

    #[test]
    fn a_tombstone_keeps_only_its_manifest_its_state_and_where_the_take_went() {
        let root = tempfile::tempdir().unwrap();
        let dir = take(root.path(), TakeState::Complete);
        let before = disk_bytes(&dir).unwrap();
        let updated_before = read_manifest(&dir).unwrap().updated_unix_ns;
        let written = bury(&dir, record()).unwrap();
        assert!(written.bytes_freed > 0 && written.bytes_freed < before);
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names, ["take.json"]);
        let m = read_manifest(&dir).unwrap();
        assert_eq!(m.state, TakeState::Complete);
        assert_eq!(m.location(), Some("s3://b/p/t1"));
        assert!(m.updated_unix_ns > updated_before, "the manifest changed");
        assert_eq!(m.schema_version, lightstage_schemas::SCHEMA_VERSION);
        assert_eq!(
            m.tombstone.as_ref().unwrap().bytes_freed,
            written.bytes_freed
        );
        // Readers of the take's contents say where it is, never panic.
        let err = TakeReader::open(&dir).unwrap_err();
        assert!(matches!(err, TakeError::Offloaded { .. }), "{err}");
        assert!(err.to_string().contains("s3://b/p/t1"), "{err}");
        let err = crate::MultiPartTake::open(&dir, &Default::default()).unwrap_err();
        assert!(err.to_string().contains("verified at s3://b/p/t1"), "{err}");
        // Buried once only, and nothing is left to finish.
        assert!(matches!(
            bury(&dir, record()).unwrap_err(),
            TakeError::Offloaded { .. }
        ));
        assert!(!has_leftovers(&dir).unwrap());
        assert_eq!(finish(&dir).unwrap(), 0);
    }

    #[test]
    fn a_take_not_final_is_refused_and_left_whole() {
        let root = tempfile::tempdir().unwrap();
        let dir = take(root.path(), TakeState::Capturing);
        let before = disk_bytes(&dir).unwrap();
        let err = bury(&dir, record()).unwrap_err();
        assert!(matches!(err, TakeError::NotFinished { .. }), "{err}");
        assert_eq!(disk_bytes(&dir).unwrap(), before);
        assert!(TakeReader::open(&dir).unwrap().camera(0).is_ok());
        // Nor are its files leftovers to delete.
        assert!(finish(&dir).is_err());
        assert!(TakeReader::open(&dir).unwrap().camera(0).is_ok());
    }

    #[test]
    fn leftovers_of_a_deletion_cut_short_are_finished() {
        let root = tempfile::tempdir().unwrap();
        let dir = take(root.path(), TakeState::Complete);
        // As if the process died after the manifest was replaced.
        let mut m = read_manifest(&dir).unwrap();
        m.tombstone = Some(record());
        write_atomic(&dir.join(MANIFEST), &serde_json::to_vec(&m).unwrap()).unwrap();
        assert!(has_leftovers(&dir).unwrap());
        assert!(finish(&dir).unwrap() > 0);
        assert!(!has_leftovers(&dir).unwrap());
    }

    #[test]
    fn a_manifest_from_a_newer_build_is_refused_naming_the_versions() {
        let root = tempfile::tempdir().unwrap();
        let dir = take(root.path(), TakeState::Complete);
        let mut m = read_manifest(&dir).unwrap();
        m.schema_version = lightstage_schemas::SCHEMA_VERSION + 1;
        write_atomic(&dir.join(MANIFEST), &serde_json::to_vec(&m).unwrap()).unwrap();
        let err = TakeReader::open(&dir).unwrap_err();
        assert!(
            err.to_string().contains(&format!(
                "`schema_version` {} is newer than this build reads (at most {})",
                lightstage_schemas::SCHEMA_VERSION + 1,
                lightstage_schemas::SCHEMA_VERSION
            )),
            "{err}"
        );
    }
}
