//! `lightstage report pattern-study` (issue 16): which pattern family to
//! capture a moving face with. A moving subject is captured with OLAT,
//! Random-5, Group-5 and Group-10 takes (every pattern frame rendered at
//! its own instant), the OLAT images at held-out instants are recovered
//! three ways (least squares over all frames, the same with a light-graph
//! prior whose weight a validation instant chooses, and a temporally local
//! solve), and compared with the simulator's OLAT images at those instants
//! and with the face relit under env maps. Method and limits:
//! `docs/relighting.md` ("The pattern study").

use std::collections::HashMap;
use std::fmt;
use std::time::Instant;

use crate::error::{Context, StudyError, StudyResult, bail};
use lightstage_dataset::align::{apply, colour_alignment};
use lightstage_dataset::demosaic::{Method, demosaic};
use lightstage_dataset::envmap::EnvMap;
use lightstage_dataset::recon::{
    LightGraph, NormalEquations, Prior, frames_in_window, select_weight,
};
use lightstage_dataset::relight::OlatBasis;
use lightstage_patterns::Plan;
use lightstage_plot::{LegendAt, Plot, Series};
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, PixelFormat, SessionConfig, StepKind, TakeLength,
};
use lightstage_simulator::render::{self, LinearImage, Renderer, SensorConfig, SubjectConfig};

use crate::report::{FAMILIES, RIDGE, ssim_rgb, sun_and_sky};

/// Neighbours per light in the prior's graph: on the simulated dome's
/// geodesic layout a light has about six nearest, so `k = 6` joins each
/// light to its ring and no further.
pub const NEIGHBOURS: usize = 6;

/// Lights whose OLAT images the SSIM is averaged over (evenly spread):
/// SSIM of all 460 at every instant would dominate the report's time.
const SSIM_LIGHTS: usize = 12;

/// One sensor setting of the sweep.
#[derive(Debug, Clone, Copy)]
pub struct Exposure {
    pub name: &'static str,
    pub sensor: SensorConfig,
}

/// What the study sweeps.
#[derive(Debug, Clone)]
pub struct Sweep {
    pub seconds: Vec<f64>,
    pub speeds: Vec<f64>,
    pub exposures: Vec<Exposure>,
    pub windows_s: Vec<f64>,
    /// The prior's relative weights the validation instant chooses among.
    pub weights: Vec<f64>,
}

impl Sweep {
    /// The report's sweep at CI scale.
    pub fn report() -> Self {
        Self {
            seconds: vec![2.0, 4.0, 8.0, 16.0],
            speeds: vec![0.0, 0.25, 1.0, 4.0],
            exposures: exposures(),
            windows_s: vec![0.5, 1.0, 2.0, 4.0],
            weights: vec![0.0, 1e-3, 1e-2, 1e-1, 1.0],
        }
    }
}

/// The default sensor, and a tenth of its light (250 us instead of 2.5 ms,
/// which for the sensor is the same as a tenth of the LED power): there a
/// Group-10 frame carries about what an OLAT frame carries at the default,
/// and an OLAT frame about a tenth of a DN.
pub fn exposures() -> Vec<Exposure> {
    let default = SensorConfig::default();
    vec![
        Exposure {
            name: "default",
            sensor: default,
        },
        Exposure {
            name: "low light",
            sensor: SensorConfig {
                exposure_us: default.exposure_us / 10.0,
                ..default
            },
        },
    ]
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Recon {
    LeastSquares,
    Prior,
    Local { window_s: f64 },
}

impl fmt::Display for Recon {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::LeastSquares => write!(f, "least squares"),
            Self::Prior => write!(f, "light prior"),
            Self::Local { window_s } => write!(f, "local {window_s} s + prior"),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    Olat,
    EnvMaps,
}

impl fmt::Display for Target {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Olat => "OLAT",
            Self::EnvMaps => "env maps",
        })
    }
}

#[derive(Debug, Clone)]
pub struct StudyRow {
    pub family: &'static str,
    pub target: Target,
    pub recon: Recon,
    pub seconds: f64,
    pub speed: f64,
    pub exposure: &'static str,
    /// The prior's relative weight the validation instant chose (0 for
    /// least squares).
    pub weight: f64,
    /// Mean frames in a solve, and mean lights they lit.
    pub frames: f64,
    pub lights_seen: f64,
    /// Relative RMS over the test instants from exact (noise-free) frames:
    /// motion, rank and bias only.
    pub err_exact: f64,
    /// The same from the sensor's frames.
    pub err_sensor: f64,
    /// Mean SSIM after the 3x3 colour alignment Q.
    pub ssim: f64,
    /// Building the normal equations and solving, for one instant.
    pub solve_ms: f64,
}

/// Mean pattern-frame signal over the subject of each family and exposure.
#[derive(Debug, Clone)]
pub struct Signal {
    pub family: &'static str,
    pub exposure: &'static str,
    pub dn: f64,
}

/// What the camera sees and what the reconstruction is measured on.
#[derive(Debug)]
pub struct Scene<'a> {
    pub dome: &'a DomeCalibration,
    pub camera: u32,
    /// The static subject's OLAT basis: the truth at speed 0, and the
    /// frames' source there.
    pub basis: &'a OlatBasis,
    pub scale: f64,
    pub maps: Vec<(&'static str, EnvMap)>,
}

/// Fixed per scene: the mosaic, the lights, the maps' weights, the prior.
struct Layout {
    format: PixelFormat,
    width: usize,
    height: usize,
    index: HashMap<u32, usize>,
    /// Per map, per light, RGB weight.
    map_weights: Vec<Vec<[f32; 3]>>,
    prior: Prior,
    ssim_lights: Vec<usize>,
}

/// `(pixel, sample)` of each measured pixel: its index in the image and
/// the RGB sample its Bayer colour reads.
type Mask = Vec<(usize, usize)>;

/// The sensor's pixel format's colour at `(x, y)`.
fn channel_of(cell: [char; 4], x: usize, y: usize) -> usize {
    match cell[(y & 1) * 2 + (x & 1)] {
        'R' => 0,
        'G' => 1,
        _ => 2,
    }
}

/// Subject pixels of the static basis (lit under all lights together),
/// each with the sample its Bayer colour reads: `pattern-family`'s mask.
pub fn static_mask(basis: &OlatBasis, format: PixelFormat) -> StudyResult<Mask> {
    let Some(cell) = format.bayer_cell() else {
        bail!("the report needs a Bayer camera, it is {format:?}");
    };
    let w = basis.width();
    let mut full = vec![0.0f32; basis.samples()];
    basis.relight_into(&vec![[1.0; 3]; basis.len()], &mut full, 1)?;
    Ok((0..w * basis.height())
        .filter(|&i| full[i * 3..i * 3 + 3].iter().any(|v| *v > 0.0))
        .map(|i| (i, i * 3 + channel_of(cell, i % w, i / w)))
        .collect())
}

/// DN per linear radiance unit of a sensor setting.
pub fn dn_per_unit(sensor: &SensorConfig) -> f64 {
    10f64.powf(sensor.gain_db / 20.0) * 255.0 / sensor.full_well_e
        * sensor.exposure_us
        * sensor.electrons_per_unit_us
}

/// The noise seed of family `fi`'s frame `frame`: `pattern-family`'s.
pub fn family_seed(sensor: &SensorConfig, fi: usize, frame: u64) -> u64 {
    sensor.seed ^ ((fi as u64) << 40) ^ frame
}

