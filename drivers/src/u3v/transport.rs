//! The USB transport a U3V camera needs: control transfers on endpoint 0
//! and bulk transfers on the control, event and stream interfaces.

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

/// A tiny USB transport; the rusb backend and the simulated camera implement it.
pub trait UsbTransport {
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
    /// One bulk OUT transfer (only [`Channel::Control`] has an OUT pipe).
    fn bulk_out(
        &mut self,
        channel: Channel,
        data: &[u8],
        timeout_ms: u32,
    ) -> Result<usize, TransportError>;
    /// One bulk IN transfer; returns its length (a short packet ends it).
    fn bulk_in(
        &mut self,
        channel: Channel,
        buf: &mut [u8],
        timeout_ms: u32,
    ) -> Result<usize, TransportError>;
    /// Clears a halted pipe (the U3V stream reset sequence uses it).
    fn clear_halt(&mut self, channel: Channel) -> Result<(), TransportError>;
}
