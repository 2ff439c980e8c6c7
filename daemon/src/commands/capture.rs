//! `lightstage capture`: one take through the pipeline, without HTTP.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use lightstage_capture::{RunControl, RunOptions, rig::Rig};
use lightstage_schemas::{PatternKind, PatternSpec, ProgressEvent, SessionConfig, TakeLength};

use crate::commands::args::PatternArg;

/// Default LED bus baud rate of the simulated dome.
pub(crate) const SIM_BAUD: u32 = 3_000_000;

#[derive(Debug, Args)]
pub(crate) struct CaptureArgs {
    /// Capture on the simulated dome (real time, through the real drivers).
    #[arg(long, required_unless_present = "dome")]
    sim: bool,
    /// Capture on the real rig this calibration describes; with --sim, the
    /// dome the simulator emulates (its lights, DMX outputs and cameras;
    /// default: the built-in dome).
    #[arg(long)]
    dome: Option<PathBuf>,
    #[arg(long, value_enum)]
    pattern: PatternArg,
    /// Length of the take in seconds.
    #[arg(long, value_parser = crate::commands::args::parse_seconds, allow_negative_numbers = true)]
    seconds: f64,
    #[arg(long, default_value_t = 90.0, value_parser = crate::commands::args::parse_fps)]
    fps: f64,
    /// Comma-separated camera ids, or `all`.
    #[arg(long, default_value = "all")]
    cameras: String,
    /// Simulated cameras render what the LEDs latched (the simulator's image
    /// formation) instead of sending test images that carry the trigger index.
    #[arg(long, requires = "sim")]
    render: bool,
    /// With --render: expose without shot and read noise (about 4x cheaper).
    #[arg(long, requires = "render")]
    no_noise: bool,
    /// With --sim: reach the cameras as GigE Vision devices on loopback
    /// (127.0.1.N) through the GigE driver instead of USB3 Vision.
    #[arg(long, requires = "sim")]
    gige: bool,
    /// With --gige: camera `i` binds this address plus `i + 1` (default
    /// 127.0.1.0, i.e. 127.0.1.1 onwards), so two simulators can share a host.
    #[arg(long, value_name = "ADDR", requires = "gige")]
    gige_base: Option<lightstage_simulator::gige_camera::GigeBase>,
    /// The software-timed fallback: the host's frame clock fires each frame,
    /// sets its LED levels and software-triggers the cameras (no sync
    /// generator). Late frames are counted.
    #[arg(long)]
    software_trigger: bool,
    /// With --sim: the simulator's resolution scale (default: the CI scale,
    /// 1/64). Without --sim it is an error, not ignored.
    #[arg(long, value_parser = crate::commands::render::parse_scale)]
    scale: Option<f64>,
    /// With --sim: a device fault, repeatable (grammar: docs/simulator.md),
    /// e.g. `camera-drop=3:0.1`, `led-bus-unplug=2@1.5`, `sync-rate-ppm=-500`.
    #[arg(long = "sim-fault", value_name = "SPEC", requires = "sim", value_parser = crate::commands::args::parse_sim_fault)]
    sim_fault: Vec<lightstage_simulator::faults::SimFault>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Directory the take is written under (`<out>/<take-id>/`).
    #[arg(long)]
    out: PathBuf,
    /// No progress bar (it is also hidden when stderr is not a terminal).
    #[arg(long)]
    quiet: bool,
    /// Soak runs (daemon/benches/soak.rs): each frame's pixels are dropped
    /// once written, so a take longer than the disk holds can run; the
    /// journal and the frame index are kept.
    #[arg(long, hide = true)]
    soak_discard_frames: bool,
    /// With --sim --gige: start N capture nodes (`lightstage node serve`
    /// processes on loopback ports), each owning an interleaved share of
    /// the cameras; this process is their controller.
    #[arg(long, requires = "gige", value_parser = clap::value_parser!(u32).range(1..=64))]
    nodes: Option<u32>,
    /// Where the --nodes processes keep their parts (default: `<out>-nodes`).
    #[arg(long, requires = "nodes")]
    node_data: Option<PathBuf>,
    /// What the take does when a capture node stops answering.
    #[arg(long, value_enum, default_value_t = NodeLossArg::Continue)]
    on_node_loss: NodeLossArg,
    /// With --offload the take is pushed once it ends (with --nodes, each
    /// node pushes its part, and this process its own files once they have).
    #[command(flatten)]
    offload: crate::commands::offload::OffloadArgs,
}

