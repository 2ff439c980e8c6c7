//! `lightstage export` and `lightstage envmap resample`: a real plan's take
//! exported through the binary, env maps through the simulator's EXR, and
//! one-line errors.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

use lightstage_patterns::Plan;
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, EventKind, EventRecord, PatternKind, PatternSpec, Segment,
    SessionConfig, SimDomeSpec, StepRecord, TakeLength, TakeManifest, TakeState,
};
use lightstage_simulator::render::exr::{self as sim_exr, ExrImage};
use lightstage_take::{FrameIndex, FrameSlot, TakeWriter};

fn lightstage(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = lightstage(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn refused(args: &[&str]) -> String {
    let out = lightstage(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "one line: {err:?}");
    err
}

/// A Group-5 take of 30 frames over 40 lights and cameras 0 and 2, with
/// frame 11 of camera 2 missing and a planned segment for frames 20..30.
fn write_take(root: &Path) -> std::path::PathBuf {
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
    config.segments = vec![Segment {
        name: "held-out".into(),
        start_frame: 20,
        end_frame: 30,
    }];
    let plan = Plan::new(&dome, &config).unwrap();
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: "cli-take".into(),
        state: TakeState::Planned,
        reason: None,
        created_unix_ns: 0,
        updated_unix_ns: 0,
        software_version: "lightstage test".into(),
        config: config.clone(),
        plan: plan.summarize().unwrap(),
        calibration: dome.clone(),
        cameras: vec![0, 2],
        frames_planned: 30,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    let mut take = TakeWriter::create(root, manifest).unwrap();
    take.write_pattern_table(&plan.pattern_table()).unwrap();
    for step in plan.steps() {
        let mut cameras = BTreeMap::new();
        for cam in [0u32, 2] {
            let lost = (cam, step.frame) == (2, 11);
            cameras.insert(
                cam,
                if lost {
                    CameraFrameStatus::Missing
                } else {
                    CameraFrameStatus::Ok
                },
            );
            if !lost {
                let entry = FrameIndex {
                    frame: step.frame,
                    block_id: step.frame + 1,
                    device_timestamp_ns: step.t_ns,
                    trigger_counter: Some(step.frame as u32),
                    slot: FrameSlot::Ok,
                };
                let level = 4 + step.lights.len() as u8;
                take.camera(cam)
                    .unwrap()
                    .write_frame(&entry, &[level; 48])
                    .unwrap();
            }
        }
        take.append_step(&StepRecord {
            frame: step.frame,
            t_ns: step.t_ns,
            pattern: step.pattern,
            cameras,
            ok: None,
            t_source: None,
        })
        .unwrap();
    }
    take.append_event(&EventRecord {
        t_ns: 0,
        frame: None,
        kind: EventKind::Fault {
            device: "cam2".into(),
            code: "timeout".into(),
            message: "frame 11".into(),
        },
    })
    .unwrap();
    take.set_state(TakeState::Complete, None).unwrap();
    take.dir().to_owned()
}

#[test]
fn export_writes_the_goliath_layout_and_lists_the_missing_frame() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path());
    let out = root.path().join("export");
    let take_s = take.to_str().unwrap();
    let out_s = out.to_str().unwrap();
    let said = ok(&[
        "export",
        take_s,
        "--out",
        out_s,
        "--demosaic",
        "bilinear",
        "--test-segments",
        "held-out",
    ]);
    assert!(
        said.contains("30 frames, 10 test") && said.contains("59 images, 1 missing"),
        "{said}"
    );
    for file in [
        "camera_calibration.json",
        "capture_meta.json",
        "lights/light_pattern_metadata.json",
        "lights/light_pattern_per_frame.json",
        "lights/fully_lit_neighbors.csv",
        "image/cam0.zip",
        "image/cam2.zip",
        "frame_splits_list.csv",
        "frame_segments_list.csv",
        "missing_frames.csv",
    ] {
        assert!(out.join(file).is_file(), "{file}");
    }
    assert_eq!(
        std::fs::read_to_string(out.join("missing_frames.csv")).unwrap(),
        "frame,camera,reason\n11,2,missing\n"
    );
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("lights/light_pattern_metadata.json")).unwrap(),
    )
    .unwrap();
    // Group-5 over 40 lights: fully lit plus 8 groups of 5.
    let patterns = meta["light_patterns"].as_array().unwrap();
    assert_eq!(patterns.len(), 9);
    assert_eq!(patterns[0]["kind"], "fully_lit");
    assert_eq!(
        patterns[0]["light_index_durations"]
            .as_array()
            .unwrap()
            .len(),
        40
    );
    assert_eq!(
        patterns[3]["light_index_durations"]
            .as_array()
            .unwrap()
            .len(),
        5
    );
    let splits = std::fs::read_to_string(out.join("frame_splits_list.csv")).unwrap();
    assert!(splits.contains("\n19,train\n20,test\n"), "{splits}");

    // Only some cameras and frames, and a directory that now holds files.
    let sub = root.path().join("sub");
    let said = ok(&[
        "export",
        take_s,
        "--out",
        sub.to_str().unwrap(),
        "--cameras",
        "2",
        "--frames",
        "9..12",
        "--image",
        "exr",
        "--demosaic",
        "none",
    ]);
    assert!(said.contains("2 images, 1 missing"), "{said}");
    let err = refused(&["export", take_s, "--out", out_s]);
    assert!(err.contains("not empty"), "{err}");
}

