//! `lightstage devices list [--discover]`.

use std::io::Write;
use std::time::Duration;

use anyhow::Context;
use clap::Subcommand;
use lightstage_drivers::devices::{self, BusListing};
use lightstage_drivers::gige::discovery::{self, Discovered};

#[derive(Debug, Subcommand)]
pub(crate) enum DevicesCommand {
    /// Enumerate serial ports, HID devices and USB3 Vision cameras.
    List {
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Also find GigE Vision cameras: a GVCP DISCOVERY broadcast on
        /// every IPv4 interface but loopback (or on --interface). Off by
        /// default: a plain listing never broadcasts.
        #[arg(long)]
        discover: bool,
        /// The one interface to broadcast on (e.g. eth1).
        #[arg(long, requires = "discover")]
        interface: Option<String>,
        /// How long to collect acknowledges.
        #[arg(long, default_value_t = 1000, requires = "discover", value_parser = clap::value_parser!(u64).range(1..=60_000))]
        discover_ms: u64,
    },
}

pub(crate) fn run(command: &DevicesCommand) -> anyhow::Result<()> {
    match command {
        DevicesCommand::List {
            json,
            discover,
            interface,
            discover_ms,
        } => list(
            *json,
            discover.then_some((interface.as_deref(), *discover_ms)),
        ),
    }
}

fn gige_json(found: &[Discovered]) -> serde_json::Value {
    let ip = |o: [u8; 4]| std::net::Ipv4Addr::from(o).to_string();
    found
        .iter()
        .map(|d| {
            serde_json::json!({
                "uri": format!("gige://{}", ip(d.info.current_ip)),
                "model": d.info.model,
                "manufacturer": d.info.manufacturer,
                "serial": d.info.serial,
                "user_name": d.info.user_name,
                "mac": discovery::format_mac(&d.info.mac),
                "ip": ip(d.info.current_ip),
                "subnet_mask": ip(d.info.subnet_mask),
                "gateway": ip(d.info.gateway),
                "interface": d.interface,
                "reachable": d.reachable,
            })
        })
        .collect()
}

/// Lists the buses, and with `discover` the GigE Vision cameras that
/// answer a DISCOVERY broadcast within the given milliseconds.
fn list(json: bool, discover: Option<(Option<&str>, u64)>) -> anyhow::Result<()> {
    let gige = match discover {
        Some((interface, ms)) => {
            let on = discovery::interfaces(interface).context("--discover")?;
            Some(discovery::discover(&on, Duration::from_millis(ms)).context("--discover")?)
        }
        None => None,
    };
    list_buses(json, gige.as_deref())
}

fn list_buses(json: bool, gige: Option<&[Discovered]>) -> anyhow::Result<()> {
    let buses = [
        ("serial", devices::serial()),
        ("hid", devices::hid()),
        ("usb", devices::usb()),
    ];
    let mut out = std::io::stdout().lock();
    if json {
        let value: serde_json::Map<String, serde_json::Value> = buses
            .iter()
            .map(|(name, listing)| {
                let v = match listing {
                    BusListing::Devices(d) => serde_json::json!({
                        "devices": d.iter().map(|d| serde_json::json!({"uri": d.uri, "description": d.description})).collect::<Vec<_>>()
                    }),
                    BusListing::Unavailable(reason) => serde_json::json!({"unavailable": reason}),
                    BusListing::NotBuilt { feature } => serde_json::json!({"not_built": feature}),
                };
                ((*name).to_owned(), v)
            })
            .collect();
        let mut value = value;
        if let Some(found) = gige {
            value.insert(
                "gige".into(),
                serde_json::json!({ "devices": gige_json(found) }),
            );
        }
        writeln!(out, "{}", serde_json::Value::Object(value))?;
        return Ok(());
    }
    for (name, listing) in &buses {
        writeln!(out, "{name}: {listing}")?;
        if let BusListing::Devices(found) = listing {
            for d in found {
                writeln!(out, "  {}  {}", d.uri, d.description)?;
            }
        }
    }
    if let Some(found) = gige {
        writeln!(out, "gige: {} found by discovery", found.len())?;
        for d in found {
            let i = &d.info;
            writeln!(
                out,
                "  gige://{}  {} {} serial {} MAC {} mask {} on {}{}",
                std::net::Ipv4Addr::from(i.current_ip),
                i.manufacturer,
                i.model,
                i.serial,
                discovery::format_mac(&i.mac),
                std::net::Ipv4Addr::from(i.subnet_mask),
                d.interface,
                if d.reachable {
                    ""
                } else {
                    " (not on this subnet: camera force-ip)"
                }
            )?;
        }
    }
    Ok(())
}
