//! Device drivers for the dome.
//!
//! Every bus is layered the same way:
//! - `protocol`: pure encode/decode, tested on golden bytes;
//! - `transport`: a tiny trait (bytes with a timeout, HID reports, USB
//!   bulk/control transfers);
//! - `driver`: generic over the transport, holding all the logic (sessions,
//!   retries, timeouts, sequencing, statistics);
//! - `backend`: thin adapters over `serialport`, `hidapi` and `rusb`, each
//!   behind its cargo feature (`serial`, `hid`, `usb`), with no logic.
//!
//! The simulator implements the same transport traits, so tests drive the
//! production code byte for byte. Devices are chosen at run time by URI
//! ([`uri::DeviceUri`]). This crate never depends on axum or on a tokio
//! runtime.

pub mod camera;
pub mod devices;
pub mod dmx;
pub mod gige;
pub mod led;
pub mod sync;
pub mod thread;
pub mod u3v;
pub mod uri;
