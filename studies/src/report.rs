//! The reports of `lightstage report envmap-resolution|pattern-family|relight-cost --out DIR`:
//! error against run time, each a markdown table and a PNG plot (issue 7).
//! The methods are written into each table's preamble; `docs/relighting.md`
//! discusses the results.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use crate::error::{Context, StudyResult, bail};
use lightstage_dataset::envmap::EnvMap;
use lightstage_dataset::metrics::{ImageRef, ssim};
use lightstage_dataset::recon::NormalEquations;
use lightstage_dataset::relight::{OlatBasis, OlatLight, plain_sum};
use lightstage_patterns::Plan;
use lightstage_plot::sig3;
use lightstage_plot::{LegendAt, Plot, Series};
use lightstage_schemas::{DomeCalibration, PatternKind, StepKind};
use lightstage_simulator::render::{self, LinearImage, Renderer, SensorConfig};

use crate::pattern_study;

/// A value as a percentage with three significant figures.
fn pct(v: f64) -> String {
    format!("{} %", sig3(v * 100.0))
}

/// How a series moves from its first to its last point: `falls from A at
/// P to B at Q`, `rises ...`, or `stays within 10 % of A (P to Q)`.
pub fn trend(points: &[(String, f64)], fmt: fn(f64) -> String) -> Option<String> {
    let ((p0, a), (p1, b)) = (points.first()?, points.last()?);
    let (lo, hi) = points
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), (_, v)| {
            (lo.min(*v), hi.max(*v))
        });
    Some(if hi - lo <= 0.1 * a.abs() {
        format!(
            "stays within 10 % of {} ({}, from {p0} to {p1})",
            fmt(*a),
            fmt(*b)
        )
    } else if b < a {
        format!("falls from {} at {p0} to {} at {p1}", fmt(*a), fmt(*b))
    } else {
        format!("rises from {} at {p0} to {} at {p1}", fmt(*a), fmt(*b))
    })
}

/// The envmap-resolution report's findings, each sentence from the rows.
pub fn envmap_findings(rows: &[EnvResRow]) -> String {
    let series = |method: &str| -> Vec<(String, f64)> {
        rows.iter()
            .filter(|r| r.method == method)
            .map(|r| (format!("{}x{}", r.size.0, r.size.1), r.rel_rms))
            .collect()
    };
    let mut out = Vec::new();
    for (method, what) in [
        (
            "env-map render",
            "The env-map render's error against the truth",
        ),
        ("OLAT relight", "The OLAT relight's error"),
    ] {
        if let Some(t) = trend(&series(method), pct) {
            out.push(format!("- {what} {t} as the map grows."));
        }
    }
    let plain = series("OLAT relight");
    let corrected = series("OLAT relight, near-field corrected");
    let diffs: Vec<f64> = plain
        .iter()
        .filter_map(|(size, e)| {
            corrected
                .iter()
                .find(|(s, _)| s == size)
                .map(|(_, c)| (c - e) * 100.0)
        })
        .collect();
    if !diffs.is_empty() {
        let (lo, hi) = diffs
            .iter()
            .fold((f64::MAX, f64::MIN), |(lo, hi), d| (lo.min(*d), hi.max(*d)));
        out.push(format!(
            "- Correcting the near field changes the OLAT relight's error by {lo:+.1} to {hi:+.1} percentage points over the {} map sizes.",
            diffs.len()
        ));
    }
    if let Some(sky) = rows
        .iter()
        .find(|r| r.method == "OLAT relight, sky only (no sun)")
    {
        let size = format!("{}x{}", sky.size.0, sky.size.1);
        let with_sun = plain.iter().find(|(s, _)| *s == size).map(|(_, e)| *e);
        out.push(format!(
            "- Without the sun, at {size}, the OLAT relight's error is {}{}.",
            pct(sky.rel_rms),
            with_sun.map_or(String::new(), |e| format!(" (with the sun: {})", pct(e)))
        ));
    }
    out.join("\n")
}

/// The pattern-family report's findings, each sentence from the rows.
pub fn family_findings(rows: &[FamilyRow], lights: usize) -> String {
    let mut out = Vec::new();
    let mut families: Vec<&str> = rows.iter().map(|r| r.family).collect();
    families.dedup();
    let secs = |s: f64| format!("{s} s");
    for family in &families {
        let mine: Vec<&FamilyRow> = rows.iter().filter(|r| r.family == *family).collect();
        let pts = |f: fn(&FamilyRow) -> f64| -> Vec<(String, f64)> {
            mine.iter().map(|r| (secs(r.seconds), f(r))).collect()
        };
        if let (Some(noisy), Some(exact)) = (
            trend(&pts(|r| r.err_noisy), sig3),
            trend(&pts(|r| r.err_exact), sig3),
        ) {
            out.push(format!(
                "- {family}: the error from sensor frames {noisy}; from exact frames it {exact}."
            ));
        }
        let unseen: Vec<String> = mine
            .iter()
            .filter(|r| r.lights_seen < lights)
            .map(|r| format!("{} of {lights} at {}", r.lights_seen, secs(r.seconds)))
            .collect();
        if !unseen.is_empty() {
            out.push(format!(
                "- {family} leaves lights unseen (black in the fit); lights seen: {}.",
                unseen.join(", ")
            ));
        }
    }
    for family in families.iter().filter(|f| **f != "OLAT") {
        let ratios: Vec<f64> = rows
            .iter()
            .filter(|r| r.family == *family)
            .filter_map(|r| {
                rows.iter()
                    .find(|o| o.family == "OLAT" && o.seconds == r.seconds)
                    .filter(|o| o.frame_signal_dn > 0.0)
                    .map(|o| r.frame_signal_dn / o.frame_signal_dn)
            })
            .collect();
        if !ratios.is_empty() {
            let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
            out.push(format!(
                "- A {family} pattern frame carries {} times the signal of an OLAT frame (mean over {} lengths).",
                sig3(mean),
                ratios.len()
            ));
        }
    }
    out.join("\n")
}

