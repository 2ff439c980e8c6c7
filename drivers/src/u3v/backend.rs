//! The `rusb` backend: a thin adapter from the U3V pipes to libusb.
//!
//! [`RusbTransport`] is an opened device; [`UsbTransport::into_pipes`]
//! splits it into a [`RusbControlPipe`] and a [`RusbStreamPipe`] that share
//! one `Arc<DeviceHandle>` (libusb's handle is thread-safe and allows
//! concurrent transfers on different endpoints), so the control and stream
//! handles of one camera can run on different threads.
//!
//! Only an explicit [`rusb::Context`] is used: rusb's global-context
//! functions panic where there is no usbfs, so a context that cannot be
//! created becomes [`TransportError::UsbUnavailable`].

use std::sync::Arc;
use std::time::Duration;

use rusb::{Context, DeviceHandle, Direction, TransferType, UsbContext};

use super::transport::{Channel, TransportError, UsbControlPipe, UsbStreamPipe, UsbTransport};
use crate::uri::DeviceUri;

/// USB3 Vision interfaces: class Miscellaneous (0xEF), subclass 0x05.
pub const U3V_INTERFACE_CLASS: u8 = 0xEF;
pub const U3V_INTERFACE_SUBCLASS: u8 = 0x05;
/// Interface protocols within the U3V subclass.
pub const U3V_PROTOCOL_CONTROL: u8 = 0x00;
pub const U3V_PROTOCOL_EVENT: u8 = 0x01;
pub const U3V_PROTOCOL_STREAM: u8 = 0x02;

/// One U3V device found on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct U3vDeviceInfo {
    pub vendor_id: u16,
    pub product_id: u16,
    pub bus: u8,
    pub address: u8,
    /// `None` when the string descriptor could not be read (e.g. no permission).
    pub serial: Option<String>,
}

impl U3vDeviceInfo {
    /// The `u3v://VID:PID/serial` URI of this device.
    pub fn uri(&self) -> DeviceUri {
        DeviceUri::U3v {
            vid: self.vendor_id,
            pid: self.product_id,
            serial: self.serial.clone().unwrap_or_default(),
        }
    }
}

fn unavailable(e: rusb::Error) -> TransportError {
    TransportError::UsbUnavailable {
        reason: format!("libusb could not start ({e}); is usbfs mounted and readable?"),
    }
}

fn map(e: rusb::Error, channel: Channel, timeout_ms: u32, buffer_len: usize) -> TransportError {
    match e {
        rusb::Error::Timeout => TransportError::Timeout {
            channel,
            timeout_ms,
        },
        rusb::Error::Pipe => TransportError::Stall { channel },
        rusb::Error::Overflow => TransportError::Overflow {
            channel,
            buffer_len,
        },
        rusb::Error::NoDevice => TransportError::Disconnected,
        other => TransportError::Io {
            message: other.to_string(),
        },
    }
}

/// The U3V interface numbers and bulk endpoints of a device's active config.
#[derive(Debug, Clone, Copy, Default)]
struct Endpoints {
    control_iface: Option<u8>,
    control_in: u8,
    control_out: u8,
    event_iface: Option<u8>,
    stream_iface: Option<u8>,
    stream_in: u8,
}

fn endpoints(device: &rusb::Device<Context>) -> Option<Endpoints> {
    let config = device.active_config_descriptor().ok()?;
    let mut eps = Endpoints::default();
    for interface in config.interfaces() {
        for d in interface.descriptors() {
            if d.class_code() != U3V_INTERFACE_CLASS || d.sub_class_code() != U3V_INTERFACE_SUBCLASS
            {
                continue;
            }
            for ep in d.endpoint_descriptors() {
                if ep.transfer_type() != TransferType::Bulk {
                    continue;
                }
                let inbound = ep.direction() == Direction::In;
                match (d.protocol_code(), inbound) {
                    (U3V_PROTOCOL_CONTROL, true) => eps.control_in = ep.address(),
                    (U3V_PROTOCOL_CONTROL, false) => eps.control_out = ep.address(),
                    (U3V_PROTOCOL_STREAM, true) => eps.stream_in = ep.address(),
                    _ => {}
                }
            }
            match d.protocol_code() {
                U3V_PROTOCOL_CONTROL => eps.control_iface = Some(d.interface_number()),
                U3V_PROTOCOL_EVENT => eps.event_iface = Some(d.interface_number()),
                U3V_PROTOCOL_STREAM => eps.stream_iface = Some(d.interface_number()),
                _ => {}
            }
        }
    }
    eps.control_iface.map(|_| eps)
}

/// Lists USB3 Vision devices. On a machine without usbfs this is
/// `Err(UsbUnavailable)` (or an empty list), never a panic.
pub fn enumerate() -> Result<Vec<U3vDeviceInfo>, TransportError> {
    let context = Context::new().map_err(unavailable)?;
    let devices = context.devices().map_err(unavailable)?;
    let mut found = Vec::new();
    for device in devices.iter() {
        let Ok(desc) = device.device_descriptor() else {
            continue;
        };
        if endpoints(&device).is_none() {
            continue;
        }
        let serial = device
            .open()
            .ok()
            .and_then(|h| h.read_serial_number_string_ascii(&desc).ok());
        found.push(U3vDeviceInfo {
            vendor_id: desc.vendor_id(),
            product_id: desc.product_id(),
            bus: device.bus_number(),
            address: device.address(),
            serial,
        });
    }
    Ok(found)
}

