//! Lat-long environment maps as distant directional lights.
//!
//! Convention (world axes: `+y` up, `+z` out of the face, `+x` the
//! subject's left): texel `(col, row)` of a `W x H` map has
//! `u = (col + 0.5) / W`, `v = (row + 0.5) / H`, polar angle
//! `theta = pi v` from `+y` and azimuth `phi = 2 pi (u - 0.5)`, and looks
//! along `d = (sin theta sin phi, cos theta, sin theta cos phi)`.
//! So row 0 is straight up, the centre column is `+z` (in front of the
//! face), `u = 0.75` is `+x` and the left and right edges are `-z`.
//! Texel values are radiances in the renderer's linear units.

use super::vec::V3;
use super::{ExrImage, LinearImage, RenderError};

#[derive(Debug, Clone, PartialEq)]
pub struct EnvMap {
    pub width: u32,
    pub height: u32,
    /// `R, G, B` per texel, row-major.
    pub rgb: Vec<f32>,
}

/// Directional lights are taken from at most this many texels per axis;
/// larger maps are area-averaged down first (rendering cost is linear in
/// the texel count). 256 admits the 256 x 128 ground truth of the dataset's
/// env-map resolution report.
pub const MAX_ENV_WIDTH: u32 = 256;

impl EnvMap {
    pub fn new(width: u32, height: u32, rgb: Vec<f32>) -> Result<Self, RenderError> {
        if width == 0 || height == 0 || rgb.len() != width as usize * height as usize * 3 {
            return Err(RenderError::EnvMap(format!(
                "{width}x{height} with {} values (3 per texel expected)",
                rgb.len()
            )));
        }
        if let Some(v) = rgb.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
            return Err(RenderError::EnvMap(format!(
                "radiance {v} (finite and >= 0 expected)"
            )));
        }
        Ok(Self { width, height, rgb })
    }

    pub fn uniform(width: u32, height: u32, radiance: [f32; 3]) -> Self {
        let rgb = (0..width * height).flat_map(|_| radiance).collect();
        Self { width, height, rgb }
    }

    pub fn from_exr(img: &ExrImage) -> Result<Self, RenderError> {
        let l = LinearImage::from_exr(img)?;
        Self::new(l.width, l.height, l.rgb)
    }

    /// Direction of image point `(u, v)` in [0, 1]^2.
    pub fn direction(u: f32, v: f32) -> [f32; 3] {
        let theta = std::f32::consts::PI * v;
        let phi = std::f32::consts::TAU * (u - 0.5);
        [
            theta.sin() * phi.sin(),
            theta.cos(),
            theta.sin() * phi.cos(),
        ]
    }

    /// Inverse of [`EnvMap::direction`] for a unit vector.
    pub fn uv(d: [f32; 3]) -> (f32, f32) {
        let theta = d[1].clamp(-1.0, 1.0).acos();
        let phi = d[0].atan2(d[2]);
        (
            phi / std::f32::consts::TAU + 0.5,
            theta / std::f32::consts::PI,
        )
    }

    /// Area-weighted average onto a coarser grid of at most
    /// [`MAX_ENV_WIDTH`] columns (and half as many rows).
    fn reduced(&self) -> EnvMap {
        let w = self.width.min(MAX_ENV_WIDTH);
        let h = self.height.clamp(1, MAX_ENV_WIDTH / 2);
        if (w, h) == (self.width, self.height) {
            return self.clone();
        }
        let mut sum = vec![0.0f64; (w * h * 3) as usize];
        let mut area = vec![0.0f64; (w * h) as usize];
        for row in 0..self.height {
            let weight =
                (std::f64::consts::PI * (f64::from(row) + 0.5) / f64::from(self.height)).sin();
            let r = (u64::from(row) * u64::from(h) / u64::from(self.height)) as usize;
            for col in 0..self.width {
                let c = (u64::from(col) * u64::from(w) / u64::from(self.width)) as usize;
                let j = r * w as usize + c;
                let src = (row as usize * self.width as usize + col as usize) * 3;
                for k in 0..3 {
                    sum[j * 3 + k] += weight * f64::from(self.rgb[src + k]);
                }
                area[j] += weight;
            }
        }
        let rgb = (0..(w * h) as usize * 3)
            .map(|i| {
                let a = area[i / 3];
                if a > 0.0 { (sum[i] / a) as f32 } else { 0.0 }
            })
            .collect();
        EnvMap {
            width: w,
            height: h,
            rgb,
        }
    }

    /// `(direction, radiance x solid angle)` per texel of the reduced map.
    pub(crate) fn directional_lights(&self) -> Vec<(V3, [f32; 3])> {
        let m = self.reduced();
        let (w, h) = (m.width as f32, m.height as f32);
        let d_omega = std::f32::consts::TAU / w * std::f32::consts::PI / h;
        let mut out = Vec::new();
        for row in 0..m.height {
            let v = (row as f32 + 0.5) / h;
            let solid = d_omega * (std::f32::consts::PI * v).sin();
            for col in 0..m.width {
                let i = (row * m.width + col) as usize * 3;
                let rad = [m.rgb[i] * solid, m.rgb[i + 1] * solid, m.rgb[i + 2] * solid];
                if rad.iter().all(|r| *r == 0.0) {
                    continue;
                }
                let d = Self::direction((col as f32 + 0.5) / w, v);
                out.push((V3::new(d[0], d[1], d[2]), rad));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_convention_maps_the_centre_to_the_face_and_round_trips() {
        let f = EnvMap::direction(0.5, 0.5);
        assert!((f[2] - 1.0).abs() < 1e-6, "{f:?}");
        let left = EnvMap::direction(0.75, 0.5);
        assert!((left[0] - 1.0).abs() < 1e-6, "{left:?}");
        assert!((EnvMap::direction(0.3, 0.0)[1] - 1.0).abs() < 1e-6);
        for (u, v) in [(0.1, 0.2), (0.6, 0.7), (0.9, 0.45)] {
            let (u2, v2) = EnvMap::uv(EnvMap::direction(u, v));
            assert!((u - u2).abs() < 1e-5 && (v - v2).abs() < 1e-5);
        }
    }

    #[test]
    fn the_solid_angles_cover_the_sphere() {
        let m = EnvMap::uniform(200, 100, [1.0; 3]);
        let total: f32 = m.directional_lights().iter().map(|d| d.1[0]).sum();
        assert!((total - 4.0 * std::f32::consts::PI).abs() < 0.01, "{total}");
    }
}
