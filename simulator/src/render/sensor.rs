//! The sensor: photons to electrons, shot and read noise, gain, black level,
//! 8-bit quantisation with clipping, and the colour filter mosaic.

use lightstage_schemas::PixelFormat;

use super::{LinearImage, RenderError};

/// Sensor settings of one exposure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorConfig {
    pub exposure_us: f64,
    /// Analogue gain; any finite value (huge gains clip, they never overflow).
    pub gain_db: f64,
    /// Offset added to every pixel, DN.
    pub black_level_dn: f64,
    /// Gaussian read noise, electrons RMS.
    pub read_noise_e: f64,
    /// Charge a pixel holds before it saturates.
    pub full_well_e: f64,
    /// Electrons collected per linear radiance unit per microsecond.
    /// At 0 dB the full well maps to 255 DN.
    pub electrons_per_unit_us: f64,
    /// False renders the expected value (no shot or read noise).
    pub noise: bool,
    pub seed: u64,
}

impl Default for SensorConfig {
    /// The simulated rig's defaults: 2.5 ms exposure, 0 dB, black level 4 DN,
    /// 3 e- read noise, 10 ke- full well; a fully-lit frame at level 0.25
    /// fills about half the well.
    fn default() -> Self {
        Self {
            exposure_us: 2500.0,
            gain_db: 0.0,
            black_level_dn: 4.0,
            read_noise_e: 3.0,
            full_well_e: 10_000.0,
            electrons_per_unit_us: 0.5,
            noise: true,
            seed: 0,
        }
    }
}

impl SensorConfig {
    pub fn validate(&self) -> Result<(), RenderError> {
        let check = |field: &'static str, v: f64, ok: bool, allowed: &'static str| {
            if v.is_finite() && ok {
                Ok(())
            } else {
                Err(RenderError::Sensor {
                    field,
                    value: v,
                    allowed,
                })
            }
        };
        check(
            "exposure_us",
            self.exposure_us,
            self.exposure_us >= 0.0,
            ">= 0",
        )?;
        check("gain_db", self.gain_db, true, "a finite number")?;
        check(
            "black_level_dn",
            self.black_level_dn,
            (0.0..=255.0).contains(&self.black_level_dn),
            "0..=255",
        )?;
        check(
            "read_noise_e",
            self.read_noise_e,
            self.read_noise_e >= 0.0,
            ">= 0",
        )?;
        check(
            "full_well_e",
            self.full_well_e,
            self.full_well_e > 0.0,
            "> 0",
        )?;
        check(
            "electrons_per_unit_us",
            self.electrons_per_unit_us,
            self.electrons_per_unit_us >= 0.0,
            ">= 0",
        )
    }
}

/// A counter-based generator: the noise of pixel `i` depends only on
/// `(seed, i)`, so a render is the same whatever the thread split.
#[derive(Debug, Clone, Copy)]
pub struct PixelRng(u64);

impl PixelRng {
    pub fn new(seed: u64, index: u64) -> Self {
        Self::at(Self::image_base(seed), index)
    }

    /// The per-image part of the state: hashing the seed once per image
    /// leaves one splitmix round per pixel for the common normal draw.
    pub fn image_base(seed: u64) -> u64 {
        splitmix(seed ^ 0x632b_e59b_d9b4_e019)
    }

    #[inline]
    pub fn at(base: u64, index: u64) -> Self {
        Self(base.wrapping_add(index.wrapping_mul(0xD1B5_4A32_D192_ED03)))
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        splitmix(self.0)
    }

