//! A calibrated camera at a render scale: pixel rays from K, the
//! Brown-Conrady distortion and the pose.

use lightstage_schemas::{Camera, DistortionModel, PixelFormat};

use super::vec::{M3, V3};

#[derive(Debug, Clone)]
pub struct CameraView {
    pub id: u32,
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
    fx: f64,
    fy: f64,
    skew: f64,
    cx: f64,
    cy: f64,
    /// `[k1, k2, p1, p2, k3]`, zeros without distortion.
    dist: [f64; 5],
    /// Camera to world rotation.
    world_from_camera: M3,
    pub centre: V3,
}

impl CameraView {
    /// The camera at `scale` of its native resolution: K is scaled by the
    /// ratio of the rounded sizes, which keeps the pixel-centre convention
    /// (pixel (0, 0) covers [0, 1)^2).
    pub fn new(cam: &Camera, scale: f64) -> Self {
        let width = ((f64::from(cam.width) * scale).round() as u32).max(1);
        let height = ((f64::from(cam.height) * scale).round() as u32).max(1);
        let sx = f64::from(width) / f64::from(cam.width);
        let sy = f64::from(height) / f64::from(cam.height);
        let mut dist = [0.0; 5];
        if cam.distortion_model == DistortionModel::RadialTangential {
            for (d, c) in dist.iter_mut().zip(&cam.distortion) {
                *d = *c;
            }
        }
        let m = &cam.camera_from_world;
        let r = M3(std::array::from_fn(|i| {
            std::array::from_fn(|j| m[i][j] as f32)
        }));
        Self {
            id: cam.id,
            width,
            height,
            pixel_format: cam.pixel_format,
            fx: cam.k[0][0] * sx,
            fy: cam.k[1][1] * sy,
            skew: cam.k[0][1] * sx,
            cx: cam.k[0][2] * sx,
            cy: cam.k[1][2] * sy,
            dist,
            world_from_camera: r.transpose(),
            centre: V3::from_f64(cam.position_mm()),
        }
    }

    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Unit world direction of the ray through image point `(u, v)` (pixels,
    /// continuous: the centre of pixel (i, j) is (i + 0.5, j + 0.5)).
    pub fn ray(&self, u: f64, v: f64) -> V3 {
        let yd = (v - self.cy) / self.fy;
        let xd = (u - self.cx - self.skew * yd) / self.fx;
        let (x, y) = self.undistort(xd, yd);
        self.world_from_camera
            .apply(V3::new(x as f32, y as f32, 1.0))
            .normalized()
    }

    /// Inverts the OpenCV distortion by fixed-point iteration, as
    /// `cv::undistortPoints` does; converges in a few steps for the
    /// calibration's mild coefficients.
    fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.dist;
        if self.dist == [0.0; 5] {
            return (xd, yd);
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..10 {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            if radial.abs() < 1e-6 {
                break;
            }
            x = (xd - dx) / radial;
            y = (yd - dy) / radial;
        }
        (x, y)
    }

    /// Forward projection of a world point to image coordinates (with
    /// distortion), `None` behind the camera. Used by the tests.
    pub fn project(&self, p: V3) -> Option<(f64, f64)> {
        let c = self.world_from_camera.transpose().apply(p - self.centre);
        if c.z <= 0.0 {
            return None;
        }
        let (x, y) = (f64::from(c.x / c.z), f64::from(c.y / c.z));
        let [k1, k2, p1, p2, k3] = self.dist;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        Some((
            self.fx * xd + self.skew * yd + self.cx,
            self.fy * yd + self.cy,
        ))
    }
}
