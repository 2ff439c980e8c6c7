//! USB3 Vision cameras.
//!
//! - [`gencp`], [`stream`], [`registers`]: pure parsers and encoders (no USB);
//! - [`transport`]: the tiny USB trait ([`transport::UsbTransport`]);
//! - [`driver`]: [`driver::U3vCamera`], generic over the transport,
//!   implementing [`crate::camera::CameraControl`] and
//!   [`crate::camera::CameraStream`];
//! - [`features`]: named features by register table (no GenApi yet);
//! - `backend` (feature `usb`): the thin adapter over `rusb`.
//!
//! The byte layouts are in `docs/protocols/u3v.md`.

pub mod driver;
pub mod features;
pub mod gencp;
pub mod registers;
pub mod stream;
pub mod transport;

#[cfg(feature = "usb")]
pub mod backend;

pub use driver::{ControlStats, U3vCamera, U3vConfig, U3vError};
pub use transport::{Channel, TransportError, UsbTransport};