/// An opened U3V device with its interfaces claimed.
pub struct RusbTransport {
    handle: Arc<DeviceHandle<Context>>,
    eps: Endpoints,
}

impl std::fmt::Debug for RusbTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RusbTransport")
            .field("eps", &self.eps)
            .finish()
    }
}

impl RusbTransport {
    /// Opens the U3V device `vendor_id:product_id` (with `serial` when given).
    pub fn open(
        vendor_id: u16,
        product_id: u16,
        serial: Option<&str>,
    ) -> Result<Self, TransportError> {
        let context = Context::new().map_err(unavailable)?;
        let devices = context.devices().map_err(unavailable)?;
        for device in devices.iter() {
            let Ok(desc) = device.device_descriptor() else {
                continue;
            };
            if desc.vendor_id() != vendor_id || desc.product_id() != product_id {
                continue;
            }
            let Some(eps) = endpoints(&device) else {
                continue;
            };
            let handle = device.open().map_err(|e| map(e, Channel::Control, 0, 0))?;
            if let Some(want) = serial {
                let got = handle.read_serial_number_string_ascii(&desc).ok();
                if got.as_deref() != Some(want) {
                    continue;
                }
            }
            // Not supported on every platform; claiming reports real failures.
            let _ = handle.set_auto_detach_kernel_driver(true);
            for iface in [eps.control_iface, eps.event_iface, eps.stream_iface]
                .into_iter()
                .flatten()
            {
                handle
                    .claim_interface(iface)
                    .map_err(|e| map(e, Channel::Control, 0, 0))?;
            }
            return Ok(RusbTransport {
                handle: Arc::new(handle),
                eps,
            });
        }
        Err(TransportError::Io {
            message: format!(
                "no U3V device {vendor_id:04x}:{product_id:04x}{}",
                serial
                    .map(|s| format!(" with serial {s:?}"))
                    .unwrap_or_default()
            ),
        })
    }

    /// Opens the device a `u3v://VID:PID/serial` URI names (any serial
    /// when it is empty).
    pub fn open_uri(uri: &DeviceUri) -> Result<Self, TransportError> {
        match uri {
            DeviceUri::U3v { vid, pid, serial } => {
                Self::open(*vid, *pid, (!serial.is_empty()).then_some(serial.as_str()))
            }
            other => Err(TransportError::Io {
                message: format!("`{other}` is not a u3v:// device URI"),
            }),
        }
    }
}

fn ms(timeout_ms: u32) -> Duration {
    Duration::from_millis(u64::from(timeout_ms))
}

impl UsbTransport for RusbTransport {
    type Control = RusbControlPipe;
    type Stream = RusbStreamPipe;

    fn into_pipes(self) -> (RusbControlPipe, RusbStreamPipe) {
        let control = RusbControlPipe {
            handle: Arc::clone(&self.handle),
            bulk_in: self.eps.control_in,
            bulk_out: self.eps.control_out,
        };
        let stream = RusbStreamPipe {
            handle: self.handle,
            bulk_in: self.eps.stream_in,
        };
        (control, stream)
    }
}

/// Endpoint 0 and the control interface's bulk endpoints.
pub struct RusbControlPipe {
    handle: Arc<DeviceHandle<Context>>,
    bulk_in: u8,
    bulk_out: u8,
}

impl std::fmt::Debug for RusbControlPipe {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RusbControlPipe")
            .field("bulk_in", &self.bulk_in)
            .field("bulk_out", &self.bulk_out)
            .finish()
    }
}

/// The streaming interface's bulk IN endpoint.
pub struct RusbStreamPipe {
    handle: Arc<DeviceHandle<Context>>,
    bulk_in: u8,
}

impl std::fmt::Debug for RusbStreamPipe {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RusbStreamPipe")
            .field("bulk_in", &self.bulk_in)
            .finish()
    }
}

impl UsbControlPipe for RusbControlPipe {
    fn control_in(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
        timeout_ms: u32,
    ) -> Result<usize, TransportError> {
        let len = buf.len();
        self.handle
            .read_control(request_type, request, value, index, buf, ms(timeout_ms))
            .map_err(|e| map(e, Channel::Control, timeout_ms, len))
    }

    fn control_out(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
        timeout_ms: u32,
    ) -> Result<usize, TransportError> {
        self.handle
            .write_control(request_type, request, value, index, data, ms(timeout_ms))
            .map_err(|e| map(e, Channel::Control, timeout_ms, data.len()))
    }

    fn send_command(&mut self, data: &[u8], timeout_ms: u32) -> Result<usize, TransportError> {
        self.handle
            .write_bulk(self.bulk_out, data, ms(timeout_ms))
            .map_err(|e| map(e, Channel::Control, timeout_ms, data.len()))
    }

    fn receive_ack(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<usize, TransportError> {
        let len = buf.len();
        self.handle
            .read_bulk(self.bulk_in, buf, ms(timeout_ms))
            .map_err(|e| map(e, Channel::Control, timeout_ms, len))
    }
}

impl UsbStreamPipe for RusbStreamPipe {
    fn read_transfer(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<usize, TransportError> {
        let len = buf.len();
        self.handle
            .read_bulk(self.bulk_in, buf, ms(timeout_ms))
            .map_err(|e| map(e, Channel::Stream, timeout_ms, len))
    }

    fn clear_halt(&mut self) -> Result<(), TransportError> {
        self.handle
            .clear_halt(self.bulk_in)
            .map_err(|e| map(e, Channel::Stream, 0, 0))
    }
}
