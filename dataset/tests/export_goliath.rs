//! The Goliath export of a take written with `TakeWriter`: a known mosaic,
//! holes, a journal gap and segment marks, checked file by file and read
//! back by a Python standard-library script that reads the way Goliath's
//! loader does.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use lightstage_dataset::export::{
    DemosaicChoice, ExportError, ExportOptions, FrameRange, ImageFormat, MissingReason,
    export_goliath,
};
use lightstage_dataset::openexr;
use lightstage_dataset::zip::{ZipWriter, crc32};
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, EventKind, EventRecord, PatternKind, PatternSpec,
    PatternTableEntry, PixelFormat, PlanSummary, SessionConfig, SimDomeSpec, StepKind, StepRecord,
    TakeLength, TakeManifest, TakeState,
};
use lightstage_take::{FrameIndex, FrameSlot, TakeError, TakeWriter};
use serde_json::Value;

const W: u32 = 6;
const H: u32 = 4;
const BLACK: f64 = 4.0;
const FRAMES: u64 = 10;
/// Frame 8 has no step record: a gap in the journal.
const GAP: u64 = 8;

/// The flat colour of frame `f` above the black level.
fn colour(f: u64) -> [u8; 3] {
    [10 + f as u8, 20 + f as u8, 30 + 2 * f as u8]
}

/// A BayerRG8 mosaic of `colour(f)` plus the black level.
fn mosaic(f: u64) -> Vec<u8> {
    let c = colour(f).map(|v| v + BLACK as u8);
    (0..H)
        .flat_map(|y| (0..W).map(move |x| (x, y)))
        .map(|(x, y)| match (y % 2, x % 2) {
            (0, 0) => c[0],
            (1, 1) => c[2],
            _ => c[1],
        })
        .collect()
}

fn pattern_of(f: u64) -> u32 {
    if f.is_multiple_of(3) {
        0
    } else {
        1 + (f % 4) as u32
    }
}

fn table() -> Vec<PatternTableEntry> {
    let mut t = vec![PatternTableEntry {
        index: 0,
        kind: StepKind::FullyLit,
        stratum: None,
        lights: (0..12).collect(),
        levels: vec![0.25; 12],
    }];
    for g in 0..4u32 {
        t.push(PatternTableEntry {
            index: g + 1,
            kind: StepKind::Pattern,
            stratum: Some(g),
            lights: (3 * g..3 * g + 3).collect(),
            levels: vec![1.0, 0.5, 0.1],
        });
    }
    t
}

fn summary(config: &SessionConfig) -> PlanSummary {
    PlanSummary {
        pattern: "group3".into(),
        seed: config.seed,
        frames: FRAMES,
        fps: 90.0,
        duration_s: FRAMES as f64 / 90.0,
        fully_lit_every: 3,
        cycle_frames: 6,
        cycle_s: 6.0 / 90.0,
        patterns_per_cycle: 4,
        cycles_complete: 1,
        lights: 12,
        strata: 4,
        stratum_sizes: vec![3; 4],
        rank: 4,
        light_use_min: 1,
        light_use_max: 2,
        light_uses: BTreeMap::new(),
        mean_consecutive_angle_deg: 0.0,
        mean_random_pair_angle_deg: 0.0,
        consecutive_spread_ratio: 0.0,
        same_stratum_repeats: 0,
        flash_hz: 30.0,
        peak_power_w: 1.0,
        mean_power_w: 1.0,
        max_rolling_power_w: 1.0,
        max_led_duty: 0.1,
        warnings: Vec::new(),
        statistics_frames: FRAMES,
        limits_checked: lightstage_schemas::LimitsChecked::Walk,
        bound_peak_power_w: 0.0,
        bound_rolling_power_w: 0.0,
        bound_led_duty: 0.0,
    }
}

fn dome() -> DomeCalibration {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 12,
        cameras: 3,
        ..SimDomeSpec::default()
    });
    for c in &mut dome.cameras {
        (c.width, c.height) = (W, H);
        c.black_level_dn = BLACK;
    }
    dome.cameras[2].white_balance = [1.5, 1.0, 2.0];
    dome
}