#[test]
fn export_errors_name_the_argument_and_the_limit() {
    let root = tempfile::tempdir().unwrap();
    let take = write_take(root.path());
    let take_s = take.to_str().unwrap();
    let out = root.path().join("e");
    let out_s = out.to_str().unwrap();
    let err = refused(&["export", take_s, "--out", out_s, "--frames", "25..40"]);
    assert!(
        err.contains("--frames 25..40: the take journaled frames 0..30"),
        "{err}"
    );
    let err = refused(&["export", take_s, "--out", out_s, "--cameras", "1"]);
    assert!(
        err.contains("camera 1 is not recorded") && err.contains("[0, 2]"),
        "{err}"
    );
    let err = refused(&["export", take_s, "--out", out_s, "--frames", "7..3"]);
    assert!(err.contains("--frames") && err.contains("A < B"), "{err}");
    let err = refused(&["export", take_s, "--out", out_s, "--image", "jpeg"]);
    assert!(err.contains("--image") && err.contains("png"), "{err}");
    let err = refused(&["export", take_s, "--out", out_s, "--full-duration", "0"]);
    assert!(err.contains("--full-duration"), "{err}");
    let err = refused(&["export", take_s, "--out", out_s, "--test-segments", "nope"]);
    assert!(err.contains("held-out"), "{err}");
    assert!(!out.exists(), "a refused export writes nothing");
}

/// A 16 x 8 map from the simulator's (uncompressed) EXR writer: a sky of
/// 1 and one bright texel.
fn sim_envmap(path: &Path, bad: bool) {
    let (w, h) = (16u32, 8u32);
    let mut r = vec![1.0f32; (w * h) as usize];
    r[2 * 16 + 5] = 1000.0;
    if bad {
        r[3] = f32::NAN;
        r[4] = -1.0;
    }
    let img = ExrImage {
        width: w,
        height: h,
        channels: vec![
            ("B".into(), vec![0.5; (w * h) as usize]),
            ("G".into(), vec![1.0; (w * h) as usize]),
            ("R".into(), r),
        ],
    };
    std::fs::write(path, sim_exr::encode(&img).unwrap()).unwrap();
}

/// Reads an EXR through the one reader (the dataset's, over the `exr` crate).
fn read_exr(bytes: &[u8]) -> ExrImage {
    let c = lightstage_dataset::openexr::decode_channels(bytes).unwrap();
    ExrImage {
        width: c.width as u32,
        height: c.height as u32,
        channels: c.channels,
    }
}

fn energy(img: &ExrImage, channel: &str) -> f64 {
    let (w, h) = (img.width as usize, img.height as usize);
    let v = img.channel(channel).unwrap();
    (0..h)
        .map(|row| {
            let top = std::f64::consts::PI * row as f64 / h as f64;
            let bottom = std::f64::consts::PI * (row + 1) as f64 / h as f64;
            let omega = 2.0 * std::f64::consts::PI / w as f64 * (top.cos() - bottom.cos());
            v[row * w..(row + 1) * w]
                .iter()
                .map(|&x| f64::from(x) * omega)
                .sum::<f64>()
        })
        .sum()
}

