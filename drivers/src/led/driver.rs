//! The LED bus driver: sessions, sequence numbers, retries, resync, stats.

use std::time::{Duration, Instant};

use thiserror::Error;

use super::protocol::{
    self, BROADCAST, DecodeError, Decoded, EncodeError, Frame, FrameDecoder, Identity, Message,
    NackCode, StepLevels, Telemetry,
};
use super::transport::{Transport, TransportError};

#[derive(Debug, Error)]
pub enum LedError {
    #[error(
        "bus {bus}: controller {address} did not answer {command:#04x} within {timeout_ms} ms ({attempts} attempts)"
    )]
    Timeout {
        bus: u16,
        address: u8,
        command: u8,
        timeout_ms: u64,
        attempts: u32,
    },
    #[error("bus {bus}: controller {address} replies failed their CRC on all {attempts} attempts")]
    Crc {
        bus: u16,
        address: u8,
        attempts: u32,
    },
    #[error("bus {bus}: controller {address} refused command {command:#04x}: {code:?}")]
    Nack {
        bus: u16,
        address: u8,
        command: u8,
        code: NackCode,
    },
    #[error("bus {bus}: controller {address} reports fault flags {flags:#06x}")]
    DeviceFault { bus: u16, address: u8, flags: u16 },
    #[error("bus {bus}: controller {address} answered {command:#04x} with an unexpected {reply:?}")]
    UnexpectedReply {
        bus: u16,
        address: u8,
        command: u8,
        reply: Box<Message>,
    },
    #[error("bus {bus}: address {address} is not a controller address (1..={max})", max = protocol::MAX_ADDRESS)]
    BadAddress { bus: u16, address: u16 },
    #[error("bus {bus}: {source}")]
    Encode {
        bus: u16,
        #[source]
        source: EncodeError,
    },
    #[error("bus {bus}: {source}")]
    Transport {
        bus: u16,
        #[source]
        source: TransportError,
    },
    #[error("light {light} is not in the dome calibration")]
    UnknownLight { light: u32 },
    #[error("light {light}: level {level} is outside [0, 1]")]
    LevelOutOfRange { light: u32, level: f32 },
    #[error("light {light}: level {level} is above its max_level {max_level}")]
    AboveMaxLevel {
        light: u32,
        level: f32,
        max_level: f32,
    },
    #[error("light {light}: channel {channel} does not fit a byte")]
    BadChannel { light: u32, channel: u16 },
    #[error("plan step {index} has {lights} lights but {levels} levels")]
    MismatchedStep {
        index: usize,
        lights: usize,
        levels: usize,
    },
    #[error("bus {bus}: no controller answered discovery")]
    NoControllers { bus: u16 },
    #[error("waiting for step {step} to be loaded on every bus: gave up after {timeout_ms} ms")]
    NotReady { step: u64, timeout_ms: u64 },
    #[error("bus {bus} upload thread stopped: {message}")]
    Stopped { bus: u16, message: String },
}

/// Per-bus counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    pub frames_sent: u64,
    pub frames_received: u64,
    pub bytes_sent: u64,
    pub bytes_received: u64,
    pub retries: u64,
    pub crc_errors: u64,
    pub timeouts: u64,
    /// Bytes between delimiters that did not form a frame (CRC errors aside).
    pub garbage_bytes: u64,
    /// Replies with the wrong sequence number or address (late replies).
    pub stale_replies: u64,
    pub nacks: u64,
    /// Steps sent again because a controller reported it had not got them.
    pub steps_resent: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusConfig {
    pub reply_timeout_ms: u64,
    /// Extra attempts after the first.
    pub retries: u32,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            reply_timeout_ms: 20,
            retries: 3,
        }
    }
}

enum Wait {
    Reply(Message),
    Crc,
    Timeout,
}

/// One RS-485 bus and the controllers on it.
#[derive(Debug)]
pub struct LedBus<T> {
    bus: u16,
    transport: T,
    config: BusConfig,
    decoder: FrameDecoder,
    seq: u8,
    stats: BusStats,
    inbox: std::collections::VecDeque<Decoded>,
}

