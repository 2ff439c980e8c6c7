//! The default simulated dome: a deterministic, plausible calibration.
//!
//! It lives here, beside the types, because every crate's tests need a dome
//! and it is pure data; the simulator serves devices for it.

use crate::dome::{
    AxisConvention, Camera, DistortionModel, DomeCalibration, DomeLimits, Light, PixelFormat,
};

/// Parameters of [`DomeCalibration::simulated`].
#[derive(Debug, Clone, PartialEq)]
pub struct SimDomeSpec {
    pub lights: u32,
    pub cameras: u32,
    pub radius_mm: f64,
    /// RS-485 buses the light controllers are spread over.
    pub buses: u16,
    /// Half-angle of the light-free cap around straight down (`-y`).
    pub bottom_cap_deg: f64,
}

impl Default for SimDomeSpec {
    fn default() -> Self {
        Self {
            lights: 460,
            cameras: 140,
            radius_mm: 1100.0,
            buses: 8,
            bottom_cap_deg: 35.0,
        }
    }
}

/// Camera sensor of the paper's rig: portrait 2668 x 4096, 8-bit Bayer.
pub const SIM_CAMERA_WIDTH: u32 = 2668;
pub const SIM_CAMERA_HEIGHT: u32 = 4096;
/// Focal length giving a ~31 degree vertical field, about 600 mm at 1.1 m:
/// a whole head with margin.
const SIM_FOCAL_PX: f64 = 7400.0;
/// Black level of the simulated cameras, DN: the simulator's default sensor
/// offset (`SensorConfig::default().black_level_dn`).
pub const SIM_BLACK_LEVEL_DN: f64 = 4.0;

