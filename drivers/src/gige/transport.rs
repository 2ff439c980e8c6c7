//! The datagram transport GigE Vision runs on: UDP on hardware, loopback
//! UDP in the simulator (`backend::UdpTransport` serves both).

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TransportError {
    #[error("UDP I/O error: {message}")]
    Io { message: String },
}

/// One UDP endpoint: commands go to a fixed peer, datagrams are received
/// from anyone (GVSP arrives from the device's stream source port).
pub trait DatagramTransport {
    fn send(&mut self, data: &[u8]) -> Result<(), TransportError>;
    /// One datagram into `buf`; `Ok(None)` when `timeout_ms` passes first.
    fn recv(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<Option<usize>, TransportError>;
}
