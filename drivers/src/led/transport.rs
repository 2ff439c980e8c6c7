//! The byte pipe under an LED bus driver.

use std::time::Duration;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum TransportError {
    /// The port went away (cable unplugged, pty closed).
    #[error("LED bus port disconnected: {0}")]
    Disconnected(String),
    #[error("LED bus I/O error: {0}")]
    Io(#[from] std::io::Error),
}

/// A half-duplex byte stream to the controllers of one bus.
pub trait Transport {
    /// Writes every byte (blocking until the OS has taken them).
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError>;
    /// Reads what is available, waiting at most `timeout`; `Ok(0)` on timeout.
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError>;
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        (**self).write_all(bytes)
    }
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        (**self).read(buf, timeout)
    }
}
