//! `lightstage doctor`: checks this host against what the dome and a
//! planned take need (docs/doctor.md).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use lightstage_doctor::cpu_cost::{self, CpuCost};
use lightstage_doctor::receive_probe::{self, LoopbackGvsp, ProbeConfig};
use lightstage_doctor::{Inputs, Report, RootHost, Status};

use crate::commands::args::{PatternArg, ScheduleArgs, parse_fps, parse_seconds};

#[derive(Debug, Args)]
pub(crate) struct DoctorArgs {
    /// Calibration file, or `sim` for the default simulated dome (every
    /// device check passes).
    #[arg(long, default_value = "sim")]
    dome: String,
    /// Print one JSON object: {"checks": [{"name", "status", "measured",
    /// "needed", "fix", "detail"}], "summary": {"ok", "warn", "fail"},
    /// "cpu_cost": {"source": "quoted"|"measured", "cpu_s_per_gb", ...}}.
    #[arg(long)]
    json: bool,
    /// Time this host's GigE receive path (the driver's GVSP receive from
    /// a sender on 127.0.0.1, 5 runs of at most 1 s) and check the CPU
    /// against that figure instead of the quoted bench figure.
    #[arg(long)]
    measure: bool,
    /// Where /proc, /sys, /dev, /run and /etc are read (a fixture in tests).
    #[arg(long, default_value = "/")]
    root: PathBuf,
    /// The planned take's pattern.
    #[arg(long, value_enum, default_value_t = PatternArg::Group5)]
    pattern: PatternArg,
    /// The planned take's length in seconds.
    #[arg(long, default_value_t = 60.0, value_parser = parse_seconds)]
    seconds: f64,
    /// The planned take's trigger rate, frames per second.
    #[arg(long, default_value_t = 90.0, value_parser = parse_fps, allow_negative_numbers = true)]
    fps: f64,
    /// Comma-separated camera ids of the take (default: every camera).
    #[arg(long, value_delimiter = ',')]
    cameras: Option<Vec<u32>>,
    /// Where takes would be written (`serve --data`); its token file is
    /// the one the nodes are called with, unless LIGHTSTAGE_TOKEN is set.
    #[arg(long, default_value = "lightstage-data")]
    data: PathBuf,
    /// MiB the disk write probe writes (then deletes); 0 skips it.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u64).range(0..=1024))]
    write_test_mib: u64,
}

/// The token the nodes share with the controller, as `serve` finds it
/// (the environment, else `<data>/token`), without creating one.
fn node_token(args: &DoctorArgs) -> String {
    if let Ok(t) = std::env::var("LIGHTSTAGE_TOKEN") {
        return t;
    }
    std::fs::read_to_string(args.data.join(lightstage_api::token::TOKEN_FILE))
        .map(|t| t.trim().to_string())
        .unwrap_or_default()
}

pub(crate) fn run(args: &DoctorArgs) -> anyhow::Result<()> {
    let schedule = ScheduleArgs {
        dome: args.dome.clone(),
        pattern: args.pattern,
        group_size: None,
        frames: None,
        seconds: Some(args.seconds),
        fps: args.fps,
        seed: 0,
        fully_lit_every: 3,
        strata: 8,
        lights: None,
        exposure_us: None,
        no_flash_ack: false,
    };
    let (mut dome, plan, _) = crate::commands::plan::quiet_plan(&schedule)?;
    let simulated = args.dome == "sim";
    if simulated {
        // The frames `serve --sim` writes: the simulator's default scale.
        let scale = lightstage_simulator::render::CI_SCALE;
        for cam in &mut dome.cameras {
            *cam = lightstage_capture::rig::scaled_camera(cam, scale);
        }
    }
    let inputs = Inputs {
        dome: &dome,
        simulated,
        cameras: args
            .cameras
            .clone()
            .unwrap_or_else(|| dome.cameras.iter().map(|c| c.id).collect()),
        fps: args.fps,
        frames: plan.frame_count(),
        data: args.data.clone(),
        token: node_token(args),
        write_test_bytes: args.write_test_mib << 20,
        cpu_cost: if args.measure {
            CpuCost::Measured(measure_receive()?)
        } else {
            CpuCost::default()
        },
    };
    let host = RootHost::new(&args.root, Box::new(node_version));
    let report = lightstage_doctor::run(&host, &inputs)?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        serde_json::to_writer(&mut out, &report)?;
        writeln!(out)?;
    } else {
        write_text(&mut out, &report)?;
    }
    out.flush().context("stdout")?;
    let s = report.summary;
    if s.fail > 0 {
        anyhow::bail!("{} of {} checks failed", s.fail, report.checks.len());
    }
    Ok(())
}

/// `--measure`: the receive path timed on loopback.
fn measure_receive() -> anyhow::Result<cpu_cost::Measurement> {
    let mut probe = LoopbackGvsp::start(ProbeConfig::default())
        .map_err(anyhow::Error::msg)
        .context("--measure")?;
    cpu_cost::measure(&mut probe, receive_probe::RUNS)
        .map_err(anyhow::Error::msg)
        .context("--measure")
}

/// One line per check: status, name, measured, needed, and the fix; then
/// the CPU cost and where it comes from, and the counts.
fn write_text(out: &mut impl Write, report: &Report) -> std::io::Result<()> {
    // A device's or a node's message may span lines; a check may not.
    let one = |s: &str| s.replace(['\n', '\r'], " ");
    for c in &report.checks {
        write!(
            out,
            "{:<4}  {}  measured {}  needs {}",
            c.status.name(),
            c.name,
            one(&c.measured),
            one(&c.needed)
        )?;
        if let Some(fix) = c.fix.as_ref().filter(|_| c.status != Status::Ok) {
            write!(out, "  fix: {}", one(fix))?;
        }
        if !c.detail.is_empty() {
            write!(out, "  ({})", one(&c.detail))?;
        }
        writeln!(out)?;
    }
    writeln!(out, "cpu cost  {}", report.cpu_cost.describe())?;
    let s = report.summary;
    writeln!(out, "{} ok, {} warn, {} fail", s.ok, s.warn, s.fail)
}

/// How long a node has to answer the doctor.
const NODE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

fn node_version(
    name: &str,
    node: &lightstage_schemas::NodeAssignment,
    token: &str,
) -> Result<String, String> {
    lightstage_capture::node_client::NodeClient::new(
        name,
        &node.url,
        node.tls_sha256.as_deref(),
        token,
    )
    .info(NODE_TIMEOUT)
    .map(|i| i.software_version)
    .map_err(|e| e.to_string())
}