/// A frame through the sensor, decoded to radiance at the mask's pixels.
pub fn sensor_values(
    image: &LinearImage,
    format: PixelFormat,
    sensor: &SensorConfig,
    seed: u64,
    mask: &Mask,
) -> StudyResult<Vec<f64>> {
    let mosaic = render::expose(image, format, &SensorConfig { seed, ..*sensor })?;
    let k = dn_per_unit(sensor);
    Ok(mask
        .iter()
        .map(|&(i, _)| (f64::from(mosaic[i]) - sensor.black_level_dn) / k)
        .collect())
}

/// A take's session config, as `pattern-family` plans it.
pub fn family_config(kind: PatternKind, k: u32, seconds: f64, exposure_us: f64) -> SessionConfig {
    let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Seconds(seconds));
    cfg.photosensitivity_acknowledged = true;
    cfg.exposure_us = exposure_us as u32;
    cfg
}

/// A pattern frame's lights as `(basis index, level)`.
fn lit_of(index: &HashMap<u32, usize>, lights: &[u32], levels: &[f32]) -> Vec<(usize, f64)> {
    lights
        .iter()
        .zip(levels)
        .filter_map(|(id, l)| index.get(id).map(|&j| (j, f64::from(*l))))
        .collect()
}

/// The pattern frames of a take: when, what they lit, their values.
struct Capture {
    family: &'static str,
    times_ns: Vec<u64>,
    frame_index: Vec<u64>,
    lits: Vec<Vec<(usize, f64)>>,
    exact: Vec<Vec<f64>>,
    /// Per exposure, per frame.
    sensor: Vec<Vec<Vec<f64>>>,
    /// Per exposure: mean frame signal over the subject, DN above black.
    signal_dn: Vec<f64>,
}

/// Renders every pattern frame of family `fi`'s take of `seconds` at its
/// own instant (static subject: the basis summed with the frame's levels,
/// as `pattern-family` does, which is what the renderer computes), and
/// exposes each on every sensor setting.
fn capture(
    scene: &Scene<'_>,
    layout: &Layout,
    renderer: &Renderer,
    fi: usize,
    seconds: f64,
    mask: &Mask,
    exposures: &[Exposure],
) -> StudyResult<Capture> {
    let (family, kind, k) = FAMILIES[fi];
    let default = SensorConfig::default();
    let plan = Plan::new(
        scene.dome,
        &family_config(kind, k, seconds, default.exposure_us),
    )
    .with_context(|| format!("{family} plan"))?;
    let n = scene.basis.len();
    let mut cap = Capture {
        family,
        times_ns: Vec::new(),
        frame_index: Vec::new(),
        lits: Vec::new(),
        exact: Vec::new(),
        sensor: vec![Vec::new(); exposures.len()],
        signal_dn: vec![0.0; exposures.len()],
    };
    let moving = !renderer.subject().is_static();
    let mut image = LinearImage::zeros(layout.width as u32, layout.height as u32);
    for step in plan.steps() {
        if step.kind != StepKind::Pattern {
            continue;
        }
        let lit = lit_of(&layout.index, &step.lights, &step.levels);
        if lit.is_empty() {
            continue;
        }
        let t_ns = plan.t_ns(step.frame);
        if moving {
            let lights: Vec<(u32, f32)> = step
                .lights
                .iter()
                .copied()
                .zip(step.levels.iter().copied())
                .collect();
            image = renderer.render_linear(scene.camera, &lights, t_ns)?;
        } else {
            let mut wv = vec![[0.0f32; 3]; n];
            for &(j, l) in &lit {
                wv[j] = [l as f32; 3];
            }
            scene.basis.relight_into(&wv, &mut image.rgb, 1)?;
        }
        cap.exact
            .push(mask.iter().map(|&(_, s)| f64::from(image.rgb[s])).collect());
        for (e, exp) in exposures.iter().enumerate() {
            let seed = family_seed(&exp.sensor, fi, step.frame);
            let y = sensor_values(&image, layout.format, &exp.sensor, seed, mask)?;
            let k = dn_per_unit(&exp.sensor);
            cap.signal_dn[e] += cap.exact.last().map_or(0.0, |v| v.iter().sum::<f64>()) * k;
            cap.sensor[e].push(y);
        }
        cap.times_ns.push(t_ns);
        cap.frame_index.push(step.frame);
        cap.lits.push(lit);
    }
    let samples = (cap.times_ns.len() * mask.len()).max(1) as f64;
    cap.signal_dn.iter_mut().for_each(|s| *s /= samples);
    Ok(cap)
}

/// Checks that every shorter take's pattern frames are the longest take's
/// first ones, so one capture serves every length; returns each length's
/// frame count.
pub fn check_prefixes(dome: &DomeCalibration, fi: usize, seconds: &[f64]) -> StudyResult<Vec<u64>> {
    let (family, kind, k) = FAMILIES[fi];
    let longest = seconds.iter().copied().fold(0.0, f64::max);
    let exposure = SensorConfig::default().exposure_us;
    let long = Plan::new(dome, &family_config(kind, k, longest, exposure))?;
    let mut counts = Vec::new();
    for &s in seconds {
        let short = Plan::new(dome, &family_config(kind, k, s, exposure))?;
        counts.push(short.frame_count());
        let same = short.steps().zip(long.steps()).all(|(a, b)| {
            a.frame == b.frame && a.kind == b.kind && a.lights == b.lights && a.levels == b.levels
        });
        if !same || short.frame_count() > long.frame_count() {
            bail!("{family}: the {s} s take is not the first part of the {longest} s take");
        }
    }
    Ok(counts)
}

/// The truth at one instant: every OLAT image (level 1, noise-free) and
/// the face under each map, at the mask's pixels; and the RGB images the
/// SSIM compares with.
#[derive(Debug, Clone)]
pub struct Truth {
    pub t_ns: u64,
    /// `lights x pixels`.
    pub olat: Vec<f64>,
    /// Per map, per pixel.
    pub env: Vec<Vec<f64>>,
    /// Demosaiced, per SSIM light then per map.
    rgb: Vec<Vec<[f32; 3]>>,
}

/// The instants of a take: the validation instant chooses the prior's
/// weight; the test instants are scored. Kept apart so that no choice can
/// see a test instant.
#[derive(Debug, Clone)]
pub struct Instants {
    pub validation: Truth,
    pub tests: Vec<Truth>,
}

/// Half a frame at 90 fps: the instants fall between frames.
const HALF_FRAME_NS: u64 = 5_555_556;

/// Validation at a fifth of the take, tests at two, three and four fifths.
fn instant_times(seconds: f64) -> (u64, Vec<u64>) {
    let at = |f: f64| (seconds * f * 1e9) as u64 + HALF_FRAME_NS;
    (at(0.2), vec![at(0.4), at(0.6), at(0.8)])
}