/// `--on-node-loss`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum NodeLossArg {
    /// The take goes on; the lost node's cameras miss their frames.
    Continue,
    /// Lights off within a frame; the take ends aborted.
    Abort,
}

impl NodeLossArg {
    pub(crate) fn policy(self) -> lightstage_capture::remote::NodeLossPolicy {
        match self {
            Self::Continue => lightstage_capture::remote::NodeLossPolicy::Continue,
            Self::Abort => lightstage_capture::remote::NodeLossPolicy::Abort,
        }
    }
}

pub(crate) fn parse_cameras(text: &str) -> anyhow::Result<Option<Vec<u32>>> {
    if text == "all" {
        return Ok(None);
    }
    let ids = text
        .split(',')
        .map(|t| {
            t.trim().parse::<u32>().map_err(|_| {
                anyhow::anyhow!("--cameras: `{t}` is not a camera id (a list like 0,1,2 or `all`)")
            })
        })
        .collect::<anyhow::Result<Vec<u32>>>()?;
    if ids.is_empty() {
        bail!("--cameras: the list is empty (a list like 0,1,2 or `all`)");
    }
    Ok(Some(ids))
}

pub(crate) fn session_config(
    pattern: &PatternArg,
    seconds: f64,
    fps: f64,
    cameras: Option<Vec<u32>>,
    seed: u64,
) -> SessionConfig {
    let (kind, k) = match pattern {
        PatternArg::Olat => (PatternKind::Olat, 1),
        PatternArg::Random5 => (PatternKind::Random, 5),
        PatternArg::Group5 => (PatternKind::Group, 5),
        PatternArg::Group10 => (PatternKind::Group, 10),
    };
    let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Seconds(seconds));
    cfg.fps = fps;
    cfg.seed = seed;
    cfg.cameras = cameras;
    cfg.exposure_us = cfg
        .exposure_us
        .min((1e6 / fps * 0.8).floor().max(1.0) as u32);
    cfg.photosensitivity_acknowledged = true;
    cfg
}

