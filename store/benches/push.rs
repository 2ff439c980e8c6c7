//! Push throughput and memory against a real S3 server (Garage on
//! loopback: `tests/garage/start-garage.sh`, `. /tmp/lightstage-garage/env`).
//!
//! 1. Throughput: a take of 4 x 32 MiB camera files, pushed by
//!    `push_take_to` (hash pass, HEAD, parallel multipart parts, manifests)
//!    against a plain sequential upload of the same bytes by the same client
//!    (one object after the other, one part after the other, same part
//!    size), alternating, in the same run. Goal: ratio >= 0.9.
//! 2. Memory: a take of 12 x 32 MiB (384 MiB) pushed with a 32 MiB bound
//!    while a thread samples the process's RSS every 20 ms.
//!
//! Without the server's settings it prints a message and exits 0. The last
//! line, `BENCH_JSON {...}`, carries the figures.

use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength,
    TakeManifest, TakeState,
};
use lightstage_store::push::{PushOptions, push_take_to};
use lightstage_store::{Bucket, S3Url};
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStoreExt, PutPayload};

const MIB: u64 = 1 << 20;
const ROUNDS: usize = 5;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn spread(v: &[f64]) -> (f64, f64) {
    let min = v.iter().copied().fold(f64::INFINITY, f64::min);
    let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (min, max)
}

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

/// A finished take with `files` camera files of `file_bytes` each
/// (pseudo-random bytes, so nothing compresses).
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
        software_version: "bench".into(),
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
    let mut chunk = vec![0u8; MIB as usize];
    for f in 0..files {
        let file = std::fs::File::create(dir.join(format!("cameras/{f}.raw"))).unwrap();
        for k in 0..file_bytes / MIB {
            for w in chunk.chunks_mut(8) {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                w.copy_from_slice(&state.to_le_bytes());
            }
            file.write_all_at(&chunk, k * MIB).unwrap();
        }
    }
    dir
}

fn unique(prefix: &str) -> String {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    format!("bench/{prefix}-{}-{nanos}", std::process::id())
}

