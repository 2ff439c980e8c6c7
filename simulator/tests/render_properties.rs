//! Properties of image formation: linearity, noise statistics, latched
//! patterns, the camera model, ground truth files and the extremes.

use std::sync::Arc;

use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, Light, PatternKind, PatternSpec, PixelFormat, SessionConfig, SimDomeSpec,
    StepKind, TakeLength,
};
use lightstage_simulator::latched::{LatchedChannel, LatchedLog};
use lightstage_simulator::render::vec::V3;
use lightstage_simulator::render::{
    EnvMap, LIGHT_INTENSITY, LinearImage, MIN_LIGHT_DISTANCE_MM, RenderError, Renderer,
    SensorConfig, SubjectConfig, expose, exr,
};

/// Tests render at 1/32 (83x128): enough pixels for statistics, and fast.
const TEST_SCALE: f64 = 1.0 / 32.0;

fn dome() -> DomeCalibration {
    DomeCalibration::simulated(&SimDomeSpec::default())
}

/// The camera nearest the subject's line of sight.
fn front(dome: &DomeCalibration) -> u32 {
    dome.cameras
        .iter()
        .max_by(|a, b| a.position_mm()[2].total_cmp(&b.position_mm()[2]))
        .unwrap()
        .id
}

/// The `k` lights nearest direction `dir`.
fn nearest(dome: &DomeCalibration, dir: [f64; 3], k: usize) -> Vec<u32> {
    let mut v: Vec<(f64, u32)> = dome
        .lights
        .iter()
        .map(|l| {
            let p = l.position_mm;
            let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            (-(p[0] * dir[0] + p[1] * dir[1] + p[2] * dir[2]) / n, l.id)
        })
        .collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    v.iter().take(k).map(|p| p.1).collect()
}

fn at(ids: &[u32], level: f32) -> Vec<(u32, f32)> {
    ids.iter().map(|&i| (i, level)).collect()
}

fn assert_close(a: &LinearImage, b: &LinearImage, rel: f32) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let max = b.rgb.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(max > 0.0, "a black image proves nothing");
    for (i, (x, y)) in a.rgb.iter().zip(&b.rgb).enumerate() {
        assert!(
            (x - y).abs() <= rel * max,
            "value {i}: {x} vs {y} (max {max})"
        );
    }
}

#[test]
fn the_image_of_a_union_of_light_sets_is_the_sum_of_their_images() {
    let dome = dome();
    let cam = front(&dome);
    for subject in [SubjectConfig::static_neutral(), SubjectConfig::moving()] {
        let r = Renderer::new(&dome, subject, TEST_SCALE).unwrap();
        let a = at(&nearest(&dome, [0.7, 0.3, 0.6], 5), 0.8);
        let b = at(&nearest(&dome, [-0.6, 0.5, 0.6], 7), 0.3);
        let t = 700_000_000;
        let union: Vec<(u32, f32)> = a.iter().chain(&b).copied().collect();
        let ia = r.render_linear(cam, &a, t).unwrap();
        let ib = r.render_linear(cam, &b, t).unwrap();
        let iu = r.render_linear(cam, &union, t).unwrap();
        assert_close(&iu, &ia.add(&ib).unwrap(), 1e-5);
        // Levels scale linearly too, and a zero level adds nothing.
        let half = r.render_linear(cam, &at(&nearest(&dome, [0.7, 0.3, 0.6], 5), 0.4), t);
        let mut doubled = half.unwrap();
        doubled.rgb.iter_mut().for_each(|v| *v *= 2.0);
        assert_close(&doubled, &ia, 1e-5);
        let mut with_zero = a.clone();
        with_zero.push((b[0].0, 0.0));
        assert_eq!(r.render_linear(cam, &with_zero, t).unwrap(), ia);
    }
}