    /// Uniform in (0, 1]: never 0, so `ln` is finite.
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 / (1u64 << 53) as f64
    }

    /// A standard normal draw by inverse-CDF table lookup with linear
    /// interpolation (4096 quantiles, rescaled to unit variance; tails cut
    /// at 3.5 sigma). Four times faster than Box-Muller, and the exposure's
    /// noise is its hot loop.
    pub fn normal(&mut self) -> f64 {
        self.normal_from(normal_table())
    }

    #[inline]
    fn normal_from(&mut self, t: &[f32; TABLE_CELLS + 1]) -> f64 {
        let r = self.next_u64();
        let x = (r >> 52) as usize; // 12 bits: the quantile cell
        let frac = ((r >> 20) & 0xFFFF_FFFF) as f32 / 4_294_967_296.0;
        f64::from(t[x] + (t[x + 1] - t[x]) * frac)
    }

    /// Poisson draw: exact (inversion) below a mean of
    /// [`POISSON_EXACT_BELOW`], normal above it, where the normal matches
    /// the variance exactly and the skew to within `1/sqrt(mean)`.
    pub fn poisson(&mut self, mean: f64) -> f64 {
        if mean <= 0.0 {
            return 0.0;
        }
        if mean < POISSON_EXACT_BELOW {
            return self.poisson_inversion(mean);
        }
        (mean + mean.sqrt() * self.normal()).max(0.0)
    }

    fn poisson_inversion(&mut self, mean: f64) -> f64 {
        let u = self.uniform();
        let mut p = (-mean).exp();
        let mut cdf = p;
        let mut k = 0.0;
        // The tail past 10 + 10 mean is far below f64 resolution.
        while u > cdf && k < 10.0 + 10.0 * mean {
            k += 1.0;
            p *= mean / k;
            cdf += p;
        }
        k
    }

    /// Shot noise on `mean` electrons plus Gaussian read noise: one normal
    /// draw of the summed variance above [`POISSON_EXACT_BELOW`].
    pub fn electrons(&mut self, mean: f64, read_noise_e: f64) -> f64 {
        if mean >= POISSON_EXACT_BELOW {
            return mean + (mean + read_noise_e * read_noise_e).sqrt() * self.normal();
        }
        self.poisson(mean) + read_noise_e * self.normal()
    }
}

/// Means from here up draw shot noise from a normal distribution.
pub const POISSON_EXACT_BELOW: f64 = 20.0;

const TABLE_CELLS: usize = 4096;

/// Quantiles of the standard normal at the cell edges `k / 4096`, the two
/// infinite ends replaced by the 3.5 sigma cut, built once by integrating
/// the density (no `erf` in std).
fn normal_table() -> &'static [f32; TABLE_CELLS + 1] {
    static TABLE: std::sync::OnceLock<[f32; TABLE_CELLS + 1]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let (lo, hi, steps) = (-8.0f64, 8.0f64, 200_000usize);
        let dx = (hi - lo) / steps as f64;
        let pdf = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let mut t = [0.0f32; TABLE_CELLS + 1];
        let (mut cdf, mut k) = (0.0, 1);
        for i in 0..steps {
            let x = lo + i as f64 * dx;
            let next = cdf + 0.5 * (pdf(x) + pdf(x + dx)) * dx;
            while k < TABLE_CELLS && next >= k as f64 / TABLE_CELLS as f64 {
                let q = k as f64 / TABLE_CELLS as f64;
                t[k] = (x + dx * (q - cdf) / (next - cdf).max(1e-300)) as f32;
                k += 1;
            }
            cdf = next;
        }
        t[0] = -3.5;
        t[TABLE_CELLS] = 3.5;
        // Variance of the piecewise-uniform distribution, then rescale to 1.
        let var: f64 = (0..TABLE_CELLS)
            .map(|k| {
                let (a, b) = (f64::from(t[k]), f64::from(t[k + 1]));
                (a * a + a * b + b * b) / 3.0 / TABLE_CELLS as f64
            })
            .sum();
        let s = (1.0 / var).sqrt() as f32;
        t.map(|v| v * s)
    })
}

#[inline]
fn splitmix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Which RGB channel each pixel of a 2x2 cell samples, for a format.
fn cell(format: PixelFormat) -> Option<[usize; 4]> {
    format.bayer_cell().map(|c| {
        c.map(|ch| match ch {
            'R' => 0,
            'G' => 1,
            _ => 2,
        })
    })
}

/// A DN value to its clipped 8-bit code, rounding half up. NaN gives 0.
/// (No `f64::round`: without SSE4.1 it is a libm call, and this is the
/// exposure's inner loop.)
#[inline]
fn to_code(v: f64) -> u8 {
    if v >= 254.5 {
        255
    } else if v > 0.0 {
        (v + 0.5) as u8
    } else {
        0
    }
}