/// One object after the other, one part after the other, `part_bytes`
/// each: what a plain sequential uploader does with the same client.
fn sequential_upload(bucket: &Bucket, dir: &Path, prefix: &str, part_bytes: u64) -> u64 {
    let mut total = 0u64;
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir.join("cameras"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files.push(dir.join("take.json"));
    for path in files {
        let key = format!("{prefix}/{}", path.file_name().unwrap().to_str().unwrap());
        let file = std::fs::File::open(&path).unwrap();
        let len = file.metadata().unwrap().len();
        bucket
            .block_on(async {
                let store = bucket.store();
                let location = ObjectPath::from(key.as_str());
                if len <= part_bytes {
                    let mut buf = vec![0u8; len as usize];
                    file.read_exact_at(&mut buf, 0).unwrap();
                    store.put(&location, PutPayload::from(buf)).await.unwrap();
                    return;
                }
                let mut upload = store.put_multipart(&location).await.unwrap();
                let mut offset = 0;
                while offset < len {
                    let n = (len - offset).min(part_bytes);
                    let mut buf = vec![0u8; n as usize];
                    file.read_exact_at(&mut buf, offset).unwrap();
                    upload.put_part(PutPayload::from(buf)).await.unwrap();
                    offset += n;
                }
                upload.complete().await.unwrap();
            })
            .unwrap();
        total += len;
    }
    total
}

fn main() {
    let Ok(bucket_name) = std::env::var("LIGHTSTAGE_S3_BUCKET") else {
        println!(
            "push bench: skipped: no Garage (tests/garage/start-garage.sh, then . /tmp/lightstage-garage/env)"
        );
        return;
    };
    let bucket = Bucket::from_env(&bucket_name).unwrap();
    let root = tempfile::tempdir_in(
        std::env::var("LIGHTSTAGE_BENCH_DIR")
            .unwrap_or_else(|_| std::env::temp_dir().display().to_string()),
    )
    .unwrap();

    // 1. Throughput.
    let small = make_take(root.path(), "tput", 4, 32 * MIB);
    let opts = PushOptions::default();
    let part_bytes =
        lightstage_store::budget::MemoryPlan::new(opts.max_memory_bytes, opts.concurrency)
            .unwrap()
            .part_bytes;
    let (mut push_mb_s, mut seq_mb_s, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    println!("round  push MB/s  sequential MB/s  ratio");
    for round in 0..ROUNDS {
        let t = Instant::now();
        let bytes = sequential_upload(&bucket, &small, &unique("seq"), part_bytes);
        let seq = bytes as f64 / t.elapsed().as_secs_f64() / 1e6;
        let dest = S3Url::parse(&format!("s3://{bucket_name}/{}", unique("push"))).unwrap();
        let t = Instant::now();
        let s = push_take_to(&bucket, &small, &dest, &opts).unwrap();
        assert!(s.finalized && s.objects_sent == s.objects);
        let push = s.bytes_total as f64 / t.elapsed().as_secs_f64() / 1e6;
        println!("{round:5}  {push:9.1}  {seq:15.1}  {:5.2}", push / seq);
        push_mb_s.push(push);
        seq_mb_s.push(seq);
        ratios.push(push / seq);
    }
    let (rmin, rmax) = spread(&ratios);
    let (pmin, pmax) = spread(&push_mb_s);
    let (smin, smax) = spread(&seq_mb_s);
    let (push_med, seq_med, ratio_med) = (
        median(&mut push_mb_s),
        median(&mut seq_mb_s),
        median(&mut ratios),
    );
    println!(
        "push {push_med:.1} MB/s [{pmin:.1}, {pmax:.1}], sequential {seq_med:.1} MB/s [{smin:.1}, {smax:.1}], ratio median {ratio_med:.2} [{rmin:.2}, {rmax:.2}] over {ROUNDS} rounds of 128 MiB"
    );
    drop(std::fs::remove_dir_all(&small));

    // 2. Memory over a take 12x the bound.
    let bound = 32 * MIB;
    let big = make_take(root.path(), "mem", 12, 32 * MIB);
    let take_bytes = 12 * 32 * MIB;
    let before_kib = rss_kib();
    let stop = Arc::new(AtomicBool::new(false));
    let sampler = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut samples = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                samples.push(rss_kib());
                std::thread::sleep(Duration::from_millis(20));
            }
            samples
        })
    };
    let dest = S3Url::parse(&format!("s3://{bucket_name}/{}", unique("mem"))).unwrap();
    let t = Instant::now();
    let s = push_take_to(
        &bucket,
        &big,
        &dest,
        &PushOptions {
            max_memory_bytes: bound,
            ..PushOptions::default()
        },
    )
    .unwrap();
    let elapsed = t.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    let samples = sampler.join().unwrap();
    let peak_kib = samples.iter().copied().max().unwrap_or(0);
    let q = samples.len() / 4;
    let first_q = samples[..q.max(1)].iter().copied().max().unwrap_or(0);
    let last_q = samples[samples.len() - q.max(1)..]
        .iter()
        .copied()
        .max()
        .unwrap_or(0);
    println!(
        "memory: {} MiB take, bound {} MiB ({} MiB parts): RSS {} MiB before, peak {} MiB, max of first quarter {} MiB, of last quarter {} MiB ({} samples); buffers peak {} MiB; {:.1} MB/s",
        take_bytes / MIB,
        bound / MIB,
        s.part_bytes / MIB,
        before_kib / 1024,
        peak_kib / 1024,
        first_q / 1024,
        last_q / 1024,
        samples.len(),
        s.peak_buffer_bytes / MIB,
        take_bytes as f64 / elapsed / 1e6,
    );
    println!(
        "BENCH_JSON {}",
        serde_json::json!({
            "push_mb_s": push_med,
            "sequential_mb_s": seq_med,
            "ratio": ratio_med,
            "ratio_min": rmin,
            "ratio_max": rmax,
            "rounds": ROUNDS,
            "memory_take_bytes": take_bytes,
            "memory_bound_bytes": bound,
            "rss_before_kib": before_kib,
            "rss_peak_kib": peak_kib,
            "rss_first_quarter_kib": first_q,
            "rss_last_quarter_kib": last_q,
            "peak_buffer_bytes": s.peak_buffer_bytes,
        })
    );
}
