//! Image formation: what each camera sees of an analytic head under the
//! lights the LED controllers latched. The method, its clamps and the CI
//! scale are in `docs/simulator.md`.
//!
//! ```no_run
//! use lightstage_schemas::{DomeCalibration, SimDomeSpec};
//! use lightstage_simulator::render::{CI_SCALE, Renderer, SensorConfig, SubjectConfig};
//! let dome = DomeCalibration::simulated(&SimDomeSpec::default());
//! let r = Renderer::new(&dome, SubjectConfig::static_neutral(), CI_SCALE).unwrap();
//! let linear = r.render_linear(0, &[(3, 1.0), (17, 0.5)], 0).unwrap();
//! let mosaic = r.expose(0, &linear, &SensorConfig::default()).unwrap();
//! ```

pub mod camera;
pub mod envmap;
pub mod exr;
pub mod sensor;
pub mod service;
pub mod subject;
pub mod vec;

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex, OnceLock};

use lightstage_schemas::DomeCalibration;
use thiserror::Error;

use crate::latched::LatchedLog;
use camera::CameraView;
pub use envmap::EnvMap;
pub use exr::{ExrError, ExrImage};
pub use sensor::{SensorConfig, expose, expose_plane, expose_plane_into, sensor_plane};
pub use service::{
    CameraFrame, ImageSource, RenderConfig, RenderService, RenderStats, RenderedCamera,
};
pub use subject::{Motion, PosedSubject, SubjectConfig};
use vec::V3;

/// The scale CI renders at: 1/64 of 2668x4096 is 42x64. At this scale the
/// take's frame mix (a fully-lit frame, then two pattern frames of up to
/// 10 lights, each exposed) for 140 cameras at 90 fps fits in 2 cores for a
/// static subject; 1/32 does not. Figures in `docs/simulator.md`.
pub const CI_SCALE: f64 = 1.0 / 64.0;

/// Radiant intensity of a light at level 1 and unit `rgb_gain`, in units
/// that make the irradiance of one light at 1100 mm, at normal incidence,
/// exactly 1. Linear images are radiances in these units.
pub const LIGHT_INTENSITY: f32 = 1100.0 * 1100.0;

/// The inverse-square law is clamped at this distance: an LED package is a
/// few millimetres across, so closer than that it is not a point source, and
/// the clamp keeps a light touching the skin finite (it saturates instead).
pub const MIN_LIGHT_DISTANCE_MM: f32 = 5.0;

/// Frames lighting at least this many lights are remembered per camera (for
/// a static subject) and returned again, bit for bit, when the same light
/// set and levels come back: the fully-lit frame of every third trigger.
const MEMO_MIN_LIGHTS: usize = 32;

