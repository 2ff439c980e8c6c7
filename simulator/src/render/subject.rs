//! The analytic head: a union of ellipsoids with a procedural albedo, a
//! Blinn-Phong lobe, and a head pose and expression that follow time.
//!
//! A union of closed convex solids is ray-cast exactly by taking the nearest
//! entry over the primitives, so shadows and primary hits are analytic (no
//! marching, no tessellation error): the only shadow precision parameter is
//! the offset of the shadow-ray origin along the normal.

use super::vec::{M3, V3};

/// Materials of the subject's parts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Material {
    Skin,
    Eye,
    Brow,
    /// Neck and shoulders: skin, but a cloth-coloured torso below.
    Body,
}

#[derive(Debug, Clone, Copy)]
struct Ellipsoid {
    centre: V3,
    inv_radii: V3,
    bound_r2: f32,
    material: Material,
    /// Head parts turn with the head pose; the neck and torso stay put.
    head: bool,
}

impl Ellipsoid {
    fn new(centre: [f32; 3], radii: [f32; 3], material: Material, head: bool) -> Self {
        let r = V3::new(radii[0], radii[1], radii[2]);
        let max = r.x.max(r.y).max(r.z);
        Self {
            centre: V3::new(centre[0], centre[1], centre[2]),
            inv_radii: V3::new(1.0 / r.x, 1.0 / r.y, 1.0 / r.z),
            bound_r2: max * max,
            material,
            head,
        }
    }

    /// Entry distance of the ray, if it enters within `(t_min, t_max)`;
    /// a ray starting inside reports its exit (it is occluded either way).
    fn hit(&self, o: V3, d: V3, t_min: f32, t_max: f32) -> Option<f32> {
        let oc = o - self.centre;
        // Bounding-sphere rejection first: most shadow rays miss most parts.
        let b0 = oc.dot(d);
        let c0 = oc.length2() - self.bound_r2;
        if c0 > 0.0 && (b0 > 0.0 || b0 * b0 < d.length2() * c0) {
            return None;
        }
        // Solve from the point of closest approach to the centre: the
        // quadratic then has no cancellation, which at 1 m range would
        // cost millimetres in f32.
        let tc = -b0 / d.length2();
        let os = (oc + d * tc).mul_elem(self.inv_radii);
        let ds = d.mul_elem(self.inv_radii);
        let a = ds.length2();
        let b = os.dot(ds);
        let c = os.length2() - 1.0;
        let disc = b * b - a * c;
        if disc < 0.0 {
            return None;
        }
        let sq = disc.sqrt();
        let t0 = tc + (-b - sq) / a;
        if t0 > t_min && t0 < t_max {
            return Some(t0);
        }
        let t1 = tc + (-b + sq) / a;
        if t0 <= t_min && t1 > t_min && t1 < t_max {
            return Some(t1);
        }
        None
    }

    fn normal(&self, p: V3) -> V3 {
        (p - self.centre)
            .mul_elem(self.inv_radii)
            .mul_elem(self.inv_radii)
            .normalized()
    }
}

/// How the subject moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Fixed pose and expression: every frame of a camera shares its
    /// geometry, which the renderer caches.
    Static { expression: f32 },
    /// Yaw and pitch oscillate and the jaw opens and closes, all sinusoids of
    /// `time_ns`.
    Moving {
        yaw_amplitude_deg: f32,
        pitch_amplitude_deg: f32,
        pose_period_ns: u64,
        expression_period_ns: u64,
    },
}

/// The subject's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubjectConfig {
    pub motion: Motion,
    /// Blinn-Phong specular albedo of skin (0.04-0.08 is skin-like).
    pub skin_specular: f32,
    /// Blinn-Phong exponent of skin.
    pub skin_exponent: i32,
}

impl SubjectConfig {
    pub fn static_neutral() -> Self {
        Self {
            motion: Motion::Static { expression: 0.0 },
            skin_specular: 0.06,
            skin_exponent: 32,
        }
    }

    /// A slow head turn (±8° yaw over 4 s, ±4° pitch over 5 s) and a jaw
    /// opening every 2 s.
    pub fn moving() -> Self {
        Self {
            motion: Motion::Moving {
                yaw_amplitude_deg: 8.0,
                pitch_amplitude_deg: 4.0,
                pose_period_ns: 4_000_000_000,
                expression_period_ns: 2_000_000_000,
            },
            ..Self::static_neutral()
        }
    }

