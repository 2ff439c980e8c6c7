//! `lightstage sim`: the emulated dome standalone (`serve`), one simulated
//! GigE camera (`gige-camera`), and the simulator's renders (`render` and
//! `olat`, in render.rs and relight.rs).

use std::io::Write;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use clap::Subcommand;
use lightstage_drivers::sync::{
    DriverOptions, HostClock, MonotonicClock, SyncConfig, SyncGenerator,
};
use lightstage_simulator::dome::{Reach, SimDome};
use lightstage_simulator::gige_camera::{GigeBase, SimGigeConfig};
use lightstage_simulator::render::RenderConfig;

use super::args::{parse_positive, parse_seconds, parse_sim_fault};
use super::plan::load_dome;

#[derive(Debug, Subcommand)]
pub(crate) enum SimCommand {
    /// One simulated GigE Vision camera on ADDRESS:3956, free-running,
    /// answering DISCOVERY and FORCEIP broadcasts (bring-up, and the
    /// discovery tests, which run it inside a network namespace). Prints
    /// `ready gige://ADDRESS MAC` and runs until killed.
    #[command(hide = true)]
    GigeCamera {
        #[arg(long)]
        address: std::net::Ipv4Addr,
        #[arg(long, default_value = "SIMGIGE900")]
        serial: String,
    },
    /// Run the emulated dome standalone: LED buses on ptys, the sync
    /// generator and the cameras. Prints `KIND ID URI REACH` per device, then
    /// `ready`, and runs until killed.
    Serve {
        /// Calibration file, or `sim` for the default simulated dome.
        #[arg(long, default_value = "sim")]
        dome: String,
        /// Baud rate the boards' wire-time model runs at.
        #[arg(long, default_value_t = 3_000_000, value_parser = parse_positive::<u32>)]
        baud: u32,
        /// Run the sync generator free at this rate, so that steps an
        /// external host uploads get latched.
        #[arg(long, value_parser = parse_trigger_fps)]
        trigger_fps: Option<f64>,
        /// Stop after this many seconds instead of running until killed.
        #[arg(long, value_parser = parse_seconds)]
        seconds: Option<f64>,
        /// Also expose every camera as a GigE Vision device on 127.0.1.N:3956
        /// and list its `gige://` URI.
        #[arg(long)]
        gige: bool,
        /// With --gige: camera `i` binds this address plus `i + 1` (default
        /// 127.0.1.0), so two simulators can share a host.
        #[arg(long, value_name = "ADDR", requires = "gige")]
        gige_base: Option<GigeBase>,
        /// Cameras stream the rendered image of what the LEDs latched, at
        /// the CI scale (42x64), instead of test images.
        #[arg(long)]
        render: bool,
        /// A device fault, repeatable (grammar: docs/simulator.md).
        #[arg(long = "sim-fault", value_name = "SPEC", value_parser = parse_sim_fault)]
        sim_fault: Vec<lightstage_simulator::faults::SimFault>,
        /// Print `lit BUS N` whenever the number of lit outputs a bus's
        /// board drives changes (and once per bus at start): what the
        /// boards really drive, for tests that pull a cable elsewhere.
        #[arg(long, hide = true)]
        report_lit: bool,
    },
    /// Render what a simulated camera sees under some lights.
    Render(super::render::RenderArgs),
    /// Write the simulator's ground-truth OLAT images of a camera as an
    /// OLAT directory (`olat.json` and one EXR per light).
    Olat(super::relight::SimOlatArgs),
}

pub(crate) fn run(command: SimCommand) -> anyhow::Result<()> {
    match command {
        SimCommand::Serve {
            dome,
            baud,
            trigger_fps,
            seconds,
            gige,
            gige_base,
            render,
            sim_fault,
            report_lit,
        } => serve(&ServeArgs {
            dome: &dome,
            baud,
            trigger_fps,
            seconds,
            gige: gige.then(|| gige_base.unwrap_or_default()),
            render,
            faults: lightstage_simulator::faults::SimFaults::new(sim_fault),
            report_lit,
        }),
        SimCommand::Render(args) => super::render::render(&args),
        SimCommand::GigeCamera { address, serial } => gige_camera(address, serial),
        SimCommand::Olat(args) => super::relight::sim_olat(&args),
    }
}

fn parse_trigger_fps(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (1.0..=10_000.0).contains(&v) => Ok(v),
        _ => Err(format!("{s} is not in the range [1, 10000]")),
    }
}

