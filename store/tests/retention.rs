//! Retention passes over real take directories against object_store's
//! `InMemory` bucket (no server): the real push, the real verify, the
//! real tombstones. Only the free space is modelled here (a disk of a
//! fixed size, less what the takes hold), so the floor can be crossed on
//! purpose; `daemon/tests/retention_garage.rs` runs the same against
//! Garage with statvfs.

use std::cell::Cell;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use lightstage_patterns::Plan;
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, PatternKind, PatternSpec, RetentionReason, SessionConfig,
    SimDomeSpec, StepRecord, TakeLength, TakeManifest, TakeState,
};
use lightstage_store::push::{PushOptions, push_take_to};
use lightstage_store::retention::{
    BucketCheck, CopyCheck, Pass, PassEvent, RetainPolicy, run_pass,
};
use lightstage_store::{Bucket, S3Url};
use lightstage_take::tombstone::disk_bytes;
use lightstage_take::{FrameIndex, FrameSlot, TakeError, TakeReader, TakeWriter};
use object_store::memory::InMemory;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStoreExt, PutPayload};

const FRAMES: u64 = 12;
const DAY_NS: u64 = 86_400_000_000_000;

/// A complete take `take_id` created `created_days` into the epoch.
fn write_take(root: &Path, take_id: &str, created_days: u64) -> PathBuf {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 40,
        cameras: 2,
        ..SimDomeSpec::default()
    });
    for c in &mut dome.cameras {
        (c.width, c.height) = (64, 48);
    }
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(FRAMES),
    );
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).unwrap();
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: take_id.into(),
        state: TakeState::Planned,
        reason: None,
        created_unix_ns: created_days * DAY_NS,
        updated_unix_ns: created_days * DAY_NS,
        software_version: "lightstage test".into(),
        config,
        plan: plan.summarize().unwrap(),
        calibration: dome,
        cameras: vec![0, 1],
        frames_planned: FRAMES,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    let mut w = TakeWriter::create(root, manifest).unwrap();
    w.write_pattern_table(&plan.pattern_table()).unwrap();
    for step in plan.steps().take(FRAMES as usize) {
        let mut statuses = BTreeMap::new();
        for camera in [0u32, 1] {
            let cam = w.camera(camera).unwrap();
            let pixels = vec![(step.frame as u8) ^ (camera as u8); cam.frame_bytes() as usize];
            let entry = FrameIndex {
                frame: step.frame,
                block_id: step.frame,
                device_timestamp_ns: step.t_ns,
                trigger_counter: Some(step.frame as u32),
                slot: FrameSlot::Ok,
            };
            cam.write_frame(&entry, &pixels).unwrap();
            statuses.insert(camera, CameraFrameStatus::Ok);
        }
        w.append_step(&StepRecord {
            frame: step.frame,
            t_ns: step.t_ns,
            pattern: step.pattern,
            cameras: statuses,
            ok: None,
            t_source: None,
        })
        .unwrap();
    }
    w.set_state(TakeState::Complete, None).unwrap();
    w.dir().to_owned()
}

struct World {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    store: Arc<InMemory>,
    bucket: Bucket,
    target: S3Url,
}

impl World {
    fn new() -> Self {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("takes");
        std::fs::create_dir_all(&root).unwrap();
        let store = Arc::new(InMemory::new());
        let bucket = Bucket::from_store(store.clone(), "mem", "memory://").unwrap();
        Self {
            _tmp: tmp,
            root,
            store,
            bucket,
            target: S3Url::parse("s3://mem/takes").unwrap(),
        }
    }

    fn take(&self, id: &str, created_days: u64, pushed: bool) -> PathBuf {
        let dir = write_take(&self.root, id, created_days);
        if pushed {
            push_take_to(&self.bucket, &dir, &self.target, &PushOptions::default()).unwrap();
        }
        dir
    }

    fn check(&self) -> BucketCheck {
        let bucket = Bucket::from_store(self.store.clone(), "mem", "memory://").unwrap();
        BucketCheck::new(bucket, self.target.clone())
    }

    fn overwrite(&self, take_id: &str, key: &str, bytes: Vec<u8>) {
        let path = ObjectPath::from(self.target.join(take_id).key(key));
        self.bucket
            .block_on(self.store.put(&path, PutPayload::from(bytes)))
            .unwrap()
            .unwrap();
    }

