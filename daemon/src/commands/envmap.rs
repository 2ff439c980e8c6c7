//! `lightstage envmap`: env map conversion (`docs/export.md`, env maps).

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use lightstage_dataset::envmap::{self, ROTATE_LAT_DEG, ROTATE_LON_DEG, Sanitize};

/// Largest side `resample` writes: 16384 x 8192 float RGB is 1.5 GiB.
const MAX_SIDE: usize = 16_384;
/// Supersampling of a rotation at source resolution.
const ROTATE_SUPERSAMPLE: usize = 4;

#[derive(Debug, Subcommand)]
pub(crate) enum EnvmapCommand {
    /// Read an EXR or HDR lat-long map, optionally rotate and normalize it,
    /// resample it energy-preservingly and write an EXR.
    Resample(ResampleArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum SanitizeArg {
    /// NaN and negative become 0, +inf the largest float.
    Clamp,
    /// Every bad value becomes 0.
    Zero,
}

#[derive(Debug, Args)]
pub(crate) struct ResampleArgs {
    /// The input map, `.exr` or `.hdr`.
    input: PathBuf,
    #[arg(long, value_parser = parse_side)]
    height: usize,
    #[arg(long, value_parser = parse_side)]
    width: usize,
    /// `LON_DEG,LAT_DEG`: turn about +y by LON (0..=360), tilt by LAT (-30..=30).
    #[arg(long, value_parser = parse_rotate, allow_hyphen_values = true)]
    rotate: Option<(f64, f64)>,
    /// Scale so that the mean-channel energy sum(E omega) is ALPHA (6..=12, as the paper).
    #[arg(long, value_parser = parse_alpha)]
    normalize: Option<f64>,
    /// Replace NaN, infinite and negative texels instead of refusing the map.
    #[arg(long, num_args = 0..=1, default_missing_value = "clamp", value_enum)]
    sanitize: Option<SanitizeArg>,
    /// The output map, `.exr`.
    #[arg(long)]
    out: PathBuf,
}

fn parse_side(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(v) if (1..=MAX_SIDE).contains(&v) => Ok(v),
        _ => Err(format!("{s} is not an integer in 1..={MAX_SIDE}")),
    }
}

fn parse_rotate(s: &str) -> Result<(f64, f64), String> {
    let bad = || {
        format!(
            "{s}: expected LON_DEG,LAT_DEG with LON in {}..={} and LAT in {}..={}",
            ROTATE_LON_DEG.0, ROTATE_LON_DEG.1, ROTATE_LAT_DEG.0, ROTATE_LAT_DEG.1
        )
    };
    let (lon, lat) = s.split_once(',').ok_or_else(bad)?;
    let lon: f64 = lon.trim().parse().map_err(|_| bad())?;
    let lat: f64 = lat.trim().parse().map_err(|_| bad())?;
    let within = |v: f64, (lo, hi): (f64, f64)| v.is_finite() && (lo..=hi).contains(&v);
    if !within(lon, ROTATE_LON_DEG) || !within(lat, ROTATE_LAT_DEG) {
        return Err(bad());
    }
    Ok((lon, lat))
}

fn parse_alpha(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (6.0..=12.0).contains(&v) => Ok(v),
        _ => Err(format!("{s} is not in 6..=12 (the paper's range of alpha)")),
    }
}

pub(crate) fn run(command: &EnvmapCommand) -> anyhow::Result<()> {
    match command {
        EnvmapCommand::Resample(args) => resample(args),
    }
}

fn resample(args: &ResampleArgs) -> anyhow::Result<()> {
    let is_exr = args
        .out
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("exr"));
    if !is_exr {
        bail!("--out {}: the name must end in .exr", args.out.display());
    }
    let input = args.input.display().to_string();
    let mut map = envmap::read_envmap(&args.input).with_context(|| input.clone())?;
    let source = (map.width, map.height);
    match args.sanitize {
        Some(how) => {
            let changed = map.sanitize(match how {
                SanitizeArg::Clamp => Sanitize::Clamp,
                SanitizeArg::Zero => Sanitize::Zero,
            });
            eprintln!("sanitized {changed} texel channels of {input}");
        }
        None => map.check().with_context(|| input.clone())?,
    }
    if let Some((lon, lat)) = args.rotate {
        map = map
            .rotated(lon, lat, ROTATE_SUPERSAMPLE)
            .context("--rotate")?;
    }
    let mut map = map
        .resample(args.width, args.height)
        .context("--width/--height")?;
    if let Some(alpha) = args.normalize {
        map = map
            .normalized(alpha)
            .with_context(|| format!("--normalize {alpha}"))?;
    }
    let bytes = map.to_exr().context("--out")?;
    std::fs::write(&args.out, bytes).with_context(|| format!("--out {}", args.out.display()))?;
    let e = map.energy();
    println!(
        "{input} {}x{} -> {} {}x{}; energy sum(E omega) = [{:.6}, {:.6}, {:.6}]",
        source.0,
        source.1,
        args.out.display(),
        map.width,
        map.height,
        e[0],
        e[1],
        e[2]
    );
    Ok(())
}