struct ServeArgs<'a> {
    pub dome: &'a str,
    pub baud: u32,
    pub trigger_fps: Option<f64>,
    pub seconds: Option<f64>,
    /// Where the GigE cameras start, with --gige.
    pub gige: Option<GigeBase>,
    pub render: bool,
    pub faults: lightstage_simulator::faults::SimFaults,
    pub report_lit: bool,
}

/// Starts the dome, prints `KIND ID URI REACH` per device and `ready`, then
/// runs until killed (or for `--seconds`).
fn serve(args: &ServeArgs<'_>) -> anyhow::Result<()> {
    let dome = load_dome(args.dome)?;
    let mut sim = if args.render {
        SimDome::start_rendered_with_faults(&dome, args.baud, RenderConfig::default(), &args.faults)
            .context("--render: starting the rendered dome")?
    } else {
        SimDome::start_with_faults(&dome, args.baud, &args.faults)
            .context("starting the simulated dome")?
    };
    if let Some(base) = args.gige {
        sim.expose_gige_at(&SimGigeConfig::default(), base)
            .with_context(|| {
                format!(
                    "--gige: binding {base}+N:3956 for each camera",
                    base = base.base()
                )
            })?;
    }
    let mut out = std::io::stdout().lock();
    for d in sim.devices() {
        let reach = match d.reach {
            Reach::External => "external",
            Reach::InProcess => "in-process",
        };
        writeln!(out, "{} {} {} {reach}", d.kind, d.id, d.uri)?;
    }
    // Without a host driving the in-process sync generator, nothing would
    // ever trigger the boards; --trigger-fps runs it free through the
    // production driver so an external host's uploads get latched.
    let _generator = match args.trigger_fps {
        Some(fps) => {
            let uri = lightstage_simulator::dome::SYNC_URI
                .parse()
                .context("the sync URI")?;
            let transport = sim.open_sync(&uri)?;
            let clock: Arc<dyn HostClock> = Arc::new(MonotonicClock::new());
            let mut sync = SyncGenerator::new(transport, clock, DriverOptions::default());
            let period_ns = (1e9 / fps).round() as u32;
            sync.configure(SyncConfig {
                period_ns,
                pulse_width_ns: period_ns / 10,
                pulse_count: 0,
                led_lead_ns: 0,
            })
            .context("--trigger-fps")?;
            sync.start().context("starting the sync generator")?;
            writeln!(out, "trigger {fps} Hz")?;
            Some(sync)
        }
        None => None,
    };
    writeln!(out, "ready")?;
    out.flush()?;
    drop(out);
    let until = args
        .seconds
        .map(|s| std::time::Instant::now() + Duration::from_secs_f64(s));
    if args.report_lit {
        report_lit(&sim, until)?;
        return Ok(());
    }
    match until {
        Some(t) => std::thread::sleep(t.saturating_duration_since(std::time::Instant::now())),
        None => loop {
            std::thread::park();
        },
    }
    Ok(())
}

/// How often `--report-lit` looks at the boards.
const LIT_POLL: Duration = Duration::from_millis(10);

/// Prints `lit BUS N` for each bus at start and whenever N changes, until
/// `until` (or for ever).
fn report_lit(sim: &SimDome, until: Option<std::time::Instant>) -> anyhow::Result<()> {
    let mut last: std::collections::BTreeMap<u16, u64> = std::collections::BTreeMap::new();
    while until.is_none_or(|t| std::time::Instant::now() < t) {
        let mut out = std::io::stdout().lock();
        for board in &sim.leds.boards {
            let lit = board.stats().lit_outputs;
            if last.insert(board.bus(), lit) != Some(lit) {
                writeln!(out, "lit {} {lit}", board.bus())?;
            }
        }
        out.flush()?;
        drop(out);
        std::thread::sleep(LIT_POLL);
    }
    Ok(())
}

/// `lightstage sim gige-camera`: one discoverable camera until a stop signal.
fn gige_camera(address: std::net::Ipv4Addr, serial: String) -> anyhow::Result<()> {
    let camera = lightstage_simulator::gige_camera::SimGigeCamera::spawn(
        SimGigeConfig {
            address,
            serial,
            discoverable: true,
            ..SimGigeConfig::default()
        },
        None,
    )
    .with_context(|| format!("--address {address}: binding {address}:3956"))?;
    let (tx, rx) = std::sync::mpsc::channel();
    crate::signals::on_stop_signal(move |_| {
        let _ = tx.send(());
    })?;
    println!("ready {} {}", camera.uri(), camera.mac());
    use std::io::Write;
    std::io::stdout().flush()?;
    let _ = rx.recv();
    Ok(())
}