/// What the sensor samples of a linear image in `format`, one value per
/// output byte: the mosaic's colour at each pixel for Bayer formats, the
/// mean of R, G, B for Mono8, all three channels for RGB8. Exposing the
/// plane ([`expose_plane`]) gives exactly [`expose`] of the image.
pub fn sensor_plane(image: &LinearImage, format: PixelFormat) -> Vec<f32> {
    let px = &image.rgb;
    let n = image.pixel_count();
    let w = image.width as usize;
    match (cell(format), format) {
        (Some(cell), _) => {
            let mut out = Vec::with_capacity(n);
            for y in 0..image.height as usize {
                let row = &cell[(y & 1) * 2..(y & 1) * 2 + 2];
                for x in 0..w {
                    let i = y * w + x;
                    out.push(px[i * 3 + row[x & 1]]);
                }
            }
            out
        }
        (None, PixelFormat::RGB8) => px.clone(),
        (None, _) => (0..n)
            .map(|i| (px[i * 3] + px[i * 3 + 1] + px[i * 3 + 2]) / 3.0)
            .collect(),
    }
}

/// Exposes a sensor plane into `out` (one code per value). The noise of
/// value `j` depends only on `(cfg.seed, j)`.
pub fn expose_plane_into(
    plane: &[f32],
    cfg: &SensorConfig,
    out: &mut [u8],
) -> Result<(), RenderError> {
    cfg.validate()?;
    if out.len() != plane.len() {
        return Err(RenderError::Option {
            field: "output length",
            value: out.len() as f64,
            allowed: "the plane's length",
        });
    }
    let gain = 10f64.powf(cfg.gain_db / 20.0);
    let dn_per_e = gain * 255.0 / cfg.full_well_e;
    let scale = cfg.exposure_us * cfg.electrons_per_unit_us;
    // Beyond a few full wells the pixel saturates anyway; capping the mean
    // keeps the Poisson draw cheap and infinities out.
    let cap = 4.0 * cfg.full_well_e;
    let (black, well) = (cfg.black_level_dn, cfg.full_well_e);
    // `0 * inf` is NaN: a dark pixel stays at the black level at any gain.
    let code = |e: f64| {
        let e = e.min(well);
        to_code(black + if e == 0.0 { 0.0 } else { e * dn_per_e })
    };
    let mean = |r: f32| {
        let r = f64::from(r);
        if r > 0.0 { (r * scale).min(cap) } else { 0.0 }
    };
    if !cfg.noise {
        if dn_per_e.is_finite() {
            // Branch-free, so it vectorises: the same codes as `code(mean(r))`
            // (clip at the well, round half up, NaN and negatives to 0).
            for (o, &r) in out.iter_mut().zip(plane) {
                let e = (f64::from(r) * scale).max(0.0).min(well);
                *o = (black + e * dn_per_e + 0.5).clamp(0.0, 255.0) as u8;
            }
        } else {
            for (o, &r) in out.iter_mut().zip(plane) {
                *o = code(mean(r));
            }
        }
        return Ok(());
    }
    let base = PixelRng::image_base(cfg.seed);
    let table = normal_table();
    let read_var = cfg.read_noise_e * cfg.read_noise_e;
    for (j, (o, &r)) in out.iter_mut().zip(plane).enumerate() {
        let m = mean(r);
        let mut rng = PixelRng::at(base, j as u64);
        // The common case inline: shot plus read noise as one normal draw
        // (what `PixelRng::electrons` does above the exact-Poisson range).
        let e = if m >= POISSON_EXACT_BELOW {
            m + (m + read_var).sqrt() * rng.normal_from(table)
        } else if m == 0.0 {
            // The background: read noise only (no shot noise on nothing).
            cfg.read_noise_e * rng.normal_from(table)
        } else {
            rng.electrons(m, cfg.read_noise_e)
        };
        *o = code(e);
    }
    Ok(())
}