    /// [`Self::moving`] at `speed` times its pace: every period divided by
    /// `speed`, the amplitudes kept. Speed 1 is the performance speed
    /// ([`Self::moving`] itself), 0 the static neutral subject (the pose
    /// `moving` has at time 0). `None` unless `speed` is finite and >= 0.
    pub fn moving_at(speed: f64) -> Option<Self> {
        if !(speed.is_finite() && speed >= 0.0) {
            return None;
        }
        if speed == 0.0 {
            return Some(Self::static_neutral());
        }
        let mut cfg = Self::moving();
        if let Motion::Moving {
            pose_period_ns,
            expression_period_ns,
            ..
        } = &mut cfg.motion
        {
            // `as` saturates: a crawl is a very long period, never a wrap.
            let slow = |p: u64| ((p as f64 / speed).round() as u64).max(1);
            *pose_period_ns = slow(*pose_period_ns);
            *expression_period_ns = slow(*expression_period_ns);
        }
        Some(cfg)
    }

    pub fn is_static(&self) -> bool {
        matches!(self.motion, Motion::Static { .. })
    }

    /// Head rotation (head frame to world) and expression in [0, 1] at `time_ns`.
    pub fn pose_at(&self, time_ns: u64) -> (M3, f32) {
        match self.motion {
            Motion::Static { expression } => (M3::IDENTITY, expression.clamp(0.0, 1.0)),
            Motion::Moving {
                yaw_amplitude_deg,
                pitch_amplitude_deg,
                pose_period_ns,
                expression_period_ns,
            } => {
                let phase = |period: u64| {
                    // Reduce in integers first so f32 keeps sub-ms precision.
                    let p = period.max(1);
                    (time_ns % p) as f64 / p as f64 * std::f64::consts::TAU
                };
                let yaw = yaw_amplitude_deg.to_radians() * phase(pose_period_ns).sin() as f32;
                let pitch = pitch_amplitude_deg.to_radians()
                    * (phase(pose_period_ns.saturating_mul(5) / 4)).sin() as f32;
                let expr = 0.5 - 0.5 * phase(expression_period_ns).cos() as f32;
                (M3::rot_y(yaw).mul(&M3::rot_x(pitch)), expr)
            }
        }
    }
}

/// What a ray hit: the surface point and its shading inputs.
#[derive(Debug, Clone, Copy)]
pub struct SurfaceHit {
    pub t: f32,
    pub position: V3,
    pub normal: V3,
    pub albedo: V3,
    pub specular: f32,
    pub exponent: i32,
}

/// The subject in one pose.
#[derive(Debug, Clone)]
pub struct PosedSubject {
    parts: Vec<Ellipsoid>,
    /// Head frame to world rotation, about `pivot`.
    rot: M3,
    rot_t: M3,
    pivot: V3,
    skin_specular: f32,
    skin_exponent: i32,
}

/// The pivot of head motion: the top of the neck.
const PIVOT_MM: V3 = V3::new(0.0, -90.0, -15.0);