#[test]
fn fully_lit_frames_from_the_memo_equal_a_fresh_render_bit_for_bit() {
    let dome = dome();
    let cam = front(&dome);
    let all: Vec<(u32, f32)> = dome.lights.iter().map(|l| (l.id, 0.25)).collect();
    let r = Renderer::new(&dome, SubjectConfig::static_neutral(), 1.0 / 64.0).unwrap();
    let first = r.render_linear(cam, &all, 0).unwrap();
    let olat = r.render_linear(cam, &[(5, 1.0)], 11_111_111).unwrap();
    let again = r.render_linear(cam, &all, 33_333_333).unwrap();
    assert_eq!(first, again);
    let fresh = Renderer::new(&dome, SubjectConfig::static_neutral(), 1.0 / 64.0).unwrap();
    assert_eq!(fresh.render_linear(cam, &all, 0).unwrap(), first);
    assert_ne!(olat, first);
    // One light fewer is a different frame, not the remembered one.
    let fewer = r.render_linear(cam, &all[1..], 0).unwrap();
    assert_ne!(fewer, first);
}

/// Per-pixel mean and SNR over many noisy exposures of one linear image.
fn snr_per_pixel(img: &LinearImage, sensor: &SensorConfig, runs: u64) -> Vec<(f64, f64)> {
    let n = img.pixel_count();
    let mut sum = vec![0.0f64; n];
    let mut sq = vec![0.0f64; n];
    for seed in 0..runs {
        let m = expose(
            img,
            PixelFormat::BayerRG8,
            &SensorConfig { seed, ..*sensor },
        )
        .unwrap();
        for (i, v) in m.iter().enumerate() {
            let s = f64::from(*v) - sensor.black_level_dn;
            sum[i] += s;
            sq[i] += s * s;
        }
    }
    (0..n)
        .map(|i| {
            let mean = sum[i] / runs as f64;
            let var = sq[i] / runs as f64 - mean * mean;
            (mean, mean / var.max(1e-12).sqrt())
        })
        .collect()
}

#[test]
fn a_group_of_five_has_about_sqrt_five_times_the_snr_of_one_light() {
    let dome = dome();
    let cam = front(&dome);
    let r = Renderer::new(&dome, SubjectConfig::static_neutral(), TEST_SCALE).unwrap();
    let group = nearest(&dome, [0.2, 0.3, 0.9], 5);
    let olat = r.render_linear(cam, &[(group[0], 1.0)], 0).unwrap();
    let g5 = r.render_linear(cam, &at(&group, 1.0), 0).unwrap();
    // 0.25 DN per electron, a deep well: shot noise dominates, nothing clips.
    let sensor = SensorConfig {
        full_well_e: 1e6,
        gain_db: 20.0 * (0.25f64 * 1e6 / 255.0).log10(),
        read_noise_e: 2.0,
        black_level_dn: 4.0,
        ..SensorConfig::default()
    };
    let e_per_unit = sensor.exposure_us * sensor.electrons_per_unit_us;
    let so = snr_per_pixel(&olat, &sensor, 200);
    let sg = snr_per_pixel(&g5, &sensor, 200);
    let (mut measured, mut model, mut signal, mut n) = (0.0, 0.0, 0.0, 0);
    for i in 0..olat.pixel_count() {
        let (x, y) = (i % olat.width as usize, i / olat.width as usize);
        let ch = [0, 1, 1, 2][(y & 1) * 2 + (x & 1)];
        let eo = f64::from(olat.rgb[i * 3 + ch]) * e_per_unit;
        let eg = f64::from(g5.rgb[i * 3 + ch]) * e_per_unit;
        if eo < 150.0 || eg * 0.25 > 240.0 {
            continue;
        }
        let snr = |e: f64| e / (e + 4.0 + 1.0 / 12.0 / 0.0625).sqrt();
        measured += sg[i].1 / so[i].1;
        model += snr(eg) / snr(eo);
        signal += eg / eo;
        n += 1;
    }
    assert!(n > 200, "{n} usable pixels");
    let (measured, model, signal) = (measured / n as f64, model / n as f64, signal / n as f64);
    // The five neighbours of a light give 3-7 times its signal here...
    assert!((3.0..7.0).contains(&signal), "signal ratio {signal}");
    // ...and the SNR grows as the square root of the signal.
    assert!(
        (measured / model - 1.0).abs() < 0.05,
        "SNR ratio {measured}, model {model}"
    );
    assert!(
        (measured - signal.sqrt()).abs() < 0.1 * signal.sqrt(),
        "{measured} vs sqrt {signal}"
    );
}

