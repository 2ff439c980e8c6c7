//! `lightstage report envmap-resolution|pattern-family|pattern-study|relight-cost --out DIR`:
//! error against run time, each a markdown table and a PNG plot (issue 7),
//! and `lightstage report benches`. The reports themselves are in
//! `lightstage_studies`; this is the command over them.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use lightstage_plot::machine::Machine;
use lightstage_simulator::render::{CI_SCALE, Renderer, SensorConfig, SubjectConfig};
use lightstage_studies::report::{
    envmap_resolution, front_camera, pattern_family, relight_cost, sim_basis, synthetic_basis,
    write_envmap_resolution, write_pattern_family, write_relight_cost,
};
use lightstage_studies::{figures, pattern_study};

use crate::commands::plan::load_dome;
use crate::commands::render::parse_scale;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ReportKind {
    /// Env-map resolution against a 256x128 ground truth (paper Fig. 16).
    EnvmapResolution,
    /// OLAT reconstructed from OLAT/Random5/Group5/Group10 captures.
    PatternFamily,
    /// Which family to capture a moving face with: OLAT at held-out
    /// instants and env-map relights, from least squares, a light-graph
    /// prior and a temporally local solve, over capture seconds, exposure
    /// and motion speed (issue 16).
    PatternStudy,
    /// Relight time against the number of non-zero lights.
    RelightCost,
    /// The benches' figure tables in the docs, from their `BENCH_JSON`
    /// lines (`--summaries`); `--out` is the docs directory.
    Benches,
}

#[derive(Debug, Args)]
pub(crate) struct ReportArgs {
    #[arg(value_enum)]
    kind: ReportKind,
    /// Directory for the table (`.md`) and the plot (`.png`).
    #[arg(long)]
    out: PathBuf,
    /// Calibration file, or `sim` for the default simulated dome.
    #[arg(long, default_value = "sim")]
    dome: String,
    /// Render scale of the simulated camera.
    #[arg(long, default_value_t = CI_SCALE, value_parser = parse_scale)]
    scale: f64,
    /// Camera (default: the one most in front of the face).
    #[arg(long)]
    camera: Option<u32>,
    /// `benches` only: the benches' collected output.
    #[arg(long)]
    summaries: Option<PathBuf>,
    /// Also write the report's findings into the `figures:KIND` blocks of
    /// the markdown under this directory (e.g. `docs`).
    #[arg(long)]
    docs: Option<PathBuf>,
}

pub(crate) fn report(args: &ReportArgs) -> anyhow::Result<()> {
    if args.kind == ReportKind::Benches {
        let Some(summaries) = &args.summaries else {
            bail!("report benches needs --summaries FILE (the benches' BENCH_JSON lines)");
        };
        return Ok(figures::report_benches(summaries, &args.out)?);
    }
    if args.summaries.is_some() {
        bail!("--summaries is for `report benches` only");
    }
    let dome = load_dome(&args.dome)?;
    let camera = args.camera.unwrap_or_else(|| front_camera(&dome));
    let renderer =
        Renderer::new(&dome, SubjectConfig::static_neutral(), args.scale).context("--scale")?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let t = Instant::now();
    let basis = sim_basis(&renderer, &dome, camera, None)?;
    let basis_s = t.elapsed().as_secs_f64();
    let setup = format!(
        "Simulated dome `{}` ({} lights), camera {camera}, {}, \
         scale {:.5} ({}x{} pixels); the OLAT basis (every light at level 1, noise-free) \
         rendered in {basis_s:.1} s. Single thread unless stated. {}",
        dome.name,
        dome.lights.len(),
        if args.kind == ReportKind::PatternStudy {
            "the subject each speed sets (the static neutral subject's basis below is the speed-0 truth)"
        } else {
            "static neutral subject"
        },
        args.scale,
        basis.width(),
        basis.height(),
        Machine::probe().sentence()
    );
    let findings = match args.kind {
        ReportKind::EnvmapResolution => {
            let rows = envmap_resolution(
                &renderer,
                camera,
                &basis,
                (256, 128),
                &[(16, 8), (32, 16), (64, 32), (128, 64)],
                5,
            )?;
            write_envmap_resolution(&args.out, &setup, &rows)?
        }
        ReportKind::PatternFamily => {
            let rows = pattern_family(
                &dome,
                &renderer,
                camera,
                &basis,
                &[2.0, 4.0, 8.0, 16.0, 32.0],
                &SensorConfig::default(),
            )?;
            write_pattern_family(&args.out, &setup, &rows, basis.len())?
        }
        ReportKind::PatternStudy => {
            let sweep = pattern_study::Sweep::report();
            let scene = pattern_study::Scene {
                dome: &dome,
                camera,
                basis: &basis,
                scale: args.scale,
                maps: pattern_study::study_maps(),
            };
            let t = Instant::now();
            let (rows, signals) = pattern_study::pattern_study(&scene, &sweep, &|_| {})?;
            let setup = format!("{setup} The sweep took {:.0} s.", t.elapsed().as_secs_f64());
            let cycles = pattern_study::cycle_seconds(&dome)?;
            pattern_study::write_pattern_study(&args.out, &setup, &rows, &signals, &cycles, &sweep)?
        }
        ReportKind::RelightCost => {
            let counts = [1, 2, 5, 10, 20, 50, 100, 200, 460];
            let mut rows = relight_cost(&basis, "sim basis", &counts, 31)?;
            rows.extend(relight_cost(
                &synthetic_basis(48, 512, 384)?,
                "synthetic",
                &[1, 2, 4, 8, 16, 32, 48],
                9,
            )?);
            write_relight_cost(&args.out, &setup, &rows)?
        }
        ReportKind::Benches => bail!("report benches takes no render"),
    };
    if let Some(docs) = &args.docs {
        let name = args
            .kind
            .to_possible_value()
            .map(|v| v.get_name().to_string())
            .context("report kind")?;
        let note = format!(
            "From `lightstage report {name} --out {} --docs {}`, {}:\n\n{findings}",
            args.out.display(),
            docs.display(),
            Machine::probe().utc
        );
        for path in figures::splice_docs(docs, &name, &note)? {
            println!("findings -> {}", path.display());
        }
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub(crate) struct BenchesArgs {
    /// The collected output of the benches (their `BENCH_JSON` lines).
    #[arg(long)]
    pub summaries: PathBuf,
}