pub(crate) fn run(args: &CaptureArgs) -> anyhow::Result<()> {
    if args.scale.is_some() && !args.sim {
        anyhow::bail!(
            "--scale: sets the simulator's resolution, so it needs --sim (a real rig would ignore it)"
        );
    }
    let cameras = parse_cameras(&args.cameras)?;
    let config = session_config(&args.pattern, args.seconds, args.fps, cameras, args.seed);
    let mut rig = if args.sim {
        let dome = crate::commands::plan::load_dome(
            &args
                .dome
                .as_ref()
                .map_or_else(|| "sim".into(), |d| d.display().to_string()),
        )?;
        let scale = args.scale.unwrap_or(lightstage_simulator::render::CI_SCALE);
        let faults = lightstage_simulator::faults::SimFaults::new(args.sim_fault.clone());
        let render = args.render.then_some((!args.no_noise, args.seed));
        Rig::open_sim_with_faults(&dome, scale, SIM_BAUD, render, &faults).context("--sim")?
    } else {
        let path = args.dome.as_ref().context("--dome or --sim is required")?;
        let dome = crate::commands::plan::load_dome(&path.display().to_string())?;
        Rig::open_hardware(&dome, path.display().to_string()).context("--dome")?
    };
    if args.gige {
        rig.use_sim_gige(args.gige_base.unwrap_or_default())
            .context("--gige")?;
    }
    // The bucket is checked before anything is captured.
    let uploader = args.offload.uploader()?;
    let _nodes = match args.nodes {
        Some(n) => Some(start_sim_nodes(&mut rig, n, args)?),
        None => {
            link_calibrated_nodes(&mut rig, args.on_node_loss)?;
            None
        }
    };
    if let Some(link) = &rig.nodes {
        lightstage_capture::remote::check_nodes(&rig.calibration, link)?;
    }
    // This process is the daemon for this directory: takes a killed run
    // left armed or capturing are interrupted.
    for id in lightstage_take::mark_interrupted(&args.out).unwrap_or_default() {
        eprintln!("marked take {id} interrupted (a previous run died while capturing it)");
    }
    if let Some(d) = rig.health().into_iter().find(|d| !d.ok) {
        bail!(
            "{} {} ({}) is not answering: {}",
            d.kind,
            d.id,
            d.uri,
            d.detail
        );
    }
    let layout = lightstage_capture::TakeLayout {
        soak_discard_frames: args.soak_discard_frames,
        ..lightstage_capture::TakeLayout::default()
    };
    let planned = lightstage_capture::plan_take_as(&rig.calibration, config, &args.out, &layout)?;
    let interactive = super::progress::stderr_is_terminal();
    if !args.quiet {
        eprintln!("take {}", planned.writer.dir().display());
    }
    for w in &planned.warnings {
        eprintln!("warning: {w}");
    }
    let frames = planned.plan.frame_count();
    let bar = super::progress::stderr_bar(frames, "frames", args.quiet || !interactive);
    let control = std::sync::Arc::new(RunControl::default());
    abort_on_signals(&control)?;
    let lines = std::cell::Cell::new(super::progress::EverySecond::default());
    let on_event = |e: ProgressEvent| match e {
        ProgressEvent::Progress(s) => {
            // Without a terminal (logs, scripts): a JSON line per second.
            let mut every = lines.get();
            if !args.quiet && !interactive && every.due() {
                lines.set(every);
                eprintln!(
                    "progress {}",
                    serde_json::json!({
                        "frames_triggered": s.frames_triggered,
                        "frames_planned": s.frames_planned,
                        "frames_missing": s.frames_missing,
                        "frames_mismatched": s.frames_mismatched,
                    })
                );
            }
            bar.set_position(s.frames_triggered);
            bar.set_message(format!(
                "missing {} mismatched {}",
                s.frames_missing, s.frames_mismatched
            ));
        }
        ProgressEvent::Fault {
            device, message, ..
        } => {
            bar.println(format!("fault: {device}: {message}"));
        }
        _ => {}
    };
    let options = RunOptions {
        software_trigger: args.software_trigger,
        ..RunOptions::default()
    };
    let status = lightstage_capture::run_take(&mut rig, planned, &control, &options, &on_event);
    bar.finish_and_clear();
    let summary = serde_json::json!({
        "take": status.take,
        "take_id": status.take_id,
        "state": status.state,
        "reason": status.reason,
        "frames_planned": status.frames_planned,
        "frames_triggered": status.frames_triggered,
        "frames_captured": status.frames_captured,
        "frames_missing": status.frames_missing,
        "frames_mismatched": status.frames_mismatched,
        "cameras": status.cameras.len(),
        "fps_achieved": status.fps_achieved,
        "fps_source": status.fps_source,
        "trigger": status.trigger,
        "bus_bytes_per_step": status.bus_bytes_per_step,
        "late_frames": status.late_frames,
        "bytes_written": status.bytes_written,
    });
    let mut summary = summary;
    if let Some(reason) = &status.fps_reason {
        summary["fps_reason"] = reason.clone().into();
    }
    // The take's own outcome holds what the status does not carry.
    if let Ok(take) = lightstage_take::TakeReader::open(std::path::Path::new(&status.take))
        && let Some(o) = &take.manifest.outcome
    {
        summary["clock_sample_errors"] = o.clock_sample_errors.into();
    }
    if let Some(ns) = status.ingest_cpu_ns {
        summary["ingest_cpu_s"] = (ns as f64 / 1e9).into();
    }
    if !status.nodes.is_empty() {
        summary["nodes"] = serde_json::to_value(&status.nodes)?;
    }
    if let Some(latency_us) = lights_off_latency_us(&status.take) {
        summary["lights_off_latency_us"] = latency_us.into();
    }
    // A failed push leaves the take as it is on disk; the summary says
    // what happened and `lightstage take push` resumes.
    let mut offload_error = None;
    if let Some(uploader) = &uploader {
        let dir = std::path::Path::new(&status.take);
        match crate::commands::offload::finish_capture_offload(uploader, &rig, dir, &status.take_id)
        {
            Ok(v) => summary["offload"] = v,
            Err(e) => {
                summary["offload"] = serde_json::json!({ "error": format!("{e:#}") });
                offload_error = Some(e);
            }
        }
    }
    println!("{}", serde_json::to_string_pretty(&summary)?);
    if let Some(e) = offload_error {
        return Err(e);
    }
    if status.state != lightstage_schemas::TakeState::Complete {
        bail!(
            "the take ended {:?}: {}",
            status.state,
            status.reason.unwrap_or_default()
        );
    }
    Ok(())
}

