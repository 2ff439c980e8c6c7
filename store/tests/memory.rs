//! The push, finalize, pull, verify and reader logic against object_store's
//! `InMemory` (no server): the file set, the memory bound, resuming, the
//! multi-part manifests, and the refusals.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use lightstage_patterns::Plan;
use lightstage_schemas::nodes::CONTROLLER_PART;
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, PartState, PatternKind, PatternSpec, SessionConfig,
    SimDomeSpec, StepRecord, TakeLength, TakeManifest, TakeObjects, TakePart, TakeParts, TakeState,
};
use lightstage_store::push::{PushOptions, finalize, merge, push_take_to};
use lightstage_store::reader::open_take_in;
use lightstage_store::{Bucket, S3Url, StoreError};
use lightstage_take::{FrameIndex, FrameSlot, TakeWriter};
use object_store::memory::InMemory;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStoreExt, PutPayload};

const FRAMES: u64 = 12;
const MIB: u64 = 1 << 20;

fn bucket() -> Bucket {
    Bucket::from_store(Arc::new(InMemory::new()), "mem", "memory://").unwrap()
}

fn manifest(take_id: &str, cameras: Vec<u32>) -> (TakeManifest, Plan) {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 40,
        cameras: 6,
        ..SimDomeSpec::default()
    });
    for c in &mut dome.cameras {
        (c.width, c.height) = (8, 6);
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
        created_unix_ns: 1,
        updated_unix_ns: 1,
        software_version: "lightstage test".into(),
        config,
        plan: plan.summarize().unwrap(),
        calibration: dome,
        cameras,
        frames_planned: FRAMES,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    (manifest, plan)
}

fn pixel(camera: u32, frame: u64, i: usize) -> u8 {
    (camera as u8).wrapping_mul(31) ^ (frame as u8).wrapping_mul(7) ^ i as u8
}