fn truth_at(
    scene: &Scene<'_>,
    layout: &Layout,
    renderer: &Renderer,
    t_ns: u64,
    mask: &Mask,
) -> StudyResult<Truth> {
    let n = scene.basis.len();
    let p = mask.len();
    let mut olat = Vec::with_capacity(n * p);
    for (j, light) in scene.basis.lights().iter().enumerate() {
        if renderer.subject().is_static() {
            let img = scene.basis.image(j).context("basis image")?;
            olat.extend(mask.iter().map(|&(_, s)| f64::from(img[s])));
        } else {
            let img = renderer.render_linear(scene.camera, &[(light.id, 1.0)], t_ns)?;
            olat.extend(mask.iter().map(|&(_, s)| f64::from(img.rgb[s])));
        }
    }
    let env = relight_maps(layout, &olat, mask);
    let mut rgb = Vec::new();
    for &j in &layout.ssim_lights {
        rgb.push(to_rgb(layout, mask, &olat[j * p..(j + 1) * p])?);
    }
    for e in &env {
        rgb.push(to_rgb(layout, mask, e)?);
    }
    Ok(Truth {
        t_ns,
        olat,
        env,
        rgb,
    })
}

/// `sum_j w_j x_j` per map at each pixel's Bayer colour.
fn relight_maps(layout: &Layout, x: &[f64], mask: &Mask) -> Vec<Vec<f64>> {
    let p = mask.len();
    layout
        .map_weights
        .iter()
        .map(|w| {
            let mut out = vec![0.0f64; p];
            for (j, wj) in w.iter().enumerate() {
                let row = &x[j * p..(j + 1) * p];
                for ((o, v), &(_, s)) in out.iter_mut().zip(row).zip(mask) {
                    *o += f64::from(wj[s % 3]) * v;
                }
            }
            out
        })
        .collect()
}

/// Mosaic values at the mask's pixels (0 elsewhere), demosaiced bilinearly.
fn to_rgb(layout: &Layout, mask: &Mask, values: &[f64]) -> StudyResult<Vec<[f32; 3]>> {
    let mut raw = vec![0.0f32; layout.width * layout.height];
    for (&(i, _), v) in mask.iter().zip(values) {
        raw[i] = *v as f32;
    }
    Ok(demosaic(
        &raw,
        layout.width,
        layout.height,
        layout.format,
        Method::Bilinear,
    )?)
}

/// Errors of one reconstruction against one instant, summed so instants pool.
#[derive(Debug, Clone, Copy, Default)]
struct Score {
    olat: (f64, f64),
    env: (f64, f64),
    ssim_olat: f64,
    ssim_env: f64,
    ssim_count: (usize, usize),
}

impl Score {
    fn add(&mut self, o: &Score) {
        self.olat.0 += o.olat.0;
        self.olat.1 += o.olat.1;
        self.env.0 += o.env.0;
        self.env.1 += o.env.1;
        self.ssim_olat += o.ssim_olat;
        self.ssim_env += o.ssim_env;
        self.ssim_count.0 += o.ssim_count.0;
        self.ssim_count.1 += o.ssim_count.1;
    }

    fn rel(&self, target: Target) -> f64 {
        let (num, den) = match target {
            Target::Olat => self.olat,
            Target::EnvMaps => self.env,
        };
        (num / den.max(1e-300)).sqrt()
    }

    fn ssim(&self, target: Target) -> f64 {
        match target {
            Target::Olat => self.ssim_olat / self.ssim_count.0.max(1) as f64,
            Target::EnvMaps => self.ssim_env / self.ssim_count.1.max(1) as f64,
        }
    }
}

fn sq_sums(a: &[f64], truth: &[f64]) -> (f64, f64) {
    a.iter().zip(truth).fold((0.0, 0.0), |(n, d), (x, t)| {
        (n + (x - t) * (x - t), d + t * t)
    })
}

/// SSIM of a reconstruction's RGB after the colour alignment Q to the truth.
fn aligned_ssim(
    layout: &Layout,
    mask: &Mask,
    values: &[f64],
    truth: &[[f32; 3]],
) -> StudyResult<f64> {
    let mut rgb = to_rgb(layout, mask, values)?;
    let q = colour_alignment(&rgb, truth, None)?;
    apply(&q, &mut rgb);
    let flat = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    ssim_rgb(&flat(&rgb), &flat(truth), layout.width, layout.height)
}

fn score(
    layout: &Layout,
    mask: &Mask,
    x: &[f64],
    truth: &Truth,
    with_ssim: bool,
) -> StudyResult<Score> {
    let p = mask.len();
    let mut s = Score {
        olat: sq_sums(x, &truth.olat),
        ..Score::default()
    };
    let env = relight_maps(layout, x, mask);
    for (e, t) in env.iter().zip(&truth.env) {
        let (n, d) = sq_sums(e, t);
        s.env.0 += n;
        s.env.1 += d;
    }
    if with_ssim {
        let nl = layout.ssim_lights.len();
        for (k, &j) in layout.ssim_lights.iter().enumerate() {
            s.ssim_olat += aligned_ssim(layout, mask, &x[j * p..(j + 1) * p], &truth.rgb[k])?;
        }
        for (m, e) in env.iter().enumerate() {
            s.ssim_env += aligned_ssim(layout, mask, e, &truth.rgb[nl + m])?;
        }
        s.ssim_count = (nl, env.len());
    }
    Ok(s)
}

/// Which frames a capture's solve reads.
#[derive(Debug, Clone, Copy)]
enum Values {
    Exact,
    Sensor(usize),
}

fn normal_equations(
    cap: &Capture,
    values: Values,
    frames: &[usize],
    lights: usize,
    pixels: usize,
) -> StudyResult<NormalEquations> {
    let mut ne = NormalEquations::new(lights, pixels);
    for &f in frames {
        let y = match values {
            Values::Exact => &cap.exact[f],
            Values::Sensor(e) => &cap.sensor[e][f],
        };
        ne.add_frame(&cap.lits[f], y)?;
    }
    Ok(ne)
}

fn lights_seen(cap: &Capture, frames: &[usize], lights: usize) -> usize {
    let mut seen = vec![false; lights];
    for &f in frames {
        for &(j, _) in &cap.lits[f] {
            seen[j] = true;
        }
    }
    seen.iter().filter(|s| **s).count()
}

/// One reconstruction's result over a take's test instants.
#[derive(Debug, Clone)]
struct Eval {
    recon: Recon,
    weight: f64,
    frames: f64,
    lights_seen: f64,
    score: Score,
    solve_ms: f64,
}

/// The prior's weight for a solve, chosen by the OLAT error at the
/// validation instant alone: `solve` builds its normal equations for the
/// validation instant, and nothing here can reach a test instant.
fn choose_weight(
    grid: &[f64],
    validation: &Truth,
    mut solve: impl FnMut(f64) -> StudyResult<Vec<f64>>,
) -> StudyResult<f64> {
    let best = select_weight(grid, |w| {
        let x = solve(w)?;
        let (n, d) = sq_sums(&x, &validation.olat);
        Ok::<_, StudyError>((n / d.max(1e-300)).sqrt())
    })?;
    Ok(best.map_or(0.0, |(w, _)| w))
}

/// Where the weights come from: chosen on the validation instant (sensor
/// frames), or given (exact frames reuse the sensor frames' choice, so the
/// two differ only by the noise).
#[derive(Debug, Clone, Copy)]
enum Weights<'a> {
    Choose(&'a [f64]),
    Given(&'a [Eval]),
}

impl Weights<'_> {
    fn pick(
        &self,
        recon: Recon,
        validation: &Truth,
        solve: impl FnMut(f64) -> StudyResult<Vec<f64>>,
    ) -> StudyResult<f64> {
        match self {
            Weights::Choose(grid) => choose_weight(grid, validation, solve),
            Weights::Given(evals) => Ok(evals
                .iter()
                .find(|e| e.recon == recon)
                .map_or(0.0, |e| e.weight)),
        }
    }
}

