//! Relighting from an OLAT basis: the image under an environment map is the
//! weighted sum of one-light-at-a-time images, `I = sum_j w_j * OLAT_j`,
//! with per-channel weights `w_j` from the map's solid-angle Voronoi cells
//! ([`EnvMap::dome_light_weights`]), optionally plus near-field point
//! lights ([`near_field_weight`]). Only lights with a non-zero weight are
//! read. The texel-to-light assignment depends only on the map's size, so
//! [`OlatBasis::voronoi_cells`] computes it once and
//! [`OlatBasis::cell_weights`] reuses it for every map of that size.
//!
//! **Units.** An OLAT image is the subject under one light at level 1.
//! The basis is taken to be in the simulator's units: a light at level 1
//! puts irradiance 1 on the dome centre at normal incidence (for light `j`
//! of the simulated dome, `LIGHT_INTENSITY / r_j^2 = 1`). A light's Voronoi
//! weight `sum E omega` is the irradiance its cell of the map delivers, so
//! it is used directly as the light's level, divided per channel by the
//! light's measured `rgb_gain` so that the dome's colour differences are
//! not baked into the relit image.
//!
//! **The OLAT directory** (`--olat DIR`) is [`OlatManifest`] in
//! `DIR/olat.json` plus one linear float RGB EXR per light (channels `R`,
//! `G`, `B`), all of one size; see `docs/relighting.md`.
//!
//! **The inner loop** accumulates in f32 over contiguous interleaved RGB
//! buffers, 12 floats (4 pixels, a multiple of the SIMD width and of 3) at
//! a time, tile by tile so the output tile stays in cache while each
//! light's tile streams through once. `benches/relight.rs` measures it
//! against a plain sum over the same buffers.

use serde::{Deserialize, Serialize};

use crate::envmap::{EnvMap, EnvMapError, EnvMapOpError, latlong, near_field_weight};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RelightError {
    #[error("the OLAT basis holds no images")]
    EmptyBasis,
    #[error("image size {width} x {height}: both must be >= 1")]
    EmptyImage { width: usize, height: usize },
    #[error("light {id}: {got} samples, the basis is {width} x {height} RGB ({expected})")]
    ImageSize {
        id: u32,
        got: usize,
        width: usize,
        height: usize,
        expected: usize,
    },
    #[error("light {id} is in the basis twice")]
    DuplicateLight { id: u32 },
    #[error("light {id}: sample {index} is {value}; OLAT images must be finite")]
    NotFinite { id: u32, index: usize, value: f32 },
    #[error("light {id}: rgb_gain {gain:?} must be finite and > 0")]
    Gain { id: u32, gain: [f32; 3] },
    #[error("{got} weights for a basis of {expected} lights")]
    WeightCount { got: usize, expected: usize },
    #[error("weight {index} is {value}: weights must be finite (f32)")]
    BadWeight { index: usize, value: f64 },
    #[error("output holds {got} samples, the basis needs {expected}")]
    OutputSize { got: usize, expected: usize },
    #[error("Voronoi cells are for {cells:?} maps, the map is {map:?} (width, height)")]
    CellsSize {
        cells: (usize, usize),
        map: (usize, usize),
    },
    #[error("threads = {0}: allowed 1..=256")]
    Threads(usize),
    #[error("relit sample {index} overflowed f32 ({value}); scale the map down")]
    Overflow { index: usize, value: f32 },
    #[error("dome radius {0} mm: must be finite and > 0")]
    DomeRadius(f64),
    #[error("`{field}` is {found}: {limit}")]
    Limit {
        field: String,
        found: String,
        limit: String,
    },
    #[error(transparent)]
    EnvMap(#[from] EnvMapError),
    #[error(transparent)]
    EnvMapOp(#[from] EnvMapOpError),
}

/// One light of a basis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OlatLight {
    pub id: u32,
    /// In the calibration's world frame (the dome centre at the origin).
    pub position_mm: [f64; 3],
    /// The light's measured relative RGB output (the calibration's `rgb_gain`).
    #[serde(default = "unit_gain")]
    pub rgb_gain: [f32; 3],
}

fn unit_gain() -> [f32; 3] {
    [1.0; 3]
}

/// A set of OLAT images of one camera: interleaved linear RGB, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct OlatBasis {
    width: usize,
    height: usize,
    lights: Vec<OlatLight>,
    images: Vec<Vec<f32>>,
}

