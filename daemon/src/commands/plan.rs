//! `lightstage plan`.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use lightstage_patterns::{Plan, PlanError, preview};
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength,
};

use super::args::{PatternArg, ScheduleArgs};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum FormatArg {
    Jsonl,
    Summary,
}

#[derive(Debug, Args)]
pub(crate) struct PlanArgs {
    #[command(flatten)]
    pub(crate) schedule: ScheduleArgs,
    #[arg(long, value_enum, default_value_t = FormatArg::Summary)]
    pub(crate) format: FormatArg,
    /// Write a PNG preview of the strata, groups and first frames.
    #[arg(long)]
    pub(crate) preview: Option<PathBuf>,
}

/// `--dome sim` or a calibration file.
pub(crate) fn load_dome(arg: &str) -> anyhow::Result<DomeCalibration> {
    if arg == "sim" {
        return Ok(DomeCalibration::simulated(&SimDomeSpec::default()));
    }
    DomeCalibration::read(Path::new(arg)).context("--dome")
}

fn session_config(args: &ScheduleArgs, dome: &DomeCalibration) -> anyhow::Result<SessionConfig> {
    let (kind, default_k) = match args.pattern {
        PatternArg::Olat => (PatternKind::Olat, 1),
        PatternArg::Random5 => (PatternKind::Random, 5),
        PatternArg::Group5 => (PatternKind::Group, 5),
        PatternArg::Group10 => (PatternKind::Group, 10),
    };
    if kind == PatternKind::Olat
        && let Some(k) = args.group_size
    {
        bail!(
            "--group-size: olat lights one light per frame, so a size ({k}) would be ignored; it applies to random5, group5 and group10"
        );
    }
    let light_count = args.lights.as_ref().map_or(dome.lights.len(), Vec::len);
    let k = args.group_size.unwrap_or(default_k);
    if kind != PatternKind::Olat && k as usize > light_count {
        bail!(
            "--group-size: {k} is larger than the {light_count} lights of the session (allowed 1..={light_count})"
        );
    }
    let length = match (args.frames, args.seconds) {
        (Some(n), _) => TakeLength::Frames(n),
        (None, Some(s)) => TakeLength::Seconds(s),
        (None, None) => TakeLength::Seconds(10.0),
    };
    let mut spec = PatternSpec::new(kind, k);
    spec.strata = args.strata;
    let mut cfg = SessionConfig::new(spec, length);
    cfg.seed = args.seed;
    cfg.fps = args.fps;
    cfg.fully_lit_every = args.fully_lit_every;
    cfg.lights = args.lights.clone();
    if let Some(us) = args.exposure_us {
        cfg.exposure_us = us;
    } else {
        // Keep the default exposure inside short frame periods.
        cfg.exposure_us = cfg
            .exposure_us
            .min((1e6 / args.fps).floor().max(1.0) as u32);
    }
    cfg.photosensitivity_acknowledged = !args.no_flash_ack;
    Ok(cfg)
}

/// Names the CLI argument behind a planning error; `length` is the flag
/// that set the take's length.
fn cli_error(err: PlanError, length: &str) -> anyhow::Error {
    use lightstage_schemas::ValidationError;
    let arg = |field: &str| match field {
        "fps" => "--fps",
        "fully_lit_every" => "--fully-lit-every",
        "duration.frames" => "--frames",
        "duration.seconds" => "--seconds",
        "exposure_us" => "--exposure-us",
        "lights" => "--lights",
        "pattern.k" => "--group-size",
        "pattern.strata" => "--strata",
        _ => "",
    };
    // The flag stands for the config field: the message names it once.
    let flagged = |flag: &str, field: &str, message: &str| {
        anyhow::anyhow!(
            "{flag}: {}",
            lightstage_schemas::without_subject(field, message)
        )
    };
    let text = err.to_string();
    match &err {
        PlanError::Config(e @ ValidationError { field, .. }) if !arg(field).is_empty() => {
            flagged(arg(field), field, &e.to_string())
        }
        PlanError::UnknownLight { .. } => flagged("--lights", "lights", &text),
        PlanError::PatternSize { .. } => flagged("--group-size", "pattern.k", &text),
        PlanError::FewerLightsThanStrata { .. } => flagged("--strata", "pattern.strata", &text),
        PlanError::Photosensitivity { .. } => {
            flagged("--no-flash-ack", "photosensitivity_acknowledged", &text)
        }
        PlanError::TakeTooLong { .. } => flagged(length, "duration", &text),
        _ => err.into(),
    }
}

/// The dome and the plan `args` make, its limits checked (warnings
/// printed to stderr).
pub(crate) fn checked_plan(
    args: &ScheduleArgs,
) -> anyhow::Result<(DomeCalibration, Plan, lightstage_schemas::PlanSummary)> {
    let (dome, plan, summary) = quiet_plan(args)?;
    for w in &summary.warnings {
        eprintln!("warning: {w}");
    }
    Ok((dome, plan, summary))
}

/// [`checked_plan`] without printing the plan's warnings (`doctor` has
/// no use for a flash warning).
pub(crate) fn quiet_plan(
    args: &ScheduleArgs,
) -> anyhow::Result<(DomeCalibration, Plan, lightstage_schemas::PlanSummary)> {
    let dome = load_dome(&args.dome)?;
    let cfg = session_config(args, &dome)?;
    let length = if args.frames.is_some() {
        "--frames"
    } else {
        "--seconds"
    };
    let plan = Plan::new(&dome, &cfg).map_err(|e| cli_error(e, length))?;
    let summary = plan.summarize().map_err(|e| cli_error(e, length))?;
    Ok((dome, plan, summary))
}

pub(crate) fn plan(args: &PlanArgs) -> anyhow::Result<()> {
    let (_, plan, summary) = checked_plan(&args.schedule)?;
    if let Some(path) = &args.preview {
        let image = preview::render(&plan, 24);
        write_png(path, &image).with_context(|| format!("--preview {}", path.display()))?;
    }
    let stdout = std::io::stdout();
    let mut out = BufWriter::new(stdout.lock());
    match args.format {
        FormatArg::Summary => {
            serde_json::to_writer(&mut out, &summary)?;
            writeln!(out)?;
        }
        FormatArg::Jsonl => {
            for step in plan.steps() {
                serde_json::to_writer(&mut out, &step)?;
                writeln!(out)?;
            }
        }
    }
    out.flush()?;
    Ok(())
}

pub(crate) fn write_png(path: &Path, image: &preview::RgbImage) -> anyhow::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), image.width, image.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(&image.pixels)?;
    writer.finish()?;
    Ok(())
}