/// Every reconstruction of one take (the first `cut` frames of `cap`).
#[allow(clippy::too_many_arguments)]
fn reconstruct(
    layout: &Layout,
    mask: &Mask,
    cap: &Capture,
    values: Values,
    cut: usize,
    seconds: f64,
    instants: &Instants,
    windows_s: &[f64],
    weights: Weights<'_>,
) -> StudyResult<Vec<Eval>> {
    let (n, p) = (layout.prior.lights(), mask.len());
    let with_ssim = matches!(values, Values::Sensor(_));
    let all: Vec<usize> = (0..cut).collect();
    let mut out = Vec::new();
    // Global solves: one answer for every instant.
    let t = Instant::now();
    let ne = normal_equations(cap, values, &all, n, p)?;
    let build_ms = t.elapsed().as_secs_f64() * 1e3;
    let seen = lights_seen(cap, &all, n) as f64;
    for recon in [Recon::LeastSquares, Recon::Prior] {
        let weight = match recon {
            Recon::Prior => weights.pick(recon, &instants.validation, |w| {
                Ok(ne.solve(RIDGE, Some((&layout.prior, w)))?)
            })?,
            _ => 0.0,
        };
        let t = Instant::now();
        let x = ne.solve(
            RIDGE,
            (recon == Recon::Prior).then_some((&layout.prior, weight)),
        )?;
        let solve_ms = build_ms + t.elapsed().as_secs_f64() * 1e3;
        let mut score = Score::default();
        for truth in &instants.tests {
            score.add(&self::score(layout, mask, &x, truth, with_ssim)?);
        }
        out.push(Eval {
            recon,
            weight,
            frames: cut as f64,
            lights_seen: seen,
            score,
            solve_ms,
        });
    }
    // Local solves: only the frames near each instant.
    let times = &cap.times_ns[..cut];
    for &window_s in windows_s.iter().filter(|w| **w <= seconds) {
        let recon = Recon::Local { window_s };
        let window_ns = (window_s * 1e9) as u64;
        let near = |t_ns: u64| frames_in_window(times, t_ns, window_ns);
        let v_frames = near(instants.validation.t_ns);
        let v_ne = normal_equations(cap, values, &v_frames, n, p)?;
        let weight = weights.pick(recon, &instants.validation, |w| {
            Ok(v_ne.solve(RIDGE, Some((&layout.prior, w)))?)
        })?;
        let (mut score, mut ms, mut frames, mut seen) = (Score::default(), 0.0, 0.0, 0.0);
        for truth in &instants.tests {
            let t = Instant::now();
            let f = near(truth.t_ns);
            let x = normal_equations(cap, values, &f, n, p)?
                .solve(RIDGE, Some((&layout.prior, weight)))?;
            ms += t.elapsed().as_secs_f64() * 1e3;
            frames += f.len() as f64;
            seen += lights_seen(cap, &f, n) as f64;
            score.add(&self::score(layout, mask, &x, truth, with_ssim)?);
        }
        let k = instants.tests.len().max(1) as f64;
        out.push(Eval {
            recon,
            weight,
            frames: frames / k,
            lights_seen: seen / k,
            score,
            solve_ms: ms / k,
        });
    }
    Ok(out)
}

fn build_layout(scene: &Scene<'_>, renderer: &Renderer) -> StudyResult<Layout> {
    let view = renderer.camera_view(scene.camera)?;
    let basis = scene.basis;
    let dirs: Vec<[f64; 3]> = basis.lights().iter().map(|l| l.position_mm).collect();
    let graph = LightGraph::nearest(&dirs, NEIGHBOURS.min(basis.len().saturating_sub(1)).max(1))?;
    let map_weights = scene
        .maps
        .iter()
        .map(|(_, m)| basis.envmap_weights(m, 2))
        .collect::<Result<Vec<_>, _>>()?;
    let n = basis.len();
    let count = SSIM_LIGHTS.min(n);
    Ok(Layout {
        format: view.pixel_format,
        width: basis.width(),
        height: basis.height(),
        index: basis
            .lights()
            .iter()
            .enumerate()
            .map(|(j, l)| (l.id, j))
            .collect(),
        map_weights,
        prior: graph.prior(),
        ssim_lights: (0..count).map(|i| i * n / count.max(1)).collect(),
    })
}

/// The static mask, and for a moving subject every pixel it covers at any
/// of the instants too.
fn study_mask(
    scene: &Scene<'_>,
    layout: &Layout,
    renderer: &Renderer,
    times: &[u64],
) -> StudyResult<Mask> {
    let mut mask = static_mask(scene.basis, layout.format)?;
    if renderer.subject().is_static() {
        return Ok(mask);
    }
    let Some(cell) = layout.format.bayer_cell() else {
        bail!("not a Bayer camera");
    };
    let mut covered = vec![false; layout.width * layout.height];
    mask.iter().for_each(|&(i, _)| covered[i] = true);
    for &t in times {
        let g = renderer.gbuffer(scene.camera, t)?;
        for (i, c) in g.coverage.iter().enumerate() {
            covered[i] |= *c > 0.0;
        }
    }
    let w = layout.width;
    mask = (0..covered.len())
        .filter(|&i| covered[i])
        .map(|i| (i, i * 3 + channel_of(cell, i % w, i / w)))
        .collect();
    Ok(mask)
}

/// The whole sweep: rows, and each family's frame signal per exposure.
/// `edit_tests` may change the test instants' truths before they are
/// scored (tests use it to show the weights never depend on them).
pub fn pattern_study(
    scene: &Scene<'_>,
    sweep: &Sweep,
    edit_tests: &dyn Fn(&mut Truth),
) -> StudyResult<(Vec<StudyRow>, Vec<Signal>)> {
    let longest = sweep.seconds.iter().copied().fold(0.0, f64::max);
    if longest <= 0.0 {
        bail!("capture seconds: need at least one length > 0");
    }
    let mut frame_counts = Vec::new();
    for fi in 0..FAMILIES.len() {
        frame_counts = check_prefixes(scene.dome, fi, &sweep.seconds)?;
    }
    let (mut rows, mut signals) = (Vec::new(), Vec::new());
    for &speed in &sweep.speeds {
        let subject = SubjectConfig::moving_at(speed)
            .with_context(|| format!("speed {speed}: must be finite and >= 0"))?;
        let renderer = Renderer::new(scene.dome, subject, scene.scale)?;
        let layout = build_layout(scene, &renderer)?;
        let all_times: Vec<u64> = sweep
            .seconds
            .iter()
            .flat_map(|&s| {
                let (v, t) = instant_times(s);
                std::iter::once(v).chain(t)
            })
            .collect();
        let mask = study_mask(scene, &layout, &renderer, &all_times)?;
        eprintln!("pattern-study: speed {speed}, {} pixels", mask.len());
        let mut instants = Vec::new();
        for &s in &sweep.seconds {
            let (v, tests) = instant_times(s);
            let mut tests = tests
                .into_iter()
                .map(|t| truth_at(scene, &layout, &renderer, t, &mask))
                .collect::<StudyResult<Vec<_>>>()?;
            tests.iter_mut().for_each(edit_tests);
            let validation = truth_at(scene, &layout, &renderer, v, &mask)?;
            instants.push(Instants { validation, tests });
        }
        for fi in 0..FAMILIES.len() {
            let cap = capture(
                scene,
                &layout,
                &renderer,
                fi,
                longest,
                &mask,
                &sweep.exposures,
            )?;
            if speed == sweep.speeds[0] {
                for (e, exp) in sweep.exposures.iter().enumerate() {
                    signals.push(Signal {
                        family: cap.family,
                        exposure: exp.name,
                        dn: cap.signal_dn[e],
                    });
                }
            }
            for (si, &s) in sweep.seconds.iter().enumerate() {
                let frames = frame_counts[si];
                let cut = cap.frame_index.partition_point(|&f| f < frames);
                for (e, exp) in sweep.exposures.iter().enumerate() {
                    let inst = &instants[si];
                    let sensor = reconstruct(
                        &layout,
                        &mask,
                        &cap,
                        Values::Sensor(e),
                        cut,
                        s,
                        inst,
                        &sweep.windows_s,
                        Weights::Choose(&sweep.weights),
                    )?;
                    let exact = reconstruct(
                        &layout,
                        &mask,
                        &cap,
                        Values::Exact,
                        cut,
                        s,
                        inst,
                        &sweep.windows_s,
                        Weights::Given(&sensor),
                    )?;
                    for (a, b) in sensor.iter().zip(&exact) {
                        for target in [Target::Olat, Target::EnvMaps] {
                            rows.push(StudyRow {
                                family: cap.family,
                                target,
                                recon: a.recon,
                                seconds: s,
                                speed,
                                exposure: exp.name,
                                weight: a.weight,
                                frames: a.frames,
                                lights_seen: a.lights_seen,
                                err_exact: b.score.rel(target),
                                err_sensor: a.score.rel(target),
                                ssim: a.score.ssim(target),
                                solve_ms: a.solve_ms,
                            });
                        }
                    }
                }
            }
        }
    }
    Ok((rows, signals))
}