    /// Runs a pass on a disk of `disk_bytes`, whose free space is that less
    /// what the takes directory holds, measured at each ask.
    fn pass(
        &self,
        policy: &str,
        disk_bytes_total: u64,
        now_days: u64,
        skip: &[&str],
        check: &dyn CopyCheck,
    ) -> Vec<PassEvent> {
        let policy: RetainPolicy = policy.parse().unwrap();
        let asked = Cell::new(0);
        let root = self.root.clone();
        let free = move || {
            asked.set(asked.get() + 1);
            Ok(disk_bytes_total.saturating_sub(disk_bytes(&root).unwrap()))
        };
        let skip: BTreeSet<String> = skip.iter().map(|s| (*s).to_owned()).collect();
        let pass = Pass {
            policy: &policy,
            takes_root: &self.root,
            check,
            free_bytes: &free,
            now_unix_ns: now_days * DAY_NS,
            session_bytes: None,
            skip: &skip,
        };
        let mut heard = Vec::new();
        let report = run_pass(&pass, &mut |e| heard.push(e.clone())).unwrap();
        assert_eq!(heard, report.events, "every event is heard as it happens");
        report.events
    }
}

fn deleted(events: &[PassEvent]) -> Vec<(&str, RetentionReason)> {
    events
        .iter()
        .filter_map(|e| match e {
            PassEvent::Deleted {
                take_id, reason, ..
            } => Some((take_id.as_str(), *reason)),
            _ => None,
        })
        .collect()
}

fn not_verified(events: &[PassEvent]) -> BTreeMap<&str, &str> {
    events
        .iter()
        .filter_map(|e| match e {
            PassEvent::NotVerified { take_id, why, .. } => Some((take_id.as_str(), why.as_str())),
            _ => None,
        })
        .collect()
}

#[test]
fn under_the_floor_only_verified_takes_go_oldest_first_and_the_rest_stay_whole() {
    let w = World::new();
    let a = w.take("a", 1, true);
    let b = w.take("b", 2, true);
    let c = w.take("c", 3, false);
    let d = w.take("d", 4, true);
    let e = w.take("e", 5, true);
    // b's copy in the bucket is spoiled; c was never pushed.
    w.overwrite("b", "cameras/1.raw", vec![0u8; 10]);
    let before_c = disk_bytes(&c).unwrap();
    let before_b = disk_bytes(&b).unwrap();
    // A floor no deletion can reach: every verified take goes.
    let events = w.pass("floor=1P", 1 << 40, 10, &[], &w.check());
    use RetentionReason::Floor;
    assert_eq!(deleted(&events), [("a", Floor), ("d", Floor), ("e", Floor)]);
    let kept = not_verified(&events);
    assert!(kept["b"].contains("cameras/1.raw"), "{kept:?}");
    assert!(kept["c"].contains("no objects.json"), "{kept:?}");
    // Oldest first: a, then b (kept), c (kept), d, e.
    let order: Vec<&str> = events
        .iter()
        .filter_map(|e| match e {
            PassEvent::Deleted { take_id, .. } | PassEvent::NotVerified { take_id, .. } => {
                Some(take_id.as_str())
            }
            _ => None,
        })
        .collect();
    assert_eq!(order, ["a", "b", "c", "d", "e"]);
    assert_eq!(disk_bytes(&b).unwrap(), before_b);
    assert_eq!(disk_bytes(&c).unwrap(), before_c);
    for (dir, id) in [(&a, "a"), (&d, "d"), (&e, "e")] {
        let m = lightstage_take::read_manifest(dir).unwrap();
        assert_eq!(m.state, TakeState::Complete);
        let t = m.tombstone.as_ref().unwrap();
        assert_eq!(t.location, format!("s3://mem/takes/{id}"));
        assert_eq!(t.reason, Floor);
        assert_eq!(t.policy, "floor=1P");
        assert!(t.objects_verified >= 6, "{t:?}");
        assert!(matches!(
            TakeReader::open(dir).unwrap_err(),
            TakeError::Offloaded { .. }
        ));
    }
    // The bucket's copy is untouched, and pushing a tombstone is refused
    // rather than replacing the take there with one manifest.
    assert!(w.check().check(&local(&b)).is_err());
    let err = push_take_to(&w.bucket, &a, &w.target, &PushOptions::default()).unwrap_err();
    assert!(
        err.to_string().contains("verified at s3://mem/takes/a"),
        "{err}"
    );
    assert!(TakeReader::open(&b).unwrap().camera(1).is_ok());
    // Pulled back into its directory, a tombstone is the take again.
    let url = w.target.join("a");
    lightstage_store::pull::pull_take_from(&w.bucket, &url, &a, 2).unwrap();
    let back = TakeReader::open(&a).unwrap();
    assert!(back.manifest.tombstone.is_none());
    assert_eq!(back.steps().unwrap().len() as u64, FRAMES);
    assert!(back.camera(1).is_ok());
}