impl PosedSubject {
    pub fn new(cfg: &SubjectConfig, time_ns: u64) -> Self {
        let (rot, e) = cfg.pose_at(time_ns);
        use Material::*;
        let jaw_drop = 14.0 * e;
        let cheek = 1.0 + 0.12 * e;
        let mut parts = vec![
            Ellipsoid::new([0.0, 25.0, -10.0], [76.0, 100.0, 96.0], Skin, true),
            Ellipsoid::new(
                [0.0, -42.0 - jaw_drop, 12.0],
                [58.0, 55.0 + 0.5 * jaw_drop, 68.0],
                Skin,
                true,
            ),
            Ellipsoid::new([0.0, -2.0, 88.0], [13.0, 27.0, 22.0], Skin, true),
            Ellipsoid::new([0.0, -58.0 - jaw_drop, 66.0], [20.0, 9.0, 12.0], Skin, true),
        ];
        for side in [-1.0f32, 1.0] {
            parts.push(Ellipsoid::new(
                [side * 31.0, 24.0, 70.0],
                [13.0; 3],
                Eye,
                true,
            ));
            parts.push(Ellipsoid::new(
                [side * 33.0, 43.0, 76.0],
                [22.0, 6.0, 10.0],
                Brow,
                true,
            ));
            parts.push(Ellipsoid::new(
                [side * 40.0, -14.0, 58.0],
                [24.0 * cheek, 20.0 * cheek, 22.0],
                Skin,
                true,
            ));
            parts.push(Ellipsoid::new(
                [side * 77.0, 8.0, -12.0],
                [10.0, 28.0, 16.0],
                Skin,
                true,
            ));
        }
        parts.push(Ellipsoid::new(
            [0.0, -160.0, -15.0],
            [48.0, 120.0, 48.0],
            Body,
            false,
        ));
        parts.push(Ellipsoid::new(
            [0.0, -290.0, -20.0],
            [210.0, 80.0, 110.0],
            Body,
            false,
        ));
        Self {
            parts,
            rot,
            rot_t: rot.transpose(),
            pivot: PIVOT_MM,
            skin_specular: cfg.skin_specular,
            skin_exponent: cfg.skin_exponent,
        }
    }

    fn to_head(&self, o: V3, d: V3) -> (V3, V3) {
        (
            self.rot_t.apply(o - self.pivot) + self.pivot,
            self.rot_t.apply(d),
        )
    }

    fn nearest(&self, o: V3, d: V3, t_min: f32, t_max: f32) -> Option<(f32, usize)> {
        let (oh, dh) = self.to_head(o, d);
        let mut best: Option<(f32, usize)> = None;
        let mut limit = t_max;
        for (i, e) in self.parts.iter().enumerate() {
            let (oo, dd) = if e.head { (oh, dh) } else { (o, d) };
            if let Some(t) = e.hit(oo, dd, t_min, limit) {
                limit = t;
                best = Some((t, i));
            }
        }
        best
    }

    /// True when anything blocks the segment `o + t d`, `t` in `(t_min, t_max)`.
    pub fn occluded(&self, o: V3, d: V3, t_min: f32, t_max: f32) -> bool {
        let (oh, dh) = self.to_head(o, d);
        self.parts.iter().any(|e| {
            let (oo, dd) = if e.head { (oh, dh) } else { (o, d) };
            e.hit(oo, dd, t_min, t_max).is_some()
        })
    }

    /// The first surface along a ray with unit direction `d`.
    pub fn intersect(&self, o: V3, d: V3) -> Option<SurfaceHit> {
        let (t, i) = self.nearest(o, d, 0.0, f32::INFINITY)?;
        let e = &self.parts[i];
        let p = o + d * t;
        let (normal, local) = if e.head {
            let ph = self.rot_t.apply(p - self.pivot) + self.pivot;
            (self.rot.apply(e.normal(ph)), ph)
        } else {
            (e.normal(p), p)
        };
        let (albedo, specular, exponent) = self.material(e, local);
        Some(SurfaceHit {
            t,
            position: p,
            normal,
            albedo,
            specular,
            exponent,
        })
    }

    /// Albedo in head coordinates, so the texture moves with the skin.
    fn material(&self, e: &Ellipsoid, p: V3) -> (V3, f32, i32) {
        match e.material {
            Material::Eye => {
                let axis = (p - e.centre).normalized();
                let a = if axis.z > 0.985 {
                    V3::new(0.02, 0.02, 0.02)
                } else if axis.z > 0.93 {
                    V3::new(0.22, 0.13, 0.06) * (0.8 + 0.4 * value_noise(p * 0.9))
                } else {
                    V3::new(0.70, 0.67, 0.63)
                };
                (a, 0.25, 256)
            }
            Material::Brow => {
                let a = V3::new(0.12, 0.08, 0.05) * (0.6 + 0.8 * value_noise(p * 0.7));
                (a, 0.02, 8)
            }
            Material::Skin | Material::Body => {
                if e.material == Material::Body && p.y < -215.0 {
                    // A shirt with stripes: strong texture for the tests.
                    let stripe = if (p.y * 0.08).sin() > 0.0 { 1.0 } else { 0.55 };
                    return (V3::new(0.20, 0.30, 0.55) * stripe, 0.01, 4);
                }
                let base = V3::new(0.62, 0.42, 0.33);
                let large = fbm(p * 0.04);
                let fine = value_noise(p * 0.45);
                let mut a = base * (0.8 + 0.35 * large);
                if fine > 0.82 {
                    // Freckles.
                    a = a * 0.7;
                }
                let lips = p.z > 60.0 && p.x.abs() < 24.0 && (p.y + 58.0).abs() < 9.0;
                if lips {
                    a = V3::new(0.55, 0.24, 0.24) * (0.9 + 0.2 * fine);
                }
                (a, self.skin_specular, self.skin_exponent)
            }
        }
    }
}