impl OlatBasis {
    pub fn new(width: usize, height: usize) -> Result<Self, RelightError> {
        if width == 0 || height == 0 {
            return Err(RelightError::EmptyImage { width, height });
        }
        let side = width.max(height) as u64;
        let pixels = (width as u64).saturating_mul(height as u64);
        if side > crate::openexr::MAX_SIDE || pixels > crate::openexr::MAX_PIXELS {
            return Err(RelightError::Limit {
                field: "width x height".into(),
                found: format!("{width} x {height}"),
                limit: format!(
                    "at most {} a side and {} pixels, as the EXR reader reads",
                    crate::openexr::MAX_SIDE,
                    crate::openexr::MAX_PIXELS
                ),
            });
        }
        Ok(Self {
            width,
            height,
            lights: Vec::new(),
            images: Vec::new(),
        })
    }

    /// Adds a light's image (`width * height * 3` finite samples).
    pub fn push(&mut self, light: OlatLight, rgb: Vec<f32>) -> Result<(), RelightError> {
        let expected = self.width * self.height * 3;
        if rgb.len() != expected {
            return Err(RelightError::ImageSize {
                id: light.id,
                got: rgb.len(),
                width: self.width,
                height: self.height,
                expected,
            });
        }
        if self.lights.iter().any(|l| l.id == light.id) {
            return Err(RelightError::DuplicateLight { id: light.id });
        }
        if let Some((index, &value)) = rgb.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(RelightError::NotFinite {
                id: light.id,
                index,
                value,
            });
        }
        if light.rgb_gain.iter().any(|g| !(g.is_finite() && *g > 0.0)) {
            return Err(RelightError::Gain {
                id: light.id,
                gain: light.rgb_gain,
            });
        }
        self.lights.push(light);
        self.images.push(rgb);
        Ok(())
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn len(&self) -> usize {
        self.lights.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lights.is_empty()
    }

    pub fn lights(&self) -> &[OlatLight] {
        &self.lights
    }

    pub fn image(&self, index: usize) -> Option<&[f32]> {
        self.images.get(index).map(Vec::as_slice)
    }

    /// Samples per image: `width * height * 3`.
    pub fn samples(&self) -> usize {
        self.width * self.height * 3
    }

    fn positions(&self) -> Vec<[f64; 3]> {
        self.lights.iter().map(|l| l.position_mm).collect()
    }

    /// Per-light RGB weights reproducing `env`: the map is checked (NaN,
    /// infinite or negative texels are [`EnvMapError::BadTexels`]; sanitize
    /// it first), each light takes its Voronoi cell's `sum E omega` with
    /// `supersample^2` directions per texel, divided by its `rgb_gain`.
    /// An all-black map gives all-zero weights (and a black image).
    pub fn envmap_weights(
        &self,
        env: &EnvMap,
        supersample: usize,
    ) -> Result<Vec<[f32; 3]>, RelightError> {
        if self.is_empty() {
            return Err(RelightError::EmptyBasis);
        }
        env.check()?;
        let cells = env.dome_light_weights(&self.positions(), supersample)?;
        let mut out = Vec::with_capacity(cells.len());
        for (j, (w, light)) in cells.iter().zip(&self.lights).enumerate() {
            let mut rgb = [0.0f32; 3];
            for (k, v) in rgb.iter_mut().enumerate() {
                *v = to_f32(j, w[k] / f64::from(light.rgb_gain[k]))?;
            }
            out.push(rgb);
        }
        Ok(out)
    }