/// Latches `lights` at `level` on edge `trigger`, as the boards record it.
fn latch(dome: &DomeCalibration, log: &LatchedLog, trigger: u64, lights: &[u32], level: f32) {
    let channels = dome.lights.iter().map(|l: &Light| LatchedChannel {
        light: Some(l.id),
        bus: l.bus,
        address: l.address as u8,
        channel: l.channel as u8,
        level: if lights.contains(&l.id) {
            (level * 65535.0).round() as u16
        } else {
            0
        },
    });
    log.record_bus(trigger, 0, channels, []);
}

#[test]
fn a_frame_latched_under_the_wrong_pattern_looks_wrong() {
    let dome = dome();
    let cam = front(&dome);
    let mut cfg = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(9),
    );
    cfg.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &cfg).unwrap();
    let patterns: Vec<_> = plan
        .steps()
        .filter(|s| s.kind != StepKind::FullyLit)
        .collect();
    let (right, wrong) = (&patterns[0], &patterns[1]);
    let log: Arc<LatchedLog> = LatchedLog::new();
    // Trigger 1 latched what the plan meant; trigger 2 latched the next
    // pattern where the first was due (a slipped step).
    latch(&dome, &log, 1, &right.lights, right.levels[0]);
    latch(&dome, &log, 2, &wrong.lights, wrong.levels[0]);
    let r = Renderer::new(&dome, SubjectConfig::static_neutral(), TEST_SCALE).unwrap();
    let sensor = SensorConfig {
        gain_db: 12.0,
        ..SensorConfig::default()
    };
    let expected = r
        .expose(
            cam,
            &r.render_linear(
                cam,
                &right
                    .lights
                    .iter()
                    .copied()
                    .zip(right.levels.iter().copied())
                    .collect::<Vec<_>>(),
                right.t_ns,
            )
            .unwrap(),
            &SensorConfig {
                noise: false,
                ..sensor
            },
        )
        .unwrap();
    let mad = |frame: &[u8]| {
        frame
            .iter()
            .zip(&expected)
            .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
            .sum::<f64>()
            / frame.len() as f64
    };
    let good = mad(&r
        .capture_latched(cam, &log, 1, right.t_ns, &sensor)
        .unwrap());
    let bad = mad(&r
        .capture_latched(cam, &log, 2, right.t_ns, &sensor)
        .unwrap());
    assert!(
        good < 1.0,
        "the right frame differs by noise only: {good} DN"
    );
    assert!(
        bad > 4.0 * good.max(0.25),
        "wrong {bad} DN vs right {good} DN"
    );
    // What was latched counts, not what was meant: a half-level latch is darker.
    latch(&dome, &log, 3, &right.lights, right.levels[0] * 0.5);
    let half = r.render_latched(cam, &log, 3, 0).unwrap();
    let full = r.render_latched(cam, &log, 1, 0).unwrap();
    let (sh, sf): (f32, f32) = (half.rgb.iter().sum(), full.rgb.iter().sum());
    assert!((sh / sf - 0.5).abs() < 1e-3, "{sh} / {sf}");
}

#[test]
fn noise_is_deterministic_per_seed() {
    let dome = dome();
    let cam = front(&dome);
    let r = Renderer::new(&dome, SubjectConfig::moving(), TEST_SCALE).unwrap();
    let img = r
        .render_linear(cam, &at(&nearest(&dome, [0.0, 0.0, 1.0], 5), 1.0), 5)
        .unwrap();
    let s = SensorConfig {
        gain_db: 10.0,
        seed: 42,
        ..SensorConfig::default()
    };
    let a = r.expose(cam, &img, &s).unwrap();
    assert_eq!(a, r.expose(cam, &img, &s).unwrap());
    assert_ne!(
        a,
        r.expose(cam, &img, &SensorConfig { seed: 43, ..s })
            .unwrap()
    );
    let other = Renderer::new(&dome, SubjectConfig::moving(), TEST_SCALE).unwrap();
    assert_eq!(
        img,
        other
            .render_linear(cam, &at(&nearest(&dome, [0.0, 0.0, 1.0], 5), 1.0), 5)
            .unwrap()
    );
}

