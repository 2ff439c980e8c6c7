//! `lightstage export`: a take to a Goliath-style dataset (`docs/export.md`).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};
use lightstage_dataset::export::{
    DemosaicChoice, ExportOptions, FrameRange, GOLIATH_FULL_DURATION, ImageFormat,
    export_goliath_take,
};
use lightstage_take::MultiPartTake;

use crate::take_cmd::PartArgs;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ExportFormat {
    /// The layout Goliath's loader reads.
    Goliath,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ImageArg {
    /// 8-bit PNG, DN above the black level.
    Png,
    /// 16-bit PNG, DN above the black level x 257.
    Png16,
    /// FLOAT OpenEXR, DN above the black level / 255.
    Exr,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum DemosaicArg {
    Bilinear,
    /// Malvar-He-Cutler.
    Mhc,
    /// The raw mosaic as one channel.
    None,
}

#[derive(Debug, Args)]
pub(crate) struct ExportArgs {
    /// The take directory, `takes/<take-id>` (a multi-part take's
    /// controller directory: its parts are read through it).
    take: PathBuf,
    #[command(flatten)]
    parts: PartArgs,
    /// A new or empty directory for the export.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, value_enum, default_value_t = ExportFormat::Goliath)]
    format: ExportFormat,
    /// Comma-separated camera ids (default: every camera the take recorded).
    #[arg(long, value_delimiter = ',')]
    cameras: Option<Vec<u32>>,
    /// Frames: `A..B` (B exclusive), `A..=B`, `A..`, `..B` or one frame `N`.
    #[arg(long, value_parser = parse_frames)]
    frames: Option<FrameRange>,
    #[arg(long, value_enum, default_value_t = ImageArg::Png)]
    image: ImageArg,
    #[arg(long, value_enum, default_value_t = DemosaicArg::Mhc)]
    demosaic: DemosaicArg,
    /// Comma-separated segments whose frames form the test split (default:
    /// the last segment when the take has two or more).
    #[arg(long, value_delimiter = ',')]
    test_segments: Option<Vec<String>>,
    /// Duration of a light at full level; intensity = duration / this.
    /// 5555 is the divisor Goliath's loader hard-codes.
    #[arg(long, default_value_t = GOLIATH_FULL_DURATION,
          value_parser = clap::value_parser!(u32).range(1..=i64::from(i32::MAX)))]
    full_duration: u32,
}

fn parse_frames(s: &str) -> Result<FrameRange, String> {
    s.parse::<FrameRange>().map_err(|e| e.to_string())
}

pub(crate) fn export(args: &ExportArgs) -> anyhow::Result<()> {
    let ExportFormat::Goliath = args.format;
    let options = ExportOptions {
        cameras: args.cameras.clone(),
        frames: args.frames.unwrap_or_default(),
        image: match args.image {
            ImageArg::Png => ImageFormat::Png8,
            ImageArg::Png16 => ImageFormat::Png16,
            ImageArg::Exr => ImageFormat::Exr,
        },
        demosaic: match args.demosaic {
            DemosaicArg::Bilinear => DemosaicChoice::Bilinear,
            DemosaicArg::Mhc => DemosaicChoice::MalvarHeCutler,
            DemosaicArg::None => DemosaicChoice::None,
        },
        full_duration: args.full_duration,
        test_segments: args.test_segments.clone(),
        software_version: format!("lightstage {}", env!("CARGO_PKG_VERSION")),
    };
    let take = MultiPartTake::open(&args.take, &args.parts.sources()?)
        .with_context(|| format!("take {}", args.take.display()))?;
    let summary = export_goliath_take(&take, &args.out, &options)
        .with_context(|| format!("export {}", args.take.display()))?;
    for w in &summary.warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "exported frames {}..={} ({} frames, {} test) x cameras {:?}: {} images, {} missing (missing_frames.csv) -> {}",
        summary.first_frame.unwrap_or(0),
        summary.last_frame.unwrap_or(0),
        summary.frames,
        summary.test_frames,
        summary.cameras,
        summary.images,
        summary.missing.len(),
        args.out.display()
    );
    Ok(())
}
