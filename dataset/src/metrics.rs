//! Image metrics: MSE and SSIM.
//!
//! SSIM follows Wang et al. 2004 exactly as their reference code does: an
//! 11-tap Gaussian window with sigma 1.5 (normalised, separable), K1 = 0.01,
//! K2 = 0.03, population (not sample) statistics, the map computed only
//! where the window fits inside the image ("valid"), and the mean over that
//! map; for several channels, the mean over channels. The data range is
//! explicit, never guessed from the image. Checked against scikit-image on
//! fixtures in `tests/data/ssim/`.

/// An interleaved image: `height x width x channels` f32 samples.
#[derive(Debug, Clone, Copy)]
pub struct ImageRef<'a> {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: &'a [f32],
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    #[error("images differ in shape: {a:?} vs {b:?} (width, height, channels)")]
    ShapeMismatch {
        a: (usize, usize, usize),
        b: (usize, usize, usize),
    },
    #[error("image buffer holds {got} samples, its shape needs {expected}")]
    BufferSize { got: usize, expected: usize },
    #[error("SSIM needs at least 11 x 11 pixels, the images are {width} x {height}")]
    TooSmall { width: usize, height: usize },
    #[error("`data_range` must be a finite number > 0, got {0}")]
    DataRange(f64),
    #[error("sample {index} is {value}: metrics need finite samples")]
    NotFinite { index: usize, value: f32 },
}

pub const SSIM_WINDOW: usize = 11;
pub const SSIM_SIGMA: f64 = 1.5;
pub const SSIM_K1: f64 = 0.01;
pub const SSIM_K2: f64 = 0.03;

fn check(a: &ImageRef<'_>, b: &ImageRef<'_>) -> Result<(), MetricError> {
    let shape = |i: &ImageRef<'_>| (i.width, i.height, i.channels);
    if shape(a) != shape(b) {
        return Err(MetricError::ShapeMismatch {
            a: shape(a),
            b: shape(b),
        });
    }
    for img in [a, b] {
        let expected = img.width * img.height * img.channels;
        if img.data.len() != expected {
            return Err(MetricError::BufferSize {
                got: img.data.len(),
                expected,
            });
        }
        if let Some((index, &value)) = img.data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(MetricError::NotFinite { index, value });
        }
    }
    Ok(())
}

/// Mean squared error over every sample, in f64.
pub fn mse(a: &ImageRef<'_>, b: &ImageRef<'_>) -> Result<f64, MetricError> {
    check(a, b)?;
    let n = a.data.len().max(1) as f64;
    Ok(a.data
        .iter()
        .zip(b.data)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum::<f64>()
        / n)
}

fn gaussian_taps() -> [f64; SSIM_WINDOW] {
    let r = (SSIM_WINDOW / 2) as f64;
    let mut taps = [0.0; SSIM_WINDOW];
    for (i, t) in taps.iter_mut().enumerate() {
        let x = i as f64 - r;
        *t = (-x * x / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp();
    }
    let sum: f64 = taps.iter().sum();
    taps.map(|t| t / sum)
}

/// Separable "valid" filtering of one plane: out is (w - 10) x (h - 10).
fn filter_valid(plane: &[f64], w: usize, h: usize, taps: &[f64; SSIM_WINDOW]) -> Vec<f64> {
    let (ow, oh) = (w + 1 - SSIM_WINDOW, h + 1 - SSIM_WINDOW);
    let mut rows = vec![0.0; ow * h];
    for y in 0..h {
        for x in 0..ow {
            rows[y * ow + x] = (0..SSIM_WINDOW)
                .map(|k| taps[k] * plane[y * w + x + k])
                .sum();
        }
    }
    let mut out = vec![0.0; ow * oh];
    for y in 0..oh {
        for x in 0..ow {
            out[y * ow + x] = (0..SSIM_WINDOW)
                .map(|k| taps[k] * rows[(y + k) * ow + x])
                .sum();
        }
    }
    out
}

/// Mean SSIM of `a` against `b`, with samples spanning `data_range`.
pub fn ssim(a: &ImageRef<'_>, b: &ImageRef<'_>, data_range: f64) -> Result<f64, MetricError> {
    check(a, b)?;
    if !(data_range.is_finite() && data_range > 0.0) {
        return Err(MetricError::DataRange(data_range));
    }
    let (w, h, c) = (a.width, a.height, a.channels);
    if w < SSIM_WINDOW || h < SSIM_WINDOW {
        return Err(MetricError::TooSmall {
            width: w,
            height: h,
        });
    }
    let taps = gaussian_taps();
    let c1 = (SSIM_K1 * data_range).powi(2);
    let c2 = (SSIM_K2 * data_range).powi(2);
    let mut total = 0.0;
    for ch in 0..c {
        let plane = |img: &ImageRef<'_>| -> Vec<f64> {
            img.data
                .iter()
                .skip(ch)
                .step_by(c)
                .map(|&v| f64::from(v))
                .collect()
        };
        let (x, y) = (plane(a), plane(b));
        let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
        let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
        let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
        let [mx, my, mxx, myy, mxy] = [&x, &y, &xx, &yy, &xy].map(|p| filter_valid(p, w, h, &taps));
        let mut sum = 0.0;
        for i in 0..mx.len() {
            let (ux, uy) = (mx[i], my[i]);
            let (vx, vy, cxy) = (mxx[i] - ux * ux, myy[i] - uy * uy, mxy[i] - ux * uy);
            sum += ((2.0 * ux * uy + c1) * (2.0 * cxy + c2))
                / ((ux * ux + uy * uy + c1) * (vx + vy + c2));
        }
        total += sum / mx.len() as f64;
    }
    Ok(total / c as f64)
}