/// A take directory under `root` whose manifest lists `all` cameras and
/// which holds the frames and journal of `local`, left in `state`.
fn write_take(root: &Path, take_id: &str, all: &[u32], local: &[u32], state: TakeState) -> PathBuf {
    let (m, plan) = manifest(take_id, all.to_vec());
    let mut w = TakeWriter::create_for(root, m, local).unwrap();
    w.write_pattern_table(&plan.pattern_table()).unwrap();
    for step in plan.steps().take(FRAMES as usize) {
        let mut statuses = BTreeMap::new();
        for &camera in local {
            let cam = w.camera(camera).unwrap();
            let pixels: Vec<u8> = (0..cam.frame_bytes() as usize)
                .map(|i| pixel(camera, step.frame, i))
                .collect();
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
    w.set_state(state, None).unwrap();
    w.dir().to_owned()
}

fn keys(bucket: &Bucket, prefix: &str) -> Vec<String> {
    bucket
        .list(prefix)
        .unwrap()
        .into_iter()
        .map(|(k, _)| k)
        .collect()
}

fn objects(bucket: &Bucket, key: &str) -> TakeObjects {
    let bytes = bucket.get_small(key, 1 << 20).unwrap().expect(key);
    serde_json::from_slice(&bytes).unwrap()
}

fn sha256_of(path: &Path) -> String {
    let bytes = std::fs::read(path).unwrap();
    let d = aws_lc_rs::digest::digest(&aws_lc_rs::digest::SHA256, &bytes);
    d.as_ref().iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn a_take_lands_under_its_id_every_file_listed_with_its_sha256_and_no_reserve_files() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_take(tmp.path(), "t1", &[0, 1], &[0, 1], TakeState::Complete);
    std::fs::write(
        dir.join("notes.txt"),
        b"anything else the writer puts there",
    )
    .unwrap();
    std::fs::write(tmp.path().join("outside"), b"secret").unwrap();
    std::os::unix::fs::symlink(tmp.path().join("outside"), dir.join("escape")).unwrap();
    // What a writer may leave: its reserve space and a temporary.
    std::fs::write(dir.join(".reserve"), vec![0u8; 4096]).unwrap();
    std::fs::write(dir.join("take.json.tmp"), b"{").unwrap();
    let b = bucket();
    let dest = S3Url::parse("s3://mem/takes").unwrap();
    let summary = push_take_to(&b, &dir, &dest, &PushOptions::default()).unwrap();
    assert!(summary.finalized, "{summary:?}");
    assert_eq!(summary.url, "s3://mem/takes/t1");
    let expected: Vec<String> = [
        "cameras/0.idx",
        "cameras/0.raw",
        "cameras/1.idx",
        "cameras/1.raw",
        "events.jsonl",
        "notes.txt",
        "objects.controller.json",
        "objects.json",
        "patterns.json",
        "steps.jsonl",
        "take.json",
    ]
    .iter()
    .map(|k| format!("takes/t1/{k}"))
    .collect();
    assert_eq!(keys(&b, "takes"), expected);
    let m = objects(&b, "takes/t1/objects.json");
    assert_eq!(m.take_id, "t1");
    assert_eq!(m.parts, vec![CONTROLLER_PART]);
    assert_eq!(m.objects.len(), 9);
    for o in &m.objects {
        let local = dir.join(&o.key);
        assert_eq!(
            o.size_bytes,
            std::fs::metadata(&local).unwrap().len(),
            "{}",
            o.key
        );
        assert_eq!(o.sha256, sha256_of(&local), "{}", o.key);
        let info = b.head(&format!("takes/t1/{}", o.key)).unwrap().unwrap();
        assert_eq!(
            info.sha256.as_deref(),
            Some(o.sha256.as_str()),
            "{} metadata",
            o.key
        );
    }
}

/// The budget's own counter of bytes granted: what the code accounts for,
/// not the process's memory. `daemon/tests/push_memory.rs` measures the
/// RSS of a push process against Garage, which catches a buffer held
/// outside the budget.
#[test]
fn the_budget_counter_stays_within_the_bound_for_a_take_many_times_larger() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_take(tmp.path(), "big", &[0], &[0], TakeState::Complete);
    // 3 files of 13 MiB: 39 MiB against a bound of 8 MiB (5 MiB parts).
    std::fs::create_dir_all(dir.join("extra")).unwrap();
    for i in 0..3u8 {
        let bytes: Vec<u8> = (0..13 * MIB as usize).map(|k| (k as u8) ^ i).collect();
        std::fs::write(dir.join(format!("extra/{i}.bin")), bytes).unwrap();
    }
    let b = bucket();
    let opts = PushOptions {
        max_memory_bytes: 8 * MIB,
        concurrency: 4,
        ..PushOptions::default()
    };
    let summary = push_take_to(&b, &dir, &S3Url::parse("s3://mem").unwrap(), &opts).unwrap();
    assert!(summary.finalized);
    assert_eq!(summary.part_bytes, 5 * MIB);
    assert!(
        summary.bytes_total > 4 * opts.max_memory_bytes,
        "{summary:?}"
    );
    assert!(
        summary.peak_buffer_bytes <= opts.max_memory_bytes,
        "{} bytes held at once, the bound is {}",
        summary.peak_buffer_bytes,
        opts.max_memory_bytes
    );
    assert!(
        summary.peak_buffer_bytes >= 5 * MIB,
        "a whole part was held"
    );
    // The multipart objects read back as the files.
    for i in 0..3u8 {
        let key = format!("big/extra/{i}.bin");
        let got = b
            .block_on(async {
                b.store()
                    .get(&ObjectPath::from(key.as_str()))
                    .await
                    .unwrap()
                    .bytes()
                    .await
            })
            .unwrap()
            .unwrap();
        assert_eq!(
            &got[..],
            &std::fs::read(dir.join(format!("extra/{i}.bin"))).unwrap()[..]
        );
    }
}

#[test]
fn a_second_push_verifies_complete_objects_and_resends_only_the_missing_and_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_take(tmp.path(), "t2", &[0, 1], &[0, 1], TakeState::Complete);
    let b = bucket();
    let dest = S3Url::parse("s3://mem/p").unwrap();
    let first = push_take_to(&b, &dir, &dest, &PushOptions::default()).unwrap();
    assert_eq!(first.objects_sent, first.objects);
    // As a push killed midway leaves it: one object missing, one with other
    // bytes (a different size), and no objects.json.
    b.block_on(async {
        let s = b.store();
        s.delete(&ObjectPath::from("p/t2/cameras/1.raw"))
            .await
            .unwrap();
        s.put(
            &ObjectPath::from("p/t2/steps.jsonl"),
            PutPayload::from_static(b"torn"),
        )
        .await
        .unwrap();
        s.delete(&ObjectPath::from("p/t2/objects.json"))
            .await
            .unwrap();
    })
    .unwrap();
    let second = push_take_to(&b, &dir, &dest, &PushOptions::default()).unwrap();
    assert!(second.finalized);
    assert_eq!(second.objects_sent, 2, "{second:?}");
    assert_eq!(second.objects_verified, second.objects - 2);
    let resent = std::fs::metadata(dir.join("cameras/1.raw")).unwrap().len()
        + std::fs::metadata(dir.join("steps.jsonl")).unwrap().len();
    assert_eq!(second.bytes_sent, resent);
    assert_eq!(
        objects(&b, "p/t2/objects.json"),
        objects(&b, "p/t2/objects.controller.json")
    );
    let v = lightstage_store::verify::verify_bucket(&b, &S3Url::parse("s3://mem/p/t2").unwrap())
        .unwrap();
    assert!(v.ok(), "{v:?}");
}

