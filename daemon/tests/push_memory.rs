//! The push's memory bound, measured where it matters: the resident memory
//! of a `lightstage take push` process sending a take a dozen times its
//! bound to a real S3 server (Garage on 127.0.0.1:
//! `tests/garage/start-garage.sh`, then `. /tmp/lightstage-garage/env`).
//! `store/tests/memory.rs` checks the budget's own counter against
//! object_store's `InMemory`; a buffer that is not granted from the budget
//! (a copy in the HTTP client, a whole file read for hashing, a pool that
//! keeps growing) passes that test and fails this one.
//!
//! The figure is the child's peak RSS as the kernel counts it, `ru_maxrss`
//! of getrusage(RUSAGE_CHILDREN) once the child is reaped (exact, not
//! sampled). That covers every child this process has waited for, so this
//! file holds one test and its only children are the two pushes: the
//! reading before the first must be 0, and after each push it is the
//! largest peak so far.
//!
//! Without Garage's settings in the environment the test skips with a
//! message; with `CI` set it fails instead.

use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{SystemTime, UNIX_EPOCH};

use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength,
    TakeManifest, TakeState,
};
use lightstage_store::{Bucket, S3Url};
use object_store::ObjectStoreExt;
use object_store::path::Path as ObjectPath;
use serde_json::Value;

const MIB: u64 = 1 << 20;
/// `--max-memory-mib` of both pushes.
const BOUND_MIB: u64 = 32;
/// `--concurrency`: 32 MiB over 4 requests, 8 MiB parts.
const CONCURRENCY: &str = "4";
/// The big take: 12 camera files of 32 MiB, 384 MiB, 12 times the bound.
const FILES: u32 = 12;
const FILE_BYTES: u64 = 32 * MIB;
/// What the peak may exceed the baseline by beyond the bound: the
/// allocator's rounding and free lists, the HTTP client's buffers and
/// connections, the blocking pool's threads. One part's worth; measured
/// here, the peak was 31.7 MiB above the baseline, within the bound itself
/// (docs/storage.md, "Measured"). A whole file held for hashing, a copy
/// per request or reading ahead of the requests exceed it many times.
const MARGIN_MIB: u64 = 8;

/// The bucket, or `None` (a skip) when Garage's settings are not in the
/// environment; with `CI` set that is a failure.
fn bucket_name() -> Option<String> {
    let bucket = std::env::var("LIGHTSTAGE_S3_BUCKET")
        .ok()
        .filter(|b| !b.is_empty());
    let endpoint = std::env::var("AWS_ENDPOINT_URL")
        .ok()
        .filter(|b| !b.is_empty());
    if let (Some(bucket), Some(_)) = (bucket, endpoint) {
        return Some(bucket);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "CI is set but Garage is not: run tests/garage/start-garage.sh and source /tmp/lightstage-garage/env"
    );
    eprintln!(
        "skipped: no Garage (run tests/garage/start-garage.sh and source /tmp/lightstage-garage/env)"
    );
    None
}

/// The largest peak RSS of the children reaped so far, KiB.
fn children_max_rss_kib() -> u64 {
    use nix::sys::resource::{UsageWho, getrusage};
    let usage = getrusage(UsageWho::RUSAGE_CHILDREN).expect("getrusage");
    u64::try_from(usage.max_rss()).expect("ru_maxrss is not negative")
}

/// A finished take of `files` camera files of `file_bytes` each, of
/// pseudo-random bytes (nothing compresses and no two MiB are alike, so
/// Garage neither compresses nor deduplicates them).
fn make_take(root: &Path, take_id: &str, files: u32, file_bytes: u64) -> PathBuf {
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 40,
        cameras: 4,
        ..SimDomeSpec::default()
    });
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(6),
    );
    config.photosensitivity_acknowledged = true;
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: take_id.into(),
        state: TakeState::Complete,
        reason: None,
        created_unix_ns: 0,
        updated_unix_ns: 0,
        software_version: "push_memory test".into(),
        plan: Plan::new(&dome, &config).unwrap().summarize().unwrap(),
        config,
        calibration: dome,
        cameras: vec![],
        frames_planned: 6,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    let dir = root.join(take_id);
    std::fs::create_dir_all(dir.join("cameras")).unwrap();
    std::fs::write(
        dir.join("take.json"),
        serde_json::to_vec(&manifest).unwrap(),
    )
    .unwrap();
    let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ u64::from(files);
    let chunk_bytes = file_bytes.min(MIB) as usize;
    let mut chunk = vec![0u8; chunk_bytes];
    for f in 0..files {
        let file = std::fs::File::create(dir.join(format!("cameras/{f}.raw"))).unwrap();
        for k in 0..file_bytes.div_ceil(chunk_bytes as u64) {
            for w in chunk.chunks_mut(8) {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                w.copy_from_slice(&state.to_le_bytes()[..w.len()]);
            }
            file.write_all_at(&chunk, k * chunk_bytes as u64).unwrap();
        }
    }
    dir
}