#[test]
fn the_mosaic_follows_the_pfnc_name() {
    let mut img = LinearImage::zeros(4, 2);
    for p in img.rgb.chunks_mut(3) {
        p.copy_from_slice(&[1.0, 0.5, 0.25]);
    }
    let s = SensorConfig {
        noise: false,
        black_level_dn: 0.0,
        electrons_per_unit_us: 1.0,
        exposure_us: 20_000.0,
        full_well_e: 20_000.0 * 255.0 / 200.0,
        ..SensorConfig::default()
    };
    let (r, g, b) = (200u8, 100u8, 50u8);
    for (format, cell) in [
        (PixelFormat::BayerRG8, [r, g, g, b]),
        (PixelFormat::BayerGR8, [g, r, b, g]),
        (PixelFormat::BayerGB8, [g, b, r, g]),
        (PixelFormat::BayerBG8, [b, g, g, r]),
    ] {
        let m = expose(&img, format, &s).unwrap();
        assert_eq!([m[0], m[1], m[4], m[5]], cell, "{format:?}");
        assert_eq!([m[2], m[3], m[6], m[7]], cell, "{format:?} repeats");
    }
    assert_eq!(expose(&img, PixelFormat::RGB8, &s).unwrap().len(), 24);
    let mono = expose(&img, PixelFormat::Mono8, &s).unwrap();
    assert_eq!(mono[0], ((1.0f64 + 0.5 + 0.25) / 3.0 * 200.0).round() as u8);
}