#[test]
fn envmap_resample_reads_the_simulators_exr_and_preserves_energy() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("sky.exr");
    sim_envmap(&input, false);
    let source = read_exr(&std::fs::read(&input).unwrap());
    let out = dir.path().join("small.exr");
    let (i, o) = (input.to_str().unwrap(), out.to_str().unwrap());
    let said = ok(&[
        "envmap", "resample", i, "--height", "4", "--width", "8", "--out", o,
    ]);
    assert!(said.contains("16x8") && said.contains("8x4"), "{said}");
    // The output reads with the simulator's own reader, so `sim render
    // --envmap` takes it.
    let small = read_exr(&std::fs::read(&out).unwrap());
    assert_eq!((small.width, small.height), (8, 4));
    for c in ["R", "G", "B"] {
        let (a, b) = (energy(&source, c), energy(&small, c));
        assert!((a - b).abs() < 1e-4 * a, "{c}: {a} vs {b}");
    }

    // Normalized: mean-channel energy becomes alpha.
    ok(&[
        "envmap",
        "resample",
        i,
        "--height",
        "4",
        "--width",
        "8",
        "--rotate",
        "90,-20",
        "--normalize",
        "8",
        "--out",
        o,
    ]);
    let n = read_exr(&std::fs::read(&out).unwrap());
    let mean = (energy(&n, "R") + energy(&n, "G") + energy(&n, "B")) / 3.0;
    assert!((mean - 8.0).abs() < 1e-3, "{mean}");
}

#[test]
fn envmap_resample_refuses_bad_texels_unless_sanitized_and_bad_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("bad.exr");
    sim_envmap(&input, true);
    let out = dir.path().join("o.exr");
    let (i, o) = (input.to_str().unwrap(), out.to_str().unwrap());
    let err = refused(&[
        "envmap", "resample", i, "--height", "4", "--width", "8", "--out", o,
    ]);
    assert!(
        err.contains("2 texels are NaN, infinite or negative"),
        "{err}"
    );
    assert!(!out.exists());
    let res = lightstage(&[
        "envmap",
        "resample",
        i,
        "--height",
        "4",
        "--width",
        "8",
        "--sanitize",
        "--out",
        o,
    ]);
    assert!(res.status.success());
    assert!(String::from_utf8_lossy(&res.stderr).contains("sanitized 2 texel channels"));
    let img = read_exr(&std::fs::read(&out).unwrap());
    assert!(
        img.channel("R")
            .unwrap()
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
    );

    let err = refused(&[
        "envmap", "resample", i, "--height", "0", "--width", "8", "--out", o,
    ]);
    assert!(
        err.contains("--height") && err.contains("1..=16384"),
        "{err}"
    );
    let err = refused(&[
        "envmap", "resample", i, "--height", "4", "--width", "8", "--rotate", "400,0", "--out", o,
    ]);
    assert!(err.contains("--rotate") && err.contains("0..=360"), "{err}");
    let err = refused(&[
        "envmap",
        "resample",
        i,
        "--height",
        "4",
        "--width",
        "8",
        "--normalize",
        "3",
        "--out",
        o,
    ]);
    assert!(
        err.contains("--normalize") && err.contains("6..=12"),
        "{err}"
    );
    let err = refused(&[
        "envmap",
        "resample",
        i,
        "--height",
        "4",
        "--width",
        "8",
        "--out",
        dir.path().join("o.png").to_str().unwrap(),
    ]);
    assert!(err.contains("must end in .exr"), "{err}");
    let err = refused(&[
        "envmap",
        "resample",
        dir.path().join("x.tif").to_str().unwrap(),
        "--height",
        "4",
        "--width",
        "8",
        "--out",
        o,
    ]);
    assert!(err.contains("expected .exr or .hdr"), "{err}");
}