/// The relight-cost report's findings, each sentence from the rows.
pub fn cost_findings(rows: &[CostRow], target: f64) -> String {
    let mut names: Vec<&str> = rows.iter().map(|r| r.series.as_str()).collect();
    names.dedup();
    let mut out = Vec::new();
    for name in names {
        let mine: Vec<&CostRow> = rows.iter().filter(|r| r.series == name).collect();
        let ratios: Vec<f64> = mine.iter().map(|r| r.baseline_ms / r.relight_ms).collect();
        let (lo, hi) = ratios
            .iter()
            .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
        let (Some(first), Some(last)) = (mine.first(), mine.last()) else {
            continue;
        };
        let met: Vec<String> = mine
            .iter()
            .zip(&ratios)
            .filter(|(_, r)| **r < target)
            .map(|(row, r)| format!("{} lights ({})", row.lights, sig3(*r)))
            .collect();
        let kb = (first.size.0 * first.size.1 * 12) as f64 / 1e3;
        out.push(format!(
            "- {name} ({}x{}, {} kB an image): plain sum / relight from {} to {} over {} to {} non-zero lights; {}.",
            first.size.0,
            first.size.1,
            sig3(kb),
            sig3(lo),
            sig3(hi),
            first.lights,
            last.lights,
            if met.is_empty() {
                format!("every count reaches the {target} target")
            } else {
                format!("below the {target} target at {}", met.join(", "))
            }
        ));
    }
    out.join("\n")
}

/// The camera most in front of the face (the report's default).
pub fn front_camera(dome: &DomeCalibration) -> u32 {
    dome.cameras
        .iter()
        .max_by(|a, b| a.position_mm()[2].total_cmp(&b.position_mm()[2]))
        .map_or(0, |c| c.id)
}

/// The noise-free OLAT images (level 1) of one camera, in memory.
pub fn sim_basis(
    renderer: &Renderer,
    dome: &DomeCalibration,
    camera: u32,
    light_ids: Option<&[u32]>,
) -> StudyResult<OlatBasis> {
    let (w, h) = renderer.size(camera).context("--camera")?;
    let mut basis = OlatBasis::new(w as usize, h as usize)?;
    for l in &dome.lights {
        if light_ids.is_some_and(|ids| !ids.contains(&l.id)) {
            continue;
        }
        let img = renderer
            .render_linear(camera, &[(l.id, 1.0)], 0)
            .with_context(|| format!("light {}", l.id))?;
        basis.push(
            OlatLight {
                id: l.id,
                position_mm: l.position_mm,
                rgb_gain: l.rgb_gain,
            },
            img.rgb,
        )?;
    }
    if let Some(ids) = light_ids
        && let Some(id) = ids
            .iter()
            .find(|id| !dome.lights.iter().any(|l| l.id == **id))
    {
        bail!("--lights: light {id} is not in the calibration");
    }
    Ok(basis)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// `sqrt(sum (a - b)^2 / sum b^2)` over all samples.
fn rel_rms(a: &[f32], truth: &[f32]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, t) in a.iter().zip(truth) {
        let d = f64::from(*x) - f64::from(*t);
        num += d * d;
        den += f64::from(*t) * f64::from(*t);
    }
    (num / den.max(1e-300)).sqrt()
}

/// SSIM of two RGB images with the data range taken as the truth's maximum.
pub fn ssim_rgb(a: &[f32], truth: &[f32], width: usize, height: usize) -> StudyResult<f64> {
    let range = truth.iter().copied().fold(0.0f32, f32::max);
    let img = |data| ImageRef {
        width,
        height,
        channels: 3,
        data,
    };
    Ok(ssim(&img(a), &img(truth), f64::from(range.max(1e-12)))?)
}

/// A sun-and-sky lat-long map: a blue sky brighter towards the zenith, a
/// dark warm ground, and a sun of radius 2.5 degrees at 40 degrees azimuth
/// (towards the subject's left) and 35 degrees elevation carrying energy
/// `sum E omega = 4`, against about 3 for the rest of the map.
pub fn sun_and_sky(width: usize, height: usize, sun_on: bool) -> EnvMap {
    let (az, el) = (40f64.to_radians(), 35f64.to_radians());
    let sun = [el.cos() * az.sin(), el.sin(), el.cos() * az.cos()];
    let cos_radius = 2.5f64.to_radians().cos();
    let sun_omega = 2.0 * std::f64::consts::PI * (1.0 - cos_radius);
    let sun_radiance = 4.0 / sun_omega;
    EnvMap::from_directions(width, height, |d| {
        let cos_sun = d[0] * sun[0] + d[1] * sun[1] + d[2] * sun[2];
        if sun_on && cos_sun >= cos_radius {
            return [
                sun_radiance as f32,
                (0.95 * sun_radiance) as f32,
                (0.85 * sun_radiance) as f32,
            ];
        }
        if d[1] > 0.0 {
            let t = d[1] as f32;
            [0.25 + 0.15 * t, 0.35 + 0.2 * t, 0.6 + 0.3 * t]
        } else {
            [0.12, 0.09, 0.06]
        }
    })
}

fn to_sim(map: &EnvMap) -> StudyResult<render::EnvMap> {
    Ok(render::EnvMap::new(
        map.width as u32,
        map.height as u32,
        map.texels.iter().flatten().copied().collect(),
    )?)
}

