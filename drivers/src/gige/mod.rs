//! GigE Vision: GVCP control and GVSP streaming over UDP, GenICam XML
//! and a minimal GenApi interpreter. See `docs/protocols/gige.md`.
//!
//! - protocol: [`gvcp`], [`gvsp`], [`registers`], [`xml_url`], [`genapi`], [`formula`];
//! - transport: [`transport::DatagramTransport`];
//! - driver: [`driver`] (client, camera, stream) and [`stream`] (assembly);
//!   [`action`]: scheduled action commands and PTP on a camera;
//! - backend: [`backend::UdpTransport`] over `std::net::UdpSocket` and
//!   `nix`'s `recvmmsg` (no system library, so no cargo feature).

pub mod action;
pub mod backend;
pub mod discovery;
pub mod driver;
pub mod formula;
pub mod genapi;
pub mod gvcp;
pub mod gvsp;
pub mod registers;
pub mod stream;
pub mod transport;
pub mod xml_url;

pub use action::{ActionAcks, ActionKeys, ActionSender, PtpStatus};
pub use backend::UdpTransport;
pub use driver::{GigeCamera, GigeError, GigeStream, GvcpClient, GvcpConfig, StreamOptions};
pub use transport::{DatagramTransport, ScatterSlot, TransportError};