/// The simulator's frames through the export: black level off, PFNC pattern
/// right, scale right. With noise off a sensor value is `round(black +
/// radiance x k)`, so at each Bayer site the exported channel of that site's
/// colour is `radiance x k / 255` to within half a DN.
#[test]
fn simulated_frames_export_to_their_linear_radiance() {
    use lightstage_dataset::openexr;
    use lightstage_simulator::render::{Renderer, SensorConfig, SubjectConfig};

    let mut dome = DomeCalibration::simulated(&SimDomeSpec::default());
    // The take's cameras at 1/64 of the sensor, as the renderer's CI scale.
    for c in &mut dome.cameras {
        let (w, h) = (
            (f64::from(c.width) / 64.0).round(),
            (f64::from(c.height) / 64.0).round(),
        );
        let (sx, sy) = (w / f64::from(c.width), h / f64::from(c.height));
        c.k[0][0] *= sx;
        c.k[0][1] *= sx;
        c.k[0][2] *= sx;
        c.k[1][1] *= sy;
        c.k[1][2] *= sy;
        (c.width, c.height) = (w as u32, h as u32);
    }
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 10),
        TakeLength::Frames(4),
    );
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).unwrap();
    let cams = [70u32, 100];
    let root = tempfile::tempdir().unwrap();
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: "sim-take".into(),
        state: TakeState::Planned,
        reason: None,
        created_unix_ns: 0,
        updated_unix_ns: 0,
        software_version: "lightstage test".into(),
        config: config.clone(),
        plan: plan.summarize().unwrap(),
        calibration: dome.clone(),
        cameras: cams.to_vec(),
        frames_planned: 4,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    let mut take = TakeWriter::create(root.path(), manifest).unwrap();
    take.write_pattern_table(&plan.pattern_table()).unwrap();
    let renderer = Renderer::new(&dome, SubjectConfig::static_neutral(), 1.0).unwrap();
    let sensor = SensorConfig {
        noise: false,
        ..SensorConfig::default()
    };
    assert_eq!(sensor.black_level_dn, dome.cameras[0].black_level_dn);
    let mut linear = BTreeMap::new();
    for step in plan.steps() {
        let lights: Vec<(u32, f32)> = step
            .lights
            .iter()
            .copied()
            .zip(step.levels.clone())
            .collect();
        for cam in cams {
            let img = renderer.render_linear(cam, &lights, step.t_ns).unwrap();
            let raw = renderer.expose(cam, &img, &sensor).unwrap();
            let entry = FrameIndex {
                frame: step.frame,
                block_id: step.frame,
                device_timestamp_ns: step.t_ns,
                trigger_counter: Some(step.frame as u32),
                slot: FrameSlot::Ok,
            };
            take.camera(cam).unwrap().write_frame(&entry, &raw).unwrap();
            linear.insert((cam, step.frame), img);
        }
        take.append_step(&StepRecord {
            frame: step.frame,
            t_ns: step.t_ns,
            pattern: step.pattern,
            cameras: cams.iter().map(|&c| (c, CameraFrameStatus::Ok)).collect(),
            ok: None,
            t_source: None,
        })
        .unwrap();
    }
    take.set_state(TakeState::Complete, None).unwrap();
    let out = root.path().join("export");
    ok(&[
        "export",
        take.dir().to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--image",
        "exr",
        "--demosaic",
        "mhc",
    ]);
    let k = sensor.exposure_us * sensor.electrons_per_unit_us * 255.0 / sensor.full_well_e;
    let zip = std::fs::read(out.join("image/cam70.zip")).unwrap();
    let mut checked = 0;
    let mut lit = 0;
    for frame in 0..4u64 {
        let name = format!("cam70/{frame:06}.exr");
        let at = zip
            .windows(name.len())
            .position(|w| w == name.as_bytes())
            .expect("entry present");
        // Stored entry: the data follows the name (no extra field here).
        let size = u32::from_le_bytes(zip[at - 12..at - 8].try_into().unwrap()) as usize;
        let img = openexr::decode_rgb(&zip[at + name.len()..at + name.len() + size]).unwrap();
        let truth = &linear[&(70, frame)];
        assert_eq!(
            (img.width as u32, img.height as u32),
            (truth.width, truth.height)
        );
        for y in 0..img.height {
            for x in 0..img.width {
                // BayerRG8: R G / G B.
                let c = [[0usize, 1], [1, 2]][y % 2][x % 2];
                let want = f64::from(truth.get(x as u32, y as u32)[c]) * k;
                if want + 4.0 >= 254.5 {
                    continue; // clipped
                }
                let got = f64::from(img.pixels[y * img.width + x][c]) * 255.0;
                assert!(
                    (got - want).abs() <= 0.5 + 1e-3,
                    "frame {frame} ({x}, {y}) channel {c}: {got} vs {want}"
                );
                checked += 1;
                lit += usize::from(want > 2.0);
            }
        }
    }
    assert!(checked > 4 * 42 * 64 * 9 / 10, "{checked}");
    assert!(lit > 1000, "the subject is lit: {lit}");
}