#[test]
fn a_take_not_final_is_refused_and_nothing_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let b = bucket();
    for state in [TakeState::Capturing, TakeState::Armed, TakeState::Planned] {
        let dir = write_take(
            tmp.path(),
            &format!("{state:?}").to_lowercase(),
            &[0],
            &[0],
            state,
        );
        let err = push_take_to(
            &b,
            &dir,
            &S3Url::parse("s3://mem/x").unwrap(),
            &PushOptions::default(),
        )
        .unwrap_err();
        assert!(matches!(err, StoreError::NotFinished { .. }), "{err}");
        assert!(err.to_string().contains("not finished"), "{err}");
    }
    assert!(keys(&b, "").is_empty());
}

#[test]
fn bad_options_are_refused_naming_the_option() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_take(tmp.path(), "t", &[0], &[0], TakeState::Complete);
    let b = bucket();
    let dest = S3Url::parse("s3://mem").unwrap();
    for (opts, says) in [
        (
            PushOptions {
                max_memory_bytes: MIB,
                ..PushOptions::default()
            },
            "max_memory_bytes",
        ),
        (
            PushOptions {
                concurrency: 0,
                ..PushOptions::default()
            },
            "concurrency",
        ),
        (
            PushOptions {
                part: Some("controller".into()),
                ..PushOptions::default()
            },
            "part",
        ),
        (
            PushOptions {
                part: Some("../n1".into()),
                ..PushOptions::default()
            },
            "part",
        ),
        (
            PushOptions {
                rate_limit_bytes_per_s: Some(0),
                ..PushOptions::default()
            },
            "rate_limit",
        ),
    ] {
        let err = push_take_to(&b, &dir, &dest, &opts)
            .unwrap_err()
            .to_string();
        assert!(err.contains(says), "{err} lacks {says}");
    }
    assert!(keys(&b, "").is_empty());
}