#[derive(Debug, Error)]
pub enum RenderError {
    #[error("camera {id} is not in the calibration")]
    UnknownCamera { id: u32 },
    #[error("light {id} is not in the calibration")]
    UnknownLight { id: u32 },
    #[error("light {id} is listed twice in one frame")]
    DuplicateLight { id: u32 },
    #[error("light {id}: level {level} is not in 0..=1")]
    Level { id: u32, level: f32 },
    #[error("scale {scale} is not in (0, 1]")]
    Scale { scale: f64 },
    #[error("{field} {value} is not allowed (allowed: {allowed})")]
    Option {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("sensor {field} = {value} is not allowed (allowed: {allowed})")]
    Sensor {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("image sizes differ: {a:?} and {b:?}")]
    SizeMismatch { a: (u32, u32), b: (u32, u32) },
    #[error("environment map: {0}")]
    EnvMap(String),
    #[error(transparent)]
    Exr(#[from] ExrError),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// The drive level of a latched level code.
pub fn level_of_code(code: u16) -> f32 {
    f32::from(code) / 65535.0
}

/// The noise seed of camera `camera_id`'s frame at `trigger`: every frame's
/// noise differs, and a rerun with the same `seed` repeats it.
pub fn frame_seed(seed: u64, camera_id: u32, trigger: u64) -> u64 {
    seed ^ u64::from(camera_id).wrapping_mul(0xA24B_AED4_963E_E407)
        ^ trigger.wrapping_mul(0x9FB2_1C65_1E98_DF25)
}

/// A linear float RGB image, row-major, radiance in [`LIGHT_INTENSITY`] units.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearImage {
    pub width: u32,
    pub height: u32,
    /// `R, G, B` per pixel.
    pub rgb: Vec<f32>,
}

impl LinearImage {
    pub fn zeros(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            rgb: vec![0.0; width as usize * height as usize * 3],
        }
    }

    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn get(&self, x: u32, y: u32) -> [f32; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Pixel-wise sum (the image under both light sets).
    pub fn add(&self, other: &Self) -> Result<Self, RenderError> {
        if (self.width, self.height) != (other.width, other.height) {
            return Err(RenderError::SizeMismatch {
                a: (self.width, self.height),
                b: (other.width, other.height),
            });
        }
        let rgb = self
            .rgb
            .iter()
            .zip(&other.rgb)
            .map(|(a, b)| a + b)
            .collect();
        Ok(Self { rgb, ..*self })
    }

    pub fn to_exr(&self) -> ExrImage {
        let ch = |c: usize| self.rgb.iter().skip(c).step_by(3).copied().collect();
        ExrImage {
            width: self.width,
            height: self.height,
            channels: vec![
                ("R".into(), ch(0)),
                ("G".into(), ch(1)),
                ("B".into(), ch(2)),
            ],
        }
    }

    pub fn from_exr(img: &ExrImage) -> Result<Self, RenderError> {
        let get = |n: &str| {
            img.channel(n)
                .ok_or_else(|| ExrError::Malformed(format!("no {n} channel")))
        };
        let (r, g, b) = (get("R")?, get("G")?, get("B")?);
        let rgb = (0..r.len()).flat_map(|i| [r[i], g[i], b[i]]).collect();
        Ok(Self {
            width: img.width,
            height: img.height,
            rgb,
        })
    }

    pub fn write_exr(&self, path: &Path) -> Result<(), RenderError> {
        write_file(path, &exr::encode(&self.to_exr())?)
    }
}

pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), RenderError> {
    std::fs::write(path, bytes).map_err(|source| RenderError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Per-pixel ground truth at pixel centres: world position (mm), unit
/// normal, and coverage (1 on the subject, 0 on the background, where
/// position and normal are 0).
#[derive(Debug, Clone, PartialEq)]
pub struct GBuffer {
    pub width: u32,
    pub height: u32,
    pub position_mm: Vec<[f32; 3]>,
    pub normal: Vec<[f32; 3]>,
    pub coverage: Vec<f32>,
}

impl GBuffer {
    /// One EXR with channels `N.X N.Y N.Z P.X P.Y P.Z A` (A = coverage).
    pub fn to_exr(&self) -> ExrImage {
        let mut channels = Vec::new();
        for (prefix, v) in [("P", &self.position_mm), ("N", &self.normal)] {
            for (c, axis) in ["X", "Y", "Z"].iter().enumerate() {
                channels.push((format!("{prefix}.{axis}"), v.iter().map(|p| p[c]).collect()));
            }
        }
        channels.push(("A".into(), self.coverage.clone()));
        ExrImage {
            width: self.width,
            height: self.height,
            channels,
        }
    }
}

/// Precision and sampling of a renderer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Stratified samples per pixel along each axis (1 = the pixel centre).
    pub samples_per_axis: u32,
    /// Shadow rays start this far off the surface along the normal, so they
    /// do not re-hit their own surface through rounding.
    pub shadow_epsilon_mm: f32,
    /// False skips shadow rays (every light facing a point reaches it).
    pub shadows: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            samples_per_axis: 1,
            shadow_epsilon_mm: 0.05,
            shadows: true,
        }
    }
}

