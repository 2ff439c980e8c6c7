//! The USB transport a U3V camera needs, split the way the device is: a
//! control pipe (endpoint 0 plus the control interface's bulk OUT/IN, where
//! GenCP runs) and a stream pipe (the streaming interface's bulk IN).
//!
//! The two pipes are separate objects, each `Send`, so the control handle
//! and the stream handle of one camera can live on different threads: a
//! consumer blocked on the stream pipe never holds up a Gain write. On real
//! hardware they are different endpoints of one device handle (libusb
//! allows concurrent transfers on different endpoints); the rusb backend
//! shares one `Arc<DeviceHandle>`, the simulated camera shares its device
//! state.

use thiserror::Error;

/// The U3V interfaces' bulk pipes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    /// Control interface, bulk OUT (commands) and bulk IN (acks).
    Control,
    /// Event interface, bulk IN.
    Event,
    /// Streaming interface, bulk IN.
    Stream,
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TransportError {
    #[error("USB transfer on {channel:?} timed out after {timeout_ms} ms")]
    Timeout { channel: Channel, timeout_ms: u32 },
    #[error("USB endpoint for {channel:?} stalled")]
    Stall { channel: Channel },
    #[error("USB transfer on {channel:?} overflowed its {buffer_len}-byte buffer")]
    Overflow { channel: Channel, buffer_len: usize },
    #[error("USB device disconnected")]
    Disconnected,
    #[error("USB unavailable: {reason}")]
    UsbUnavailable { reason: String },
    #[error("USB I/O error: {message}")]
    Io { message: String },
}

/// Endpoint 0 and the control interface's bulk pipes (GenCP).
pub trait UsbControlPipe: Send {
    /// A control transfer from the device (IN) on endpoint 0.
    fn control_in(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
        timeout_ms: u32,
    ) -> Result<usize, TransportError>;
    /// A control transfer to the device (OUT) on endpoint 0.
    fn control_out(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
        timeout_ms: u32,
    ) -> Result<usize, TransportError>;
    /// One bulk OUT transfer on the control interface (a GenCP command).
    fn send_command(&mut self, data: &[u8], timeout_ms: u32) -> Result<usize, TransportError>;
    /// One bulk IN transfer on the control interface (a GenCP ack); returns
    /// its length.
    fn receive_ack(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<usize, TransportError>;
}

/// The streaming interface's bulk IN pipe.
pub trait UsbStreamPipe: Send {
    /// One bulk IN transfer; returns its length (a short packet ends it).
    fn read_transfer(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<usize, TransportError>;
    /// Clears a halted stream pipe (done before the stream is enabled).
    fn clear_halt(&mut self) -> Result<(), TransportError>;
}

/// An opened device that hands out its two pipes. Implemented by the rusb
/// backend, the simulated camera, and any `(control, stream)` pair (so a
/// test can script one pipe and keep the other real).
pub trait UsbTransport {
    type Control: UsbControlPipe;
    type Stream: UsbStreamPipe;

    fn into_pipes(self) -> (Self::Control, Self::Stream);
}

impl<C: UsbControlPipe, S: UsbStreamPipe> UsbTransport for (C, S) {
    type Control = C;
    type Stream = S;

    fn into_pipes(self) -> (C, S) {
        self
    }
}