/// Writes the take: cameras 0 and 2; camera 0 lacks frame 7 (a hole in
/// its index), camera 2's step record says frame 4 is missing, frame 8 is
/// never journaled. Segments: `warmup` 0..3, `sentence-1` from the frame
/// of t = frame 5's time (no frame in the event) to the end.
fn write_take(root: &Path, patterns: bool) -> PathBuf {
    let dome = dome();
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 3),
        TakeLength::Frames(FRAMES),
    );
    config.photosensitivity_acknowledged = true;
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: "take-1".into(),
        state: TakeState::Planned,
        reason: None,
        created_unix_ns: 0,
        updated_unix_ns: 0,
        software_version: "lightstage test".into(),
        plan: summary(&config),
        config,
        calibration: dome,
        cameras: vec![0, 2],
        frames_planned: FRAMES,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    let mut take = TakeWriter::create(root, manifest).unwrap();
    if patterns {
        take.write_pattern_table(&table()).unwrap();
    }
    let t_ns = |f: u64| f * 11_111_111;
    for f in (0..FRAMES).filter(|&f| f != GAP) {
        for cam in [0u32, 2] {
            if (cam, f) == (0, 7) || (cam, f) == (2, 4) {
                continue;
            }
            let entry = FrameIndex {
                frame: f,
                block_id: f + 1,
                device_timestamp_ns: t_ns(f),
                trigger_counter: Some(f as u32),
                slot: FrameSlot::Ok,
            };
            take.camera(cam)
                .unwrap()
                .write_frame(&entry, &mosaic(f))
                .unwrap();
        }
        let cameras = BTreeMap::from([
            (0, CameraFrameStatus::Ok),
            (
                2,
                if f == 4 {
                    CameraFrameStatus::Missing
                } else {
                    CameraFrameStatus::Ok
                },
            ),
        ]);
        take.append_step(&StepRecord {
            frame: f,
            t_ns: t_ns(f),
            pattern: pattern_of(f),
            cameras,
            ok: None,
            t_source: None,
        })
        .unwrap();
    }
    let event = |t_ns, frame, kind| EventRecord { t_ns, frame, kind };
    let start = |name: &str| EventKind::SegmentStart { name: name.into() };
    take.append_event(&event(0, Some(0), start("warmup")))
        .unwrap();
    take.append_event(&event(
        t_ns(3),
        Some(3),
        EventKind::SegmentEnd {
            name: "warmup".into(),
        },
    ))
    .unwrap();
    take.append_event(&event(t_ns(5) + 5, None, start("sentence-1")))
        .unwrap();
    take.set_state(TakeState::Complete, None).unwrap();
    take.dir().to_owned()
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn goliath_read(export: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/goliath_read.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(export)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "goliath_read.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The stored entries of a ZIP, by walking its local headers.
fn stored_entries(zip: &[u8]) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut pos = 0;
    let u16_at = |i: usize| u16::from_le_bytes([zip[i], zip[i + 1]]) as usize;
    let u32_at = |i: usize| u32::from_le_bytes(zip[i..i + 4].try_into().unwrap()) as usize;
    while u32_at(pos) == 0x0403_4b50 {
        let size = u32_at(pos + 18);
        let (name_len, extra_len) = (u16_at(pos + 26), u16_at(pos + 28));
        let name = String::from_utf8(zip[pos + 30..pos + 30 + name_len].to_vec()).unwrap();
        let data_at = pos + 30 + name_len + extra_len;
        out.insert(name, zip[data_at..data_at + size].to_vec());
        pos = data_at + size;
    }
    out
}