/// An indoor-like lat-long map: dim warm walls and floor, a bright ceiling
/// panel overhead (elevation above 60 degrees) and a cool window on the
/// subject's right (azimuth -70 to -30 degrees, elevation 0 to 35).
pub fn indoor(width: usize, height: usize) -> EnvMap {
    EnvMap::from_directions(width, height, |d| {
        let el = d[1].clamp(-1.0, 1.0).asin().to_degrees();
        let az = d[0].atan2(d[2]).to_degrees();
        if el > 60.0 {
            [2.0, 1.9, 1.6]
        } else if (-70.0..=-30.0).contains(&az) && (0.0..=35.0).contains(&el) {
            [1.2, 1.4, 1.7]
        } else if el < 0.0 {
            [0.10, 0.08, 0.06]
        } else {
            [0.16, 0.14, 0.12]
        }
    })
}

/// The study's maps, 64x32: sun and sky, the sky alone, and indoor.
pub fn study_maps() -> Vec<(&'static str, EnvMap)> {
    vec![
        ("sun and sky", sun_and_sky(64, 32, true)),
        ("sky without sun", sun_and_sky(64, 32, false)),
        ("indoor", indoor(64, 32)),
    ]
}

/// A family's cycle (every light, group or set once, fully-lit frames
/// included) in seconds at the plan's frame rate.
pub fn cycle_seconds(dome: &DomeCalibration) -> StudyResult<Vec<(&'static str, f64)>> {
    FAMILIES
        .iter()
        .map(|&(family, kind, k)| {
            let plan = Plan::new(
                dome,
                &family_config(kind, k, 1.0, SensorConfig::default().exposure_us),
            )?;
            let fps = plan.config().fps_millihertz() as f64 / 1000.0;
            Ok((family, plan.cycle_frames() as f64 / fps))
        })
        .collect()
}

/// The least sensor-frame error over the reconstructions of one setting.
fn best<'a>(
    rows: &'a [StudyRow],
    family: &str,
    target: Target,
    speed: f64,
    exposure: &str,
    seconds: f64,
) -> Option<&'a StudyRow> {
    rows.iter()
        .filter(|r| {
            r.family == family
                && r.target == target
                && r.speed == speed
                && r.exposure == exposure
                && r.seconds == seconds
        })
        .min_by(|a, b| a.err_sensor.total_cmp(&b.err_sensor))
}

fn pct(v: f64) -> String {
    format!("{} %", lightstage_plot::sig3(v * 100.0))
}

fn unique<T: PartialEq + Copy>(it: impl Iterator<Item = T>) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for v in it {
        if !out.contains(&v) {
            out.push(v);
        }
    }
    out
}

/// Which term dominates a row's error: the exact-frame error (motion,
/// rank, the prior's bias) or the noise `sqrt(sensor^2 - exact^2)`.
fn dominance(r: &StudyRow) -> String {
    let noise = (r.err_sensor * r.err_sensor - r.err_exact * r.err_exact)
        .max(0.0)
        .sqrt();
    let what = if r.err_exact >= noise {
        "motion and rank dominate"
    } else {
        "noise dominates"
    };
    format!(
        "{} with {}: {} from sensor frames, {} from exact frames (motion, rank, bias), noise term {}: {what}",
        r.family,
        r.recon,
        pct(r.err_sensor),
        pct(r.err_exact),
        pct(noise)
    )
}