impl<T: Transport> LedBus<T> {
    pub fn new(bus: u16, transport: T, config: BusConfig) -> Self {
        Self {
            bus,
            transport,
            config,
            decoder: FrameDecoder::new(),
            seq: 0,
            stats: BusStats::default(),
            inbox: std::collections::VecDeque::new(),
        }
    }

    pub fn bus(&self) -> u16 {
        self.bus
    }

    pub fn stats(&self) -> BusStats {
        self.stats
    }

    pub fn config(&self) -> BusConfig {
        self.config
    }

    pub fn set_config(&mut self, config: BusConfig) {
        self.config = config;
    }

    fn transport_err(&self, source: TransportError) -> LedError {
        LedError::Transport {
            bus: self.bus,
            source,
        }
    }

    fn send(&mut self, address: u8, seq: u8, message: &Message) -> Result<(), LedError> {
        let frame = Frame {
            address,
            seq,
            message: message.clone(),
        };
        let bytes = protocol::encode_frame(&frame).map_err(|source| LedError::Encode {
            bus: self.bus,
            source,
        })?;
        self.transport
            .write_all(&bytes)
            .map_err(|e| self.transport_err(e))?;
        self.stats.frames_sent += 1;
        self.stats.bytes_sent += bytes.len() as u64;
        Ok(())
    }

    /// Sends to every controller; nobody replies.
    pub fn broadcast(&mut self, message: &Message) -> Result<(), LedError> {
        let seq = self.next_seq();
        self.send(BROADCAST, seq, message)
    }

    fn next_seq(&mut self) -> u8 {
        self.seq = self.seq.wrapping_add(1);
        self.seq
    }

    /// Waits for the reply from `address` with `seq`, skipping anything else.
    fn wait_reply(&mut self, address: u8, seq: u8, deadline: Instant) -> Result<Wait, LedError> {
        let mut buf = [0u8; 512];
        let mut past_deadline = false;
        loop {
            while let Some(decoded) = self.inbox.pop_front() {
                match decoded {
                    Decoded::Frame(f)
                        if f.address == address && f.seq == seq && f.message.is_reply() =>
                    {
                        self.stats.frames_received += 1;
                        return Ok(Wait::Reply(f.message));
                    }
                    Decoded::Frame(_) => {
                        self.stats.frames_received += 1;
                        self.stats.stale_replies += 1;
                    }
                    Decoded::Error {
                        error: DecodeError::Crc { .. },
                        ..
                    } => {
                        self.stats.crc_errors += 1;
                        return Ok(Wait::Crc);
                    }
                    Decoded::Error { bytes, .. } => self.stats.garbage_bytes += bytes as u64,
                }
            }
            if past_deadline {
                return Ok(Wait::Timeout);
            }
            let now = Instant::now();
            // Past the deadline, still take (once) what already arrived:
            // this thread may have been descheduled while the reply came in.
            past_deadline = now >= deadline;
            let wait = deadline.saturating_duration_since(now);
            let n = self
                .transport
                .read(&mut buf, wait)
                .map_err(|e| self.transport_err(e))?;
            self.stats.bytes_received += n as u64;
            let inbox = &mut self.inbox;
            self.decoder.push(&buf[..n], |d| inbox.push_back(d));
        }
    }

