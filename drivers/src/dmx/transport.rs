//! What a DMX output sends through: one datagram at a time to its peer.

/// A datagram link to one output's receiver (a gateway, a fixture, olad).
pub trait DatagramTransport: Send {
    fn send(&mut self, datagram: &[u8]) -> std::io::Result<()>;
    /// Where it sends, for error messages.
    fn peer(&self) -> String;
}

/// Keeps every datagram, for tests and dry runs.
#[derive(Debug, Default, Clone)]
pub struct RecordingTransport {
    pub sent: Vec<Vec<u8>>,
}

impl DatagramTransport for RecordingTransport {
    fn send(&mut self, datagram: &[u8]) -> std::io::Result<()> {
        self.sent.push(datagram.to_vec());
        Ok(())
    }
    fn peer(&self) -> String {
        "recording".into()
    }
}