    /// The texel-to-light assignment [`Self::envmap_weights`] computes on
    /// every call, computed once for maps of `width x height`: the basis
    /// light each of a texel's `supersample^2` directions falls to (the
    /// nearest in direction, ties to the later light, exactly as
    /// [`EnvMap::dome_light_weights`]). [`Self::cell_weights`] then costs one
    /// pass over the map.
    pub fn voronoi_cells(
        &self,
        width: usize,
        height: usize,
        supersample: usize,
    ) -> Result<VoronoiCells, RelightError> {
        if self.is_empty() {
            return Err(RelightError::EmptyBasis);
        }
        if width == 0 || height == 0 {
            return Err(EnvMapOpError::EmptyTarget { width, height }.into());
        }
        if supersample == 0 || supersample > 16 {
            return Err(EnvMapOpError::OutOfRange {
                field: "supersample",
                value: supersample as f64,
                allowed: "1..=16",
            }
            .into());
        }
        let units: Vec<[f64; 3]> = self
            .positions()
            .iter()
            .map(|d| {
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                [d[0] / n, d[1] / n, d[2] / n]
            })
            .collect();
        let n = supersample as f64;
        let mut offsets = Vec::with_capacity(width * height + 1);
        let mut entries: Vec<(u32, u32)> = Vec::new();
        offsets.push(0);
        let mut hits: Vec<u32> = Vec::with_capacity(supersample * supersample);
        for row in 0..height {
            for col in 0..width {
                hits.clear();
                for sy in 0..supersample {
                    for sx in 0..supersample {
                        let u = (col as f64 + (sx as f64 + 0.5) / n) / width as f64;
                        let v = (row as f64 + (sy as f64 + 0.5) / n) / height as f64;
                        let d = latlong::direction(u, v);
                        let dot =
                            |i: usize| units[i][0] * d[0] + units[i][1] * d[1] + units[i][2] * d[2];
                        let nearest = (0..units.len())
                            .max_by(|&a, &b| dot(a).total_cmp(&dot(b)))
                            .unwrap_or(0);
                        hits.push(nearest as u32);
                    }
                }
                hits.sort_unstable();
                for chunk in hits.chunk_by(|a, b| a == b) {
                    entries.push((chunk[0], chunk.len() as u32));
                }
                offsets.push(entries.len() as u32);
            }
        }
        Ok(VoronoiCells {
            width,
            height,
            lights: self.len(),
            per_texel: (supersample * supersample) as f64,
            offsets,
            entries,
        })
    }

    /// [`Self::envmap_weights`] from a precomputed assignment: the same
    /// weights (up to summation order) in one pass over the map.
    pub fn cell_weights(
        &self,
        cells: &VoronoiCells,
        env: &EnvMap,
    ) -> Result<Vec<[f32; 3]>, RelightError> {
        if (env.width, env.height) != (cells.width, cells.height) {
            return Err(RelightError::CellsSize {
                cells: (cells.width, cells.height),
                map: (env.width, env.height),
            });
        }
        if cells.lights != self.len() {
            return Err(RelightError::WeightCount {
                got: cells.lights,
                expected: self.len(),
            });
        }
        env.check()?;
        let mut acc = vec![[0.0f64; 3]; self.len()];
        for row in 0..env.height {
            let omega = latlong::texel_solid_angle(row, env.width, env.height) / cells.per_texel;
            for col in 0..env.width {
                let t = row * env.width + col;
                let e = env.texels[t];
                if e == [0.0; 3] {
                    continue;
                }
                let range = cells.offsets[t] as usize..cells.offsets[t + 1] as usize;
                for &(light, count) in &cells.entries[range] {
                    let w = omega * f64::from(count);
                    let a = &mut acc[light as usize];
                    for (a, e) in a.iter_mut().zip(e) {
                        *a += f64::from(e) * w;
                    }
                }
            }
        }
        let mut out = Vec::with_capacity(acc.len());
        for (j, (w, light)) in acc.iter().zip(&self.lights).enumerate() {
            let mut rgb = [0.0f32; 3];
            for (k, v) in rgb.iter_mut().enumerate() {
                *v = to_f32(j, w[k] / f64::from(light.rgb_gain[k]))?;
            }
            out.push(rgb);
        }
        Ok(out)
    }