#[test]
fn a_take_exports_file_by_file_as_goliath_reads_it() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), true);
    let out = root.path().join("export");
    let summary = export_goliath(&take, &out, &ExportOptions::default()).unwrap();
    assert_eq!(summary.cameras, vec![0, 2]);
    assert_eq!(summary.frames, 9);
    // 9 frames x 2 cameras, less frame 7 of camera 0 and frame 4 of camera 2.
    assert_eq!(summary.images, 16);
    assert_eq!(summary.test_frames, 4);
    let missing: Vec<_> = summary
        .missing
        .iter()
        .map(|m| (m.frame, m.camera, m.reason))
        .collect();
    assert_eq!(
        missing,
        vec![
            (4, 2, MissingReason::Missing),
            (7, 0, MissingReason::NotWritten),
            (8, 0, MissingReason::NotJournaled),
            (8, 2, MissingReason::NotJournaled),
        ]
    );
    assert_eq!(
        std::fs::read_to_string(out.join("missing_frames.csv")).unwrap(),
        "frame,camera,reason\n4,2,missing\n7,0,not_written\n8,0,not_journaled\n8,2,not_journaled\n"
    );

    // camera_calibration.json: K and T transposed, principal point to
    // integer pixel centres.
    let dome = dome();
    let calib = read_json(&out.join("camera_calibration.json"));
    let krt = calib["KRT"].as_array().unwrap();
    assert_eq!(krt.len(), 2);
    let c2 = &krt[1];
    assert_eq!(c2["cameraId"], "2");
    assert_eq!(c2["projectionModel"], "Pinhole");
    assert_eq!(c2["distortionModel"], "RadialAndTangential");
    let cam = dome.camera(2).unwrap();
    assert_eq!(c2["K"][2][0].as_f64().unwrap(), cam.k[0][2] - 0.5);
    assert_eq!(c2["K"][0][0].as_f64().unwrap(), cam.k[0][0]);
    assert_eq!(c2["T"][3][1].as_f64().unwrap(), cam.camera_from_world[1][3]);
    assert_eq!(c2["T"][0][1].as_f64().unwrap(), cam.camera_from_world[1][0]);
    assert_eq!(c2["distortion"].as_array().unwrap().len(), 5);

    let meta = read_json(&out.join("lights/light_pattern_metadata.json"));
    assert_eq!(meta["full_duration"], 5555);
    assert_eq!(meta["light_positions"].as_array().unwrap().len(), 12);
    assert_eq!(meta["light_patterns"][0]["kind"], "fully_lit");
    assert_eq!(
        meta["light_patterns"][0]["light_index_durations"][5][1],
        1389
    );
    assert_eq!(
        meta["light_patterns"][2]["light_index_durations"],
        serde_json::json!([[3, 5555], [4, 2778], [5, 556]])
    );
    let per_frame = read_json(&out.join("lights/light_pattern_per_frame.json"));
    assert_eq!(per_frame.as_array().unwrap().len(), 9);
    assert_eq!(per_frame[4], serde_json::json!([4, 1]));
    assert_eq!(per_frame[8], serde_json::json!([9, 0]));
    assert_eq!(
        std::fs::read_to_string(out.join("frame_segments_list.csv")).unwrap(),
        "frame,segment_name\n0,warmup\n1,warmup\n2,warmup\n5,sentence-1\n6,sentence-1\n7,sentence-1\n9,sentence-1\n"
    );
    let capture = read_json(&out.join("capture_meta.json"));
    assert_eq!(capture["missing_frames"], 4);
    assert_eq!(capture["frames_with_missing_images"], 3);
    assert_eq!(capture["fps"], 90.0);
    assert_eq!(capture["conventions"]["units"], "mm");
    assert_eq!(
        capture["camera_sensors"]["2"]["white_balance"],
        serde_json::json!([1.5, 1.0, 2.0])
    );
    assert_eq!(capture["image"]["white_balance_applied"], false);

    // The reading side, in Python, as Goliath's loader reads.
    let report = goliath_read(&out);
    assert_eq!(report["splits"]["test"], serde_json::json!([5, 6, 7, 9]));
    assert_eq!(
        report["splits"]["train"],
        serde_json::json!([0, 1, 2, 3, 4])
    );
    assert_eq!(report["fully_lit"], serde_json::json!([0, 3, 6, 9]));
    let lit = report["lights"]["4"].as_array().unwrap();
    assert_eq!(lit.len(), 3);
    assert!((lit[1]["intensity"].as_f64().unwrap() - 0.5).abs() < 1e-4);
    // Pattern 1 lights 0, 1, 2: the second is light index 1.
    let want_pos = dome.lights[1].position_mm;
    for k in 0..3 {
        assert_eq!(lit[1]["position"][k].as_f64().unwrap(), want_pos[k]);
    }
    let full = report["lights"]["0"].as_array().unwrap();
    assert_eq!(full.len(), 12);
    assert!((full[0]["intensity"].as_f64().unwrap() - 0.25).abs() < 1.0 / 5555.0);
    // campos from the transposed T is the camera centre.
    let campos = &report["cameras"]["2"]["campos"];
    for k in 0..3 {
        assert!((campos[k].as_f64().unwrap() - cam.position_mm()[k]).abs() < 1e-6);
    }
    assert_eq!(
        report["neighbors"][1],
        serde_json::json!([1, 0, 3, 1.0 / 3.0])
    );
    // Frame 7 -> 9: frame 8 is not journaled, and 9 is the next fully lit.
    assert_eq!(
        report["neighbors"][7],
        serde_json::json!([7, 6, 9, 1.0 / 3.0])
    );
    let cam0 = report["images"]["0"].as_object().unwrap();
    assert_eq!(cam0.len(), 8);
    assert!(!cam0.contains_key("cam0/000007.png"));
    assert!(report["images"]["2"].get("cam2/000004.png").is_none());
    let img = &cam0["cam0/000005.png"];
    assert_eq!(
        (img["width"].as_u64(), img["height"].as_u64()),
        (Some(6), Some(4))
    );
    assert_eq!(img["bit_depth"], 8);
    // Black level off, demosaiced (a flat colour comes back exactly).
    let want = colour(5);
    for px in img["pixels"].as_array().unwrap() {
        assert_eq!(px, &serde_json::json!(want), "{px}");
    }
}

