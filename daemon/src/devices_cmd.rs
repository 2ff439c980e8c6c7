//! `lightstage devices list`.

use std::io::Write;

use lightstage_drivers::devices::{self, BusListing};

pub(crate) fn list(json: bool) -> anyhow::Result<()> {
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
    Ok(())
}