    /// Adds near-field point lights (position, RGB intensity in units of a
    /// dome light at level 1) to `weights`: each goes to the basis light
    /// nearest in direction with `(r0 / r)^2` fall-off, `r` clamped to
    /// [`crate::envmap::NEAR_FIELD_MIN_DISTANCE_MM`].
    pub fn add_near_field(
        &self,
        weights: &mut [[f32; 3]],
        lights: &[([f64; 3], [f64; 3])],
        dome_radius_mm: f64,
    ) -> Result<(), RelightError> {
        if weights.len() != self.len() {
            return Err(RelightError::WeightCount {
                got: weights.len(),
                expected: self.len(),
            });
        }
        if !(dome_radius_mm.is_finite() && dome_radius_mm > 0.0) {
            return Err(RelightError::DomeRadius(dome_radius_mm));
        }
        let positions = self.positions();
        for &(position, rgb) in lights {
            for (k, &intensity) in rgb.iter().enumerate() {
                if let Some((j, w)) =
                    near_field_weight(position, intensity, &positions, dome_radius_mm)?
                {
                    let total =
                        f64::from(weights[j][k]) + w / f64::from(self.lights[j].rgb_gain[k]);
                    weights[j][k] = to_f32(j, total)?;
                }
            }
        }
        Ok(())
    }

    /// The relit image: `sum_j weights[j] * image_j`, per channel.
    pub fn relight(&self, weights: &[[f32; 3]]) -> Result<Relit, RelightError> {
        let mut rgb = vec![0.0f32; self.samples()];
        let lights_used = self.relight_into(weights, &mut rgb, 1)?;
        Ok(Relit { rgb, lights_used })
    }

    /// [`Self::relight`] into a caller's buffer (overwritten), split over
    /// `threads` scoped threads by pixel range. Returns how many lights had
    /// a non-zero weight (the only ones read).
    pub fn relight_into(
        &self,
        weights: &[[f32; 3]],
        out: &mut [f32],
        threads: usize,
    ) -> Result<usize, RelightError> {
        if self.is_empty() {
            return Err(RelightError::EmptyBasis);
        }
        if weights.len() != self.len() {
            return Err(RelightError::WeightCount {
                got: weights.len(),
                expected: self.len(),
            });
        }
        if out.len() != self.samples() {
            return Err(RelightError::OutputSize {
                got: out.len(),
                expected: self.samples(),
            });
        }
        if !(1..=256).contains(&threads) {
            return Err(RelightError::Threads(threads));
        }
        if let Some((i, v)) = weights
            .iter()
            .flatten()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
        {
            return Err(RelightError::BadWeight {
                index: i / 3,
                value: f64::from(*v),
            });
        }
        let active: Vec<(&[f32], [f32; 12])> = self
            .images
            .iter()
            .zip(weights)
            .filter(|(_, w)| w.iter().any(|v| *v != 0.0))
            .map(|(img, w)| (img.as_slice(), std::array::from_fn(|k| w[k % 3])))
            .collect();
        let bad = if threads == 1 {
            weighted_sum(&active, out, 0)
        } else {
            // Chunks start on a multiple of 12 so the weight pattern lines up.
            let chunk = (out.len().div_ceil(threads).div_ceil(12) * 12).max(12);
            std::thread::scope(|s| {
                let handles: Vec<_> = out
                    .chunks_mut(chunk)
                    .enumerate()
                    .map(|(i, part)| {
                        let active = &active;
                        s.spawn(move || weighted_sum(active, part, i * chunk))
                    })
                    .collect();
                // A panicking worker would be a bug in the loop above; report
                // it as an overflow at its chunk rather than unwinding.
                handles
                    .into_iter()
                    .enumerate()
                    .find_map(|(i, h)| h.join().unwrap_or(Some(i * chunk)))
            })
        };
        // Finite weights times finite images can still overflow: never hand
        // back an infinity or a NaN.
        if let Some(index) = bad {
            return Err(RelightError::Overflow {
                index,
                value: out.get(index).copied().unwrap_or(f32::NAN),
            });
        }
        Ok(active.len())
    }
}