fn hash3(x: i32, y: i32, z: i32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ (z as u32).wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    (h >> 8) as f32 / (1u32 << 24) as f32
}

/// Trilinear value noise in [0, 1).
fn value_noise(p: V3) -> f32 {
    let (fx, fy, fz) = (p.x.floor(), p.y.floor(), p.z.floor());
    let (ix, iy, iz) = (fx as i32, fy as i32, fz as i32);
    let s = |t: f32| t * t * (3.0 - 2.0 * t);
    let (tx, ty, tz) = (s(p.x - fx), s(p.y - fy), s(p.z - fz));
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let mut c = [0.0f32; 8];
    for (k, v) in c.iter_mut().enumerate() {
        *v = hash3(
            ix + (k & 1) as i32,
            iy + ((k >> 1) & 1) as i32,
            iz + ((k >> 2) & 1) as i32,
        );
    }
    let x00 = lerp(c[0], c[1], tx);
    let x10 = lerp(c[2], c[3], tx);
    let x01 = lerp(c[4], c[5], tx);
    let x11 = lerp(c[6], c[7], tx);
    lerp(lerp(x00, x10, ty), lerp(x01, x11, ty), tz)
}

fn fbm(p: V3) -> f32 {
    (value_noise(p) + 0.5 * value_noise(p * 2.03) + 0.25 * value_noise(p * 4.01)) / 1.75
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ray_from_the_front_hits_the_nose_tip_first() {
        let s = PosedSubject::new(&SubjectConfig::static_neutral(), 0);
        let h = s
            .intersect(V3::new(0.0, -2.0, 1100.0), V3::new(0.0, 0.0, -1.0))
            .expect("the face is in front");
        // Nose centre z 88 plus its 22 mm half-depth.
        assert!((h.position.z - 110.0).abs() < 1e-3, "{:?}", h.position);
        assert!(h.normal.z > 0.99);
    }

    #[test]
    fn the_moving_subject_turns_and_opens_its_jaw() {
        let cfg = SubjectConfig::moving();
        let (r0, e0) = cfg.pose_at(0);
        let (r1, e1) = cfg.pose_at(1_000_000_000);
        assert_eq!(r0, M3::IDENTITY);
        assert!(e0 < 1e-6 && (e1 - 1.0).abs() < 1e-6);
        assert!(r1.0[0][2].abs() > 0.1, "yaw at a quarter period");
    }

    #[test]
    fn moving_at_divides_the_periods_by_the_speed() {
        assert_eq!(SubjectConfig::moving_at(1.0), Some(SubjectConfig::moving()));
        assert_eq!(
            SubjectConfig::moving_at(0.0),
            Some(SubjectConfig::static_neutral())
        );
        let fast = SubjectConfig::moving_at(4.0).unwrap();
        let Motion::Moving {
            pose_period_ns,
            expression_period_ns,
            yaw_amplitude_deg,
            ..
        } = fast.motion
        else {
            panic!("speed 4 moves");
        };
        assert_eq!(
            (pose_period_ns, expression_period_ns),
            (1_000_000_000, 500_000_000)
        );
        assert_eq!(yaw_amplitude_deg, 8.0);
        // At speed 4 the jaw is fully open at 0.25 s, as speed 1 at 1 s.
        assert!((fast.pose_at(250_000_000).1 - 1.0).abs() < 1e-6);
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(SubjectConfig::moving_at(bad), None);
        }
        // A crawl saturates the period instead of wrapping.
        assert!(SubjectConfig::moving_at(1e-30).is_some());
    }
}