/// `x^e`: the materials' exponents are powers of two, which repeated
/// squaring computes in `log2 e` multiplications.
#[inline]
fn lobe(x: f32, e: i32) -> f32 {
    if e > 0 && (e & (e - 1)) == 0 {
        let mut v = x;
        for _ in 0..e.trailing_zeros() {
            v *= v;
        }
        v
    } else {
        x.powi(e)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_lobe_is_the_power() {
        for e in [1, 4, 8, 32, 256, 20] {
            for x in [0.0f32, 0.3, 0.9, 0.999, 1.0] {
                let (a, b) = (super::lobe(x, e), x.powi(e));
                assert!((a - b).abs() <= 1e-5 * b.max(1e-30), "{x}^{e}: {a} vs {b}");
            }
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct LightData {
    position: V3,
    normal: V3,
    gain: V3,
}

/// One surface sample: everything shading needs, so a frame only loops over
/// lights and samples.
#[derive(Debug, Clone, Copy)]
struct Sample {
    p: V3,
    n: V3,
    /// Unit vector towards the camera.
    v: V3,
    albedo_over_pi: V3,
    /// Blinn-Phong normalisation folded in: `ks (e + 8) / (8 pi)`.
    spec: f32,
    exponent: i32,
    pixel: u32,
}

#[derive(Debug)]
struct Geometry {
    posed: PosedSubject,
    /// Samples that hit the subject; background samples are not stored.
    samples: Vec<Sample>,
    /// Weight of one sample in its pixel (1 / samples per pixel).
    weight: f32,
}

/// A frame's lit lights: `(light index, level bits)`, sorted.
type LightKey = Vec<(usize, u32)>;

#[derive(Debug)]
struct CameraState {
    view: CameraView,
    rays: OnceLock<Vec<V3>>,
    static_geometry: OnceLock<Arc<Geometry>>,
    /// Static subject: per light, one bit per sample: lit and unshadowed.
    visibility: Vec<OnceLock<Vec<u64>>>,
    memo: Mutex<Option<(LightKey, Arc<LinearImage>)>>,
    /// Moving subject: the geometry of the last time rendered.
    last_moving: Mutex<Option<(u64, Arc<Geometry>)>>,
}

/// Renders the subject for every camera of a calibration.
#[derive(Debug)]
pub struct Renderer {
    subject: SubjectConfig,
    options: RenderOptions,
    scale: f64,
    lights: Vec<LightData>,
    light_index: HashMap<u32, usize>,
    light_ids: Vec<u32>,
    cameras: HashMap<u32, CameraState>,
}

impl Renderer {
    pub fn new(
        dome: &DomeCalibration,
        subject: SubjectConfig,
        scale: f64,
    ) -> Result<Self, RenderError> {
        Self::with_options(dome, subject, scale, RenderOptions::default())
    }

    pub fn with_options(
        dome: &DomeCalibration,
        subject: SubjectConfig,
        scale: f64,
        options: RenderOptions,
    ) -> Result<Self, RenderError> {
        if !(scale > 0.0 && scale <= 1.0) {
            return Err(RenderError::Scale { scale });
        }
        if !(1..=16).contains(&options.samples_per_axis) {
            return Err(RenderError::Option {
                field: "samples_per_axis",
                value: f64::from(options.samples_per_axis),
                allowed: "1..=16",
            });
        }
        let eps = options.shadow_epsilon_mm;
        if !(eps.is_finite() && eps >= 0.0) {
            return Err(RenderError::Option {
                field: "shadow_epsilon_mm",
                value: f64::from(eps),
                allowed: "a finite number >= 0",
            });
        }
        let lights: Vec<LightData> = dome
            .lights
            .iter()
            .map(|l| LightData {
                position: V3::from_f64(l.position_mm),
                normal: V3::from_f64(l.normal).normalized(),
                gain: V3::new(l.rgb_gain[0], l.rgb_gain[1], l.rgb_gain[2]),
            })
            .collect();
        let light_index = dome
            .lights
            .iter()
            .enumerate()
            .map(|(i, l)| (l.id, i))
            .collect();
        let cameras = dome
            .cameras
            .iter()
            .map(|c| {
                (
                    c.id,
                    CameraState {
                        view: CameraView::new(c, scale),
                        rays: OnceLock::new(),
                        static_geometry: OnceLock::new(),
                        visibility: (0..lights.len()).map(|_| OnceLock::new()).collect(),
                        memo: Mutex::new(None),
                        last_moving: Mutex::new(None),
                    },
                )
            })
            .collect();
        Ok(Self {
            subject,
            options,
            scale,
            lights,
            light_index,
            light_ids: dome.lights.iter().map(|l| l.id).collect(),
            cameras,
        })
    }

    pub fn scale(&self) -> f64 {
        self.scale
    }

    pub fn subject(&self) -> &SubjectConfig {
        &self.subject
    }

    /// Rendered size of a camera.
    pub fn size(&self, camera_id: u32) -> Result<(u32, u32), RenderError> {
        let v = &self.camera(camera_id)?.view;
        Ok((v.width, v.height))
    }

    pub fn camera_view(&self, camera_id: u32) -> Result<&CameraView, RenderError> {
        Ok(&self.camera(camera_id)?.view)
    }

    fn camera(&self, id: u32) -> Result<&CameraState, RenderError> {
        self.cameras
            .get(&id)
            .ok_or(RenderError::UnknownCamera { id })
    }

    /// Sample rays of a camera, pixel-major: they depend on the camera only,
    /// so a moving subject does not pay for undistortion every frame.
    fn rays<'a>(&self, cam: &'a CameraState) -> &'a [V3] {
        cam.rays.get_or_init(|| {
            let view = &cam.view;
            let n = self.options.samples_per_axis;
            let mut rays = Vec::with_capacity(view.pixel_count() * (n * n) as usize);
            for y in 0..view.height {
                for x in 0..view.width {
                    for sy in 0..n {
                        for sx in 0..n {
                            let u = f64::from(x) + (f64::from(sx) + 0.5) / f64::from(n);
                            let v = f64::from(y) + (f64::from(sy) + 0.5) / f64::from(n);
                            rays.push(view.ray(u, v));
                        }
                    }
                }
            }
            rays
        })
    }

    fn build_geometry(&self, cam: &CameraState, time_ns: u64) -> Geometry {
        let view = &cam.view;
        let posed = PosedSubject::new(&self.subject, time_ns);
        let n = self.options.samples_per_axis;
        let per_pixel = (n * n) as usize;
        let mut samples = Vec::new();
        for (k, &d) in self.rays(cam).iter().enumerate() {
            let pixel = (k / per_pixel) as u32;
            let Some(h) = posed.intersect(view.centre, d) else {
                continue;
            };
            samples.push(Sample {
                p: h.position,
                n: h.normal,
                v: -d,
                albedo_over_pi: h.albedo * std::f32::consts::FRAC_1_PI,
                spec: h.specular * (h.exponent as f32 + 8.0) / (8.0 * std::f32::consts::PI),
                exponent: h.exponent,
                pixel,
            });
        }
        Geometry {
            posed,
            samples,
            weight: 1.0 / (n * n) as f32,
        }
    }

    fn geometry(&self, cam: &CameraState, time_ns: u64) -> Arc<Geometry> {
        if self.subject.is_static() {
            return cam
                .static_geometry
                .get_or_init(|| Arc::new(self.build_geometry(cam, 0)))
                .clone();
        }
        let mut last = cam.last_moving.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((t, g)) = last.as_ref()
            && *t == time_ns
        {
            return g.clone();
        }
        let g = Arc::new(self.build_geometry(cam, time_ns));
        *last = Some((time_ns, g.clone()));
        g
    }

    /// Whether light `li` reaches sample `s`: the surface faces it, the LED
    /// faces the surface, and no part of the subject is in between.
    fn reaches(&self, geom: &Geometry, s: &Sample, light: &LightData) -> bool {
        let to_light = light.position - s.p;
        if s.n.dot(to_light) <= 0.0 || light.normal.dot(to_light) >= 0.0 {
            return false;
        }
        if !self.options.shadows {
            return true;
        }
        let dist = to_light.length();
        let d = to_light * (1.0 / dist);
        let eps = self.options.shadow_epsilon_mm;
        !geom.posed.occluded(s.p + s.n * eps, d, 0.0, dist - eps)
    }

    fn visibility<'a>(&self, cam: &'a CameraState, geom: &Geometry, li: usize) -> &'a [u64] {
        cam.visibility[li].get_or_init(|| {
            let light = &self.lights[li];
            let mut bits = vec![0u64; geom.samples.len().div_ceil(64)];
            for (k, s) in geom.samples.iter().enumerate() {
                if self.reaches(geom, s, light) {
                    bits[k / 64] |= 1 << (k % 64);
                }
            }
            bits
        })
    }

    /// Adds `level` times light `li`'s image to `out`.
    fn accumulate(
        &self,
        out: &mut [f32],
        geom: &Geometry,
        li: usize,
        level: f32,
        vis: Option<&[u64]>,
    ) {
        let light = &self.lights[li];
        let min_r2 = MIN_LIGHT_DISTANCE_MM * MIN_LIGHT_DISTANCE_MM;
        let k = level * LIGHT_INTENSITY * geom.weight;
        let mut shade = |s: &Sample| {
            let l = light.position - s.p;
            let r2 = l.length2();
            let ld = l * (1.0 / r2.sqrt());
            let cos = s.n.dot(ld);
            let h = (ld + s.v).normalized();
            let nh = s.n.dot(h).max(0.0);
            let spec = s.spec * lobe(nh, s.exponent);
            let scale = k * cos / r2.max(min_r2);
            let o = s.pixel as usize * 3;
            out[o] += (s.albedo_over_pi.x + spec) * light.gain.x * scale;
            out[o + 1] += (s.albedo_over_pi.y + spec) * light.gain.y * scale;
            out[o + 2] += (s.albedo_over_pi.z + spec) * light.gain.z * scale;
        };
        match vis {
            // Walk the set bits only: a light reaches about half the samples.
            Some(bits) => {
                for (w, &word) in bits.iter().enumerate() {
                    let mut word = word;
                    while word != 0 {
                        let b = word.trailing_zeros() as usize;
                        word &= word - 1;
                        shade(&geom.samples[w * 64 + b]);
                    }
                }
            }
            None => {
                for s in geom.samples.iter().filter(|s| self.reaches(geom, s, light)) {
                    shade(s);
                }
            }
        }
    }

    /// Lights sorted by index with their levels, checked.
    fn resolve(&self, lights: &[(u32, f32)]) -> Result<Vec<(usize, f32)>, RenderError> {
        let mut out = Vec::with_capacity(lights.len());
        for &(id, level) in lights {
            let li = *self
                .light_index
                .get(&id)
                .ok_or(RenderError::UnknownLight { id })?;
            if !(0.0..=1.0).contains(&level) {
                return Err(RenderError::Level { id, level });
            }
            out.push((li, level));
        }
        out.sort_unstable_by_key(|p| p.0);
        if let Some(w) = out.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(RenderError::DuplicateLight {
                id: self.light_ids[w[0].0],
            });
        }
        out.retain(|p| p.1 > 0.0);
        Ok(out)
    }

    /// The noise-free linear image of camera `camera_id` at `time_ns` under
    /// `lights` (`(light id, level)`, levels in 0..=1 of full drive).
    /// Only the listed lights with a level above zero are evaluated.
    pub fn render_linear(
        &self,
        camera_id: u32,
        lights: &[(u32, f32)],
        time_ns: u64,
    ) -> Result<LinearImage, RenderError> {
        let cam = self.camera(camera_id)?;
        let lit = self.resolve(lights)?;
        let is_static = self.subject.is_static();
        let key: LightKey = lit.iter().map(|&(i, l)| (i, l.to_bits())).collect();
        let memoise = is_static && lit.len() >= MEMO_MIN_LIGHTS;
        if memoise {
            let memo = cam.memo.lock().unwrap_or_else(|p| p.into_inner());
            if let Some((k, img)) = memo.as_ref()
                && *k == key
            {
                return Ok(LinearImage::clone(img));
            }
        }
        let geom = self.geometry(cam, time_ns);
        let mut img = LinearImage::zeros(cam.view.width, cam.view.height);
        for &(li, level) in &lit {
            let vis = if is_static {
                Some(self.visibility(cam, &geom, li))
            } else {
                None
            };
            self.accumulate(&mut img.rgb, &geom, li, level, vis);
        }
        if memoise {
            let mut memo = cam.memo.lock().unwrap_or_else(|p| p.into_inner());
            *memo = Some((key, Arc::new(img.clone())));
        }
        Ok(img)
    }

    /// The linear image under what the controllers latched at `trigger`.
    pub fn render_latched(
        &self,
        camera_id: u32,
        log: &LatchedLog,
        trigger: u64,
        time_ns: u64,
    ) -> Result<LinearImage, RenderError> {
        let lights: Vec<(u32, f32)> = log
            .lit_codes_at(trigger)
            .into_iter()
            .map(|(id, code)| (id, level_of_code(code)))
            .collect();
        self.render_linear(camera_id, &lights, time_ns)
    }

    /// Exposes a linear image on camera `camera_id`'s sensor, in its pixel format.
    pub fn expose(
        &self,
        camera_id: u32,
        image: &LinearImage,
        sensor: &SensorConfig,
    ) -> Result<Vec<u8>, RenderError> {
        expose(image, self.camera(camera_id)?.view.pixel_format, sensor)
    }

    /// The 8-bit frame camera `camera_id` captures at `trigger`: the latched
    /// lights, exposed with noise seeded by `sensor.seed`, the camera and the
    /// trigger, so every frame's noise differs and reruns repeat.
    pub fn capture_latched(
        &self,
        camera_id: u32,
        log: &LatchedLog,
        trigger: u64,
        time_ns: u64,
        sensor: &SensorConfig,
    ) -> Result<Vec<u8>, RenderError> {
        let img = self.render_latched(camera_id, log, trigger, time_ns)?;
        let seed = frame_seed(sensor.seed, camera_id, trigger);
        self.expose(camera_id, &img, &SensorConfig { seed, ..*sensor })
    }

    /// Position and normal at pixel centres.
    pub fn gbuffer(&self, camera_id: u32, time_ns: u64) -> Result<GBuffer, RenderError> {
        let view = &self.camera(camera_id)?.view;
        let posed = PosedSubject::new(&self.subject, time_ns);
        let n = view.pixel_count();
        let mut g = GBuffer {
            width: view.width,
            height: view.height,
            position_mm: vec![[0.0; 3]; n],
            normal: vec![[0.0; 3]; n],
            coverage: vec![0.0; n],
        };
        for i in 0..n {
            let (x, y) = (i as u32 % view.width, i as u32 / view.width);
            let d = view.ray(f64::from(x) + 0.5, f64::from(y) + 0.5);
            if let Some(h) = posed.intersect(view.centre, d) {
                g.position_mm[i] = h.position.to_array();
                g.normal[i] = h.normal.to_array();
                g.coverage[i] = 1.0;
            }
        }
        Ok(g)
    }

    /// The linear image under an environment map, its texels treated as
    /// distant directional lights (with shadow rays to infinity).
    pub fn render_envmap(
        &self,
        camera_id: u32,
        env: &EnvMap,
        time_ns: u64,
    ) -> Result<LinearImage, RenderError> {
        let cam = self.camera(camera_id)?;
        let geom = self.geometry(cam, time_ns);
        let dirs = env.directional_lights();
        let mut img = LinearImage::zeros(cam.view.width, cam.view.height);
        let eps = self.options.shadow_epsilon_mm;
        for s in &geom.samples {
            let o = s.pixel as usize * 3;
            for (d, rad) in &dirs {
                let cos = s.n.dot(*d);
                if cos <= 0.0 {
                    continue;
                }
                if self.options.shadows
                    && geom.posed.occluded(s.p + s.n * eps, *d, 0.0, f32::INFINITY)
                {
                    continue;
                }
                let h = (*d + s.v).normalized();
                let spec = s.spec * lobe(s.n.dot(h).max(0.0), s.exponent);
                let k = cos * geom.weight;
                for c in 0..3 {
                    let a = [s.albedo_over_pi.x, s.albedo_over_pi.y, s.albedo_over_pi.z][c];
                    img.rgb[o + c] += (a + spec) * rad[c] * k;
                }
            }
        }
        Ok(img)
    }
}