fn local(dir: &Path) -> lightstage_store::retention::LocalTake {
    let m = lightstage_take::read_manifest(dir).unwrap();
    lightstage_store::retention::LocalTake {
        take_id: m.take_id,
        dir: dir.to_owned(),
        created_unix_ns: m.created_unix_ns,
        disk_bytes: disk_bytes(dir).unwrap(),
    }
}

#[test]
fn the_pass_stops_once_free_space_is_back_over_the_floor() {
    let w = World::new();
    let dirs: Vec<PathBuf> = (0..4).map(|i| w.take(&format!("t{i}"), i, true)).collect();
    let each = disk_bytes(&dirs[0]).unwrap();
    let used = disk_bytes(&w.root).unwrap();
    // The disk is full but for one take's bytes; the floor wants two and a
    // half takes' worth free, so the two oldest go and the rest stay.
    let floor = each * 5 / 2;
    let events = w.pass(&format!("floor={floor}"), used + each, 10, &[], &w.check());
    let gone: Vec<&str> = deleted(&events).into_iter().map(|(id, _)| id).collect();
    assert_eq!(gone, ["t0", "t1"]);
    assert!(TakeReader::open(&dirs[2]).is_ok() && TakeReader::open(&dirs[3]).is_ok());
    // A floor already met deletes nothing.
    assert!(deleted(&w.pass("floor=1", 1 << 40, 10, &[], &w.check())).is_empty());
}

#[test]
fn age_deletes_only_old_verified_takes_and_skipped_takes_are_never_touched() {
    let w = World::new();
    w.take("old", 1, true);
    w.take("held", 2, true);
    w.take("young", 9, true);
    let events = w.pass("age=7d", 1 << 40, 10, &["held"], &w.check());
    assert_eq!(deleted(&events), [("old", RetentionReason::Age)]);
    assert!(TakeReader::open(&w.root.join("held")).is_ok());
    assert!(TakeReader::open(&w.root.join("young")).is_ok());
}

#[test]
fn a_local_file_the_bucket_lacks_or_holds_otherwise_keeps_the_take() {
    let w = World::new();
    let added = w.take("added", 1, true);
    let changed = w.take("changed", 2, true);
    std::fs::write(added.join("notes.txt"), b"written after the push").unwrap();
    let mut events = std::fs::read(changed.join("events.jsonl")).unwrap();
    events.extend_from_slice(b"{\"appended\":true}\n");
    std::fs::write(changed.join("events.jsonl"), events).unwrap();
    let events = w.pass("floor=1P", 1 << 40, 10, &[], &w.check());
    assert!(deleted(&events).is_empty(), "{events:?}");
    let kept = not_verified(&events);
    assert!(
        kept["added"].contains("notes.txt is not in the bucket"),
        "{kept:?}"
    );
    assert!(kept["changed"].contains("events.jsonl differs"), "{kept:?}");
}

#[test]
fn takes_not_final_and_tombstones_are_never_candidates() {
    let w = World::new();
    w.take("done", 1, true);
    // A take still capturing, whatever the bucket holds.
    let dir = w.take("live", 0, true);
    let mut m = lightstage_take::read_manifest(&dir).unwrap();
    m.state = TakeState::Capturing;
    lightstage_take::write_atomic(&dir.join("take.json"), &serde_json::to_vec(&m).unwrap())
        .unwrap();
    let first = w.pass("floor=1P", 1 << 40, 10, &[], &w.check());
    assert_eq!(deleted(&first), [("done", RetentionReason::Floor)]);
    assert!(not_verified(&first).is_empty(), "{first:?}");
    // Passes again find nothing to do: the tombstone is not a candidate.
    assert!(w.pass("floor=1P", 1 << 40, 10, &[], &w.check()).is_empty());
    assert!(dir.join("cameras/0.raw").exists());
}
