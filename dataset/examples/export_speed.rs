//! Export time per full-size frame (2668 x 4096 BayerRG8) for each image
//! format and demosaic: `cargo run --release -p lightstage-dataset
//! --example export_speed [FRAMES]`. Prints the median over the frames of
//! each configuration, measured in this run.

use std::collections::BTreeMap;
use std::time::Instant;

use lightstage_dataset::demosaic::{Method, demosaic};
use lightstage_dataset::export::{DemosaicChoice, ExportOptions, ImageFormat, export_goliath};
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, PatternKind, PatternSpec, PatternTableEntry, PixelFormat,
    PlanSummary, SessionConfig, SimDomeSpec, StepKind, StepRecord, TakeLength, TakeManifest,
    TakeState,
};
use lightstage_take::{FrameIndex, FrameSlot, TakeWriter};

fn main() {
    let frames: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 12,
        cameras: 1,
        ..SimDomeSpec::default()
    });
    let cam = &dome.cameras[0];
    let (w, h) = (cam.width as usize, cam.height as usize);
    let config = SessionConfig::new(
        PatternSpec::new(PatternKind::Olat, 1),
        TakeLength::Frames(frames),
    );
    let plan = PlanSummary {
        pattern: "olat".into(),
        seed: 0,
        frames,
        fps: 90.0,
        duration_s: frames as f64 / 90.0,
        fully_lit_every: 0,
        cycle_frames: 12,
        cycle_s: 12.0 / 90.0,
        patterns_per_cycle: 12,
        cycles_complete: 0,
        lights: 12,
        strata: 1,
        stratum_sizes: vec![12],
        rank: 12,
        light_use_min: 0,
        light_use_max: 1,
        light_uses: BTreeMap::new(),
        mean_consecutive_angle_deg: 0.0,
        mean_random_pair_angle_deg: 0.0,
        consecutive_spread_ratio: 0.0,
        same_stratum_repeats: 0,
        flash_hz: 0.0,
        peak_power_w: 0.0,
        mean_power_w: 0.0,
        max_rolling_power_w: 0.0,
        max_led_duty: 0.0,
        warnings: Vec::new(),
        statistics_frames: frames,
        limits_checked: lightstage_schemas::LimitsChecked::Walk,
        bound_peak_power_w: 0.0,
        bound_rolling_power_w: 0.0,
        bound_led_duty: 0.0,
    };
    let root = tempfile::tempdir().expect("a temporary directory");
    let manifest = TakeManifest {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: "speed".into(),
        state: TakeState::Complete,
        reason: None,
        created_unix_ns: 0,
        updated_unix_ns: 0,
        software_version: "bench".into(),
        config,
        plan,
        calibration: dome.clone(),
        cameras: vec![0],
        frames_planned: frames,
        frames_journaled: frames,
        trigger: None,
        outcome: None,
        tombstone: None,
    };
    let mut take = TakeWriter::create(root.path(), manifest).expect("take");
    take.write_pattern_table(&[PatternTableEntry {
        index: 0,
        kind: StepKind::FullyLit,
        stratum: None,
        lights: (0..12).collect(),
        levels: vec![0.25; 12],
    }])
    .expect("patterns");
    // A textured mosaic: smooth gradients plus a fine checker, like skin
    // under noise, so PNG does not compress it to nothing.
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    for f in 0..frames {
        let raw: Vec<u8> = (0..w * h)
            .map(|i| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let (x, y) = (i % w, i / w);
                (4 + (x * 200 / w + y * 40 / h) % 230 + (state % 8) as usize) as u8
            })
            .collect();
        let entry = FrameIndex {
            frame: f,
            block_id: f,
            device_timestamp_ns: 0,
            trigger_counter: Some(f as u32),
            slot: FrameSlot::Ok,
        };
        take.camera(0)
            .expect("camera")
            .write_frame(&entry, &raw)
            .expect("frame");
        take.append_step(&StepRecord {
            frame: f,
            t_ns: f * 11_111_111,
            pattern: 0,
            cameras: BTreeMap::from([(0, CameraFrameStatus::Ok)]),
            ok: None,
            t_source: None,
        })
        .expect("step");
    }
    take.sync().expect("sync");
    println!("{w} x {h} BayerRG8, {frames} frames, one camera; median ms per frame");
    let mosaic: Vec<f32> = (0..w * h).map(|i| (i % 251) as f32).collect();
    for (method, name) in [
        (Method::Bilinear, "bilinear"),
        (Method::MalvarHeCutler, "mhc"),
    ] {
        let t = Instant::now();
        demosaic(&mosaic, w, h, PixelFormat::BayerRG8, method).expect("demosaic");
        println!(
            "demosaic {name:>9} alone: {:>8.0} ms",
            t.elapsed().as_secs_f64() * 1e3
        );
    }
    for (image, name, demosaic, dname) in [
        (ImageFormat::Png8, "png", DemosaicChoice::None, "none"),
        (
            ImageFormat::Png8,
            "png",
            DemosaicChoice::Bilinear,
            "bilinear",
        ),
        (
            ImageFormat::Png8,
            "png",
            DemosaicChoice::MalvarHeCutler,
            "mhc",
        ),
        (
            ImageFormat::Png16,
            "png16",
            DemosaicChoice::MalvarHeCutler,
            "mhc",
        ),
        (
            ImageFormat::Exr,
            "exr",
            DemosaicChoice::MalvarHeCutler,
            "mhc",
        ),
    ] {
        {
            let mut per_frame = Vec::new();
            for f in 0..frames {
                let out = root.path().join(format!("out-{name}-{dname}-{f}"));
                let options = ExportOptions {
                    frames: lightstage_dataset::export::FrameRange {
                        start: f,
                        end: Some(f + 1),
                    },
                    image,
                    demosaic,
                    ..ExportOptions::default()
                };
                let t = Instant::now();
                export_goliath(take.dir(), &out, &options).expect("export");
                per_frame.push(t.elapsed().as_secs_f64() * 1e3);
                let bytes = std::fs::metadata(out.join("image/cam0.zip"))
                    .map(|m| m.len())
                    .unwrap_or(0);
                if f == 0 {
                    print!("{name:>6} {dname:>9}: {:>6.1} MB/frame", bytes as f64 / 1e6);
                }
                std::fs::remove_dir_all(&out).expect("cleanup");
            }
            per_frame.sort_by(f64::total_cmp);
            println!("  {:>8.0} ms", per_frame[per_frame.len() / 2]);
        }
    }
}