#[derive(Debug, Clone)]
pub struct EnvResRow {
    pub method: &'static str,
    /// `(width, height)` of the map.
    pub size: (usize, usize),
    pub ms: f64,
    /// OLAT relight only: the weights' share of `ms` (from cached cells).
    pub weights_ms: f64,
    /// OLAT relight only: computing the Voronoi cells, once per map size.
    pub cells_ms: f64,
    pub lights_used: usize,
    pub rel_rms: f64,
    pub ssim: f64,
}

/// Relights at each of `sizes` and compares with the simulator's render at
/// `truth_size`, two ways: the simulator's distant-light render of the
/// resampled map, and the OLAT basis weighted by the resampled map.
pub fn envmap_resolution(
    renderer: &Renderer,
    camera: u32,
    basis: &OlatBasis,
    truth_size: (usize, usize),
    sizes: &[(usize, usize)],
    runs: usize,
) -> StudyResult<Vec<EnvResRow>> {
    let source = sun_and_sky(truth_size.0, truth_size.1, true);
    let truth = renderer.render_envmap(camera, &to_sim(&source)?, 0)?;
    let (w, h) = (basis.width(), basis.height());
    let corrected = near_field_corrected(basis, &renderer.gbuffer(camera, 0)?)?;
    let mut rows = Vec::new();
    let mut all: Vec<(usize, usize)> = sizes.to_vec();
    all.push(truth_size);
    for &(mw, mh) in &all {
        let map = source.resample(mw, mh)?;
        if (mw, mh) != truth_size {
            let sim_map = to_sim(&map)?;
            let mut times = Vec::new();
            let mut img = None;
            for _ in 0..runs {
                let t = Instant::now();
                img = Some(renderer.render_envmap(camera, &sim_map, 0)?);
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let img = img.context("runs >= 1")?;
            rows.push(EnvResRow {
                method: "env-map render",
                size: (mw, mh),
                ms: median(times),
                weights_ms: 0.0,
                cells_ms: 0.0,
                lights_used: map.texels.iter().filter(|t| **t != [0.0; 3]).count(),
                rel_rms: rel_rms(&img.rgb, &truth.rgb),
                ssim: ssim_rgb(&img.rgb, &truth.rgb, w, h)?,
            });
        }
        let t = Instant::now();
        let cells = basis.voronoi_cells(mw, mh, 2)?;
        let cells_ms = t.elapsed().as_secs_f64() * 1e3;
        for (method, b) in [
            ("OLAT relight", basis),
            ("OLAT relight, near-field corrected", &corrected),
        ] {
            let (mut times, mut weight_times) = (Vec::new(), Vec::new());
            let mut relit = None;
            for _ in 0..runs {
                let t = Instant::now();
                let weights = b.cell_weights(&cells, &map)?;
                weight_times.push(t.elapsed().as_secs_f64() * 1e3);
                relit = Some(b.relight(&weights)?);
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let relit = relit.context("runs >= 1")?;
            rows.push(EnvResRow {
                method,
                size: (mw, mh),
                ms: median(times),
                weights_ms: median(weight_times),
                cells_ms,
                lights_used: relit.lights_used,
                rel_rms: rel_rms(&relit.rgb, &truth.rgb),
                ssim: ssim_rgb(&relit.rgb, &truth.rgb, w, h)?,
            });
        }
    }
    // The same at the truth's size without the sun, against its own truth:
    // how much of the floor the sun's one-light quantisation causes.
    let sky = sun_and_sky(truth_size.0, truth_size.1, false);
    let sky_truth = renderer.render_envmap(camera, &to_sim(&sky)?, 0)?;
    let cells = basis.voronoi_cells(truth_size.0, truth_size.1, 2)?;
    let t = Instant::now();
    let relit = basis.relight(&basis.cell_weights(&cells, &sky)?)?;
    rows.push(EnvResRow {
        method: "OLAT relight, sky only (no sun)",
        size: truth_size,
        ms: t.elapsed().as_secs_f64() * 1e3,
        weights_ms: 0.0,
        cells_ms: 0.0,
        lights_used: relit.lights_used,
        rel_rms: rel_rms(&relit.rgb, &sky_truth.rgb),
        ssim: ssim_rgb(&relit.rgb, &sky_truth.rgb, w, h)?,
    });
    Ok(rows)
}

/// The basis as if every light were at infinity: each pixel of light `j`'s
/// image scaled by `|L_j - P|^2 / |L_j|^2`, with `P` the surface point the
/// pixel sees (from the G-buffer, exact at one sample per pixel), which
/// undoes the dome's inverse-square fall-off across the head relative to
/// the centre. Background pixels are left as they are (black).
fn near_field_corrected(
    basis: &OlatBasis,
    g: &lightstage_simulator::render::GBuffer,
) -> StudyResult<OlatBasis> {
    if (g.width as usize, g.height as usize) != (basis.width(), basis.height()) {
        bail!(
            "G-buffer {}x{} for a {}x{} basis",
            g.width,
            g.height,
            basis.width(),
            basis.height()
        );
    }
    let mut out = OlatBasis::new(basis.width(), basis.height())?;
    for (j, light) in basis.lights().iter().enumerate() {
        let l = light.position_mm;
        let r0 = l.iter().map(|v| v * v).sum::<f64>();
        let mut img = basis.image(j).context("basis image")?.to_vec();
        for (i, px) in img.chunks_exact_mut(3).enumerate() {
            if g.coverage[i] <= 0.0 {
                continue;
            }
            let p = g.position_mm[i];
            let d2: f64 = (0..3).map(|k| (l[k] - f64::from(p[k])).powi(2)).sum();
            let f = (d2 / r0) as f32;
            px.iter_mut().for_each(|v| *v *= f);
        }
        out.push(light.clone(), img)?;
    }
    Ok(out)
}

pub fn write_envmap_resolution(out: &Path, setup: &str, rows: &[EnvResRow]) -> StudyResult<String> {
    let findings = envmap_findings(rows);
    let rest = sun_and_sky(256, 128, false).energy()[0];
    let mut md = format!(
        "# Env-map resolution: error against time per relight\n\n\
         Written by `lightstage report envmap-resolution --out docs/results`. {setup}\n\n\
         The map is a procedural sun and sky (`sun_and_sky` in `studies/src/report.rs`: \
         blue sky, dark ground, a 2.5-degree sun whose energy `sum E omega` is 4 against \
         {rest:.2} (red channel) for the rest of the map), made at 256x128 and area-resampled (exact solid angles, f64) to each \
         size. Ground truth: the simulator's render of the 256x128 map, every texel a \
         distant light with a shadow ray (`Renderer::render_envmap`). Two ways to light the \
         subject at each size:\n\n\
         - **env-map render**: the simulator's same distant-light render of the smaller \
           map (the paper's Fig. 16 question: how coarse may the map be);\n\
         - **OLAT relight**: the dome's OLAT images weighted by the smaller map's \
           solid-angle Voronoi cells (2x2 directions per texel). Which light each \
           direction falls to depends only on the map size, so it is computed once per \
           size (*cells*, brute force over all lights) and each relight pays one pass \
           over the map for the weights plus the weighted sum;\n\
         - **OLAT relight, near-field corrected**: the same with each OLAT pixel scaled \
           by `|L - P|^2 / |L|^2` (`P` the surface point from the G-buffer), as if the \
           lights were at infinity.\n\n\
         What these rows show (each sentence computed from the table below):\n\n\
         {findings}\n\n\
         Error: relative RMS over all RGB samples, and SSIM (Wang 2004, data range the \
         truth's maximum). Time: median of 5 runs, ms.\n\n\
         | method | map (W x H) | lights or texels used | ms per relight | of which weights (ms) | sum (ms) | cells, once per size (ms) | relative RMS | SSIM |\n\
         |---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        writeln!(
            md,
            "| {} | {}x{} | {} | {:.3} | {} | {} | {} | {:.3e} | {:.4} |",
            r.method,
            r.size.0,
            r.size.1,
            r.lights_used,
            r.ms,
            if r.method.starts_with("OLAT") && r.cells_ms > 0.0 {
                format!("{:.3}", r.weights_ms)
            } else {
                "-".into()
            },
            if r.method.starts_with("OLAT") && r.cells_ms > 0.0 {
                format!("{:.3}", r.ms - r.weights_ms)
            } else {
                "-".into()
            },
            if r.method.starts_with("OLAT") && r.cells_ms > 0.0 {
                format!("{:.1}", r.cells_ms)
            } else {
                "-".into()
            },
            r.rel_rms,
            r.ssim
        )?;
    }
    md.push_str("\n![error against time per relight](envmap-resolution.png)\n");
    std::fs::write(out.join("envmap-resolution.md"), md)?;
    let series = [
        "env-map render",
        "OLAT relight",
        "OLAT relight, near-field corrected",
    ]
    .iter()
    .map(|m| Series {
        name: (*m).into(),
        points: rows
            .iter()
            .filter(|r| r.method == *m)
            .map(|r| (r.ms, r.rel_rms))
            .collect(),
    })
    .collect();
    Plot {
        title: "map 16x8 .. 256x128".into(),
        x_label: "ms per relight (log)".into(),
        y_label: "relative RMS error vs 256x128 truth (log)".into(),
        series,
        legend_at: LegendAt::UpperRight,
    }
    .write_png(&out.join("envmap-resolution.png"))?;
    for r in rows {
        println!(
            "{:34} {:>4}x{:<4} {:9.3} ms  rel RMS {:.3e}  SSIM {:.4}",
            r.method, r.size.0, r.size.1, r.ms, r.rel_rms, r.ssim
        );
    }
    Ok(findings)
}

/// Ridge added to the normal equations, as a fraction of their mean
/// diagonal. Group patterns light fixed groups, so `A^T A` is singular
/// (a group's members are never seen apart) and so is OLAT shorter than a
/// cycle (unseen lights); the ridge picks the least-norm solution there
/// (a group's image split evenly over its members, an unseen light black)
/// and costs well-posed fits about this fraction of bias.
pub const RIDGE: f64 = 1e-4;

#[derive(Debug, Clone)]
pub struct FamilyRow {
    pub family: &'static str,
    pub seconds: f64,
    pub pattern_frames: usize,
    /// Lights lit in at least one pattern frame.
    pub lights_seen: usize,
    /// Mean pattern-frame signal over the subject, DN above black.
    pub frame_signal_dn: f64,
    /// Relative RMS of one decoded noisy frame against its exact value.
    pub frame_noise: f64,
    /// Reconstruction error from exact frames: rank and ridge only.
    pub err_exact: f64,
    /// Reconstruction error from the sensor's frames.
    pub err_noisy: f64,
    pub solve_ms: f64,
}

pub const FAMILIES: [(&str, PatternKind, u32); 4] = [
    ("OLAT", PatternKind::Olat, 1),
    ("Random-5", PatternKind::Random, 5),
    ("Group-5", PatternKind::Group, 5),
    ("Group-10", PatternKind::Group, 10),
];

/// For each family and capture length: plan the take, capture its pattern
/// frames (exact, and through the sensor with noise), reconstruct every
/// OLAT image by least squares and compare with the basis. Fully-lit
/// frames are left out of the fit. Works on the Bayer mosaic: each pixel
/// recovers its own colour channel.
pub fn pattern_family(
    dome: &DomeCalibration,
    renderer: &Renderer,
    camera: u32,
    basis: &OlatBasis,
    seconds: &[f64],
    sensor: &SensorConfig,
) -> StudyResult<Vec<FamilyRow>> {
    let format = renderer.camera_view(camera)?.pixel_format;
    let (w, h) = (basis.width(), basis.height());
    let mask =
        pattern_study::static_mask(basis, format).with_context(|| format!("camera {camera}"))?;
    let p = mask.len();
    if p == 0 {
        bail!("camera {camera} does not see the subject");
    }
    let truth: Vec<f64> = (0..basis.len())
        .flat_map(|j| {
            let img = basis.image(j).unwrap_or_default();
            mask.iter().map(move |&(_, s)| f64::from(img[s]))
        })
        .collect();
    let index: HashMap<u32, usize> = basis
        .lights()
        .iter()
        .enumerate()
        .map(|(j, l)| (l.id, j))
        .collect();
    let dn_per_unit = pattern_study::dn_per_unit(sensor);
    let mut rows = Vec::new();
    for (fi, &(family, kind, k)) in FAMILIES.iter().enumerate() {
        for &s in seconds {
            let cfg = pattern_study::family_config(kind, k, s, sensor.exposure_us);
            let plan = Plan::new(dome, &cfg).with_context(|| format!("{family} plan"))?;
            let mut exact = NormalEquations::new(basis.len(), p);
            let mut noisy = NormalEquations::new(basis.len(), p);
            let (mut frames, mut seen) = (0usize, vec![false; basis.len()]);
            let (mut signal, mut noise_num, mut noise_den) = (0.0f64, 0.0f64, 0.0f64);
            let mut image = LinearImage::zeros(w as u32, h as u32);
            for step in plan.steps() {
                if step.kind != StepKind::Pattern {
                    continue;
                }
                let lit: Vec<(usize, f64)> = step
                    .lights
                    .iter()
                    .zip(&step.levels)
                    .filter_map(|(id, l)| index.get(id).map(|&j| (j, f64::from(*l))))
                    .collect();
                let weights: Vec<[f32; 3]> = {
                    let mut wv = vec![[0.0f32; 3]; basis.len()];
                    for &(j, l) in &lit {
                        wv[j] = [l as f32; 3];
                        seen[j] = true;
                    }
                    wv
                };
                if lit.is_empty() {
                    continue;
                }
                basis.relight_into(&weights, &mut image.rgb, 1)?;
                let y: Vec<f64> = mask.iter().map(|&(_, s)| f64::from(image.rgb[s])).collect();
                let seed = pattern_study::family_seed(sensor, fi, step.frame);
                let decoded = pattern_study::sensor_values(&image, format, sensor, seed, &mask)?;
                for (d, t) in decoded.iter().zip(&y) {
                    noise_num += (d - t) * (d - t);
                    noise_den += t * t;
                    signal += t * dn_per_unit;
                }
                exact.add_frame(&lit, &y)?;
                noisy.add_frame(&lit, &decoded)?;
                frames += 1;
            }
            let t = Instant::now();
            let x_exact = exact.solve(RIDGE, None)?;
            let x_noisy = noisy.solve(RIDGE, None)?;
            let solve_ms = t.elapsed().as_secs_f64() * 1e3 / 2.0;
            let err = |x: &[f64]| {
                let (mut num, mut den) = (0.0, 0.0);
                for (a, b) in x.iter().zip(&truth) {
                    num += (a - b) * (a - b);
                    den += b * b;
                }
                (num / den.max(1e-300)).sqrt()
            };
            rows.push(FamilyRow {
                family,
                seconds: s,
                pattern_frames: frames,
                lights_seen: seen.iter().filter(|s| **s).count(),
                frame_signal_dn: signal / (frames.max(1) * p) as f64,
                frame_noise: (noise_num / noise_den.max(1e-300)).sqrt(),
                err_exact: err(&x_exact),
                err_noisy: err(&x_noisy),
                solve_ms,
            });
        }
    }
    Ok(rows)
}

pub fn write_pattern_family(
    out: &Path,
    setup: &str,
    rows: &[FamilyRow],
    lights: usize,
) -> StudyResult<String> {
    let findings = family_findings(rows, lights);
    let mut md = format!(
        "# Pattern family by capture seconds: OLAT reconstruction error\n\n\
         Written by `lightstage report pattern-family --out docs/results`. {setup}\n\n\
         The analogue of the paper's Table 3. For each family the take is planned with \
         `lightstage_patterns::Plan` (90 fps, a fully-lit frame every third frame, pattern \
         level 1, 2.5 ms exposure, default sensor: 0 dB, 10 ke- full well, 3 e- read noise, \
         8 bits), and every pattern frame is captured: the exact linear image (the OLAT \
         images summed with the frame's levels, which is what the renderer computes) and \
         the same frame through the sensor (shot and read noise, 8-bit quantisation, its \
         own seed per frame), decoded as `(DN - black) / DN per unit`. The OLAT images are \
         then recovered per pixel (on the Bayer mosaic, each pixel its own channel) by \
         least squares in f64 over the pattern frames: `(A^T A + lambda I) x = A^T y` by \
         Cholesky, with a ridge `lambda = {RIDGE:e} x mean diag(A^T A)`. Group patterns \
         light fixed groups, so `A^T A` is singular and the members of a group are never \
         told apart: the ridge gives the least-norm answer (the group's image shared \
         evenly). A light no pattern frame lit is left black. Fully-lit frames are not \
         used.\n\n\
         Columns: *signal* is a pattern frame's mean over the subject in DN above black; \
         *frame noise* is one decoded frame's \
         relative RMS against its exact value, the noise floor each frame carries; *exact* \
         is the reconstruction error from exact frames (rank and ridge only); *noisy* the \
         error from the sensor's frames. Errors are relative RMS over the subject's pixels \
         and all lights.\n\n\
         What these rows show (each sentence computed from the table below):\n\n\
         {findings}\n\n\
         | family | seconds | pattern frames | lights seen | signal (DN) | frame noise | error, exact frames | error, sensor frames | solve (ms) |\n\
         |---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        writeln!(
            md,
            "| {} | {} | {} | {} | {:.2} | {:.3} | {:.3e} | {:.3e} | {:.0} |",
            r.family,
            r.seconds,
            r.pattern_frames,
            r.lights_seen,
            r.frame_signal_dn,
            r.frame_noise,
            r.err_exact,
            r.err_noisy,
            r.solve_ms
        )?;
    }
    md.push_str("\n![reconstruction error against capture seconds](pattern-family.png)\n");
    std::fs::write(out.join("pattern-family.md"), md)?;
    let series = FAMILIES
        .iter()
        .map(|(name, _, _)| Series {
            name: format!("{name} sensor"),
            points: rows
                .iter()
                .filter(|r| r.family == *name)
                .map(|r| (r.seconds, r.err_noisy))
                .collect(),
        })
        .chain(std::iter::once(Series {
            name: "OLAT frame noise floor".into(),
            points: rows
                .iter()
                .filter(|r| r.family == "OLAT")
                .map(|r| (r.seconds, r.frame_noise))
                .collect(),
        }))
        .collect();
    Plot {
        title: "OLAT from pattern frames".into(),
        x_label: "capture seconds (log)".into(),
        y_label: "relative RMS error of the OLAT images (log)".into(),
        series,
        legend_at: LegendAt::LowerLeft,
    }
    .write_png(&out.join("pattern-family.png"))?;
    for r in rows {
        println!(
            "{:9} {:5} s {:5} frames {:4} seen signal {:7.2} DN noise {:.3} exact {:.3e} noisy {:.3e}",
            r.family,
            r.seconds,
            r.pattern_frames,
            r.lights_seen,
            r.frame_signal_dn,
            r.frame_noise,
            r.err_exact,
            r.err_noisy
        );
    }
    Ok(findings)
}