    /// Sends `message` to one controller and returns its reply, retrying on
    /// timeouts and CRC errors. A NACK is returned at once as an error.
    pub fn request(&mut self, address: u8, message: &Message) -> Result<Message, LedError> {
        if address == BROADCAST || address == 0 {
            return Err(LedError::BadAddress {
                bus: self.bus,
                address: address.into(),
            });
        }
        let command = message.command();
        let seq = self.next_seq();
        let timeout = Duration::from_millis(self.config.reply_timeout_ms);
        let attempts = self.config.retries + 1;
        let mut crc_failures = 0;
        for attempt in 0..attempts {
            if attempt > 0 {
                self.stats.retries += 1;
            }
            // Bytes left over from an earlier exchange must not be taken for
            // this reply; the decoder keeps any partial block for resync.
            self.send(address, seq, message)?;
            match self.wait_reply(address, seq, Instant::now() + timeout)? {
                Wait::Reply(Message::Nack { command, code }) => {
                    self.stats.nacks += 1;
                    return Err(LedError::Nack {
                        bus: self.bus,
                        address,
                        command,
                        code,
                    });
                }
                Wait::Reply(reply) => return Ok(reply),
                Wait::Crc => crc_failures += 1,
                Wait::Timeout => self.stats.timeouts += 1,
            }
        }
        if crc_failures == attempts {
            Err(LedError::Crc {
                bus: self.bus,
                address,
                attempts,
            })
        } else {
            Err(LedError::Timeout {
                bus: self.bus,
                address,
                command,
                timeout_ms: self.config.reply_timeout_ms,
                attempts,
            })
        }
    }

    fn unexpected(&self, address: u8, command: u8, reply: Message) -> LedError {
        LedError::UnexpectedReply {
            bus: self.bus,
            address,
            command,
            reply: Box::new(reply),
        }
    }

    fn expect_ack(&mut self, address: u8, message: &Message) -> Result<(), LedError> {
        let command = message.command();
        match self.request(address, message)? {
            Message::Ack { command: c } if c == command => Ok(()),
            other => Err(self.unexpected(address, command, other)),
        }
    }

    pub fn identify(&mut self, address: u8) -> Result<Identity, LedError> {
        match self.request(address, &Message::Identify)? {
            Message::Identity(id) => Ok(id),
            other => Err(self.unexpected(address, protocol::cmd::IDENTIFY, other)),
        }
    }

    /// Identifies each candidate address; those that time out are absent.
    /// Other errors (corrupt replies, a NACK, a dead port) stop the scan:
    /// a controller that answers badly is present and broken.
    pub fn discover(
        &mut self,
        candidates: impl IntoIterator<Item = u8>,
    ) -> Result<Vec<(u8, Identity)>, LedError> {
        let mut found = Vec::new();
        for address in candidates {
            match self.identify(address) {
                Ok(id) => found.push((address, id)),
                Err(LedError::Timeout { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        Ok(found)
    }

    pub fn status(&mut self, address: u8) -> Result<Telemetry, LedError> {
        match self.request(address, &Message::Status)? {
            Message::Telemetry(t) => Ok(t),
            other => Err(self.unexpected(address, protocol::cmd::STATUS, other)),
        }
    }

    /// Status, with any error flag turned into [`LedError::DeviceFault`].
    pub fn checked_status(&mut self, address: u8) -> Result<Telemetry, LedError> {
        let t = self.status(address)?;
        if t.error_flags != 0 {
            return Err(LedError::DeviceFault {
                bus: self.bus,
                address,
                flags: t.error_flags,
            });
        }
        Ok(t)
    }

    /// Sets levels now on one controller (acknowledged) or all (broadcast).
    pub fn set_levels(&mut self, address: u8, levels: StepLevels) -> Result<(), LedError> {
        let message = Message::SetLevels(levels);
        if address == BROADCAST {
            self.broadcast(&message)
        } else {
            self.expect_ack(address, &message)
        }
    }

    pub fn set_limit(&mut self, address: u8, channel: u8, max_level: u16) -> Result<(), LedError> {
        self.expect_ack(address, &Message::SetLimits { channel, max_level })
    }

    /// Clears every ring and step counter; step 0 latches on the next edge.
    pub fn arm(&mut self) -> Result<(), LedError> {
        self.broadcast(&Message::Arm)
    }

    /// All outputs off, rings cleared, disarmed, on every controller.
    pub fn abort(&mut self) -> Result<(), LedError> {
        self.broadcast(&Message::Abort)
    }

    pub(crate) fn note_resent(&mut self, steps: u64) {
        self.stats.steps_resent += steps;
    }

    pub fn load(&mut self, first_step: u32, steps: &[StepLevels]) -> Result<(), LedError> {
        self.broadcast(&Message::Load {
            first_step,
            steps: steps.to_vec(),
        })
    }
}