/// `lightstage take push` in a child process, reaped; its summary.
fn push(take: &Path, dest: &S3Url) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["take", "push"])
        .arg(take)
        .arg(dest.to_string())
        .args(["--max-memory-mib", &BOUND_MIB.to_string()])
        .args(["--concurrency", CONCURRENCY])
        .output()
        .expect("lightstage runs");
    assert!(
        out.status.success(),
        "push {}: {}",
        take.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the push prints its summary")
}

/// Deletes every object under the prefix when dropped, so a run (passed
/// or failed) leaves no 384 MiB behind in the test server.
struct Cleanup {
    bucket: Bucket,
    prefix: String,
}

impl Drop for Cleanup {
    fn drop(&mut self) {
        let Ok(keys) = self.bucket.list(&self.prefix) else {
            return;
        };
        let store = self.bucket.store().clone();
        let _ = self.bucket.block_on(async move {
            for (key, _) in keys {
                let _ = store.delete(&ObjectPath::from(key.as_str())).await;
            }
        });
    }
}

#[test]
fn a_push_process_peak_rss_stays_within_its_baseline_plus_the_bound_on_a_take_12_times_larger() {
    let Some(bucket_name) = bucket_name() else {
        return;
    };
    assert_eq!(
        children_max_rss_kib(),
        0,
        "a child was reaped before the pushes: the figures would not be theirs"
    );
    let tmp = tempfile::tempdir().unwrap();
    let small = make_take(tmp.path(), "rss-small", 1, 64 << 10);
    let big = make_take(tmp.path(), "rss-big", FILES, FILE_BYTES);
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    let dest = S3Url::parse(&format!(
        "s3://{bucket_name}/tests/push-memory-{}-{nanos}",
        std::process::id()
    ))
    .unwrap();
    let _cleanup = Cleanup {
        bucket: Bucket::from_env(&bucket_name).unwrap(),
        prefix: dest.prefix.clone(),
    };

    // The baseline: the same binary and flags pushing a 64 KiB take (the
    // runtime, the client, the listing, the manifests; one small buffer).
    let s = push(&small, &dest);
    assert_eq!(s["finalized"], true, "{s}");
    let baseline_kib = children_max_rss_kib();
    assert!(baseline_kib > 0, "no peak RSS for the baseline push");

    let s = push(&big, &dest);
    assert_eq!(s["finalized"], true, "{s}");
    let peak_kib = children_max_rss_kib();
    let take_bytes = s["bytes_total"].as_u64().unwrap();
    let bound = BOUND_MIB * MIB;
    assert_eq!(take_bytes, u64::from(FILES) * FILE_BYTES + take_json(&big));
    assert_eq!(s["objects_sent"], s["objects"], "{s}");
    assert_eq!(s["part_bytes"], 8 * MIB, "{s}");
    let limit_kib = baseline_kib + (bound + MARGIN_MIB * MIB) / 1024;
    eprintln!(
        "take {:.0} MiB, bound {BOUND_MIB} MiB ({CONCURRENCY} requests, 8 MiB parts): \
         peak RSS {:.1} MiB (baseline push {:.1} MiB, so {:.1} MiB above it; \
         budget counter {:.1} MiB); limit {:.1} MiB = baseline + bound + {MARGIN_MIB} MiB",
        take_bytes as f64 / MIB as f64,
        peak_kib as f64 / 1024.0,
        baseline_kib as f64 / 1024.0,
        peak_kib.saturating_sub(baseline_kib) as f64 / 1024.0,
        s["peak_buffer_bytes"].as_u64().unwrap() as f64 / MIB as f64,
        limit_kib as f64 / 1024.0,
    );
    assert!(
        take_bytes > 10 * bound,
        "the take must dwarf the bound: {take_bytes} bytes"
    );
    assert!(
        peak_kib <= limit_kib,
        "the push held {:.1} MiB at its peak: more than its baseline {:.1} MiB + the {BOUND_MIB} MiB bound + {MARGIN_MIB} MiB",
        peak_kib as f64 / 1024.0,
        baseline_kib as f64 / 1024.0
    );
}

fn take_json(dir: &Path) -> u64 {
    std::fs::metadata(dir.join("take.json")).unwrap().len()
}