#[test]
fn a_frame_range_camera_subset_and_exr_images_export_linear_floats() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), true);
    let out = root.path().join("exr");
    let options = ExportOptions {
        cameras: Some(vec![2]),
        frames: "2..=5".parse::<FrameRange>().unwrap(),
        image: ImageFormat::Exr,
        demosaic: DemosaicChoice::Bilinear,
        test_segments: Some(vec!["warmup".into()]),
        ..ExportOptions::default()
    };
    let summary = export_goliath(&take, &out, &options).unwrap();
    assert_eq!((summary.frames, summary.images), (4, 3));
    assert_eq!(summary.test_frames, 1); // frame 2 of warmup 0..3
    assert!(!out.join("image/cam0.zip").exists());
    let entries = stored_entries(&std::fs::read(out.join("image/cam2.zip")).unwrap());
    let names: Vec<&str> = entries.keys().map(String::as_str).collect();
    assert_eq!(
        names,
        ["cam2/000002.exr", "cam2/000003.exr", "cam2/000005.exr"]
    );
    let img = openexr::decode_rgb(&entries["cam2/000003.exr"]).unwrap();
    let want = colour(3).map(|v| f32::from(v) / 255.0);
    assert!(img.pixels.iter().all(|p| *p == want), "{:?}", img.pixels[0]);
    let report = goliath_read(&out);
    assert_eq!(report["images"]["2"]["cam2/000005.exr"]["magic_ok"], true);
    assert_eq!(report["splits"]["test"], serde_json::json!([2]));

    // The raw mosaic as one 16-bit channel, scaled by 257.
    let out = root.path().join("mosaic");
    let options = ExportOptions {
        cameras: Some(vec![0]),
        frames: "1".parse().unwrap(),
        image: ImageFormat::Png16,
        demosaic: DemosaicChoice::None,
        ..ExportOptions::default()
    };
    export_goliath(&take, &out, &options).unwrap();
    let report = goliath_read(&out);
    let img = &report["images"]["0"]["cam0/000001.png"];
    assert_eq!(
        (img["channels"].as_u64(), img["bit_depth"].as_u64()),
        (Some(1), Some(16))
    );
    let c = colour(1);
    assert_eq!(img["pixels"][0], serde_json::json!([u32::from(c[0]) * 257]));
    assert_eq!(img["pixels"][1], serde_json::json!([u32::from(c[1]) * 257]));
    assert_eq!(img["pixels"][7], serde_json::json!([u32::from(c[2]) * 257]));
}

