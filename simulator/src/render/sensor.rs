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
        Self(splitmix(
            seed ^ splitmix(index.wrapping_add(0x632b_e59b_d9b4_e019)),
        ))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        splitmix(self.0)
    }

    /// Uniform in (0, 1]: never 0, so `ln` is finite.
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 / (1u64 << 53) as f64
    }

    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Poisson draw: exact (Knuth) below a mean of 30, normal above it,
    /// where the normal's error in the variance is nil and in the skew
    /// below 1/sqrt(30).
    pub fn poisson(&mut self, mean: f64) -> f64 {
        if mean <= 0.0 {
            return 0.0;
        }
        if mean < 30.0 {
            let limit = (-mean).exp();
            let mut k = 0.0;
            let mut p = self.uniform();
            while p > limit {
                k += 1.0;
                p *= self.uniform();
            }
            return k;
        }
        (mean + mean.sqrt() * self.normal()).max(0.0)
    }
}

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

/// Electrons to a clipped 8-bit code.
fn quantise(electrons: f64, cfg: &SensorConfig, dn_per_e: f64) -> u8 {
    let e = electrons.min(cfg.full_well_e);
    // `0 * inf` is NaN: a dark pixel stays at the black level at any gain.
    let signal = if e == 0.0 { 0.0 } else { e * dn_per_e };
    let v = (cfg.black_level_dn + signal).round();
    if v.is_nan() {
        0
    } else {
        v.clamp(0.0, 255.0) as u8
    }
}

/// Exposes a linear image: the mosaic for Bayer formats, one byte per pixel
/// for Mono8 (mean of R, G, B), three for RGB8.
pub fn expose(
    image: &LinearImage,
    format: PixelFormat,
    cfg: &SensorConfig,
) -> Result<Vec<u8>, RenderError> {
    cfg.validate()?;
    let gain = 10f64.powf(cfg.gain_db / 20.0);
    let dn_per_e = gain * 255.0 / cfg.full_well_e;
    let scale = cfg.exposure_us * cfg.electrons_per_unit_us;
    // Beyond a few full wells the pixel saturates anyway; capping the mean
    // keeps the Poisson draw cheap and infinities out.
    let cap = 4.0 * cfg.full_well_e;
    let w = image.width as usize;
    let sample = |i: usize, radiance: f32| -> u8 {
        let r = f64::from(radiance);
        let mean = if r > 0.0 { (r * scale).min(cap) } else { 0.0 };
        let e = if cfg.noise {
            let mut rng = PixelRng::new(cfg.seed, i as u64);
            rng.poisson(mean) + cfg.read_noise_e * rng.normal()
        } else {
            mean
        };
        quantise(e, cfg, dn_per_e)
    };
    let px = &image.rgb;
    let n = image.pixel_count();
    Ok(match (cell(format), format) {
        (Some(cell), _) => (0..n)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let ch = cell[(y & 1) * 2 + (x & 1)];
                sample(i, px[i * 3 + ch])
            })
            .collect(),
        (None, PixelFormat::RGB8) => (0..n * 3).map(|j| sample(j, px[j])).collect(),
        (None, _) => (0..n)
            .map(|i| sample(i, (px[i * 3] + px[i * 3 + 1] + px[i * 3 + 2]) / 3.0))
            .collect(),
    })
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
    fn the_same_seed_gives_the_same_noise_and_another_does_not() {
        let a: Vec<u64> = (0..8).map(|i| PixelRng::new(1, i).next_u64()).collect();
        let b: Vec<u64> = (0..8).map(|i| PixelRng::new(1, i).next_u64()).collect();
        let c: Vec<u64> = (0..8).map(|i| PixelRng::new(2, i).next_u64()).collect();
        assert_eq!(a, b);
        assert!(a.iter().zip(&c).all(|(x, y)| x != y));
    }
}
