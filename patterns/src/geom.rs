//! Small vector helpers on unit directions seen from the dome centre.

pub(crate) type Vec3 = [f64; 3];

pub(crate) fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

/// `a / |a|`, or `None` for a vector too short to have a direction.
pub(crate) fn unit(a: Vec3) -> Option<Vec3> {
    let n = norm(a);
    (n > 1e-12).then(|| [a[0] / n, a[1] / n, a[2] / n])
}

pub(crate) fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub(crate) fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Angle between two unit vectors, in radians, robust near 0 and pi.
pub(crate) fn angle(a: Vec3, b: Vec3) -> f64 {
    let cross = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    norm(cross).atan2(dot(a, b))
}

/// Unit mean direction of `points`, or `None` if they cancel out.
pub(crate) fn mean_direction(points: impl IntoIterator<Item = Vec3>) -> Option<Vec3> {
    unit(points.into_iter().fold([0.0; 3], add))
}

/// The direction of a light (or camera) at `position_mm` from the dome's
/// centre; one at the centre points against its `normal`.
pub fn direction_of(position_mm: Vec3, normal: Vec3) -> Vec3 {
    unit(position_mm).unwrap_or(normal.map(|c| -c))
}

/// Where direction `d` falls on the equirectangular map every preview
/// draws: `x = (lon + 180°) / 360°`, `y = (90° - lat) / 180°`, in `[0, 1]`.
pub fn map_point(d: Vec3) -> (f64, f64) {
    let (lon, lat) = lon_lat(d);
    let pi = std::f64::consts::PI;
    ((lon + pi) / (2.0 * pi), (pi / 2.0 - lat) / pi)
}

/// Longitude (0 at `+z`, positive towards `+x`) and latitude of a direction,
/// both in radians.
pub fn lon_lat(d: [f64; 3]) -> (f64, f64) {
    (d[0].atan2(d[2]), d[1].clamp(-1.0, 1.0).asin())
}

/// Principal axis of a point set: the dominant eigenvector of its
/// covariance, by power iteration from a fixed start (deterministic).
pub(crate) fn principal_axis(points: &[Vec3]) -> Vec3 {
    let n = points.len().max(1) as f64;
    let mean = scale(points.iter().copied().fold([0.0; 3], add), 1.0 / n);
    let mut cov = [[0.0; 3]; 3];
    for p in points {
        let d = [p[0] - mean[0], p[1] - mean[1], p[2] - mean[2]];
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += d[i] * d[j];
            }
        }
    }
    // Start away from any symmetry axis of a typical dome.
    let mut v = unit([0.57, 0.61, 0.55]).expect("non-zero");
    for _ in 0..64 {
        let w = [dot(cov[0], v), dot(cov[1], v), dot(cov[2], v)];
        match unit(w) {
            Some(w) => v = w,
            None => return [1.0, 0.0, 0.0],
        }
    }
    v
}