#[derive(Debug, Clone)]
pub struct CostRow {
    pub series: String,
    pub size: (usize, usize),
    pub lights: usize,
    pub relight_ms: f64,
    pub baseline_ms: f64,
}

/// `lights` images of deterministic content, for sizes the simulator's
/// basis does not reach.
pub fn synthetic_basis(lights: usize, width: usize, height: usize) -> StudyResult<OlatBasis> {
    let mut b = OlatBasis::new(width, height)?;
    for j in 0..lights {
        let img = (0..width * height * 3)
            .map(|i| ((i + j * 31) % 97) as f32 / 97.0)
            .collect();
        b.push(
            OlatLight {
                id: j as u32,
                position_mm: [0.0, 0.0, 1100.0],
                rgb_gain: [1.0; 3],
            },
            img,
        )?;
    }
    Ok(b)
}

/// Median relight time with `k` non-zero lights (spread evenly over the
/// basis) for each `k` in `counts`, and the plain sum over the same `k`
/// images measured alternately in the same run.
pub fn relight_cost(
    basis: &OlatBasis,
    series: &str,
    counts: &[usize],
    runs: usize,
) -> StudyResult<Vec<CostRow>> {
    let mut out = vec![0.0f32; basis.samples()];
    let mut rows = Vec::new();
    for &k in counts.iter().filter(|&&k| k >= 1 && k <= basis.len()) {
        let chosen: Vec<usize> = (0..k).map(|i| i * basis.len() / k).collect();
        let mut weights = vec![[0.0f32; 3]; basis.len()];
        for &j in &chosen {
            weights[j] = [0.8, 0.7, 0.6];
        }
        let images: Vec<&[f32]> = chosen
            .iter()
            .map(|&j| basis.image(j).unwrap_or_default())
            .collect();
        basis.relight_into(&weights, &mut out, 1)?;
        plain_sum(&images, &mut out);
        let (mut relit, mut base) = (Vec::new(), Vec::new());
        for _ in 0..runs {
            let t = Instant::now();
            basis.relight_into(std::hint::black_box(&weights), &mut out, 1)?;
            relit.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            plain_sum(std::hint::black_box(&images), &mut out);
            base.push(t.elapsed().as_secs_f64() * 1e3);
        }
        rows.push(CostRow {
            series: series.into(),
            size: (basis.width(), basis.height()),
            lights: k,
            relight_ms: median(relit),
            baseline_ms: median(base),
        });
    }
    Ok(rows)
}