/// A stable hash in [-1, 1) from a tag and an index, for small deterministic
/// perturbations that do not depend on any random-number crate's algorithm.
fn jitter(tag: u64, index: u64) -> f64 {
    let mut z = tag
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index.wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

impl DomeCalibration {
    /// The default simulated dome: `spec.lights` LEDs spread evenly over the
    /// sphere except a cap below the subject, and `spec.cameras` cameras in
    /// rows over the frontal band, all looking at the centre.
    pub fn simulated(spec: &SimDomeSpec) -> Self {
        let r = spec.radius_mm;
        let buses = u32::from(spec.buses.max(1));
        // Fibonacci lattice over the zone y in [y_min, 1]: uniform in y is
        // uniform in area on a sphere, and the golden angle spreads azimuth.
        let y_min = -spec.bottom_cap_deg.to_radians().cos();
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        let n = spec.lights;
        let lights = (0..n)
            .map(|i| {
                let y = 1.0 - (f64::from(i) + 0.5) / f64::from(n) * (1.0 - y_min);
                let ring = (1.0 - y * y).max(0.0).sqrt();
                let phi = f64::from(i) * golden;
                let dir = [ring * phi.sin(), y, ring * phi.cos()];
                let id = u64::from(i);
                Light {
                    id: i,
                    position_mm: dir.map(|d| d * r),
                    normal: dir.map(|d| -d),
                    bus: (i % buses) as u16,
                    address: (i / buses + 1) as u16,
                    channel: 0,
                    max_level: 1.0,
                    watts_at_full: 3.0,
                    rgb_gain: [
                        (1.0 + 0.02 * jitter(1, id)) as f32,
                        1.0,
                        (1.0 + 0.02 * jitter(2, id)) as f32,
                    ],
                    dmx: None,
                }
            })
            .collect();

        // Rows from 30 degrees below to 50 degrees above the eyes, over 240
        // degrees of azimuth centred on the face; cameras per row follow the
        // row's circumference.
        let m = spec.cameras as usize;
        let rows: usize = if m == 0 {
            0
        } else {
            (m as f64 / 20.0).ceil().clamp(1.0, 7.0) as usize
        };
        let elevations: Vec<f64> = (0..rows)
            .map(|j| {
                if rows == 1 {
                    10.0
                } else {
                    -30.0 + 80.0 * j as f64 / (rows - 1) as f64
                }
            })
            .collect();
        let weights: Vec<f64> = elevations.iter().map(|e| e.to_radians().cos()).collect();
        let total: f64 = weights.iter().sum();
        let mut per_row: Vec<usize> = weights
            .iter()
            .map(|w| (w / total * m as f64).floor() as usize)
            .collect();
        let mut short = m - per_row.iter().sum::<usize>();
        let mut j = 0;
        while short > 0 {
            per_row[j % rows] += 1;
            short -= 1;
            j += 1;
        }
        let mut cameras = Vec::with_capacity(m);
        for (row, (&elev, &count)) in elevations.iter().zip(&per_row).enumerate() {
            for c in 0..count {
                let id = cameras.len() as u32;
                let stagger = if row % 2 == 0 { 0.0 } else { 0.5 };
                let az = if count == 1 {
                    0.0
                } else {
                    -120.0 + 240.0 * (c as f64 + 0.25 + stagger * 0.5) / count as f64
                };
                let (e, a) = (elev.to_radians(), az.to_radians());
                let dir = [e.cos() * a.sin(), e.sin(), e.cos() * a.cos()];
                let centre = dir.map(|d| d * r);
                cameras.push(look_at_centre(id, centre));
            }
        }

        DomeCalibration {
            schema_version: crate::SCHEMA_VERSION,
            name: format!("sim-{}x{}", spec.lights, spec.cameras),
            radius_mm: r,
            axis_convention: AxisConvention::RightHandedYUpZFront,
            limits: DomeLimits::default(),
            lights,
            cameras,
            devices: None,
        }
    }
}

fn look_at_centre(id: u32, centre_mm: [f64; 3]) -> Camera {
    let forward = normalize(centre_mm.map(|c| -c));
    // World up is +y; the image's down is camera +y.
    let right = normalize(cross(forward, [0.0, 1.0, 0.0]));
    let down = cross(forward, right);
    let rot = [right, down, forward];
    let t: [f64; 3] =
        std::array::from_fn(|i| -(0..3).map(|k| rot[i][k] * centre_mm[k]).sum::<f64>());
    let mut camera_from_world = [[0.0; 4]; 4];
    for i in 0..3 {
        camera_from_world[i][..3].copy_from_slice(&rot[i]);
        camera_from_world[i][3] = t[i];
    }
    camera_from_world[3][3] = 1.0;
    let idx = u64::from(id);
    let f = SIM_FOCAL_PX * (1.0 + 0.01 * jitter(10, idx));
    let k = [
        [
            f,
            0.0,
            f64::from(SIM_CAMERA_WIDTH) / 2.0 + 8.0 * jitter(11, idx),
        ],
        [
            0.0,
            f,
            f64::from(SIM_CAMERA_HEIGHT) / 2.0 + 8.0 * jitter(12, idx),
        ],
        [0.0, 0.0, 1.0],
    ];
    Camera {
        id,
        serial: format!("SIM{id:05}"),
        k,
        distortion_model: DistortionModel::RadialTangential,
        distortion: vec![
            0.03 * jitter(13, idx),
            0.01 * jitter(14, idx),
            0.0005 * jitter(15, idx),
            0.0005 * jitter(16, idx),
            0.0,
        ],
        camera_from_world,
        width: SIM_CAMERA_WIDTH,
        height: SIM_CAMERA_HEIGHT,
        pixel_format: PixelFormat::BayerRG8,
        // The simulator's default sensor (`SensorConfig::default`).
        black_level_dn: SIM_BLACK_LEVEL_DN,
        white_balance: [1.0; 3],
        uri: format!("sim://dome/camera/{id}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(p: [f64; 3]) -> [f64; 3] {
        normalize(p)
    }

    #[test]
    fn default_dome_has_the_papers_counts_and_validates() {
        let dome = DomeCalibration::simulated(&SimDomeSpec::default());
        assert_eq!(dome.lights.len(), 460);
        assert_eq!(dome.cameras.len(), 140);
        assert_eq!(dome.radius_mm, 1100.0);
        dome.validate().unwrap();
        for l in &dome.lights {
            let r = l.position_mm.iter().map(|c| c * c).sum::<f64>().sqrt();
            assert!((r - 1100.0).abs() < 1e-9);
        }
    }

    #[test]
    fn no_light_sits_in_the_bottom_cap() {
        let dome = DomeCalibration::simulated(&SimDomeSpec::default());
        let cap_cos = 35f64.to_radians().cos();
        for l in &dome.lights {
            let d = unit(l.position_mm);
            assert!(
                -d[1] < cap_cos,
                "light {} at {:?} is in the bottom cap",
                l.id,
                d
            );
        }
        // ...but the lights do reach below the equator and up to the top.
        let ys: Vec<f64> = dome.lights.iter().map(|l| unit(l.position_mm)[1]).collect();
        assert!(ys.iter().cloned().fold(f64::MAX, f64::min) < -0.75);
        assert!(ys.iter().cloned().fold(f64::MIN, f64::max) > 0.99);
    }

    #[test]
    fn cameras_look_at_the_centre_from_the_frontal_band() {
        let dome = DomeCalibration::simulated(&SimDomeSpec::default());
        for c in &dome.cameras {
            let p = c.position_mm();
            let fwd = c.forward();
            let to_centre = unit(p.map(|v| -v));
            let dot: f64 = (0..3).map(|i| fwd[i] * to_centre[i]).sum();
            assert!(
                dot > 1.0 - 1e-9,
                "camera {} does not look at the centre",
                c.id
            );
            let d = unit(p);
            assert!(d[2] > -0.6, "camera {} is behind the head: {:?}", c.id, d);
            assert!((c.width, c.height) == (2668, 4096));
            // The centre projects near the principal point.
            assert!(c.k[0][0] > 5000.0 && c.k[0][0] < 10000.0);
        }
    }

    #[test]
    fn the_generator_is_deterministic_and_counts_are_parameters() {
        let spec = SimDomeSpec {
            lights: 64,
            cameras: 9,
            ..SimDomeSpec::default()
        };
        let a = DomeCalibration::simulated(&spec);
        assert_eq!(a, DomeCalibration::simulated(&spec));
        assert_eq!((a.lights.len(), a.cameras.len()), (64, 9));
        a.validate().unwrap();
    }
}
