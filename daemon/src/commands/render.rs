//! `lightstage sim render`: one simulated camera frame, as the 8-bit mosaic
//! (PNG) or the noise-free linear RGB (EXR).

use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use lightstage_schemas::PixelFormat;
use lightstage_simulator::render::{
    CI_SCALE, EnvMap, LinearImage, Renderer, SensorConfig, SubjectConfig, exr,
};

use crate::commands::plan::load_dome;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum OnOff {
    On,
    Off,
}

#[derive(Debug, Args)]
pub(crate) struct RenderArgs {
    /// Calibration file, or `sim` for the default simulated dome.
    #[arg(long)]
    dome: String,
    #[arg(long)]
    camera: u32,
    /// Comma-separated light ids.
    #[arg(long, value_delimiter = ',')]
    lights: Option<Vec<u32>>,
    /// One level for every light, or one per light, in 0..=1 (default 1).
    #[arg(long, value_delimiter = ',')]
    levels: Option<Vec<f32>>,
    /// A lat-long environment map (RGB FLOAT EXR) lighting the subject as
    /// distant lights, added to the lights.
    #[arg(long)]
    envmap: Option<PathBuf>,
    /// Resolution as a fraction of the sensor, `1/32` or `0.03125`, in (0, 1]
    /// (default: the CI scale).
    #[arg(long, default_value_t = CI_SCALE, value_parser = parse_scale)]
    scale: f64,
    #[arg(long, value_enum, default_value_t = OnOff::On)]
    noise: OnOff,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Time in the take, for the moving subject.
    #[arg(long, default_value_t = 0)]
    time_ns: u64,
    /// Let the head turn and the jaw move over time.
    #[arg(long)]
    moving: bool,
    /// Exposure, microseconds, in [0, 10000000] (10 s).
    #[arg(long, default_value_t = 2500.0, value_parser = parse_exposure_us)]
    exposure_us: f64,
    /// Gain, dB, any finite number (a huge gain saturates every lit pixel).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_gain_db)]
    gain_db: f64,
    /// Also write per-pixel position and normal (EXR: P.X.. N.X.. A).
    #[arg(long)]
    gbuffer: Option<PathBuf>,
    /// `.png`: the 8-bit sensor frame; `.exr`: linear float RGB.
    #[arg(long)]
    out: PathBuf,
}

fn parse_exposure_us(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (0.0..=1e7).contains(&v) => Ok(v),
        _ => Err(format!(
            "{s} is not a number of microseconds in [0, 10000000]"
        )),
    }
}

fn parse_gain_db(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("{s} is not a finite number of dB")),
    }
}

pub(crate) fn parse_scale(s: &str) -> Result<f64, String> {
    let v = match s.split_once('/') {
        Some((a, b)) => match (a.trim().parse::<f64>(), b.trim().parse::<f64>()) {
            (Ok(a), Ok(b)) if b != 0.0 => a / b,
            _ => f64::NAN,
        },
        None => s.parse().unwrap_or(f64::NAN),
    };
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(format!("{s} is not a fraction in (0, 1] such as 1/32"))
    }
}

fn read_envmap(path: &Path) -> anyhow::Result<EnvMap> {
    let what = || format!("--envmap {}", path.display());
    let bytes = std::fs::read(path).with_context(what)?;
    let img = lightstage_dataset::olat::read_exr_linear(&bytes).with_context(what)?;
    let width = u32::try_from(img.width).with_context(what)?;
    let height = u32::try_from(img.height).with_context(what)?;
    EnvMap::new(width, height, img.rgb).with_context(what)
}

pub(crate) fn render(args: &RenderArgs) -> anyhow::Result<()> {
    let ext = args
        .out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let png_out = match ext.as_deref() {
        Some("png") => true,
        Some("exr") => false,
        _ => bail!(
            "--out {}: the name must end in .png or .exr",
            args.out.display()
        ),
    };
    let dome = load_dome(&args.dome)?;
    let ids = args.lights.clone().unwrap_or_default();
    if ids.is_empty() && args.envmap.is_none() {
        bail!("--lights: give at least one light id, or an --envmap");
    }
    let levels: Vec<f32> = match args.levels.as_deref() {
        None => vec![1.0; ids.len()],
        Some([one]) => vec![*one; ids.len()],
        Some(l) if l.len() == ids.len() => l.to_vec(),
        Some(l) => bail!(
            "--levels: {} values for {} lights (allowed: one, or one per light)",
            l.len(),
            ids.len()
        ),
    };
    let envmap = args.envmap.as_deref().map(read_envmap).transpose()?;
    let subject = if args.moving {
        SubjectConfig::moving()
    } else {
        SubjectConfig::static_neutral()
    };
    let renderer = Renderer::new(&dome, subject, args.scale).context("--scale")?;
    let lights: Vec<(u32, f32)> = ids.iter().copied().zip(levels).collect();
    let mut image = renderer
        .render_linear(args.camera, &lights, args.time_ns)
        .context("--camera/--lights/--levels")?;
    if let Some(env) = &envmap {
        let lit = renderer.render_envmap(args.camera, env, args.time_ns)?;
        image = image.add(&lit)?;
    }
    if let Some(path) = &args.gbuffer {
        let g = renderer.gbuffer(args.camera, args.time_ns)?;
        std::fs::write(path, exr::encode(&g.to_exr())?)
            .with_context(|| format!("--gbuffer {}", path.display()))?;
    }
    if png_out {
        let sensor = SensorConfig {
            exposure_us: args.exposure_us,
            gain_db: args.gain_db,
            noise: args.noise == OnOff::On,
            seed: args.seed,
            ..SensorConfig::default()
        };
        let frame = renderer
            .expose(args.camera, &image, &sensor)
            .context("--exposure-us/--gain-db")?;
        let view = renderer.camera_view(args.camera)?;
        write_png(&args.out, &image, view.pixel_format, &frame)
    } else {
        image
            .write_exr(&args.out)
            .with_context(|| format!("--out {}", args.out.display()))
    }
}

fn write_png(
    path: &Path,
    image: &LinearImage,
    format: PixelFormat,
    frame: &[u8],
) -> anyhow::Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("--out {}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), image.width, image.height);
    enc.set_color(if format == PixelFormat::RGB8 {
        png::ColorType::Rgb
    } else {
        png::ColorType::Grayscale
    });
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().context("--out")?;
    w.write_image_data(frame).context("--out")?;
    w.finish().context("--out")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scales_parse_as_fractions_or_decimals() {
        assert_eq!(parse_scale("1/32"), Ok(1.0 / 32.0));
        assert_eq!(parse_scale("0.5"), Ok(0.5));
        assert_eq!(parse_scale("1"), Ok(1.0));
        for bad in ["0", "2", "1/0", "x", "-1/4", "nan"] {
            assert!(parse_scale(bad).is_err(), "{bad}");
        }
    }
}