#[test]
fn envmap_resample_reads_radiance_hdr() {
    let hdr = Path::new(env!("CARGO_MANIFEST_DIR")).join("../dataset/tests/data/hdr/sky_rle.hdr");
    let source = lightstage_dataset::envmap::read_hdr(&std::fs::read(&hdr).unwrap()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sky.exr");
    ok(&[
        "envmap",
        "resample",
        hdr.to_str().unwrap(),
        "--height",
        "4",
        "--width",
        "8",
        "--out",
        out.to_str().unwrap(),
    ]);
    let small = read_exr(&std::fs::read(&out).unwrap());
    assert_eq!((small.width, small.height), (8, 4));
    let e = source.energy();
    for (k, c) in ["R", "G", "B"].into_iter().enumerate() {
        let got = energy(&small, c);
        assert!(
            (got - e[k]).abs() <= 1e-4 * e[k].abs().max(1e-9),
            "{c}: {got} vs {}",
            e[k]
        );
    }
}

/// An OLAT take of a 12-light dome whose camera 0 has a black level of
/// 10 DN in the calibration; every frame is flat at 30 DN.
fn write_olat_take(root: &Path) -> std::path::PathBuf {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 12,
        cameras: 1,
        ..SimDomeSpec::default()
    });
    for c in &mut dome.cameras {
        (c.width, c.height) = (8, 6);
        c.black_level_dn = 10.0;
    }
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Olat, 1),
        TakeLength::Frames(20),
    );
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).unwrap();
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: "olat-take".into(),
        state: TakeState::Planned,
        reason: None,
        created_unix_ns: 0,
        updated_unix_ns: 0,
        software_version: "lightstage test".into(),
        config,
        plan: plan.summarize().unwrap(),
        calibration: dome,
        cameras: vec![0],
        frames_planned: 20,
        frames_journaled: 0,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    let mut take = TakeWriter::create(root, manifest).unwrap();
    take.write_pattern_table(&plan.pattern_table()).unwrap();
    for step in plan.steps() {
        let entry = FrameIndex {
            frame: step.frame,
            block_id: step.frame + 1,
            device_timestamp_ns: step.t_ns,
            trigger_counter: Some(step.frame as u32),
            slot: FrameSlot::Ok,
        };
        take.camera(0)
            .unwrap()
            .write_frame(&entry, &[30; 48])
            .unwrap();
        take.append_step(&StepRecord {
            frame: step.frame,
            t_ns: step.t_ns,
            pattern: step.pattern,
            cameras: BTreeMap::from([(0, CameraFrameStatus::Ok)]),
            ok: None,
            t_source: None,
        })
        .unwrap();
    }
    take.set_state(TakeState::Complete, None).unwrap();
    take.dir().to_owned()
}

#[test]
fn olat_subtracts_the_calibrations_black_level_unless_told_otherwise() {
    let root = tempfile::tempdir().unwrap();
    let take = write_olat_take(root.path());
    let take = take.to_str().unwrap();
    let first_sample = |out: &Path| {
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("olat.json")).unwrap()).unwrap();
        let file = manifest["lights"][0]["file"].as_str().unwrap().to_owned();
        read_exr(&std::fs::read(out.join(file)).unwrap())
            .channel("G")
            .unwrap()[0]
    };
    let by_default = root.path().join("default");
    ok(&[
        "olat",
        take,
        "--camera",
        "0",
        "--out",
        by_default.to_str().unwrap(),
    ]);
    let told = root.path().join("told");
    ok(&[
        "olat",
        take,
        "--camera",
        "0",
        "--black-level-dn",
        "4",
        "--out",
        told.to_str().unwrap(),
    ]);
    // (30 - 10) / level against (30 - 4) / level: the level cancels.
    let ratio = first_sample(&by_default) / first_sample(&told);
    assert!((ratio - 20.0 / 26.0).abs() < 1e-5, "ratio {ratio}");
}

#[test]
fn olat_names_a_camera_the_takes_calibration_does_not_have() {
    let root = tempfile::tempdir().unwrap();
    let take = write_olat_take(root.path());
    let out = root.path().join("out");
    let err = refused(&[
        "olat",
        take.to_str().unwrap(),
        "--camera",
        "7",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        err.contains("--camera 7: not in the take's calibration"),
        "{err}"
    );
    assert!(!out.exists(), "nothing is written");
}
