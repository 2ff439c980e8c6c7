//! The datagram transport GigE Vision runs on: UDP on hardware, loopback
//! UDP in the simulator (`backend::UdpTransport` serves both).

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TransportError {
    #[error("UDP I/O error: {message}")]
    Io { message: String },
}

/// Where one datagram of a [`DatagramTransport::recv_scatter`] lands: its
/// first `head.len()` bytes in `head`, the next `body.len()` in `body`, the
/// rest in `tail`. GVSP puts the header in `head` and the payload straight
/// into its place in the frame (`body`).
#[derive(Debug)]
pub struct ScatterSlot<'a> {
    pub head: &'a mut [u8],
    pub body: &'a mut [u8],
    pub tail: &'a mut [u8],
    /// Bytes stored (set by the transport).
    pub len: usize,
    /// The datagram was longer than head + body + tail; the rest is lost.
    pub truncated: bool,
}

impl<'a> ScatterSlot<'a> {
    pub fn new(head: &'a mut [u8], body: &'a mut [u8], tail: &'a mut [u8]) -> ScatterSlot<'a> {
        ScatterSlot {
            head,
            body,
            tail,
            len: 0,
            truncated: false,
        }
    }

    pub fn capacity(&self) -> usize {
        self.head.len() + self.body.len() + self.tail.len()
    }

    /// Stores `datagram` across head, body and tail (what the kernel does
    /// for a scatter receive).
    pub fn fill(&mut self, datagram: &[u8]) {
        let mut rest = datagram;
        for part in [&mut *self.head, &mut *self.body, &mut *self.tail] {
            let n = part.len().min(rest.len());
            part[..n].copy_from_slice(&rest[..n]);
            rest = &rest[n..];
        }
        self.len = datagram.len() - rest.len();
        self.truncated = !rest.is_empty();
    }
}

/// One UDP endpoint: commands go to a fixed peer, datagrams are received
/// from anyone (GVSP arrives from the device's stream source port).
pub trait DatagramTransport {
    fn send(&mut self, data: &[u8]) -> Result<(), TransportError>;
    /// One datagram into `buf`; `Ok(None)` when `timeout_ms` passes first.
    fn recv(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<Option<usize>, TransportError>;

    /// Up to `slots.len()` datagrams, one per slot, waiting up to
    /// `timeout_ms` for the first only; returns how many arrived (0: the
    /// timeout passed). This default receives one datagram through
    /// [`Self::recv`] and copies it; `UdpTransport` receives a batch in one
    /// `recvmmsg` call, straight into the slots.
    fn recv_scatter(
        &mut self,
        slots: &mut [ScatterSlot<'_>],
        timeout_ms: u32,
    ) -> Result<usize, TransportError> {
        let Some(slot) = slots.first_mut() else {
            return Ok(0);
        };
        // One spare byte tells a datagram that exactly fits from a longer one.
        let mut buf = vec![0u8; slot.capacity() + 1];
        match self.recv(&mut buf, timeout_ms)? {
            Some(n) => {
                slot.fill(&buf[..n]);
                Ok(1)
            }
            None => Ok(0),
        }
    }
}
