//! Backend: a serial port (RS-485 adapter) through `serialport`. No logic.

use std::io::{Read, Write};
use std::time::Duration;

use thiserror::Error;

use super::protocol::{UnsupportedBaud, check_baud};
use super::transport::{Transport, TransportError};

#[derive(Debug, Error)]
pub enum SerialOpenError {
    #[error(transparent)]
    Baud(#[from] UnsupportedBaud),
    #[error("serial port {path} does not exist")]
    NotFound { path: String },
    #[error("serial port {path} is already in use ({message})")]
    InUse { path: String, message: String },
    #[error("device URI `{uri}` is not an LED bus (expected serial://PATH?baud=N)")]
    NotSerial { uri: String },
    #[error("cannot open serial port {path} at {baud} baud: {message}")]
    Other {
        path: String,
        baud: u32,
        message: String,
    },
}

/// An LED bus on a serial port, opened with exclusive access.
#[derive(Debug)]
pub struct SerialTransport {
    port: serialport::TTYPort,
}

impl SerialTransport {
    /// Opens the bus a `serial://` URI names.
    pub fn open_uri(uri: &crate::uri::DeviceUri) -> Result<Self, SerialOpenError> {
        match uri {
            crate::uri::DeviceUri::Serial { path, baud } => Self::open(
                path.to_str().ok_or_else(|| SerialOpenError::NotFound {
                    path: path.display().to_string(),
                })?,
                *baud,
            ),
            other => Err(SerialOpenError::NotSerial {
                uri: other.to_string(),
            }),
        }
    }

    pub fn open(path: &str, baud: u32) -> Result<Self, SerialOpenError> {
        check_baud(baud)?;
        if !std::path::Path::new(path).exists() {
            return Err(SerialOpenError::NotFound { path: path.into() });
        }
        // serialport opens exclusively by default (TIOCEXCL + flock).
        let port = serialport::new(path, baud)
            .timeout(Duration::from_millis(10))
            .open_native()
            .map_err(|e| match e.kind {
                // The path exists (checked above), so serialport's NoDevice
                // here is EBUSY from TIOCEXCL or a held flock.
                serialport::ErrorKind::NoDevice
                | serialport::ErrorKind::Io(std::io::ErrorKind::WouldBlock) => {
                    SerialOpenError::InUse {
                        path: path.into(),
                        message: e.description,
                    }
                }
                _ => SerialOpenError::Other {
                    path: path.into(),
                    baud,
                    message: e.description,
                },
            })?;
        Ok(Self { port })
    }
}

fn map_io(e: std::io::Error) -> TransportError {
    use std::io::ErrorKind as K;
    match e.kind() {
        K::BrokenPipe | K::UnexpectedEof | K::NotConnected => {
            TransportError::Disconnected(e.to_string())
        }
        // A pty whose master closed reads EIO: that is the unplug.
        _ if e.raw_os_error() == Some(5) => TransportError::Disconnected(e.to_string()),
        _ => TransportError::Io(e),
    }
}

impl Transport for SerialTransport {
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.port.write_all(bytes).map_err(map_io)?;
        self.port.flush().map_err(map_io)
    }

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        use serialport::SerialPort;
        self.port
            .set_timeout(timeout.max(Duration::from_micros(1)))
            .map_err(|e| TransportError::Io(std::io::Error::other(e.description)))?;
        match self.port.read(buf) {
            Ok(0) => Err(TransportError::Disconnected("end of file".into())),
            Ok(n) => Ok(n),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => Ok(0),
            Err(e) => Err(map_io(e)),
        }
    }
}