#[test]
fn bad_requests_are_typed_errors_naming_the_limit() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), true);
    let run = |name: &str, options: ExportOptions| {
        export_goliath(&take, &root.path().join(name), &options).unwrap_err()
    };
    let e = run(
        "a",
        ExportOptions {
            cameras: Some(vec![1]),
            ..ExportOptions::default()
        },
    );
    assert!(
        matches!(e, ExportError::UnknownCamera { camera: 1, .. }),
        "{e}"
    );
    let e = run(
        "b",
        ExportOptions {
            frames: "5..20".parse().unwrap(),
            ..ExportOptions::default()
        },
    );
    assert_eq!(
        e.to_string(),
        "--frames 5..20: the take journaled frames 0..10"
    );
    let e = run(
        "c",
        ExportOptions {
            test_segments: Some(vec!["nope".into()]),
            ..ExportOptions::default()
        },
    );
    assert!(e.to_string().contains("warmup, sentence-1"), "{e}");
    let e = run(
        "d",
        ExportOptions {
            full_duration: 0,
            ..ExportOptions::default()
        },
    );
    assert!(matches!(e, ExportError::FullDuration(0)));
    // Never merged into a directory that holds something.
    let busy = root.path().join("busy");
    std::fs::create_dir(&busy).unwrap();
    std::fs::write(busy.join("x"), b"").unwrap();
    let e = export_goliath(&take, &busy, &ExportOptions::default()).unwrap_err();
    assert!(matches!(e, ExportError::OutNotEmpty { .. }), "{e}");

    // A take without its pattern table cannot say which lights were lit.
    let other = tempfile::tempdir().unwrap();
    let bare = write_take(other.path(), false);
    let e =
        export_goliath(&bare, &other.path().join("out"), &ExportOptions::default()).unwrap_err();
    assert!(
        matches!(e, ExportError::Take(TakeError::NoPatternTable { .. })),
        "{e}"
    );
    assert_eq!(PixelFormat::BayerRG8, dome().cameras[0].pixel_format);
}

#[test]
fn pythons_zipfile_reads_our_archives_classic_and_zip64() {
    let dir = tempfile::tempdir().unwrap();
    let data: Vec<(String, Vec<u8>)> = (0..5)
        .map(|i| {
            (
                format!("cam7/{i:06}.png"),
                (0..i * 1000).map(|b| (b * 31 % 251) as u8).collect(),
            )
        })
        .collect();
    for (name, force) in [("classic.zip", false), ("zip64.zip", true)] {
        let path = dir.path().join(name);
        let file = std::fs::File::create(&path).unwrap();
        let mut zip = ZipWriter::new(file).unwrap();
        if force {
            zip = zip.force_zip64();
        }
        for (entry, bytes) in &data {
            zip.add(entry, bytes).unwrap();
        }
        zip.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let has_zip64_end = bytes.windows(4).any(|w| w == 0x0606_4b50u32.to_le_bytes());
        assert_eq!(has_zip64_end, force, "{name}");
        let script = r#"
import sys, zipfile, zlib
with zipfile.ZipFile(sys.argv[1]) as zf:
    assert zf.testzip() is None
    for info in zf.infolist():
        assert info.compress_type == zipfile.ZIP_STORED
        print(info.filename, info.file_size, zlib.crc32(zf.read(info)))
"#;
        let out = Command::new("python3")
            .args(["-c", script])
            .arg(&path)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let lines: Vec<String> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(str::to_owned)
            .collect();
        assert_eq!(lines.len(), 5, "{name}");
        // Names, sizes, and the CRC Python computes over the bytes it read.
        for ((entry, bytes), line) in data.iter().zip(&lines) {
            assert_eq!(
                line,
                &format!("{entry} {} {}", bytes.len(), crc32(bytes)),
                "{name}"
            );
        }
    }
}

#[test]
fn entries_past_4_gib_get_zip64_records_without_forcing() {
    use std::io::{Seek, SeekFrom};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.zip");
    let mut file = std::fs::File::create(&path).unwrap();
    // A sparse 4.5 GiB prefix: the entries' offsets overflow 32 bits.
    let prefix = 4_500_000_000u64;
    file.seek(SeekFrom::Start(prefix)).unwrap();
    let mut zip = ZipWriter::new(file).unwrap();
    zip.add("cam1/000000.png", b"first").unwrap();
    zip.add("cam1/000001.png", b"second").unwrap();
    zip.finish().unwrap();
    let script = r#"
import sys, zipfile
with zipfile.ZipFile(sys.argv[1]) as zf:
    for info in zf.infolist():
        print(info.filename, info.header_offset, zf.read(info).decode())
"#;
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(
        text,
        format!(
            "cam1/000000.png {prefix} first\ncam1/000001.png {} second\n",
            prefix + 30 + 15 + 5
        )
    );
}