/// Exposes a sensor plane: one byte per value.
pub fn expose_plane(plane: &[f32], cfg: &SensorConfig) -> Result<Vec<u8>, RenderError> {
    let mut out = vec![0u8; plane.len()];
    expose_plane_into(plane, cfg, &mut out)?;
    Ok(out)
}

/// Exposes a linear image: the mosaic for Bayer formats, one byte per pixel
/// for Mono8 (mean of R, G, B), three for RGB8.
pub fn expose(
    image: &LinearImage,
    format: PixelFormat,
    cfg: &SensorConfig,
) -> Result<Vec<u8>, RenderError> {
    cfg.validate()?;
    expose_plane(&sensor_plane(image, format), cfg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poisson_draws_have_the_mean_and_variance_of_the_mean() {
        for mean in [0.5, 4.0, 25.0, 100.0, 5000.0] {
            let n = 20_000;
            let draws: Vec<f64> = (0..n).map(|i| PixelRng::new(7, i).poisson(mean)).collect();
            let m = draws.iter().sum::<f64>() / n as f64;
            let var = draws.iter().map(|d| (d - m) * (d - m)).sum::<f64>() / n as f64;
            let se = (mean / n as f64).sqrt();
            assert!((m - mean).abs() < 5.0 * se, "mean {m} for {mean}");
            assert!((var / mean - 1.0).abs() < 0.06, "variance {var} for {mean}");
        }
    }

    #[test]
    fn table_normals_have_unit_variance_and_normal_quantiles() {
        let n = 200_000;
        let mut d: Vec<f64> = (0..n).map(|i| PixelRng::new(3, i).normal()).collect();
        let m = d.iter().sum::<f64>() / n as f64;
        let var = d.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64;
        assert!(
            m.abs() < 0.01 && (var - 1.0).abs() < 0.01,
            "mean {m} var {var}"
        );
        d.sort_by(f64::total_cmp);
        // Phi(1) = 0.8413, Phi(2) = 0.9772.
        let frac = |x: f64| d.partition_point(|v| *v < x) as f64 / n as f64;
        assert!((frac(1.0) - 0.8413).abs() < 0.005 && (frac(2.0) - 0.9772).abs() < 0.003);
    }

    #[test]
    fn the_noise_free_fast_path_gives_the_reference_codes() {
        let plane: Vec<f32> = (0..4000)
            .map(|i| match i % 5 {
                0 => 0.0,
                1 => i as f32 * 1e-4,
                2 => i as f32 * 0.37,
                3 => 1e30,
                _ => (i as f32 * 0.618).fract() * 20.0,
            })
            .collect();
        for gain_db in [-20.0, 0.0, 6.0, 24.0, 60.0, 1e4] {
            let cfg = SensorConfig {
                noise: false,
                gain_db,
                ..SensorConfig::default()
            };
            let got = expose_plane(&plane, &cfg).unwrap();
            let dn_per_e = 10f64.powf(gain_db / 20.0) * 255.0 / cfg.full_well_e;
            let scale = cfg.exposure_us * cfg.electrons_per_unit_us;
            for (j, &r) in plane.iter().enumerate() {
                let e = if r > 0.0 { f64::from(r) * scale } else { 0.0 };
                let e = e.min(cfg.full_well_e);
                let v = cfg.black_level_dn + if e == 0.0 { 0.0 } else { e * dn_per_e };
                let want = if v.is_nan() {
                    0
                } else {
                    v.round().clamp(0.0, 255.0) as u8
                };
                assert_eq!(got[j], want, "gain {gain_db} dB, radiance {r}");
            }
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_noise_and_another_does_not() {
        let a: Vec<u64> = (0..8).map(|i| PixelRng::new(1, i).next_u64()).collect();
        let b: Vec<u64> = (0..8).map(|i| PixelRng::new(1, i).next_u64()).collect();
        let c: Vec<u64> = (0..8).map(|i| PixelRng::new(2, i).next_u64()).collect();
        assert_eq!(a, b);
        assert!(a.iter().zip(&c).all(|(x, y)| x != y));
    }
}