/// The study's findings, each sentence computed from the rows.
pub fn study_findings(rows: &[StudyRow], signals: &[Signal], cycles: &[(&str, f64)]) -> String {
    let mut out = Vec::new();
    let Some(longest) = rows.iter().map(|r| r.seconds).reduce(f64::max) else {
        return String::new();
    };
    let speeds = unique(rows.iter().map(|r| r.speed));
    let exposures = unique(rows.iter().map(|r| r.exposure));
    let families = unique(rows.iter().map(|r| r.family));
    let sig = |f: &str, e: &str| {
        signals
            .iter()
            .find(|s| s.family == f && s.exposure == e)
            .map(|s| s.dn)
    };
    for e in &exposures {
        let parts: Vec<String> = families
            .iter()
            .filter_map(|f| sig(f, e).map(|dn| format!("{f} {} DN", lightstage_plot::sig3(dn))))
            .collect();
        out.push(format!(
            "- Mean pattern-frame signal over the subject at {e} exposure: {}.",
            parts.join(", ")
        ));
    }
    if let Some(zero) = speeds.iter().find(|s| **s == 0.0) {
        let ls: Vec<String> = families
            .iter()
            .filter_map(|f| {
                rows.iter()
                    .find(|r| {
                        r.family == *f
                            && r.speed == *zero
                            && r.exposure == exposures[0]
                            && r.seconds == longest
                            && r.target == Target::Olat
                            && r.recon == Recon::LeastSquares
                    })
                    .map(|r| format!("{f} {}", lightstage_plot::sig3(r.err_sensor)))
            })
            .collect();
        out.push(format!(
            "- Zero motion ({} exposure, {longest} s, least squares, OLAT target): {} — the setup of `report pattern-family`, whose numbers a test pins.",
            exposures[0],
            ls.join(", ")
        ));
    }
    for target in [Target::Olat, Target::EnvMaps] {
        for e in &exposures {
            let parts: Vec<String> = speeds
                .iter()
                .filter_map(|&sp| {
                    families
                        .iter()
                        .filter_map(|f| best(rows, f, target, sp, e, longest))
                        .min_by(|a, b| a.err_sensor.total_cmp(&b.err_sensor))
                        .map(|w| {
                            format!(
                                "speed {sp}: {} ({}, {})",
                                w.family,
                                w.recon,
                                pct(w.err_sensor)
                            )
                        })
                })
                .collect();
            out.push(format!(
                "- Winner, {target} target, {e} exposure, {longest} s: {}.",
                parts.join("; ")
            ));
        }
    }
    // Group-5 against OLAT in every setting.
    let settings: Vec<(Target, f64, &str, f64)> = unique(
        rows.iter()
            .map(|r| (r.target, r.speed, r.exposure, r.seconds)),
    );
    let close: Vec<String> = settings
        .iter()
        .filter_map(|&(t, sp, e, s)| {
            let (g, o) = (
                best(rows, "Group-5", t, sp, e, s)?,
                best(rows, "OLAT", t, sp, e, s)?,
            );
            (g.err_sensor <= 1.1 * o.err_sensor).then(|| {
                format!(
                    "{t} at speed {sp}, {e}, {s} s ({} against {})",
                    pct(g.err_sensor),
                    pct(o.err_sensor)
                )
            })
        })
        .collect();
    if close.is_empty() {
        out.push(format!(
            "- Group-5 never comes within 10 % of OLAT's error in any of the {} settings (target, speed, exposure, seconds; each family's best reconstruction).",
            settings.len()
        ));
    } else {
        let shown: Vec<&String> = close.iter().take(8).collect();
        out.push(format!(
            "- Group-5 comes within 10 % of OLAT's error, or beats it, in {} of {} settings (each family's best reconstruction), e.g. {}.",
            close.len(),
            settings.len(),
            shown.iter().map(|s| s.as_str()).collect::<Vec<_>>().join("; ")
        ));
    }
    let prior_rows: Vec<&StudyRow> = rows
        .iter()
        .filter(|r| r.recon != Recon::LeastSquares && r.target == Target::Olat)
        .collect();
    if let Some(top) = prior_rows.iter().map(|r| r.weight).reduce(f64::max) {
        let at_top = prior_rows.iter().filter(|r| r.weight == top).count();
        out.push(format!(
            "- The validation instant chose the grid's largest prior weight ({top}) for {at_top} of {} solves with the prior: where it did, a stronger prior might do better still.",
            prior_rows.len()
        ));
    }
    let perf = speeds
        .iter()
        .copied()
        .find(|s| *s == 1.0)
        .or(speeds.last().copied());
    if let Some(sp) = perf {
        for f in ["OLAT", "Group-5"] {
            if let Some(r) = best(rows, f, Target::Olat, sp, exposures[0], longest) {
                out.push(format!(
                    "- Why, at speed {sp}, {} exposure, {longest} s, OLAT target: {}.",
                    exposures[0],
                    dominance(r)
                ));
            }
        }
    }
    if let (Some(&fast), Some(g5)) = (
        speeds.iter().max_by(|a, b| a.total_cmp(b)),
        cycles.iter().find(|c| c.0 == "Group-5"),
    ) && fast > 0.0
    {
        let mine: Vec<&StudyRow> = rows.iter().filter(|r| r.speed == fast).collect();
        let finite = mine
            .iter()
            .all(|r| r.err_sensor.is_finite() && r.err_exact.is_finite() && r.ssim.is_finite());
        let (lo, hi) = mine.iter().fold((f64::MAX, f64::MIN), |(lo, hi), r| {
            (lo.min(r.err_sensor), hi.max(r.err_sensor))
        });
        out.push(format!(
            "- Faster than a cycle: at speed {fast} the expression period is {} s against Group-5's cycle of {} s; its {} rows are {}, errors {} to {}.",
            lightstage_plot::sig3(2.0 / fast),
            lightstage_plot::sig3(g5.1),
            mine.len(),
            if finite { "all finite" } else { "NOT all finite" },
            pct(lo),
            pct(hi)
        ));
    }
    if let Some(low) = exposures.get(1) {
        let mine: Vec<&StudyRow> = rows
            .iter()
            .filter(|r| r.family == "Group-10" && r.exposure == *low)
            .collect();
        let finite = mine
            .iter()
            .all(|r| r.err_sensor.is_finite() && r.ssim.is_finite());
        if let Some(b) = speeds
            .first()
            .and_then(|&sp| best(rows, "Group-10", Target::Olat, sp, low, longest))
        {
            out.push(format!(
                "- Group-10 at the noise floor ({low}, frame signal {} DN): {} rows {}; at speed {}, {longest} s its best OLAT-target error is {} ({}).",
                sig("Group-10", low).map_or("?".into(), lightstage_plot::sig3),
                mine.len(),
                if finite { "all finite" } else { "NOT all finite" },
                b.speed,
                pct(b.err_sensor),
                b.recon
            ));
        }
    }
    out.join("\n")
}

/// The reconstructions a plot shows: least squares, the prior, and the
/// local solve with the window closest to 2 s (longer than Group-5's cycle).
fn plotted(recon: Recon, windows_s: &[f64]) -> Option<&'static str> {
    let local = windows_s
        .iter()
        .copied()
        .min_by(|a, b| (a - 2.0).abs().total_cmp(&(b - 2.0).abs()));
    match recon {
        Recon::LeastSquares => Some("ls"),
        Recon::Prior => Some("prior"),
        Recon::Local { window_s } if Some(window_s) == local => Some("local"),
        Recon::Local { .. } => None,
    }
}

