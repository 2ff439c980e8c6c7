//! The HID transport: whole reports in and out, nothing else.
//!
//! The real backend ([`super::backend`], feature `hid`) and the simulated
//! generator (`lightstage_simulator::sync_gen`) both implement it, so the
//! driver above is the same code against either.

/// A transport-level failure (not a protocol one).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TransportError {
    #[error("HID device disconnected")]
    Disconnected,
    #[error("HID I/O error: {0}")]
    Io(String),
}

pub trait HidTransport {
    /// Writes one output report, report id in byte 0.
    fn write_report(&mut self, report: &[u8]) -> Result<(), TransportError>;

    /// Reads one input report into `buf` (report id in byte 0), waiting at
    /// most `timeout_ms`. `Ok(None)` means nothing arrived in time.
    fn read_report(
        &mut self,
        buf: &mut [u8],
        timeout_ms: u32,
    ) -> Result<Option<usize>, TransportError>;
}

impl<T: HidTransport + ?Sized> HidTransport for Box<T> {
    fn write_report(&mut self, report: &[u8]) -> Result<(), TransportError> {
        (**self).write_report(report)
    }

    fn read_report(
        &mut self,
        buf: &mut [u8],
        timeout_ms: u32,
    ) -> Result<Option<usize>, TransportError> {
        (**self).read_report(buf, timeout_ms)
    }
}
