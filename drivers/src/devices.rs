//! What is attached, bus by bus, for `lightstage devices list`.
//!
//! Each bus's enumeration comes from its backend; a bus whose backend was
//! left out of the build, or whose host support is missing (no usbfs, no
//! hidraw), says so plainly instead of listing nothing.

use std::fmt;

/// One device found, with the URI that opens it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListedDevice {
    pub uri: String,
    pub description: String,
}

/// The result of enumerating one bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusListing {
    Devices(Vec<ListedDevice>),
    /// The bus cannot be enumerated on this host; the reason says why.
    Unavailable(String),
    /// This build leaves the backend out (its cargo feature is off).
    NotBuilt {
        feature: &'static str,
    },
}

impl fmt::Display for BusListing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Devices(d) if d.is_empty() => write!(f, "no devices"),
            Self::Devices(d) => write!(f, "{} device(s)", d.len()),
            Self::Unavailable(reason) => write!(f, "{reason}"),
            Self::NotBuilt { feature } => write!(f, "not built (cargo feature `{feature}` is off)"),
        }
    }
}

/// Serial ports (LED controller buses).
pub fn serial() -> BusListing {
    #[cfg(feature = "serial")]
    {
        match serialport::available_ports() {
            Ok(ports) => BusListing::Devices(
                ports
                    .into_iter()
                    .map(|p| ListedDevice {
                        uri: crate::uri::DeviceUri::Serial {
                            path: p.port_name.clone().into(),
                            baud: crate::uri::DEFAULT_BAUD,
                        }
                        .to_string(),
                        description: format!("{:?}", p.port_type),
                    })
                    .collect(),
            ),
            Err(e) => BusListing::Unavailable(e.to_string()),
        }
    }
    #[cfg(not(feature = "serial"))]
    {
        BusListing::NotBuilt { feature: "serial" }
    }
}

/// HID devices (the sync generator).
pub fn hid() -> BusListing {
    #[cfg(feature = "hid")]
    {
        match crate::sync::backend::enumerate() {
            Ok(devices) => BusListing::Devices(
                devices
                    .into_iter()
                    .map(|d| ListedDevice {
                        uri: d.uri().to_string(),
                        description: d.product.clone().unwrap_or_else(|| d.path.clone()),
                    })
                    .collect(),
            ),
            Err(e) => BusListing::Unavailable(e.to_string()),
        }
    }
    #[cfg(not(feature = "hid"))]
    {
        BusListing::NotBuilt { feature: "hid" }
    }
}

/// USB3 Vision cameras.
pub fn usb() -> BusListing {
    #[cfg(feature = "usb")]
    {
        match crate::u3v::backend::enumerate() {
            Ok(devices) => BusListing::Devices(
                devices
                    .into_iter()
                    .map(|d| ListedDevice {
                        uri: d.uri().to_string(),
                        description: format!("USB3 Vision, bus {} address {}", d.bus, d.address),
                    })
                    .collect(),
            ),
            Err(e) => BusListing::Unavailable(e.to_string()),
        }
    }
    #[cfg(not(feature = "usb"))]
    {
        BusListing::NotBuilt { feature: "usb" }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bus_answers_without_panicking() {
        // On a build machine without USB or hidraw this must still answer,
        // with an empty list or a reason.
        for listing in [serial(), hid(), usb()] {
            let text = listing.to_string();
            assert!(!text.is_empty());
            if let BusListing::Unavailable(reason) = &listing {
                assert!(!reason.is_empty());
            }
        }
    }
}
