//! `lightstage export`: a take to a Goliath-style dataset (`docs/export.md`),
//! one task per camera and a finish step, on an executor (`docs/jobs.md`).

use std::sync::Mutex;

use crate::address::{Address, export_dest, open_take};
use crate::commands::take::PartArgs;
use anyhow::Context;
use clap::{Args, ValueEnum};
use lightstage_dataset::dest::ExportDest;
use lightstage_dataset::export::{
    CAPTURE_META, DemosaicChoice, ExportOptions, ExportSummary, FrameRange, GOLIATH_FULL_DURATION,
    ImageFormat, PreparedExport, cameras_done, check_dest_empty, prepare_export,
};
use lightstage_jobs::{TaskArg, TaskWork, WorkError};

use super::args::ExecutorArgs;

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
    /// The take: its directory, `takes/<take-id>` (a multi-part take's
    /// controller directory: its parts are read through it), or its
    /// address in object storage, `s3://BUCKET/PREFIX/<take-id>`.
    #[arg(value_parser = parse_address)]
    take: Address,
    #[command(flatten)]
    parts: PartArgs,
    /// A new or empty directory for the export, or an empty prefix in
    /// object storage, `s3://BUCKET/PREFIX`.
    #[arg(long, value_parser = parse_address)]
    out: Address,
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
    #[command(flatten)]
    exec: ExecutorArgs,
    /// Run one task of the export and exit: `N` exports the N-th camera of
    /// `--cameras` (idempotent: done when its marker is there), `finish`
    /// writes the shared files and `capture_meta.json` once every camera is
    /// done (docs/export.md, "Tasks"). What the Slurm executor runs.
    #[arg(long, value_parser = lightstage_jobs::parse_task)]
    task: Option<TaskArg>,
    /// With `--task finish`: tasks given up on, recorded as `task_failed`.
    #[arg(long, value_delimiter = ',', requires = "task")]
    failed_tasks: Vec<usize>,
}

pub(crate) fn parse_address(s: &str) -> Result<Address, String> {
    Address::parse(s).map_err(|e| format!("{e:#}"))
}

fn parse_frames(s: &str) -> Result<FrameRange, String> {
    s.parse::<FrameRange>().map_err(|e| e.to_string())
}

fn options_of(args: &ExportArgs) -> ExportOptions {
    ExportOptions {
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
    }
}

/// The export as a job: task `i` is camera `cameras()[i]`.
struct ExportWork<'a> {
    prepared: PreparedExport<'a>,
    dest: &'a dyn ExportDest,
    args: &'a ExportArgs,
    summary: Mutex<Option<ExportSummary>>,
}

impl TaskWork for ExportWork<'_> {
    fn tasks(&self) -> usize {
        self.prepared.cameras().len()
    }

    fn label(&self, task: usize) -> String {
        format!("camera {}", self.prepared.cameras()[task])
    }

    fn run(&self, task: usize) -> Result<(), WorkError> {
        let camera = self.prepared.cameras()[task];
        self.prepared
            .run_camera_task(self.dest, camera)
            .with_context(|| format!("export camera {camera}"))?;
        Ok(())
    }

    fn done(&self) -> Result<Vec<bool>, WorkError> {
        Ok(cameras_done(self.dest, self.prepared.cameras())?)
    }

    fn finish(&self, failed: &[usize]) -> Result<(), WorkError> {
        let cameras: Vec<u32> = failed.iter().map(|&t| self.prepared.cameras()[t]).collect();
        let summary = self
            .prepared
            .finish(self.dest, &cameras)
            .context("export finish")?;
        if let Ok(mut s) = self.summary.lock() {
            *s = summary;
        }
        Ok(())
    }

    fn finished(&self) -> Result<bool, WorkError> {
        Ok(self.dest.read(CAPTURE_META, 64 << 20)?.is_some())
    }

    fn command(&self) -> Result<Vec<String>, WorkError> {
        let a = self.args;
        let exe = std::env::current_exe().context("the lightstage binary's path")?;
        let mut argv = vec![
            exe.display().to_string(),
            "export".into(),
            a.take.absolute()?,
        ];
        argv.extend(a.parts.to_args()?);
        argv.push(format!("--out={}", a.out.absolute()?));
        let cameras: Vec<String> = self.prepared.cameras().iter().map(u32::to_string).collect();
        argv.push(format!("--cameras={}", cameras.join(",")));
        let f = a.frames.unwrap_or_default();
        argv.push(match f.end {
            Some(end) => format!("--frames={}..{end}", f.start),
            None => format!("--frames={}..", f.start),
        });
        for (flag, value) in [
            ("--image", a.image.to_possible_value()),
            ("--demosaic", a.demosaic.to_possible_value()),
        ] {
            if let Some(v) = value {
                argv.push(format!("{flag}={}", v.get_name()));
            }
        }
        if let Some(t) = &a.test_segments {
            argv.push(format!("--test-segments={}", t.join(",")));
        }
        argv.push(format!("--full-duration={}", a.full_duration));
        Ok(argv)
    }
}

pub(crate) fn export(args: &ExportArgs) -> anyhow::Result<()> {
    let ExportFormat::Goliath = args.format;
    let options = options_of(args);
    let take = open_take(&args.take, &args.parts)?;
    let what = || format!("export {}", args.take);
    let prepared = prepare_export(&take, &options).with_context(what)?;
    let dest = export_dest(&args.out)?;
    let work = ExportWork {
        prepared,
        dest: dest.as_ref(),
        args,
        summary: Mutex::new(None),
    };
    if let Some(task) = args.task {
        return lightstage_jobs::run_task_arg(&work, task, &args.failed_tasks).with_context(what);
    }
    check_dest_empty(dest.as_ref()).with_context(what)?;
    let cancel = crate::signals::cancel_flag().with_context(what)?;
    let report =
        super::progress::run_job(&work, &args.exec, "export", &cancel).with_context(what)?;
    let summary = work.summary.lock().ok().and_then(|mut s| s.take());
    print_summary(&work, summary.as_ref())?;
    lightstage_jobs::check_report(
        &work,
        &report,
        "the dataset records them (missing_frames.csv reason task_failed, capture_meta.json failed_cameras)",
    )
    .with_context(what)
}

fn print_summary(work: &ExportWork<'_>, summary: Option<&ExportSummary>) -> anyhow::Result<()> {
    let args = work.args;
    if let Some(summary) = summary {
        for w in &summary.warnings {
            eprintln!("warning: {w}");
        }
    }
    let frames = work.prepared.frames();
    // The finish step ran elsewhere: the figures from what it wrote.
    let (images, missing) = match summary {
        Some(s) => (s.images, s.missing.len()),
        None => {
            let csv = work
                .dest
                .read("missing_frames.csv", 1 << 30)?
                .unwrap_or_default();
            let text = String::from_utf8_lossy(&csv);
            let rows: Vec<&str> = text.lines().skip(1).collect();
            let absent = rows
                .iter()
                .filter(|r| !r.ends_with(",not_journaled"))
                .count();
            let all = frames.len() * work.prepared.cameras().len();
            ((all - absent.min(all)) as u64, rows.len())
        }
    };
    println!(
        "exported frames {}..={} ({} frames, {} test) x cameras {:?}: {} images, {} missing (missing_frames.csv) -> {}",
        frames.first().copied().unwrap_or(0),
        frames.last().copied().unwrap_or(0),
        frames.len(),
        summary.map_or_else(|| "?".to_owned(), |s| s.test_frames.to_string()),
        work.prepared.cameras(),
        images,
        missing,
        args.out
    );
    Ok(())
}