fn to_f32(index: usize, v: f64) -> Result<f32, RelightError> {
    let f = v as f32;
    if f.is_finite() {
        Ok(f)
    } else {
        Err(RelightError::BadWeight { index, value: v })
    }
}

/// Which basis lights each texel of a lat-long map stands for: see
/// [`OlatBasis::voronoi_cells`].
#[derive(Debug, Clone, PartialEq)]
pub struct VoronoiCells {
    width: usize,
    height: usize,
    lights: usize,
    per_texel: f64,
    /// Texel `t`'s entries are `entries[offsets[t]..offsets[t + 1]]`.
    offsets: Vec<u32>,
    /// `(light index, directions of the texel that fall to it)`.
    entries: Vec<(u32, u32)>,
}

impl VoronoiCells {
    /// `(width, height)` of the maps these cells are for.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
}

/// The result of [`OlatBasis::relight`].
#[derive(Debug, Clone, PartialEq)]
pub struct Relit {
    /// Interleaved linear RGB, the basis's size.
    pub rgb: Vec<f32>,
    /// Lights with a non-zero weight: the only images read.
    pub lights_used: usize,
}

/// Floats per tile: 48 KiB of output, which stays in L1/L2 while each
/// light's tile streams past. A multiple of 12.
pub const TILE: usize = 12 * 1024;

const EXPONENT: u32 = 0x7f80_0000;

/// `out = sum (w * img)[offset..offset + out.len()]`, tile by tile: the
/// first light assigns (no separate clearing pass) and each tile is
/// checked for overflow while it is still in cache. Returns the first
/// non-finite output sample, if any. `offset` is a multiple of 12.
fn weighted_sum(active: &[(&[f32], [f32; 12])], out: &mut [f32], offset: usize) -> Option<usize> {
    let mut bad = None;
    for (t, tile) in out.chunks_mut(TILE).enumerate() {
        let start = offset + t * TILE;
        let len = tile.len();
        match active.split_first() {
            None => tile.fill(0.0),
            Some(((img, w), rest)) => {
                scale12(tile, &img[start..start + len], w);
                for (img, w) in rest {
                    axpy12(tile, &img[start..start + len], w);
                }
            }
        }
        // Exponent all ones is NaN or infinity; a branch-free OR vectorizes,
        // the position is looked up only when something is wrong.
        let any_bad = tile.iter().fold(0u32, |acc, v| {
            acc | u32::from(v.to_bits() & EXPONENT == EXPONENT)
        });
        if bad.is_none() && any_bad != 0 {
            bad = tile.iter().position(|v| !v.is_finite()).map(|i| start + i);
        }
    }
    bad
}

/// The memory-bandwidth baseline the relight is measured against: the same
/// tiling and the same reads, `out = sum img`, no weights (the least work
/// that touches every byte). For benchmarks and the relight-cost report.
pub fn plain_sum(images: &[&[f32]], out: &mut [f32]) {
    for (t, tile) in out.chunks_mut(TILE).enumerate() {
        let start = t * TILE;
        let len = tile.len();
        match images.split_first() {
            None => tile.fill(0.0),
            Some((first, rest)) => {
                tile.copy_from_slice(&first[start..start + len]);
                for img in rest {
                    for (o, i) in tile.iter_mut().zip(&img[start..start + len]) {
                        *o += *i;
                    }
                }
            }
        }
    }
}