#[test]
fn ground_truth_positions_lie_on_their_pixel_rays() {
    let dome = dome();
    let cam = front(&dome);
    let r = Renderer::new(&dome, SubjectConfig::moving(), TEST_SCALE).unwrap();
    let g = r.gbuffer(cam, 250_000_000).unwrap();
    let view = r.camera_view(cam).unwrap();
    let covered: Vec<usize> = (0..g.coverage.len())
        .filter(|&i| g.coverage[i] == 1.0)
        .collect();
    assert!(covered.len() > 1000, "the head fills part of the frame");
    for &i in &covered {
        let p = g.position_mm[i];
        let (u, v) = view.project(V3::new(p[0], p[1], p[2])).unwrap();
        let (x, y) = (
            (i % g.width as usize) as f64 + 0.5,
            (i / g.width as usize) as f64 + 0.5,
        );
        assert!(
            (u - x).abs() < 0.01 && (v - y).abs() < 0.01,
            "pixel {i}: {u},{v} vs {x},{y}"
        );
        let n = g.normal[i];
        assert!(((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt() - 1.0).abs() < 1e-4);
        // Normals face the camera.
        let c = view.centre;
        let to_cam = [c.x - p[0], c.y - p[1], c.z - p[2]];
        assert!(n[0] * to_cam[0] + n[1] * to_cam[1] + n[2] * to_cam[2] > 0.0);
    }
    // The EXR keeps them exactly.
    let back = read_exr(&exr::encode(&g.to_exr()).unwrap());
    assert_eq!(
        back.channel("P.Z").unwrap()[covered[0]],
        g.position_mm[covered[0]][2]
    );
    assert_eq!(back.channel("A").unwrap(), g.coverage.as_slice());
}

#[test]
fn olat_images_round_trip_through_exr_files() {
    let dome = dome();
    let cam = front(&dome);
    let r = Renderer::new(&dome, SubjectConfig::static_neutral(), TEST_SCALE).unwrap();
    let img = r
        .render_linear(cam, &[(nearest(&dome, [0.0, 0.2, 1.0], 1)[0], 1.0)], 0)
        .unwrap();
    let dir = tempfile_dir();
    let path = dir.join("olat.exr");
    img.write_exr(&path).unwrap();
    let back = LinearImage::from_exr(&read_exr(&std::fs::read(&path).unwrap())).unwrap();
    assert_eq!(back, img);
    std::fs::remove_dir_all(dir).unwrap();
}

/// Reads an EXR through the one reader (the dataset's, over the `exr` crate).
fn read_exr(bytes: &[u8]) -> exr::ExrImage {
    let c = lightstage_dataset::openexr::decode_channels(bytes).unwrap();
    exr::ExrImage {
        width: c.width as u32,
        height: c.height as u32,
        channels: c.channels,
    }
}

fn tempfile_dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("render-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn the_environment_map_lights_the_side_the_convention_says() {
    let dome = dome();
    let cam = front(&dome);
    let r = Renderer::new(&dome, SubjectConfig::static_neutral(), TEST_SCALE).unwrap();
    let g = r.gbuffer(cam, 0).unwrap();
    // Light only from u in (0.5, 1): the +x hemisphere, the subject's left.
    let (w, h) = (32u32, 16u32);
    let rgb = (0..w * h)
        .flat_map(|i| if i % w >= w / 2 { [1.0; 3] } else { [0.0; 3] })
        .collect();
    let img = r
        .render_envmap(cam, &EnvMap::new(w, h, rgb).unwrap(), 0)
        .unwrap();
    let (mut left, mut right) = (0.0, 0.0);
    for i in 0..g.coverage.len() {
        if g.coverage[i] == 1.0 && g.normal[i][0].abs() > 0.5 {
            let v = img.rgb[i * 3 + 1];
            if g.normal[i][0] > 0.0 {
                left += v
            } else {
                right += v
            }
        }
    }
    // Mirrored, the ratio would be below 1/3; sides still see a little of
    // the other hemisphere through their y and z tilt.
    assert!(left > 3.0 * right.max(1e-6), "left {left} right {right}");
    // Linear in the map.
    let uni = r
        .render_envmap(cam, &EnvMap::uniform(w, h, [1.0; 3]), 0)
        .unwrap();
    let two = r
        .render_envmap(cam, &EnvMap::uniform(w, h, [2.0; 3]), 0)
        .unwrap();
    let mut doubled = uni.clone();
    doubled.rgb.iter_mut().for_each(|v| *v *= 2.0);
    assert_close(&two, &doubled, 1e-6);
    // Under a uniform sky a surface can reflect no more than it receives.
    let max = uni.rgb.iter().fold(0.0f32, |m, v| m.max(*v));
    assert!(
        uni.rgb.iter().all(|v| v.is_finite() && *v >= 0.0) && max < 1.0,
        "max {max}"
    );
}

fn one_light_dome(position: [f64; 3], normal: [f64; 3]) -> DomeCalibration {
    let mut d = dome();
    let mut l = d.lights[0].clone();
    l.position_mm = position;
    l.normal = normal;
    l.rgb_gain = [1.0; 3];
    d.lights = vec![l];
    d
}

/// The pixel that sees the nose tip, (0, -2, 110), from the front camera.
fn nose_pixel(r: &Renderer, cam: u32) -> (u32, u32) {
    let (u, v) = r
        .camera_view(cam)
        .unwrap()
        .project(V3::new(0.0, -2.0, 110.0))
        .unwrap();
    (u as u32, v as u32)
}

#[test]
fn a_light_almost_touching_the_skin_is_clamped_not_infinite() {
    let base = dome();
    let cam = front(&base);
    let sat = SensorConfig {
        noise: false,
        ..SensorConfig::default()
    };
    // The surface point the nose pixel's centre ray hits, and its normal.
    let probe = Renderer::new(&base, SubjectConfig::static_neutral(), TEST_SCALE).unwrap();
    let (x, y) = nose_pixel(&probe, cam);
    let g = probe.gbuffer(cam, 0).unwrap();
    let i = (y * g.width + x) as usize;
    let (p, n) = (g.position_mm[i], g.normal[i]);
    let mut values = Vec::new();
    for gap_mm in [100.0f32, 10.0, 1.0, 1e-3, 0.0] {
        let pos = std::array::from_fn(|k| f64::from(p[k] + n[k] * gap_mm));
        let d = one_light_dome(pos, n.map(|c| -f64::from(c)));
        let r = Renderer::new(&d, SubjectConfig::static_neutral(), TEST_SCALE).unwrap();
        let img = r.render_linear(cam, &[(d.lights[0].id, 1.0)], 0).unwrap();
        assert!(
            img.rgb.iter().all(|v| v.is_finite() && *v >= 0.0),
            "gap {gap_mm}"
        );
        let bound = LIGHT_INTENSITY / (MIN_LIGHT_DISTANCE_MM * MIN_LIGHT_DISTANCE_MM);
        assert!(img.rgb.iter().all(|v| *v <= bound), "gap {gap_mm}");
        values.push(img.get(x, y)[1]);
        let m = r.expose(cam, &img, &sat).unwrap();
        if gap_mm > 0.0 && gap_mm <= 1.0 {
            assert_eq!(m[i], 255, "gap {gap_mm} saturates");
        }
    }
    // Brighter as it nears, constant inside the clamp, dark when the LED sits
    // in the surface (it faces along the tangent plane).
    assert!(values[0] < values[1] && values[1] < values[2], "{values:?}");
    assert!(
        (values[2] - values[3]).abs() <= 1e-4 * values[2],
        "{values:?}"
    );
    assert_eq!(values[4], 0.0);
}

#[test]
fn light_at_grazing_angles_fades_to_zero_without_artefacts() {
    let base = dome();
    let cam = front(&base);
    let mut prev = f32::INFINITY;
    for deg in [60.0f64, 80.0, 89.0, 89.9, 90.0, 90.5, 120.0] {
        // Around the nose tip's normal (+z), in the y-z plane, 500 mm away.
        let a = deg.to_radians();
        let dir = [0.0, a.sin(), a.cos()];
        let pos = [0.0, -2.0 + 500.0 * dir[1], 110.0 + 500.0 * dir[2]];
        let d = one_light_dome(pos, dir.map(|c| -c));
        let r = Renderer::new(&d, SubjectConfig::static_neutral(), TEST_SCALE).unwrap();
        let img = r.render_linear(cam, &[(d.lights[0].id, 1.0)], 0).unwrap();
        assert!(img.rgb.iter().all(|v| v.is_finite() && *v >= 0.0));
        let (x, y) = nose_pixel(&r, cam);
        let v = img.get(x, y)[1];
        assert!(v <= prev, "{deg} deg: {v} after {prev}");
        if deg >= 90.0 {
            assert_eq!(v, 0.0, "{deg} deg is behind the surface");
        }
        prev = v;
    }
}

#[test]
fn saturation_zero_exposure_and_huge_gain_clip_without_nan_or_panic() {
    let dome = dome();
    let cam = front(&dome);
    let r = Renderer::new(&dome, SubjectConfig::static_neutral(), 1.0 / 64.0).unwrap();
    let img = r
        .render_linear(cam, &at(&nearest(&dome, [0.0, 0.3, 1.0], 10), 1.0), 0)
        .unwrap();
    let g = r.gbuffer(cam, 0).unwrap();
    let lit: Vec<usize> = (0..img.pixel_count())
        .filter(|&i| img.rgb[i * 3..i * 3 + 3].iter().all(|v| *v > 1e-3))
        .collect();
    let dark: Vec<usize> = (0..img.pixel_count())
        .filter(|&i| g.coverage[i] == 0.0)
        .collect();
    assert!(lit.len() > 50 && dark.len() > 50);
    let base = SensorConfig {
        noise: false,
        ..SensorConfig::default()
    };
    // Saturation: a long exposure clips the subject at 255, not wraps.
    let m = r
        .expose(
            cam,
            &img,
            &SensorConfig {
                exposure_us: 1e9,
                ..base
            },
        )
        .unwrap();
    assert!(lit.iter().all(|&i| m[i] == 255));
    assert!(dark.iter().all(|&i| m[i] == 4));
    // Zero exposure: black level, plus read noise only when noise is on.
    let m = r
        .expose(
            cam,
            &img,
            &SensorConfig {
                exposure_us: 0.0,
                ..base
            },
        )
        .unwrap();
    assert!(m.iter().all(|v| *v == 4));
    let m = r
        .expose(
            cam,
            &img,
            &SensorConfig {
                exposure_us: 0.0,
                noise: true,
                ..base
            },
        )
        .unwrap();
    let mean = m.iter().map(|v| f64::from(*v)).sum::<f64>() / m.len() as f64;
    assert!(
        (mean - 4.0).abs() < 0.2 && m.iter().all(|v| *v <= 10),
        "mean {mean}"
    );
    // Huge gain: signal clips to 255, darkness stays at the black level
    // (no 0 x inf), and noise goes to either rail.
    for gain_db in [400.0, 1e6, f64::MAX] {
        let m = r
            .expose(cam, &img, &SensorConfig { gain_db, ..base })
            .unwrap();
        assert!(lit.iter().all(|&i| m[i] == 255) && dark.iter().all(|&i| m[i] == 4));
        let m = r
            .expose(
                cam,
                &img,
                &SensorConfig {
                    gain_db,
                    noise: true,
                    ..base
                },
            )
            .unwrap();
        assert!(m.iter().all(|v| *v == 0 || *v == 255), "gain {gain_db}");
    }
    // Bad settings are typed errors naming the field.
    for (bad, field) in [
        (
            SensorConfig {
                gain_db: f64::NAN,
                ..base
            },
            "gain_db",
        ),
        (
            SensorConfig {
                exposure_us: -1.0,
                ..base
            },
            "exposure_us",
        ),
        (
            SensorConfig {
                full_well_e: 0.0,
                ..base
            },
            "full_well_e",
        ),
        (
            SensorConfig {
                black_level_dn: 300.0,
                ..base
            },
            "black_level_dn",
        ),
    ] {
        match r.expose(cam, &img, &bad) {
            Err(RenderError::Sensor { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

#[test]
fn bad_requests_are_typed_errors() {
    let dome = dome();
    let r = Renderer::new(&dome, SubjectConfig::static_neutral(), 1.0 / 64.0).unwrap();
    assert!(matches!(
        r.render_linear(999, &[], 0),
        Err(RenderError::UnknownCamera { id: 999 })
    ));
    assert!(matches!(
        r.render_linear(0, &[(9999, 1.0)], 0),
        Err(RenderError::UnknownLight { id: 9999 })
    ));
    assert!(matches!(
        r.render_linear(0, &[(3, 1.5)], 0),
        Err(RenderError::Level { id: 3, .. })
    ));
    assert!(matches!(
        r.render_linear(0, &[(3, f32::NAN)], 0),
        Err(RenderError::Level { id: 3, .. })
    ));
    assert!(matches!(
        r.render_linear(0, &[(3, 1.0), (3, 0.5)], 0),
        Err(RenderError::DuplicateLight { id: 3 })
    ));
    for scale in [0.0, -1.0, 1.5, f64::NAN] {
        assert!(matches!(
            Renderer::new(&dome, SubjectConfig::static_neutral(), scale),
            Err(RenderError::Scale { .. })
        ));
    }
    // No lights: a black frame of the right size.
    let img = r.render_linear(0, &[], 0).unwrap();
    assert_eq!((img.width, img.height), (42, 64));
    assert!(img.rgb.iter().all(|v| *v == 0.0));
}

#[test]
fn the_moving_subject_changes_over_time_and_the_static_one_does_not() {
    let dome = dome();
    let cam = front(&dome);
    let lights = at(&nearest(&dome, [0.0, 0.2, 1.0], 5), 1.0);
    let moving = Renderer::new(&dome, SubjectConfig::moving(), TEST_SCALE).unwrap();
    let still = Renderer::new(&dome, SubjectConfig::static_neutral(), TEST_SCALE).unwrap();
    let diff = |a: &LinearImage, b: &LinearImage| {
        a.rgb
            .iter()
            .zip(&b.rgb)
            .map(|(x, y)| (x - y).abs())
            .sum::<f32>()
            / a.rgb.iter().sum::<f32>()
    };
    let m0 = moving.render_linear(cam, &lights, 0).unwrap();
    let m1 = moving.render_linear(cam, &lights, 1_000_000_000).unwrap();
    // Same time again: the per-frame geometry cache gives the same image.
    assert_eq!(moving.render_linear(cam, &lights, 0).unwrap(), m0);
    assert!(
        diff(&m0, &m1) > 0.05,
        "a turned head and open jaw: {}",
        diff(&m0, &m1)
    );
    // At t = 0 the moving subject is in the neutral pose.
    assert_close(&m0, &still.render_linear(cam, &lights, 0).unwrap(), 1e-5);
    assert_eq!(
        still.render_linear(cam, &lights, 0).unwrap(),
        still.render_linear(cam, &lights, 1_000_000_000).unwrap()
    );
}
