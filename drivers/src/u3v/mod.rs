//! USB3 Vision cameras.
//!
//! - [`gencp`], [`stream`], [`registers`]: pure parsers and encoders (no USB);
//! - [`transport`]: the tiny USB traits, one per pipe
//!   ([`transport::UsbControlPipe`], [`transport::UsbStreamPipe`], each
//!   `Send`), and [`transport::UsbTransport`], an opened device that hands
//!   them out;
//! - [`driver`]: [`driver::U3vCamera::open`] yields two handles that can
//!   live on different threads: [`driver::U3vControl`] (GenCP; implements
//!   [`crate::camera::CameraControl`]) and [`driver::U3vStream`] (the pool
//!   and frame assembly; implements [`crate::camera::CameraStream`]).
//!   `U3vStream::start(&mut control)` is the one call that needs both;
//!   stopping is `U3vControl::stop_acquisition`;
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

pub use driver::{ControlStats, U3vCamera, U3vConfig, U3vControl, U3vError, U3vHandles, U3vStream};
pub use transport::{Channel, TransportError, UsbControlPipe, UsbStreamPipe, UsbTransport};
