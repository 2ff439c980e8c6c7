//! The real sync generator over `hidapi` (feature `hid`). No logic: open,
//! write, read with a timeout, enumerate.

use std::fmt;

use super::driver::SyncError;
use super::transport::{HidTransport, TransportError};
use crate::uri::DeviceUri;

/// A HID device as enumeration sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HidDeviceInfo {
    pub vid: u16,
    pub pid: u16,
    pub serial: Option<String>,
    pub product: Option<String>,
    pub path: String,
}

impl HidDeviceInfo {
    /// The URI that opens this device.
    pub fn uri(&self) -> DeviceUri {
        DeviceUri::Hid {
            vid: self.vid,
            pid: self.pid,
            serial: self.serial.clone().filter(|s| !s.is_empty()),
        }
    }
}

fn api() -> Result<hidapi::HidApi, SyncError> {
    hidapi::HidApi::new().map_err(|e| SyncError::HidUnavailable {
        reason: e.to_string(),
    })
}

/// Every HID device on the host (an empty list on a host without hidraw
/// devices; an error only when HID itself cannot be initialised).
pub fn enumerate() -> Result<Vec<HidDeviceInfo>, SyncError> {
    Ok(api()?
        .device_list()
        .map(|d| HidDeviceInfo {
            vid: d.vendor_id(),
            pid: d.product_id(),
            serial: d.serial_number().map(str::to_owned),
            product: d.product_string().map(str::to_owned),
            path: d.path().to_string_lossy().into_owned(),
        })
        .collect())
}

/// An open hidraw device.
pub struct HidBackend {
    device: hidapi::HidDevice,
}

impl fmt::Debug for HidBackend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HidBackend").finish_non_exhaustive()
    }
}

impl HidBackend {
    /// Opens `hid://VID:PID[/SERIAL]`.
    pub fn open(uri: &DeviceUri) -> Result<Self, SyncError> {
        let DeviceUri::Hid { vid, pid, serial } = uri else {
            return Err(SyncError::NotAHidUri {
                uri: uri.to_string(),
            });
        };
        let api = api()?;
        let info = api
            .device_list()
            .find(|d| {
                d.vendor_id() == *vid
                    && d.product_id() == *pid
                    && serial
                        .as_deref()
                        .is_none_or(|s| d.serial_number() == Some(s))
            })
            .ok_or_else(|| SyncError::DeviceNotFound {
                uri: uri.to_string(),
            })?;
        let device = info
            .open_device(&api)
            .map_err(|e| SyncError::Transport(TransportError::Io(format!("opening {uri}: {e}"))))?;
        Ok(Self { device })
    }
}

impl HidTransport for HidBackend {
    fn write_report(&mut self, report: &[u8]) -> Result<(), TransportError> {
        self.device
            .write(report)
            .map(|_| ())
            .map_err(|e| TransportError::Io(e.to_string()))
    }

    fn read_report(
        &mut self,
        buf: &mut [u8],
        timeout_ms: u32,
    ) -> Result<Option<usize>, TransportError> {
        let timeout = i32::try_from(timeout_ms).unwrap_or(i32::MAX);
        match self.device.read_timeout(buf, timeout) {
            Ok(0) => Ok(None),
            Ok(n) => Ok(Some(n)),
            Err(e) => Err(TransportError::Io(e.to_string())),
        }
    }
}