fn take_part(name: &str, cameras: &[u32]) -> TakePart {
    TakePart {
        name: name.into(),
        url: (name != CONTROLLER_PART).then(|| format!("http://127.0.0.1:1/{name}")),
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
fn a_multi_part_take_completes_when_the_last_part_lands_and_reads_back_from_the_bucket() {
    let tmp = tempfile::tempdir().unwrap();
    let all = [0, 1, 2, 3];
    let layout: [(&str, &[u32]); 3] = [(CONTROLLER_PART, &[0]), ("n1", &[1, 3]), ("n2", &[2])];
    let ctrl = write_take(
        &tmp.path().join("ctrl"),
        "mp",
        &all,
        &[0],
        TakeState::Complete,
    );
    let parts = TakeParts {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: "mp".into(),
        parts: layout.iter().map(|(n, c)| take_part(n, c)).collect(),
    };
    lightstage_take::write_atomic(
        &ctrl.join("parts.json"),
        &serde_json::to_vec(&parts).unwrap(),
    )
    .unwrap();
    let node_dirs: Vec<(String, PathBuf)> = layout[1..]
        .iter()
        .map(|(n, c)| {
            (
                n.to_string(),
                write_take(&tmp.path().join(n), "mp", c, c, TakeState::Complete),
            )
        })
        .collect();
    let b = bucket();
    let dest = S3Url::parse("s3://mem/takes").unwrap();
    let node = |name: &str| PushOptions {
        part: Some(name.into()),
        ..PushOptions::default()
    };
    // A node first: the controller's parts.json is not there yet.
    let s = push_take_to(&b, &node_dirs[0].1, &dest, &node("n1")).unwrap();
    assert_eq!(
        (s.finalized, s.waiting_for.clone()),
        (false, vec![CONTROLLER_PART.to_owned()])
    );
    let s = push_take_to(&b, &ctrl, &dest, &PushOptions::default()).unwrap();
    assert_eq!(
        (s.finalized, s.waiting_for.clone()),
        (false, vec!["n2".to_owned()])
    );
    assert!(b.head("takes/mp/objects.json").unwrap().is_none());
    let err = open_take_in(
        Arc::new(bucket_clone(&b)),
        &S3Url::parse("s3://mem/takes/mp").unwrap(),
    );
    assert!(matches!(err, Err(StoreError::Incomplete { .. })), "{err:?}");
    let s = push_take_to(&b, &node_dirs[1].1, &dest, &node("n2")).unwrap();
    assert!(s.finalized, "{s:?}");

    let merged = objects(&b, "takes/mp/objects.json");
    assert_eq!(merged.parts, vec!["controller", "n1", "n2"]);
    let keys: Vec<&str> = merged.objects.iter().map(|o| o.key.as_str()).collect();
    for k in [
        "cameras/0.raw",
        "cameras/1.raw",
        "cameras/2.raw",
        "cameras/3.idx",
        "parts.json",
        "take.json",
        "parts/n1/take.json",
        "parts/n2/steps.jsonl",
    ] {
        assert!(keys.contains(&k), "{k} not in {keys:?}");
    }
    assert!(keys.windows(2).all(|w| w[0] < w[1]), "sorted, each once");
    // A second finalizer writes the same bytes.
    let before = b
        .get_small("takes/mp/objects.json", 1 << 20)
        .unwrap()
        .unwrap();
    let take_url = S3Url::parse("s3://mem/takes/mp").unwrap();
    assert!(finalize(&b, &take_url, true).unwrap().is_empty());
    assert_eq!(
        b.get_small("takes/mp/objects.json", 1 << 20)
            .unwrap()
            .unwrap(),
        before
    );

    // Read back through MultiPartTake: a node camera's frame is its pixels.
    let take = open_take_in(Arc::new(bucket_clone(&b)), &take_url).unwrap();
    assert_eq!(take.parts().len(), 3);
    let merged = take.merge_steps().unwrap();
    assert_eq!(merged.steps.len(), FRAMES as usize);
    assert!(
        merged.steps.iter().all(
            |s| s.cameras.len() == 4 && s.cameras.values().all(|c| *c == CameraFrameStatus::Ok)
        )
    );
    let cam = take.camera(3).unwrap();
    let mut out = vec![0u8; cam.frame_bytes() as usize];
    cam.read_frame(7, &mut out).unwrap();
    assert!(out.iter().enumerate().all(|(i, &p)| p == pixel(3, 7, i)));
    assert_eq!(cam.index(7).unwrap().slot, FrameSlot::Ok);
}

/// The same InMemory store behind a second facade (the reader takes an Arc).
fn bucket_clone(b: &Bucket) -> Bucket {
    Bucket::from_store(b.store().clone(), b.name(), b.endpoint()).unwrap()
}

#[test]
fn manifests_merge_in_key_order_and_two_objects_under_one_key_are_refused() {
    let o = |key: &str, sha: &str| lightstage_schemas::StoredObject {
        key: key.into(),
        size_bytes: 1,
        sha256: sha.into(),
    };
    let m = |objects| TakeObjects {
        schema_version: 2,
        take_id: "t".into(),
        parts: vec![],
        objects,
    };
    let a = (
        "a".to_owned(),
        m(vec![o("take.json", "1"), o("cameras/0.raw", "2")]),
    );
    let b = (
        "b".to_owned(),
        m(vec![o("parts/n1/take.json", "3"), o("cameras/0.raw", "2")]),
    );
    let merged = merge("t", vec!["controller".into(), "n1".into()], &[a.clone(), b]).unwrap();
    let keys: Vec<&str> = merged.objects.iter().map(|o| o.key.as_str()).collect();
    assert_eq!(keys, ["cameras/0.raw", "parts/n1/take.json", "take.json"]);
    let c = ("c".to_owned(), m(vec![o("cameras/0.raw", "9")]));
    let err = merge("t", vec![], &[a.clone(), c]).unwrap_err();
    assert!(
        err.contains("cameras/0.raw") && err.contains("different"),
        "{err}"
    );
    let err = merge("u", vec![], &[a]).unwrap_err();
    assert!(err.contains("take_id"), "{err}");
}

#[test]
fn pull_gives_the_same_bytes_resumes_and_verify_catches_a_changed_object() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_take(
        &tmp.path().join("src"),
        "t3",
        &[0, 1],
        &[0, 1],
        TakeState::Complete,
    );
    let b = bucket();
    push_take_to(
        &b,
        &dir,
        &S3Url::parse("s3://mem/p").unwrap(),
        &PushOptions::default(),
    )
    .unwrap();
    let url = S3Url::parse("s3://mem/p/t3").unwrap();
    let out = tmp.path().join("pulled");
    let first = lightstage_store::pull::pull_take_from(&b, &url, &out, 4).unwrap();
    assert_eq!(first.objects_fetched, first.objects);
    let m = objects(&b, "p/t3/objects.json");
    for o in &m.objects {
        assert_eq!(
            std::fs::read(out.join(&o.key)).unwrap(),
            std::fs::read(dir.join(&o.key)).unwrap(),
            "{}",
            o.key
        );
    }
    assert!(lightstage_store::verify::verify_dir(&out).unwrap().ok());
    // A pull run again fetches only what is not there or wrong.
    std::fs::remove_file(out.join("cameras/0.idx")).unwrap();
    std::fs::write(out.join("take.json"), b"{}").unwrap();
    let again = lightstage_store::pull::pull_take_from(&b, &url, &out, 4).unwrap();
    assert_eq!(
        (again.objects_fetched, again.objects_kept),
        (2, again.objects - 2)
    );
    assert!(lightstage_store::verify::verify_dir(&out).unwrap().ok());

    // Other bytes of the same length through the store: verify names the key.
    let raw = std::fs::read(dir.join("cameras/1.raw")).unwrap();
    let mut other = raw.clone();
    other[0] ^= 0xff;
    b.block_on(async {
        b.store()
            .put(
                &ObjectPath::from("p/t3/cameras/1.raw"),
                PutPayload::from(other),
            )
            .await
            .unwrap();
    })
    .unwrap();
    let v = lightstage_store::verify::verify_bucket(&b, &url).unwrap();
    assert_eq!(v.bad.len(), 1, "{v:?}");
    assert_eq!(v.bad[0].key, "cameras/1.raw");
    assert!(v.bad[0].problem.contains("SHA-256"), "{v:?}");
    // The local copy: a flipped byte is caught too.
    std::fs::write(out.join("steps.jsonl"), b"x").unwrap();
    let v = lightstage_store::verify::verify_dir(&out).unwrap();
    assert_eq!(
        v.bad.iter().map(|x| x.key.as_str()).collect::<Vec<_>>(),
        ["steps.jsonl"]
    );
    // A pull of the changed object refuses it and leaves no file under its name.
    std::fs::remove_file(out.join("cameras/1.raw")).unwrap();
    let err = lightstage_store::pull::pull_take_from(&b, &url, &out, 4).unwrap_err();
    assert!(matches!(err, StoreError::Checksum { .. }), "{err}");
    assert!(!out.join("cameras/1.raw").exists());
    assert!(!out.join("cameras/1.raw.pulling").exists());
}

#[test]
fn readers_refuse_a_prefix_without_objects_json() {
    let b = Arc::new(bucket());
    for url in ["s3://mem/nothing/t", "s3://mem/t"] {
        let err = open_take_in(b.clone(), &S3Url::parse(url).unwrap()).unwrap_err();
        assert!(matches!(err, StoreError::Incomplete { .. }), "{err}");
        assert!(err.to_string().contains("no objects.json"), "{err}");
    }
}

#[test]
fn the_blocking_api_works_where_another_runtime_is_entered() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write_take(tmp.path(), "rt", &[0], &[0], TakeState::Complete);
    let b = bucket();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .build()
        .unwrap();
    // Inside an async task and on the blocking pool, as an offload might call it.
    assert_eq!(rt.block_on(async { b.head("x") }).unwrap(), None);
    let b = Arc::new(b);
    let pushed = {
        let b = b.clone();
        rt.block_on(async move {
            tokio::task::spawn_blocking(move || {
                push_take_to(
                    &b,
                    &dir,
                    &S3Url::parse("s3://mem").unwrap(),
                    &PushOptions::default(),
                )
            })
            .await
            .unwrap()
        })
    };
    assert!(pushed.unwrap().finalized);
    assert!(b.head("rt/objects.json").unwrap().is_some());
}