/// `out = w * x` with a 12-periodic weight.
// The indexed loop over exact 12-chunks is what the compiler unrolls and
// vectorizes best here (the zipped-iterator form ran at half the speed).
#[allow(clippy::needless_range_loop)]
#[inline]
fn scale12(out: &mut [f32], x: &[f32], w: &[f32; 12]) {
    let mut o = out.chunks_exact_mut(12);
    let mut i = x.chunks_exact(12);
    for (o, i) in (&mut o).zip(&mut i) {
        for k in 0..12 {
            o[k] = w[k] * i[k];
        }
    }
    for (k, (o, i)) in o.into_remainder().iter_mut().zip(i.remainder()).enumerate() {
        *o = w[k] * i;
    }
}

/// `out += w * x` with a 12-periodic weight (RGB repeated four times).
#[allow(clippy::needless_range_loop)]
#[inline]
pub fn axpy12(out: &mut [f32], x: &[f32], w: &[f32; 12]) {
    let mut o = out.chunks_exact_mut(12);
    let mut i = x.chunks_exact(12);
    for (o, i) in (&mut o).zip(&mut i) {
        for k in 0..12 {
            o[k] += w[k] * i[k];
        }
    }
    for (k, (o, i)) in o.into_remainder().iter_mut().zip(i.remainder()).enumerate() {
        *o += w[k] * i;
    }
}

/// `DIR/olat.json`: the OLAT directory's index.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OlatManifest {
    /// Always [`OLAT_FORMAT`].
    pub format: String,
    pub version: u32,
    pub width: usize,
    pub height: usize,
    /// The camera the images are from, if known.
    #[serde(default)]
    pub camera_id: Option<u32>,
    /// Where the images came from (`simulator ground truth`, a take's id).
    #[serde(default)]
    pub source: String,
    pub dome_radius_mm: f64,
    pub lights: Vec<OlatManifestLight>,
    /// Frames of the source take that should have been OLAT images of
    /// these lights but were missing or mismatched; listed, never skipped
    /// silently.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub missing_frames: Vec<u64>,
}

/// One entry of [`OlatManifest::lights`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OlatManifestLight {
    #[serde(flatten)]
    pub light: OlatLight,
    /// The light's EXR, relative to the directory.
    pub file: String,
}

impl OlatManifest {
    /// Where `lights[index].file` is, confined to `dir`: the name must be
    /// a relative path of plain components (no `..`, no root), and once
    /// symbolic links are resolved it must still lie inside `dir`.
    pub fn entry_path(
        &self,
        dir: &std::path::Path,
        index: usize,
    ) -> Result<std::path::PathBuf, RelightError> {
        use std::path::{Component, Path};
        let field = format!("lights[{index}].file");
        let file = self.lights.get(index).map_or("", |l| l.file.as_str());
        let outside = |why: &str| RelightError::Limit {
            field: field.clone(),
            found: format!("{file:?}"),
            limit: format!("a file inside the OLAT directory; {why}"),
        };
        let relative = Path::new(file);
        if file.is_empty()
            || !relative
                .components()
                .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
        {
            return Err(outside("a relative path without `..`"));
        }
        let path = dir.join(relative);
        if let (Ok(root), Ok(real)) = (dir.canonicalize(), path.canonicalize())
            && !real.starts_with(&root)
        {
            return Err(outside("a symbolic link leads out of it"));
        }
        Ok(path)
    }
}

pub const OLAT_FORMAT: &str = "lightstage-olat";
pub const OLAT_VERSION: u32 = 1;
pub const OLAT_MANIFEST: &str = "olat.json";