/// Writes `pattern-study.md` and its plots under `out`; returns the findings.
pub fn write_pattern_study(
    out: &std::path::Path,
    setup: &str,
    rows: &[StudyRow],
    signals: &[Signal],
    cycles: &[(&str, f64)],
    sweep: &Sweep,
) -> StudyResult<String> {
    use std::fmt::Write as _;
    let findings = study_findings(rows, signals, cycles);
    let cyc: Vec<String> = cycles
        .iter()
        .map(|(f, s)| format!("{f} {} s", lightstage_plot::sig3(*s)))
        .collect();
    let exp: Vec<String> = sweep
        .exposures
        .iter()
        .map(|e| format!("*{}* {} us", e.name, e.sensor.exposure_us))
        .collect();
    let mut md = format!(
        "# Pattern study: which family to capture a moving face with\n\n\
         Written by `lightstage report pattern-study --out docs/results`. {setup}\n\n\
         The question of the paper's Table 3, without its network. **Subject**: \
         `SubjectConfig::moving_at(speed)`: yaw 8 degrees over 4 s, pitch 4 degrees over 5 s, \
         the jaw opening every 2 s, all periods divided by `speed` (1 is the *performance \
         speed*, 0 the static neutral subject); speeds {speeds:?}. **Capture**: each family's \
         take (`lightstage_patterns::Plan`, 90 fps, a fully-lit frame every third frame, \
         pattern level 1) is planned for the longest length and every pattern frame is rendered \
         at its own instant `t_f = plan.t_ns(frame)` with `Renderer::render_linear` (at speed 0, \
         the static basis summed with the frame's levels, exactly as `report pattern-family`), \
         then exposed through the sensor per setting ({exposures}; shot and read noise, 8 bits, \
         a seed per frame). Shorter takes are the longest take's first frames (checked against \
         their own plans). Cycles: {cycles}. **Instants**: validation at 1/5 of the take, tests \
         at 2/5, 3/5, 4/5 (each half a frame off the frame grid, so no frame shows it). \
         **Truth** at an instant `t*`: every light's OLAT image rendered at `t*` (level 1, \
         noise-free); under a map, `sum_j w_j OLAT_j(t*)` with the envmap report's Voronoi \
         weights (2x2 directions per texel) for three 64x32 maps: *sun and sky* \
         (`sun_and_sky`), *sky without sun*, and *indoor* (dim walls, a ceiling panel above \
         60 degrees elevation, a cool window on the subject's right). **Reconstructions** \
         (per pixel of the Bayer mosaic, f64, Cholesky, ridge {RIDGE:e} x mean diag(A^T A)): \
         *least squares* over all the take's pattern frames; *light prior*: the same plus \
         `lambda L^T L`, `L` the Laplacian of the lights' {NEIGHBOURS}-nearest-neighbour graph \
         on the sphere (symmetric, unit weights), `lambda = w x mean diag(A^T A) / mean \
         diag(L^T L)` with `w` from {weights:?} chosen by the least OLAT error at the \
         validation instant (the test instants never take part); *local W s + prior*: only the \
         frames with `|t_f - t*| <= W/2`, prior included (its `w` chosen the same way, at the \
         validation instant's own window), windows {windows:?} s up to the take's length. \
         Global solves give one answer for every instant; local solves one per instant. \
         Fully-lit frames are not used.\n\n\
         Columns: *error* is the relative RMS over the subject's pixels (mosaic) and the three \
         test instants, of all lights (OLAT target) or of the three relit images (env maps); \
         *exact* uses the noise-free frames (motion, rank and the prior's bias only) with the \
         weight the sensor frames chose; *SSIM* is the mean over the test instants of {SSIM_LIGHTS} \
         lights spread over the dome (OLAT) or of the three maps, after the 3x3 colour \
         alignment Q (`align::colour_alignment`), both images demosaiced bilinearly from the \
         subject's mosaic; *solve* is building the normal equations and solving for one \
         instant (the weight's choice not included); *frames* and *lights seen* are per solve.\n\n\
         What these rows show (each sentence computed from the table below):\n\n\
         {findings}\n\n\
         | family | target | reconstruction | seconds | speed | exposure | prior w | frames | lights seen | error, exact frames | error, sensor frames | SSIM after Q | solve (ms) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        speeds = sweep.speeds,
        exposures = exp.join(", "),
        cycles = cyc.join(", "),
        weights = sweep.weights,
        windows = sweep.windows_s,
    );
    for r in rows {
        writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {:.0} | {:.0} | {:.3e} | {:.3e} | {:.4} | {:.1} |",
            r.family,
            r.target,
            r.recon,
            r.seconds,
            r.speed,
            r.exposure,
            r.weight,
            r.frames,
            r.lights_seen,
            r.err_exact,
            r.err_sensor,
            r.ssim,
            r.solve_ms
        )?;
    }
    let perf = if sweep.speeds.contains(&1.0) {
        1.0
    } else {
        sweep.speeds.last().copied().unwrap_or(0.0)
    };
    let e0 = sweep.exposures.first().map_or("default", |e| e.name);
    md.push('\n');
    for target in [Target::Olat, Target::EnvMaps] {
        let t = match target {
            Target::Olat => "olat",
            Target::EnvMaps => "env",
        };
        for kind in ["ls", "prior", "local"] {
            let name = format!("pattern-study-{t}-{kind}.png");
            let series = FAMILIES
                .iter()
                .map(|(f, _, _)| (*f, perf))
                .map(|(f, sp)| Series {
                    name: format!("{f}, speed {sp}"),
                    points: rows
                        .iter()
                        .filter(|r| {
                            r.family == f
                                && r.speed == sp
                                && r.exposure == e0
                                && r.target == target
                                && plotted(r.recon, &sweep.windows_s) == Some(kind)
                        })
                        .map(|r| (r.seconds, r.err_sensor))
                        .collect(),
                })
                .collect();
            Plot {
                title: format!("{target} target, {kind}, speed {perf}, {e0} exposure"),
                x_label: "capture seconds (log)".into(),
                y_label: "relative RMS error at the test instants (log)".into(),
                series,
                legend_at: LegendAt::LowerLeft,
            }
            .write_png(&out.join(&name))?;
            writeln!(
                md,
                "![{target} target, {kind}: error against capture seconds]({name})"
            )?;
        }
    }
    let longest = sweep.seconds.iter().copied().fold(0.0, f64::max);
    let series = FAMILIES
        .iter()
        .map(|(f, _, _)| {
            let mut points: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| {
                    r.family == *f
                        && r.speed == perf
                        && r.exposure == e0
                        && r.target == Target::Olat
                        && r.seconds == longest
                })
                .map(|r| (r.solve_ms.max(1e-3), r.err_sensor))
                .collect();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            Series {
                name: (*f).into(),
                points,
            }
        })
        .collect();
    Plot {
        title: format!(
            "OLAT target, speed {perf}, {e0} exposure, {longest} s: every reconstruction"
        ),
        x_label: "solve ms per instant (log)".into(),
        y_label: "relative RMS error (log)".into(),
        series,
        legend_at: LegendAt::UpperRight,
    }
    .write_png(&out.join("pattern-study-time.png"))?;
    md.push_str("![error against solve time](pattern-study-time.png)\n");
    std::fs::write(out.join("pattern-study.md"), md)?;
    Ok(findings)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::sim_basis;
    use crate::report::{FamilyRow, pattern_family};
    use lightstage_schemas::SimDomeSpec;

    /// A 40-light dome at 1/128 scale, the reports' test size.
    fn tiny() -> (DomeCalibration, u32, OlatBasis) {
        let dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 40,
            cameras: 6,
            ..SimDomeSpec::default()
        });
        let cam = dome
            .cameras
            .iter()
            .max_by(|a, b| a.position_mm()[2].total_cmp(&b.position_mm()[2]))
            .map_or(0, |c| c.id);
        let r = Renderer::new(&dome, SubjectConfig::static_neutral(), SCALE).unwrap();
        let basis = sim_basis(&r, &dome, cam, None).unwrap();
        (dome, cam, basis)
    }

    const SCALE: f64 = 1.0 / 128.0;

    fn sweep(seconds: &[f64], speeds: &[f64], exposures: Vec<Exposure>) -> Sweep {
        Sweep {
            seconds: seconds.to_vec(),
            speeds: speeds.to_vec(),
            exposures,
            windows_s: vec![0.5],
            weights: vec![0.0, 1e-2, 1.0],
        }
    }

    fn run(
        dome: &DomeCalibration,
        cam: u32,
        basis: &OlatBasis,
        sw: &Sweep,
        edit: &dyn Fn(&mut Truth),
    ) -> (Vec<StudyRow>, Vec<Signal>) {
        let scene = Scene {
            dome,
            camera: cam,
            basis,
            scale: SCALE,
            maps: study_maps(),
        };
        pattern_study(&scene, sw, edit).unwrap()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * b.abs().max(1e-30)
    }

    #[test]
    fn zero_motion_reproduces_the_pattern_family_numbers() {
        let (dome, cam, basis) = tiny();
        let r = Renderer::new(&dome, SubjectConfig::static_neutral(), SCALE).unwrap();
        let family: Vec<FamilyRow> =
            pattern_family(&dome, &r, cam, &basis, &[1.0], &SensorConfig::default()).unwrap();
        let (rows, _) = run(
            &dome,
            cam,
            &basis,
            &sweep(&[1.0], &[0.0], exposures()[..1].to_vec()),
            &|_| {},
        );
        for f in &family {
            let s = rows
                .iter()
                .find(|r| {
                    r.family == f.family
                        && r.target == Target::Olat
                        && r.recon == Recon::LeastSquares
                })
                .unwrap();
            assert!(
                close(s.err_sensor, f.err_noisy),
                "{}: {} vs {}",
                f.family,
                s.err_sensor,
                f.err_noisy
            );
            assert!(
                close(s.err_exact, f.err_exact),
                "{}: {} vs {}",
                f.family,
                s.err_exact,
                f.err_exact
            );
            assert_eq!(s.frames as usize, f.pattern_frames);
            assert_eq!(s.lights_seen as usize, f.lights_seen);
        }
        // The numbers differ between families, so equality is not vacuous.
        assert!(family[0].err_noisy != family[2].err_noisy);
    }

    #[test]
    fn the_prior_weight_is_chosen_without_the_test_instants() {
        let (dome, cam, basis) = tiny();
        let sw = sweep(&[1.0], &[1.0], exposures()[..1].to_vec());
        let (plain, _) = run(&dome, cam, &basis, &sw, &|_| {});
        // Test truths replaced by something else entirely: the scores move,
        // the chosen weights do not.
        let (edited, _) = run(&dome, cam, &basis, &sw, &|t| {
            t.olat.iter_mut().for_each(|v| *v = 0.5 * *v + 0.01);
            t.env.iter_mut().flatten().for_each(|v| *v *= 3.0);
        });
        assert_eq!(plain.len(), edited.len());
        let mut moved = 0;
        for (a, b) in plain.iter().zip(&edited) {
            assert_eq!((a.family, a.recon, a.target), (b.family, b.recon, b.target));
            assert_eq!(a.weight, b.weight, "{} {}", a.family, a.recon);
            moved += usize::from(!close(a.err_sensor, b.err_sensor));
        }
        assert_eq!(moved, plain.len(), "every score reads the test truths");
        // Directly: the validation truth alone decides.
        let truth = |scale: f64| Truth {
            t_ns: 0,
            olat: vec![scale; 4],
            env: Vec::new(),
            rgb: Vec::new(),
        };
        let solve = |w: f64| Ok(vec![w; 4]);
        assert_eq!(
            choose_weight(&[0.0, 1.0, 2.0], &truth(1.0), solve).unwrap(),
            1.0
        );
        assert_eq!(
            choose_weight(&[0.0, 1.0, 2.0], &truth(2.0), solve).unwrap(),
            2.0
        );
    }

    #[test]
    fn a_subject_faster_than_a_cycle_gives_finite_errors() {
        let (dome, cam, basis) = tiny();
        let cycles = cycle_seconds(&dome).unwrap();
        let group5 = cycles.iter().find(|c| c.0 == "Group-5").unwrap().1;
        // The jaw's period, 2 s / speed, is shorter than a Group-5 cycle.
        let speed = 40.0;
        assert!(2.0 / speed < group5, "{group5}");
        let (rows, _) = run(
            &dome,
            cam,
            &basis,
            &sweep(&[1.0], &[speed], exposures()[..1].to_vec()),
            &|_| {},
        );
        assert_eq!(rows.len(), FAMILIES.len() * 3 * 2);
        assert!(
            rows.iter()
                .all(|r| r.err_sensor.is_finite() && r.err_exact.is_finite() && r.ssim.is_finite())
        );
        // Motion leaves an error no noise-free frame removes.
        let olat = best(&rows, "OLAT", Target::Olat, speed, "default", 1.0).unwrap();
        assert!(olat.err_exact > 1e-2, "{olat:?}");
        let f = study_findings(&rows, &[], &cycles);
        assert!(
            f.contains(&format!(
                "at speed {speed} the expression period is 0.0500 s"
            )),
            "{f}"
        );
        assert!(f.contains("all finite"), "{f}");
    }

    #[test]
    fn group10_at_the_noise_floor_is_finite_and_worse_than_at_the_default() {
        let (dome, cam, basis) = tiny();
        let (rows, signals) = run(
            &dome,
            cam,
            &basis,
            &sweep(&[1.0], &[0.0], exposures()),
            &|_| {},
        );
        let g10: Vec<&StudyRow> = rows.iter().filter(|r| r.family == "Group-10").collect();
        assert!(
            g10.iter()
                .all(|r| r.err_sensor.is_finite() && r.ssim.is_finite())
        );
        let at = |e: &str| {
            best(&rows, "Group-10", Target::Olat, 0.0, e, 1.0)
                .unwrap()
                .err_sensor
        };
        assert!(
            at("low light") > at("default"),
            "{} vs {}",
            at("low light"),
            at("default")
        );
        let dn = |f: &str, e: &str| {
            signals
                .iter()
                .find(|s| s.family == f && s.exposure == e)
                .unwrap()
                .dn
        };
        // A tenth of the light: Group-10 carries about an OLAT frame's default signal.
        let ratio = dn("Group-10", "low light") / dn("OLAT", "default");
        assert!((0.5..2.0).contains(&ratio), "{ratio}");
    }

    #[test]
    fn shorter_takes_are_the_first_frames_of_the_longest() {
        let (dome, _, _) = tiny();
        for fi in 0..FAMILIES.len() {
            assert_eq!(
                check_prefixes(&dome, fi, &[1.0, 2.0, 4.0]).unwrap(),
                [90, 180, 360]
            );
        }
    }

    fn row(family: &'static str, speed: f64, recon: Recon, err: f64, exact: f64) -> StudyRow {
        StudyRow {
            family,
            target: Target::Olat,
            recon,
            seconds: 16.0,
            speed,
            exposure: "default",
            weight: 0.0,
            frames: 1.0,
            lights_seen: 1.0,
            err_exact: exact,
            err_sensor: err,
            ssim: 0.9,
            solve_ms: 1.0,
        }
    }

    #[test]
    fn the_findings_say_whether_group5_comes_close_and_why_not() {
        let cycles = [("Group-5", 1.53)];
        let far = vec![
            row("OLAT", 1.0, Recon::LeastSquares, 0.10, 0.02),
            row("Group-5", 1.0, Recon::LeastSquares, 0.30, 0.29),
            row("Group-5", 1.0, Recon::Prior, 0.25, 0.24),
        ];
        let f = study_findings(&far, &[], &cycles);
        assert!(
            f.contains("Group-5 never comes within 10 % of OLAT's error in any of the 1 settings"),
            "{f}"
        );
        assert!(
            f.contains(
                "Group-5 with light prior: 25.0 % from sensor frames, 24.0 % from exact frames"
            ),
            "{f}"
        );
        assert!(f.contains("motion and rank dominate"), "{f}");
        assert!(f.contains("OLAT with least squares: 10.0 % from sensor frames, 2.00 % from exact frames (motion, rank, bias), noise term 9.80 %: noise dominates"), "{f}");
        assert!(
            f.contains(
                "Winner, OLAT target, default exposure, 16 s: speed 1: OLAT (least squares, 10.0 %)"
            ),
            "{f}"
        );
        assert!(
            f.contains("largest prior weight (0) for 1 of 1 solves"),
            "{f}"
        );
        let mut near = far.clone();
        near[2].err_sensor = 0.105;
        let f = study_findings(&near, &[], &cycles);
        assert!(
            f.contains(
                "Group-5 comes within 10 % of OLAT's error, or beats it, in 1 of 1 settings"
            ),
            "{f}"
        );
        assert_eq!(study_findings(&[], &[], &cycles), "");
    }
}
