//! `lightstage sim serve`: the emulated dome, standalone.

use std::io::Write;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use lightstage_drivers::sync::{
    DriverOptions, HostClock, MonotonicClock, SyncConfig, SyncGenerator,
};
use lightstage_simulator::dome::{Reach, SimDome};
use lightstage_simulator::gige_camera::SimGigeConfig;
use lightstage_simulator::render::RenderConfig;

use crate::plan_cmd::load_dome;

pub(crate) struct ServeArgs<'a> {
    pub dome: &'a str,
    pub baud: u32,
    pub trigger_fps: Option<f64>,
    pub seconds: Option<f64>,
    pub gige: bool,
    pub render: bool,
    pub faults: lightstage_simulator::faults::SimFaults,
}

/// Starts the dome, prints `KIND ID URI REACH` per device and `ready`, then
/// runs until killed (or for `--seconds`).
pub(crate) fn serve(args: &ServeArgs<'_>) -> anyhow::Result<()> {
    let dome = load_dome(args.dome)?;
    let mut sim = if args.render {
        SimDome::start_rendered_with_faults(&dome, args.baud, RenderConfig::default(), &args.faults)
            .context("--render: starting the rendered dome")?
    } else {
        SimDome::start_with_faults(&dome, args.baud, &args.faults)
            .context("starting the simulated dome")?
    };
    if args.gige {
        sim.expose_gige(&SimGigeConfig::default())
            .context("--gige: binding 127.0.1.N:3956 for each camera")?;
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
    match args.seconds {
        Some(s) => std::thread::sleep(Duration::from_secs_f64(s)),
        None => loop {
            std::thread::park();
        },
    }
    Ok(())
}

/// `lightstage sim gige-camera`: one discoverable camera until a stop signal.
pub(crate) fn gige_camera(address: std::net::Ipv4Addr, serial: String) -> anyhow::Result<()> {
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