/// The file name an OLAT directory uses for light `id`.
pub fn olat_file_name(id: u32) -> String {
    format!("light_{id:04}.exr")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn basis(n: usize, w: usize, h: usize) -> OlatBasis {
        let mut b = OlatBasis::new(w, h).unwrap();
        for j in 0..n {
            let phi = j as f64 * 2.4;
            let y = 1.0 - 2.0 * (j as f64 + 0.5) / n as f64;
            let r = (1.0 - y * y).sqrt();
            let light = OlatLight {
                id: j as u32 + 1,
                position_mm: [1100.0 * r * phi.sin(), 1100.0 * y, 1100.0 * r * phi.cos()],
                rgb_gain: [1.0; 3],
            };
            let img = (0..w * h * 3)
                .map(|i| ((i * 7 + j * 13) % 17) as f32 * 0.1)
                .collect();
            b.push(light, img).unwrap();
        }
        b
    }

    #[test]
    fn the_sum_is_the_weighted_sum_per_channel_and_skips_zero_weights() {
        // 5 x 3 pixels: 45 samples, not a multiple of 12, so the tail runs.
        let b = basis(4, 5, 3);
        let w = [[1.0, 0.0, 2.0], [0.0; 3], [0.5, 0.5, 0.5], [0.0; 3]];
        let r = b.relight(&w).unwrap();
        assert_eq!(r.lights_used, 2);
        for (i, got) in r.rgb.iter().enumerate() {
            let want: f32 = (0..4).map(|j| w[j][i % 3] * b.image(j).unwrap()[i]).sum();
            assert!((got - want).abs() < 1e-5, "sample {i}");
        }
        // Threads give the same image, bit for bit.
        let mut out = vec![1.0; b.samples()];
        b.relight_into(&w, &mut out, 3).unwrap();
        assert_eq!(out, r.rgb);
    }

    #[test]
    fn threads_split_on_tile_boundaries_agree_with_one_thread() {
        let b = basis(3, 200, 37); // 22200 samples: more than one tile
        let w = [[0.3, 0.2, 0.1], [1.0, 1.0, 1.0], [0.0, 4.0, 0.0]];
        let one = b.relight(&w).unwrap().rgb;
        for threads in [2, 5, 7] {
            let mut out = vec![0.0; b.samples()];
            b.relight_into(&w, &mut out, threads).unwrap();
            assert_eq!(out, one, "{threads} threads");
        }
    }

    #[test]
    fn bad_bases_and_weights_are_typed_errors() {
        assert!(matches!(
            OlatBasis::new(0, 4),
            Err(RelightError::EmptyImage { .. })
        ));
        let empty = OlatBasis::new(2, 2).unwrap();
        assert_eq!(empty.relight(&[]), Err(RelightError::EmptyBasis));
        let mut b = basis(2, 2, 2);
        let light = |id| OlatLight {
            id,
            position_mm: [0.0, 0.0, 1100.0],
            rgb_gain: [1.0; 3],
        };
        assert!(matches!(
            b.push(light(9), vec![0.0; 11]),
            Err(RelightError::ImageSize {
                got: 11,
                expected: 12,
                ..
            })
        ));
        assert_eq!(
            b.push(light(1), vec![0.0; 12]),
            Err(RelightError::DuplicateLight { id: 1 })
        );
        let mut nan = vec![0.0; 12];
        nan[5] = f32::NAN;
        assert!(matches!(
            b.push(light(9), nan),
            Err(RelightError::NotFinite {
                id: 9,
                index: 5,
                ..
            })
        ));
        assert_eq!(
            b.relight(&[[1.0; 3]]),
            Err(RelightError::WeightCount {
                got: 1,
                expected: 2
            })
        );
        assert!(matches!(
            b.relight(&[[1.0; 3], [f32::INFINITY, 0.0, 0.0]]),
            Err(RelightError::BadWeight { index: 1, .. })
        ));
        let mut short = vec![0.0; 3];
        assert!(matches!(
            b.relight_into(&[[1.0; 3]; 2], &mut short, 1),
            Err(RelightError::OutputSize { .. })
        ));
        let mut out = vec![0.0; 12];
        assert_eq!(
            b.relight_into(&[[1.0; 3]; 2], &mut out, 0),
            Err(RelightError::Threads(0))
        );
    }

    #[test]
    fn cached_cells_give_the_per_call_weights() {
        let b = basis(30, 2, 2);
        let env = EnvMap {
            width: 24,
            height: 12,
            texels: (0..288)
                .map(|i| [1.0 + (i % 7) as f32, 0.5, (i / 24) as f32])
                .collect(),
        };
        let cells = b.voronoi_cells(24, 12, 3).unwrap();
        assert_eq!(cells.size(), (24, 12));
        let cached = b.cell_weights(&cells, &env).unwrap();
        let direct = b.envmap_weights(&env, 3).unwrap();
        for (c, d) in cached.iter().flatten().zip(direct.iter().flatten()) {
            assert!((c - d).abs() <= 1e-5 * d.abs().max(1e-6), "{c} vs {d}");
        }
        let small = EnvMap {
            width: 8,
            height: 4,
            texels: vec![[1.0; 3]; 32],
        };
        assert!(matches!(
            b.cell_weights(&cells, &small),
            Err(RelightError::CellsSize { .. })
        ));
    }

    #[test]
    fn the_manifest_round_trips_with_flattened_lights() {
        let m = OlatManifest {
            format: OLAT_FORMAT.into(),
            version: OLAT_VERSION,
            width: 4,
            height: 2,
            camera_id: Some(7),
            source: "test".into(),
            dome_radius_mm: 1100.0,
            lights: vec![OlatManifestLight {
                light: OlatLight {
                    id: 3,
                    position_mm: [1.0, 2.0, 3.0],
                    rgb_gain: [1.0, 0.9, 1.1],
                },
                file: olat_file_name(3),
            }],
            missing_frames: vec![12],
        };
        let text = serde_json::to_string(&m).unwrap();
        assert!(text.contains("\"file\":\"light_0003.exr\""), "{text}");
        assert!(text.contains("\"position_mm\":[1.0,2.0,3.0]"), "{text}");
        let back: OlatManifest = serde_json::from_str(&text).unwrap();
        assert_eq!(back, m);
        // rgb_gain is optional.
        let light: OlatLight = serde_json::from_str(r#"{"id":1,"position_mm":[0,0,1]}"#).unwrap();
        assert_eq!(light.rgb_gain, [1.0; 3]);
    }

    #[test]
    fn olat_entries_outside_their_directory_are_refused_by_name() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("olat");
        std::fs::create_dir(&dir).unwrap();
        std::fs::write(root.path().join("secret.exr"), b"x").unwrap();
        std::os::unix::fs::symlink(root.path().join("secret.exr"), dir.join("link.exr")).unwrap();
        std::fs::write(dir.join("light_0001.exr"), b"x").unwrap();
        let files = [
            "light_0001.exr",
            "../secret.exr",
            "/etc/passwd",
            "a/../../secret.exr",
            "",
            "link.exr",
        ];
        let m = OlatManifest {
            format: OLAT_FORMAT.into(),
            version: OLAT_VERSION,
            width: 1,
            height: 1,
            camera_id: None,
            source: String::new(),
            dome_radius_mm: 1100.0,
            lights: files
                .iter()
                .enumerate()
                .map(|(i, f)| OlatManifestLight {
                    light: OlatLight {
                        id: i as u32,
                        position_mm: [0.0, 0.0, 1.0],
                        rgb_gain: [1.0; 3],
                    },
                    file: (*f).into(),
                })
                .collect(),
            missing_frames: Vec::new(),
        };
        assert_eq!(m.entry_path(&dir, 0).unwrap(), dir.join("light_0001.exr"));
        for (i, file) in files.iter().enumerate().skip(1) {
            match m.entry_path(&dir, i) {
                Err(e @ RelightError::Limit { .. }) => {
                    let text = e.to_string();
                    assert!(text.contains(&format!("lights[{i}].file")), "{text}");
                    assert!(text.contains("inside the OLAT directory"), "{text}");
                }
                other => panic!("{file:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn a_basis_larger_than_the_reader_reads_is_refused_not_overflowed() {
        for (w, h) in [(usize::MAX, 2), (40_000, 1), (20_000, 20_000)] {
            match OlatBasis::new(w, h) {
                Err(e @ RelightError::Limit { .. }) => {
                    assert!(e.to_string().contains("width x height"), "{e}");
                }
                other => panic!("{w}x{h}: {other:?}"),
            }
        }
    }
}