/// `--nodes N` on the simulated dome: N node processes under
/// `--node-data` (default `<out>-nodes`), this rig their controller.
fn start_sim_nodes(
    rig: &mut Rig,
    n: u32,
    args: &CaptureArgs,
) -> anyhow::Result<crate::sim_nodes::SimNodes> {
    let data_root = match &args.node_data {
        Some(d) => d.clone(),
        None => {
            let mut name = args.out.file_name().unwrap_or_default().to_os_string();
            name.push("-nodes");
            args.out.with_file_name(name)
        }
    };
    crate::sim_nodes::start_for_rig(
        rig,
        n,
        parse_cameras(&args.cameras)?,
        &data_root,
        None,
        args.on_node_loss.policy(),
        &args.offload.node_args(),
    )
}

/// A calibration with `devices.nodes`: this rig is their controller, with
/// the token of `LIGHTSTAGE_TOKEN` (the nodes must share it).
fn link_calibrated_nodes(rig: &mut Rig, on_loss: NodeLossArg) -> anyhow::Result<()> {
    let has_nodes = rig
        .calibration
        .devices
        .as_ref()
        .is_some_and(|d| !d.nodes.is_empty());
    if !has_nodes {
        return Ok(());
    }
    let token = std::env::var("LIGHTSTAGE_TOKEN")
        .context("the calibration lists capture nodes: set LIGHTSTAGE_TOKEN to their token")?;
    rig.nodes = Some(lightstage_capture::remote::NodeLink {
        token,
        on_loss: on_loss.policy(),
    });
    Ok(())
}

/// How long the lights stayed on after an early end, from the take's
/// `lights_off` event.
fn lights_off_latency_us(take_dir: &str) -> Option<u64> {
    let reader = lightstage_take::TakeReader::open(std::path::Path::new(take_dir)).ok()?;
    reader
        .events()
        .ok()?
        .iter()
        .rev()
        .find_map(|e| match e.kind {
            lightstage_schemas::EventKind::LightsOff { latency_us, .. } => Some(latency_us),
            _ => None,
        })
}

/// SIGINT and SIGTERM abort the take, which then ends as any abort does:
/// lights off, journals drained, final state, the summary printed. The
/// handlers are in place before this returns.
fn abort_on_signals(control: &std::sync::Arc<RunControl>) -> anyhow::Result<()> {
    let control = std::sync::Arc::clone(control);
    crate::signals::on_stop_signal(move |name| {
        control.request_abort_because(&format!("aborted by {name}"));
    })
}