#[test]
fn a_journal_line_past_the_plan_is_refused_not_walked_to() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path(), true);
    // One more line, at the last frame number there is: before, the export
    // listed every frame up to it as missing (and `frame + 1` overflowed).
    let mut journal = std::fs::OpenOptions::new()
        .append(true)
        .open(take.join("steps.jsonl"))
        .unwrap();
    use std::io::Write;
    writeln!(
        journal,
        r#"{{"frame": {}, "t_ns": 0, "pattern": 0, "cameras": {{}}}}"#,
        u64::MAX
    )
    .unwrap();
    let e = export_goliath(&take, &root.path().join("out"), &ExportOptions::default()).unwrap_err();
    assert!(
        matches!(
            e,
            ExportError::JournalFrame {
                frame: u64::MAX,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("planned frames (0.."), "{e}");
}

/// Every file under `dir` by relative path, with its bytes.
fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn stages_in_any_order_and_repeated_give_the_bytes_of_one_call() {
    use lightstage_dataset::dest::LocalDest;
    use lightstage_dataset::export::{PreparedExport, prepare_export};
    use lightstage_take::{MultiPartTake, PartSources};
    let root = tempfile::tempdir().unwrap();
    let take_dir = write_take(root.path(), true);
    let whole = root.path().join("whole");
    export_goliath(&take_dir, &whole, &ExportOptions::default()).unwrap();
    let take = MultiPartTake::open(&take_dir, &PartSources::default()).unwrap();
    let options = ExportOptions::default();
    let prepared: PreparedExport<'_> = prepare_export(&take, &options).unwrap();
    let staged = root.path().join("staged");
    let dest = LocalDest::new(&staged);
    let cameras = prepared.cameras().to_vec();
    assert_eq!(cameras, vec![0, 2]);
    // The last camera first; the first twice (the second run finds its marker).
    let second = prepared.run_camera_task(&dest, 2).unwrap();
    assert!(!second.already_done);
    assert!(!prepared.run_camera_task(&dest, 0).unwrap().already_done);
    let again = prepared.run_camera_task(&dest, 0).unwrap();
    assert!(again.already_done, "a done task does nothing");
    assert!(staged.join(".tasks/cam0.json").exists());
    let summary = prepared.finish(&dest, &[]).unwrap().expect("finished now");
    assert_eq!(summary.cameras, cameras);
    assert_eq!(tree(&whole), tree(&staged), "the same files, byte for byte");
    // A finish run again changes nothing.
    assert!(prepared.finish(&dest, &[]).unwrap().is_none());
    assert_eq!(tree(&whole), tree(&staged));
}

#[test]
fn finish_refuses_unfinished_cameras_and_records_failed_ones() {
    use lightstage_dataset::dest::LocalDest;
    use lightstage_dataset::export::prepare_export;
    use lightstage_take::{MultiPartTake, PartSources};
    let root = tempfile::tempdir().unwrap();
    let take_dir = write_take(root.path(), true);
    let take = MultiPartTake::open(&take_dir, &PartSources::default()).unwrap();
    let options = ExportOptions::default();
    let prepared = prepare_export(&take, &options).unwrap();
    let out = root.path().join("out");
    let dest = LocalDest::new(&out);
    prepared.run_camera_task(&dest, 0).unwrap();
    let e = prepared.finish(&dest, &[]).unwrap_err();
    assert!(matches!(e, ExportError::Unfinished { .. }), "{e}");
    assert!(e.to_string().contains("[2]"), "{e}");
    assert!(!out.join("capture_meta.json").exists());
    let e = prepared.finish(&dest, &[7]).unwrap_err();
    assert!(
        matches!(e, ExportError::NotExported { camera: 7, .. }),
        "{e}"
    );
    let summary = prepared.finish(&dest, &[2]).unwrap().unwrap();
    let failed: Vec<_> = summary
        .missing
        .iter()
        .filter(|m| m.reason == MissingReason::TaskFailed)
        .collect();
    // Every exported frame of camera 2 (the journal's gap is not_journaled).
    assert_eq!(failed.len() as u64, FRAMES - 1);
    assert!(failed.iter().all(|m| m.camera == 2));
    let meta = read_json(&out.join("capture_meta.json"));
    assert_eq!(meta["failed_cameras"], serde_json::json!(["2"]));
    assert!(!out.join("image/cam2.zip").exists());
    assert!(!out.join(".tasks").exists());
}
