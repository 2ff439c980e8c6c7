//! `lightstage serve`: the daemon. Opens the dome once, marks takes a dead
//! daemon left behind as interrupted, and serves the HTTP API.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use lightstage_daemon::capture::rig::Rig;
use lightstage_daemon::capture::service::DomeService;
use lightstage_daemon::serve_cmd;

#[derive(Debug, Args)]
pub(crate) struct ServeArgs {
    /// Serve the simulated dome (real time, through the real drivers).
    #[arg(long, required_unless_present = "dome")]
    sim: bool,
    /// Serve on the real rig this calibration describes; with --sim, the
    /// dome the simulator emulates (its lights, DMX outputs and cameras;
    /// default: the built-in dome).
    #[arg(long)]
    dome: Option<PathBuf>,
    /// Address to listen on; loopback by default.
    #[arg(long, default_value_t = serve_cmd::DEFAULT_BIND)]
    bind: SocketAddr,
    /// Where takes (`<data>/takes/`) and the generated token live.
    #[arg(long, default_value = "lightstage-data")]
    data: PathBuf,
    /// Simulated cameras render what the LEDs latched (the simulator's image
    /// formation) instead of sending test images that carry the trigger index.
    #[arg(long, requires = "sim")]
    render: bool,
    /// With --render: expose without shot and read noise (about 4x cheaper).
    #[arg(long, requires = "render")]
    no_noise: bool,
    /// The software-timed fallback for every take (no sync generator).
    #[arg(long)]
    software_trigger: bool,
    /// With --sim: the simulator's resolution scale (default: the CI scale,
    /// 1/64). Without --sim it is an error, not ignored.
    #[arg(long, value_parser = crate::render_cmd::parse_scale)]
    scale: Option<f64>,
    /// With --sim: a device fault, repeatable (grammar: docs/simulator.md).
    #[arg(long = "sim-fault", value_name = "SPEC", requires = "sim", value_parser = crate::parse_sim_fault)]
    sim_fault: Vec<lightstage_simulator::faults::SimFault>,
    /// What a take does when a capture node (`devices.nodes`) stops answering.
    #[arg(long, value_enum, default_value_t = crate::capture_cmd::NodeLossArg::Continue)]
    on_node_loss: crate::capture_cmd::NodeLossArg,
    /// With --sim: reach the cameras as GigE Vision devices on loopback.
    #[arg(long, requires = "sim")]
    gige: bool,
    /// With --sim --gige: start N capture nodes (`lightstage node serve`
    /// processes on loopback ports) sharing the cameras; the daemon is
    /// their controller for every take. They stop when it does.
    #[arg(long, requires = "gige", value_parser = clap::value_parser!(u32).range(1..=64))]
    nodes: Option<u32>,
    /// Where the --nodes processes keep their parts (default: `<data>/nodes`).
    #[arg(long, requires = "nodes")]
    node_data: Option<PathBuf>,
    /// Each take's own files are pushed when it ends; with --nodes, every
    /// node pushes its parts too.
    #[command(flatten)]
    offload: crate::offload_cmd::OffloadArgs,
}

pub(crate) fn run(args: &ServeArgs) -> anyhow::Result<()> {
    if args.scale.is_some() && !args.sim {
        anyhow::bail!(
            "--scale: sets the simulator's resolution, so it needs --sim (a real rig would ignore it)"
        );
    }
    std::fs::create_dir_all(&args.data)
        .with_context(|| format!("--data {}", args.data.display()))?;
    let mut rig = if args.sim {
        let dome = crate::plan_cmd::load_dome(
            &args
                .dome
                .as_ref()
                .map_or_else(|| "sim".into(), |d| d.display().to_string()),
        )?;
        let scale = args.scale.unwrap_or(lightstage_simulator::render::CI_SCALE);
        let faults = lightstage_simulator::faults::SimFaults::new(args.sim_fault.clone());
        let render = args.render.then_some((!args.no_noise, 0));
        Rig::open_sim_with_faults(&dome, scale, crate::capture_cmd::SIM_BAUD, render, &faults)
            .context("--sim")?
    } else {
        let path = args.dome.as_ref().context("--dome or --sim is required")?;
        let dome = crate::plan_cmd::load_dome(&path.display().to_string())?;
        Rig::open_hardware(&dome, path.display().to_string()).context("--dome")?
    };
    if args.gige {
        rig.use_sim_gige().context("--gige")?;
    }
    let offloader = args.offload.start()?;
    // The daemon's token, which its capture nodes share.
    let daemon_token = || -> anyhow::Result<String> {
        let env_token = std::env::var("LIGHTSTAGE_TOKEN").ok();
        let (token, _) =
            lightstage_daemon::api::token::load_or_create(&args.data, env_token.as_deref())
                .context("the API token")?;
        Ok(token.expose().to_string())
    };
    let _nodes = match args.nodes {
        Some(n) => {
            let token = daemon_token()?;
            let data_root = args
                .node_data
                .clone()
                .unwrap_or_else(|| args.data.join("nodes"));
            let nodes = crate::sim_nodes::start_for_rig(
                &mut rig,
                n,
                None,
                &data_root,
                Some(&token),
                args.on_node_loss.policy(),
                &args.offload.node_args(),
            )?;
            Some(nodes)
        }
        None => None,
    };
    // With `devices.nodes` the daemon is the nodes' controller.
    if args.nodes.is_none()
        && rig
            .calibration
            .devices
            .as_ref()
            .is_some_and(|d| !d.nodes.is_empty())
    {
        rig.nodes = Some(lightstage_daemon::capture::remote::NodeLink {
            token: daemon_token()?,
            on_loss: args.on_node_loss.policy(),
        });
    }
    let options = lightstage_daemon::capture::RunOptions {
        software_trigger: args.software_trigger,
        ..lightstage_daemon::capture::RunOptions::default()
    };
    let (service, interrupted) =
        DomeService::with_options(rig, &args.data, options).context("--data")?;
    for id in interrupted {
        eprintln!("lightstage: marked take {id} interrupted (the daemon died while capturing it)");
    }
    if let Some(offloader) = &offloader {
        eprintln!(
            "lightstage: offloading finished takes to {}",
            offloader.status().target
        );
        let offloader = std::sync::Arc::clone(offloader);
        service.set_after_take(std::sync::Arc::new(move |dir, status| {
            let job = lightstage_daemon::offload::OffloadJob {
                take_id: status.take_id.clone(),
                dir: dir.to_path_buf(),
                part: None,
            };
            if let Err(e) = offloader.enqueue(job) {
                eprintln!("lightstage: {e}");
            }
        }));
    }
    eprintln!("lightstage: takes under {}", service.takes_root().display());
    serve_cmd::serve(Arc::new(service), args.bind, &args.data)?;
    Ok(())
}