/// The relight's target: at least this fraction of the plain sum's throughput.
const COST_TARGET: f64 = 0.5;

pub fn write_relight_cost(out: &Path, setup: &str, rows: &[CostRow]) -> StudyResult<String> {
    let findings = cost_findings(rows, COST_TARGET);
    let mut md = format!(
        "# Relight cost against the number of non-zero lights\n\n\
         Written by `lightstage report relight-cost --out docs/results`. {setup}\n\n\
         `OlatBasis::relight_into` (one thread) with `k` lights of non-zero weight, spread \
         evenly over the basis; the others are never read. Baseline: `plain_sum`, the same \
         tiling and reads with no weights (`out += img`), measured alternately in the same \
         run, so the ratio *baseline / relight* is the fraction of the plain sum's \
         throughput (memory bandwidth, once the images leave the caches) the relight \
         reaches; the target is >= {COST_TARGET}. *sim basis*: the simulator's OLAT images \
         at the report's scale; *synthetic*: larger images of deterministic content. \
         Medians of 31 (sim) and 9 (synthetic) runs. The bench `cargo bench -p \
         lightstage-dataset --bench relight` measures the same ratio on its own.\n\n\
         What these rows show (each sentence computed from the table below):\n\n\
         {findings}\n\n\
         | series | image | non-zero lights | relight (ms) | plain sum (ms) | ratio | relight GB/s |\n\
         |---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        let bytes = (r.lights * r.size.0 * r.size.1 * 12) as f64;
        writeln!(
            md,
            "| {} | {}x{} | {} | {:.4} | {:.4} | {:.2} | {:.2} |",
            r.series,
            r.size.0,
            r.size.1,
            r.lights,
            r.relight_ms,
            r.baseline_ms,
            r.baseline_ms / r.relight_ms,
            bytes / (r.relight_ms * 1e-3) / 1e9
        )?;
    }
    md.push_str("\n![relight time against non-zero lights](relight-cost.png)\n");
    std::fs::write(out.join("relight-cost.md"), md)?;
    let mut names: Vec<String> = rows.iter().map(|r| r.series.clone()).collect();
    names.dedup();
    let mut series = Vec::new();
    for name in &names {
        let size = rows
            .iter()
            .find(|r| &r.series == name)
            .map_or((0, 0), |r| r.size);
        for (what, pick) in [
            (
                "relight",
                (|r: &CostRow| r.relight_ms) as fn(&CostRow) -> f64,
            ),
            ("plain sum", |r: &CostRow| r.baseline_ms),
        ] {
            series.push(Series {
                name: format!("{what} {}x{}", size.0, size.1),
                points: rows
                    .iter()
                    .filter(|r| &r.series == name)
                    .map(|r| (r.lights as f64, pick(r)))
                    .collect(),
            });
        }
    }
    Plot {
        title: "one thread".into(),
        x_label: "non-zero lights (log)".into(),
        y_label: "ms per relight (log)".into(),
        series,
        legend_at: LegendAt::UpperLeft,
    }
    .write_png(&out.join("relight-cost.png"))?;
    for r in rows {
        println!(
            "{:10} {:>4}x{:<4} {:4} lights relight {:9.4} ms plain {:9.4} ms ratio {:.2}",
            r.series,
            r.size.0,
            r.size.1,
            r.lights,
            r.relight_ms,
            r.baseline_ms,
            r.baseline_ms / r.relight_ms
        );
    }
    Ok(findings)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_schemas::SimDomeSpec;
    use lightstage_simulator::render::SubjectConfig;

    /// A small dome at a small scale: each report's core in well under a second.
    fn tiny() -> (DomeCalibration, Renderer, u32, OlatBasis) {
        let dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 40,
            cameras: 6,
            ..SimDomeSpec::default()
        });
        let cam = front_camera(&dome);
        let r = Renderer::new(&dome, SubjectConfig::static_neutral(), 1.0 / 128.0).unwrap();
        let basis = sim_basis(&r, &dome, cam, None).unwrap();
        (dome, r, cam, basis)
    }

    #[test]
    fn envmap_resolution_core_runs_and_finer_maps_do_not_get_worse() {
        let (_, r, cam, basis) = tiny();
        let rows = envmap_resolution(&r, cam, &basis, (64, 32), &[(8, 4), (32, 16)], 1).unwrap();
        // Two sizes x three methods, both OLAT relights at the truth's size,
        // and the sky-only relight.
        assert_eq!(rows.len(), 9);
        assert!(
            rows.iter()
                .all(|r| r.rel_rms.is_finite() && r.ssim.is_finite())
        );
        let render: Vec<&EnvResRow> = rows
            .iter()
            .filter(|r| r.method == "env-map render")
            .collect();
        assert!(render[1].rel_rms < render[0].rel_rms, "{render:?}");
        // OLAT relighting reads at most every light of the basis.
        assert!(
            rows.iter()
                .filter(|r| r.method.starts_with("OLAT relight"))
                .all(|r| r.lights_used <= basis.len() && r.lights_used > 0)
        );
    }

    #[test]
    fn pattern_family_core_recovers_olat_exactly_from_a_full_olat_cycle() {
        let (dome, r, cam, basis) = tiny();
        // 40 lights: one OLAT cycle is 40 pattern frames, 60 frames = 0.67 s.
        let rows =
            pattern_family(&dome, &r, cam, &basis, &[1.0], &SensorConfig::default()).unwrap();
        assert_eq!(rows.len(), FAMILIES.len());
        let olat = &rows[0];
        assert_eq!(olat.lights_seen, 40);
        // Exact frames of a full cycle: only the ridge's bias remains.
        assert!(olat.err_exact < 1e-3, "{olat:?}");
        assert!(olat.err_noisy > olat.err_exact);
        // Groups are never told apart: a floor the exact frames cannot beat.
        let group5 = rows.iter().find(|r| r.family == "Group-5").unwrap();
        assert!(group5.err_exact > 10.0 * olat.err_exact, "{group5:?}");
        // Group-5 frames carry about five times the light of OLAT frames.
        let ratio = group5.frame_signal_dn / olat.frame_signal_dn;
        assert!((3.0..7.0).contains(&ratio), "signal ratio {ratio}");
    }

    #[test]
    fn relight_cost_core_times_each_count_against_the_plain_sum() {
        let b = synthetic_basis(6, 16, 8).unwrap();
        let rows = relight_cost(&b, "synthetic", &[1, 3, 6, 7], 3).unwrap();
        // 7 is more lights than the basis holds: skipped.
        assert_eq!(rows.iter().map(|r| r.lights).collect::<Vec<_>>(), [1, 3, 6]);
        assert!(
            rows.iter()
                .all(|r| r.relight_ms > 0.0 && r.baseline_ms > 0.0)
        );
    }

    fn env_row(method: &'static str, w: usize, rel_rms: f64) -> EnvResRow {
        EnvResRow {
            method,
            size: (w, w / 2),
            ms: 1.0,
            weights_ms: 0.0,
            cells_ms: 0.0,
            lights_used: 1,
            rel_rms,
            ssim: 0.9,
        }
    }

    #[test]
    fn envmap_findings_follow_the_rows() {
        let rows = |olat: [f64; 3], nf: [f64; 3], sky: f64| {
            let mut v = Vec::new();
            for (i, w) in [16, 64, 256].into_iter().enumerate() {
                v.push(env_row("env-map render", w, 0.4 / (i + 1) as f64));
                v.push(env_row("OLAT relight", w, olat[i]));
                v.push(env_row("OLAT relight, near-field corrected", w, nf[i]));
            }
            v.push(env_row("OLAT relight, sky only (no sun)", 256, sky));
            v
        };
        let flat = envmap_findings(&rows([0.15, 0.151, 0.149], [0.13, 0.16, 0.15], 0.12));
        assert!(
            flat.contains("The OLAT relight's error stays within 10 % of 15.0 %"),
            "{flat}"
        );
        assert!(flat.contains("by -2.0 to +0.9 percentage points"), "{flat}");
        assert!(
            flat.contains("at 256x128, the OLAT relight's error is 12.0 % (with the sun: 14.9 %)"),
            "{flat}"
        );
        let falling = envmap_findings(&rows([0.30, 0.10, 0.02], [0.30, 0.10, 0.02], 0.01));
        assert!(
            falling.contains(
                "The OLAT relight's error falls from 30.0 % at 16x8 to 2.00 % at 256x128"
            ),
            "{falling}"
        );
        assert!(falling.contains("by +0.0 to +0.0"), "{falling}");
        // The old text's fixed floor is gone whatever the rows say.
        assert!(
            !falling.contains("15 %") && !flat.contains("about"),
            "{flat}"
        );
        assert_eq!(envmap_findings(&[]), "");
    }

    fn family_row(family: &'static str, seconds: f64, seen: usize, err: f64, dn: f64) -> FamilyRow {
        FamilyRow {
            family,
            seconds,
            pattern_frames: 10,
            lights_seen: seen,
            frame_signal_dn: dn,
            frame_noise: 0.1,
            err_exact: err / 10.0,
            err_noisy: err,
            solve_ms: 1.0,
        }
    }

    #[test]
    fn family_findings_follow_the_rows() {
        let rows = vec![
            family_row("OLAT", 2.0, 100, 0.9, 1.0),
            family_row("OLAT", 32.0, 460, 0.07, 1.0),
            family_row("Group-5", 2.0, 460, 0.25, 4.0),
            family_row("Group-5", 32.0, 460, 0.26, 6.0),
        ];
        let f = family_findings(&rows, 460);
        assert!(
            f.contains(
                "- OLAT: the error from sensor frames falls from 0.900 at 2 s to 0.0700 at 32 s"
            ),
            "{f}"
        );
        assert!(
            f.contains("- Group-5: the error from sensor frames stays within 10 % of 0.250"),
            "{f}"
        );
        assert!(
            f.contains(
                "OLAT leaves lights unseen (black in the fit); lights seen: 100 of 460 at 2 s."
            ),
            "{f}"
        );
        assert!(!f.contains("Group-5 leaves"), "{f}");
        assert!(
            f.contains("A Group-5 pattern frame carries 5.00 times the signal"),
            "{f}"
        );
        // Groups that are told apart with time: the sentence says so.
        let mut better = rows.clone();
        better[3].err_noisy = 0.05;
        let f = family_findings(&better, 460);
        assert!(
            f.contains("Group-5: the error from sensor frames falls from 0.250"),
            "{f}"
        );
    }

    #[test]
    fn cost_findings_follow_the_rows() {
        let row = |lights, relight_ms, baseline_ms| CostRow {
            series: "sim basis".into(),
            size: (42, 64),
            lights,
            relight_ms,
            baseline_ms,
        };
        let f = cost_findings(
            &[row(1, 1.0, 0.2), row(10, 1.0, 0.8), row(100, 1.0, 0.9)],
            0.5,
        );
        assert!(
            f.contains("- sim basis (42x64, 32.3 kB an image): plain sum / relight from 0.200 to 0.900 over 1 to 100"),
            "{f}"
        );
        assert!(
            f.contains("below the 0.5 target at 1 lights (0.200)"),
            "{f}"
        );
        let f = cost_findings(&[row(1, 1.0, 0.6), row(10, 1.0, 0.8)], 0.5);
        assert!(f.contains("every count reaches the 0.5 target"), "{f}");
    }

    #[test]
    fn the_sun_carries_an_energy_of_about_four() {
        let m = sun_and_sky(256, 128, true);
        let sky = EnvMap {
            texels: m
                .texels
                .iter()
                .map(|t| if t[0] > 100.0 { [0.0; 3] } else { *t })
                .collect(),
            ..m.clone()
        };
        let (all, rest) = (m.energy()[0], sky.energy()[0]);
        let sun = all - rest;
        assert!(sun > 3.0 && sun < 5.0, "sun {sun}");
    }
}
