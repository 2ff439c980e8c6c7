//! LED bus wire format: pure encode/decode (see `docs/protocols/led-bus.md`).
//!
//! A frame on the wire is `0x00, COBS(raw), 0x00`, where raw is
//! `address, seq, command, body.., crc16_hi, crc16_lo`. Multi-byte fields are
//! big-endian. The CRC is CRC-16/CCITT-FALSE over `address..body`.

use thiserror::Error;

/// Address every controller on a bus listens to; nobody replies to it.
pub const BROADCAST: u8 = 0xFF;
/// Controller addresses are `1..=MAX_ADDRESS`; 0 is reserved for the host.
pub const MAX_ADDRESS: u8 = 0xFE;
/// Longest raw frame (header, body and CRC) a controller must accept.
pub const MAX_RAW_FRAME_LEN: usize = 1024;
/// Longest COBS-encoded frame, delimiters excluded.
pub const MAX_ENCODED_FRAME_LEN: usize = MAX_RAW_FRAME_LEN + MAX_RAW_FRAME_LEN / 254 + 1;
/// Address, sequence number and command.
pub const HEADER_LEN: usize = 3;
pub const CRC_LEN: usize = 2;
/// Level code of full drive; code / `LEVEL_FULL` is the fraction of full drive.
pub const LEVEL_FULL: u16 = u16::MAX;
/// Step tag of the compact "every channel of every controller at level L" form.
pub const TAG_ALL: u8 = 0xFF;
/// Most entries a sparse step may list (the tag byte is the count).
pub const MAX_SPARSE_ENTRIES: usize = 0xFE;
/// Bytes of one sparse entry: address, channel, level (u16).
pub const ENTRY_LEN: usize = 4;
/// Bytes of a LOAD body before its steps: first step (u32) and count (u8).
pub const LOAD_HEADER_LEN: usize = 5;
/// Wire bits per byte: start, 8 data, stop.
pub const BITS_PER_BYTE: u32 = 10;
/// Baud rates the controllers' RS-485 transceivers and UARTs support.
pub const SUPPORTED_BAUD_RATES: [u32; 8] = [
    115_200, 230_400, 460_800, 921_600, 1_000_000, 1_500_000, 2_000_000, 3_000_000,
];

/// Command codes (host to controller).
pub mod cmd {
    pub const IDENTIFY: u8 = 0x01;
    pub const SET_LEVELS: u8 = 0x02;
    pub const LOAD: u8 = 0x03;
    pub const ARM: u8 = 0x04;
    pub const STATUS: u8 = 0x05;
    pub const ABORT: u8 = 0x06;
    pub const SET_LIMITS: u8 = 0x07;
    /// Replies (controller to host) have the top bit set.
    pub const ACK: u8 = 0x80;
    pub const NACK: u8 = 0x81;
    pub const IDENTITY: u8 = 0x82;
    pub const TELEMETRY: u8 = 0x83;
}

/// Error flags a controller reports in its telemetry; they stay set until ARM.
pub mod flags {
    /// A trigger edge found the ring empty; the controller went dark.
    pub const UNDERRUN: u16 = 1 << 0;
    /// A LOAD would have overfilled the ring; the extra steps were dropped.
    pub const OVERFLOW: u16 = 1 << 1;
    /// A LOAD started past the next expected step; it was dropped.
    pub const SEQUENCE_GAP: u16 = 1 << 2;
    /// A level above the channel's limit was asked for; the step was dropped.
    pub const OVER_LIMIT: u16 = 1 << 3;
    /// The driver stage is too hot; outputs are off.
    pub const OVER_TEMPERATURE: u16 = 1 << 4;
}

/// Why a controller refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NackCode {
    UnknownCommand,
    BadLength,
    /// The channel does not exist on this controller.
    BadChannel,
    /// The level is above the channel's limit.
    OverLimit,
    /// A code this host does not know.
    Other(u8),
}

impl NackCode {
    pub fn to_byte(self) -> u8 {
        match self {
            Self::UnknownCommand => 1,
            Self::BadLength => 2,
            Self::BadChannel => 3,
            Self::OverLimit => 4,
            Self::Other(b) => b,
        }
    }

    pub fn from_byte(b: u8) -> Self {
        match b {
            1 => Self::UnknownCommand,
            2 => Self::BadLength,
            3 => Self::BadChannel,
            4 => Self::OverLimit,
            b => Self::Other(b),
        }
    }
}

/// One lit channel of a sparse step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Entry {
    pub address: u8,
    pub channel: u8,
    pub level: u16,
}

/// The levels of one step on one bus. Channels not listed are off.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum StepLevels {
    Sparse(Vec<Entry>),
    /// Every channel of every controller on the bus at this level.
    All(u16),
}

impl StepLevels {
    pub fn off() -> Self {
        Self::Sparse(Vec::new())
    }

    /// Encoded length in bytes.
    pub fn encoded_len(&self) -> usize {
        match self {
            Self::Sparse(e) => 1 + ENTRY_LEN * e.len(),
            Self::All(_) => 3,
        }
    }

    /// The level this step gives `(address, channel)`.
    pub fn level_of(&self, address: u8, channel: u8) -> u16 {
        match self {
            Self::All(level) => *level,
            Self::Sparse(entries) => entries
                .iter()
                .find(|e| e.address == address && e.channel == channel)
                .map_or(0, |e| e.level),
        }
    }
}

/// A controller's identity, the reply to IDENTIFY.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Identity {
    pub firmware: u16,
    pub channels: u8,
    /// Steps the ring buffer holds.
    pub ring_capacity: u16,
}

/// A controller's telemetry, the reply to STATUS.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Telemetry {
    /// Trigger edges latched since ARM.
    pub steps_latched: u32,
    /// Index of the next step the controller expects in a LOAD.
    pub loaded_until: u32,
    pub ring_fill: u16,
    pub ring_capacity: u16,
    pub temperature_centi_c: i16,
    pub error_flags: u16,
    pub underruns: u16,
}

const TELEMETRY_LEN: usize = 18;

/// Every message of the protocol.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Message {
    Identify,
    SetLevels(StepLevels),
    Load {
        first_step: u32,
        steps: Vec<StepLevels>,
    },
    Arm,
    Status,
    Abort,
    SetLimits {
        channel: u8,
        max_level: u16,
    },
    Ack {
        command: u8,
    },
    Nack {
        command: u8,
        code: NackCode,
    },
    Identity(Identity),
    Telemetry(Telemetry),
}

impl Message {
    pub fn command(&self) -> u8 {
        match self {
            Self::Identify => cmd::IDENTIFY,
            Self::SetLevels(_) => cmd::SET_LEVELS,
            Self::Load { .. } => cmd::LOAD,
            Self::Arm => cmd::ARM,
            Self::Status => cmd::STATUS,
            Self::Abort => cmd::ABORT,
            Self::SetLimits { .. } => cmd::SET_LIMITS,
            Self::Ack { .. } => cmd::ACK,
            Self::Nack { .. } => cmd::NACK,
            Self::Identity(_) => cmd::IDENTITY,
            Self::Telemetry(_) => cmd::TELEMETRY,
        }
    }

    /// Whether this is a controller-to-host reply.
    pub fn is_reply(&self) -> bool {
        self.command() & 0x80 != 0
    }
}

/// One frame: who it is for (or from), its sequence number and message.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Frame {
    pub address: u8,
    pub seq: u8,
    pub message: Message,
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error("a sparse step lists {entries} entries; at most {MAX_SPARSE_ENTRIES} fit")]
    TooManyEntries { entries: usize },
    #[error("a LOAD carries {steps} steps; at most 255 fit")]
    TooManySteps { steps: usize },
    #[error("frame is {len} bytes raw; at most {MAX_RAW_FRAME_LEN}")]
    TooLong { len: usize },
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DecodeError {
    #[error("COBS error at byte {at} of a {len}-byte frame")]
    Cobs { at: usize, len: usize },
    #[error("frame of {len} bytes is shorter than the {min}-byte minimum")]
    TooShort { len: usize, min: usize },
    #[error("frame of {len} bytes is longer than the {max}-byte maximum")]
    TooLong { len: usize, max: usize },
    #[error("CRC mismatch: frame says {received:#06x}, bytes give {computed:#06x}")]
    Crc { received: u16, computed: u16 },
    #[error("unknown command {command:#04x}")]
    UnknownCommand { command: u8 },
    #[error("command {command:#04x}: body of {len} bytes, expected {expected}")]
    BadLength {
        command: u8,
        len: usize,
        expected: String,
    },
}

/// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, xorout 0.
/// Check value: `crc16(b"123456789") == 0x29B1`.
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in bytes {
        crc ^= u16::from(b) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// COBS-encodes `data` (no delimiter) onto `out`.
pub fn cobs_encode(data: &[u8], out: &mut Vec<u8>) {
    let mut code_at = out.len();
    out.push(0);
    let mut code: u8 = 1;
    for &b in data {
        if b == 0 {
            out[code_at] = code;
            code_at = out.len();
            out.push(0);
            code = 1;
        } else {
            out.push(b);
            code += 1;
            if code == 0xFF {
                out[code_at] = code;
                code_at = out.len();
                out.push(0);
                code = 1;
            }
        }
    }
    out[code_at] = code;
}

/// Decodes one COBS block (no delimiters). Never panics.
pub fn cobs_decode(data: &[u8]) -> Result<Vec<u8>, DecodeError> {
    let mut out = Vec::with_capacity(data.len());
    let mut i = 0;
    while i < data.len() {
        let code = data[i];
        if code == 0 {
            return Err(DecodeError::Cobs {
                at: i,
                len: data.len(),
            });
        }
        let end = i + usize::from(code);
        if end > data.len() {
            return Err(DecodeError::Cobs {
                at: i,
                len: data.len(),
            });
        }
        out.extend_from_slice(&data[i + 1..end]);
        i = end;
        if code != 0xFF && i < data.len() {
            out.push(0);
        }
    }
    Ok(out)
}

fn encode_step(step: &StepLevels, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    match step {
        StepLevels::All(level) => {
            out.push(TAG_ALL);
            out.extend_from_slice(&level.to_be_bytes());
        }
        StepLevels::Sparse(entries) => {
            if entries.len() > MAX_SPARSE_ENTRIES {
                return Err(EncodeError::TooManyEntries {
                    entries: entries.len(),
                });
            }
            out.push(entries.len() as u8);
            for e in entries {
                out.push(e.address);
                out.push(e.channel);
                out.extend_from_slice(&e.level.to_be_bytes());
            }
        }
    }
    Ok(())
}

/// The raw frame: header, body and CRC, before COBS.
pub fn encode_raw(frame: &Frame) -> Result<Vec<u8>, EncodeError> {
    let mut raw = vec![frame.address, frame.seq, frame.message.command()];
    match &frame.message {
        Message::Identify | Message::Arm | Message::Status | Message::Abort => {}
        Message::SetLevels(step) => encode_step(step, &mut raw)?,
        Message::Load { first_step, steps } => {
            let count = u8::try_from(steps.len())
                .map_err(|_| EncodeError::TooManySteps { steps: steps.len() })?;
            raw.extend_from_slice(&first_step.to_be_bytes());
            raw.push(count);
            for step in steps {
                encode_step(step, &mut raw)?;
            }
        }
        Message::SetLimits { channel, max_level } => {
            raw.push(*channel);
            raw.extend_from_slice(&max_level.to_be_bytes());
        }
        Message::Ack { command } => raw.push(*command),
        Message::Nack { command, code } => {
            raw.push(*command);
            raw.push(code.to_byte());
        }
        Message::Identity(id) => {
            raw.extend_from_slice(&id.firmware.to_be_bytes());
            raw.push(id.channels);
            raw.extend_from_slice(&id.ring_capacity.to_be_bytes());
        }
        Message::Telemetry(t) => {
            raw.extend_from_slice(&t.steps_latched.to_be_bytes());
            raw.extend_from_slice(&t.loaded_until.to_be_bytes());
            raw.extend_from_slice(&t.ring_fill.to_be_bytes());
            raw.extend_from_slice(&t.ring_capacity.to_be_bytes());
            raw.extend_from_slice(&t.temperature_centi_c.to_be_bytes());
            raw.extend_from_slice(&t.error_flags.to_be_bytes());
            raw.extend_from_slice(&t.underruns.to_be_bytes());
        }
    }
    let crc = crc16(&raw);
    raw.extend_from_slice(&crc.to_be_bytes());
    if raw.len() > MAX_RAW_FRAME_LEN {
        return Err(EncodeError::TooLong { len: raw.len() });
    }
    Ok(raw)
}

/// The bytes to put on the wire: `0x00, COBS(raw), 0x00`. The leading
/// delimiter ends any garbage or partial frame before it.
pub fn encode_frame(frame: &Frame) -> Result<Vec<u8>, EncodeError> {
    let raw = encode_raw(frame)?;
    let mut out = Vec::with_capacity(raw.len() + raw.len() / 254 + 3);
    out.push(0);
    cobs_encode(&raw, &mut out);
    out.push(0);
    Ok(out)
}

/// Wire bytes of a frame whose raw length is `raw_len`: exact below 254 raw
/// bytes, an upper bound above (COBS adds a code byte only per run of 254
/// non-zero bytes).
pub fn wire_len(raw_len: usize) -> usize {
    // Two delimiters, one COBS code byte, at most one more per 254 bytes.
    raw_len + 3 + raw_len / 254
}

/// Wire bytes of one LOAD frame carrying `steps_bytes` bytes of steps.
pub fn load_frame_wire_len(steps_bytes: usize) -> usize {
    wire_len(HEADER_LEN + LOAD_HEADER_LEN + steps_bytes + CRC_LEN)
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.at.checked_add(n)?;
        let s = self.bytes.get(self.at..end)?;
        self.at = end;
        Some(s)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|s| s[0])
    }
    fn u16(&mut self) -> Option<u16> {
        self.take(2).map(|s| u16::from_be_bytes([s[0], s[1]]))
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .map(|s| u32::from_be_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn done(&self) -> bool {
        self.at == self.bytes.len()
    }
}

fn decode_step(r: &mut Reader<'_>) -> Option<StepLevels> {
    let tag = r.u8()?;
    if tag == TAG_ALL {
        return Some(StepLevels::All(r.u16()?));
    }
    let mut entries = Vec::with_capacity(usize::from(tag));
    for _ in 0..tag {
        entries.push(Entry {
            address: r.u8()?,
            channel: r.u8()?,
            level: r.u16()?,
        });
    }
    Some(StepLevels::Sparse(entries))
}

/// Decodes a raw frame (after COBS): header, body, CRC. Never panics.
pub fn decode_raw(raw: &[u8]) -> Result<Frame, DecodeError> {
    let min = HEADER_LEN + CRC_LEN;
    if raw.len() < min {
        return Err(DecodeError::TooShort {
            len: raw.len(),
            min,
        });
    }
    if raw.len() > MAX_RAW_FRAME_LEN {
        return Err(DecodeError::TooLong {
            len: raw.len(),
            max: MAX_RAW_FRAME_LEN,
        });
    }
    let (content, crc_bytes) = raw.split_at(raw.len() - CRC_LEN);
    let received = u16::from_be_bytes([crc_bytes[0], crc_bytes[1]]);
    let computed = crc16(content);
    if received != computed {
        return Err(DecodeError::Crc { received, computed });
    }
    let (address, seq, command) = (content[0], content[1], content[2]);
    let body = &content[HEADER_LEN..];
    let bad = |expected: &str| DecodeError::BadLength {
        command,
        len: body.len(),
        expected: expected.to_string(),
    };
    let mut r = Reader { bytes: body, at: 0 };
    let message = match command {
        cmd::IDENTIFY | cmd::ARM | cmd::STATUS | cmd::ABORT => {
            if !body.is_empty() {
                return Err(bad("0"));
            }
            match command {
                cmd::IDENTIFY => Message::Identify,
                cmd::ARM => Message::Arm,
                cmd::STATUS => Message::Status,
                _ => Message::Abort,
            }
        }
        cmd::SET_LEVELS => Message::SetLevels(decode_step(&mut r).ok_or_else(|| bad("one step"))?),
        cmd::LOAD => {
            let (first_step, count) = r
                .u32()
                .zip(r.u8())
                .ok_or_else(|| bad("a 5-byte LOAD header"))?;
            let mut steps = Vec::with_capacity(usize::from(count));
            for _ in 0..count {
                steps.push(decode_step(&mut r).ok_or_else(|| bad("the steps counted"))?);
            }
            Message::Load { first_step, steps }
        }
        cmd::SET_LIMITS => {
            let channel = r.u8().ok_or_else(|| bad("3"))?;
            let max_level = r.u16().ok_or_else(|| bad("3"))?;
            Message::SetLimits { channel, max_level }
        }
        cmd::ACK => Message::Ack {
            command: r.u8().ok_or_else(|| bad("1"))?,
        },
        cmd::NACK => {
            let command = r.u8().ok_or_else(|| bad("2"))?;
            let code = NackCode::from_byte(r.u8().ok_or_else(|| bad("2"))?);
            Message::Nack { command, code }
        }
        cmd::IDENTITY => {
            let (firmware, channels, ring_capacity) = (r.u16(), r.u8(), r.u16());
            Message::Identity(Identity {
                firmware: firmware.ok_or_else(|| bad("5"))?,
                channels: channels.ok_or_else(|| bad("5"))?,
                ring_capacity: ring_capacity.ok_or_else(|| bad("5"))?,
            })
        }
        cmd::TELEMETRY => {
            if body.len() != TELEMETRY_LEN {
                return Err(bad("18"));
            }
            let mut t = || r.u16().unwrap_or(0);
            let steps_latched = (u32::from(t()) << 16) | u32::from(t());
            let loaded_until = (u32::from(t()) << 16) | u32::from(t());
            Message::Telemetry(Telemetry {
                steps_latched,
                loaded_until,
                ring_fill: t(),
                ring_capacity: t(),
                temperature_centi_c: t() as i16,
                error_flags: t(),
                underruns: t(),
            })
        }
        command => return Err(DecodeError::UnknownCommand { command }),
    };
    if !r.done() {
        return Err(bad("no trailing bytes"));
    }
    Ok(Frame {
        address,
        seq,
        message,
    })
}

/// Decodes one COBS block (delimiters stripped).
pub fn decode_frame(encoded: &[u8]) -> Result<Frame, DecodeError> {
    if encoded.len() > MAX_ENCODED_FRAME_LEN {
        return Err(DecodeError::TooLong {
            len: encoded.len(),
            max: MAX_ENCODED_FRAME_LEN,
        });
    }
    decode_raw(&cobs_decode(encoded)?)
}

/// What the streaming decoder found between two delimiters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Decoded {
    Frame(Frame),
    /// Bytes that did not form a frame; `bytes` is how many were discarded.
    Error {
        error: DecodeError,
        bytes: usize,
    },
}

/// Splits a byte stream on `0x00` delimiters and decodes each block.
/// Resynchronises on the next delimiter after garbage or a partial frame.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    block: Vec<u8>,
    /// Bytes dropped from an over-long block (it is still one error).
    overflowed: usize,
}

impl FrameDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes, calling `sink` for every completed block.
    pub fn push(&mut self, bytes: &[u8], mut sink: impl FnMut(Decoded)) {
        for &b in bytes {
            if b != 0 {
                if self.block.len() < MAX_ENCODED_FRAME_LEN {
                    self.block.push(b);
                } else {
                    self.overflowed += 1;
                }
                continue;
            }
            if self.block.is_empty() && self.overflowed == 0 {
                continue;
            }
            let len = self.block.len() + self.overflowed;
            let result = if self.overflowed > 0 {
                Err(DecodeError::TooLong {
                    len,
                    max: MAX_ENCODED_FRAME_LEN,
                })
            } else {
                decode_frame(&self.block)
            };
            sink(match result {
                Ok(frame) => Decoded::Frame(frame),
                Err(error) => Decoded::Error { error, bytes: len },
            });
            self.block.clear();
            self.overflowed = 0;
        }
    }

    /// Bytes of a block not yet terminated.
    pub fn pending(&self) -> usize {
        self.block.len() + self.overflowed
    }
}

/// Level code for a fraction of full drive; the caller has validated it.
pub fn level_code(level: f32) -> u16 {
    (f64::from(level.clamp(0.0, 1.0)) * f64::from(LEVEL_FULL)).round() as u16
}

/// Checks `baud` against [`SUPPORTED_BAUD_RATES`].
pub fn check_baud(baud: u32) -> Result<u32, UnsupportedBaud> {
    if SUPPORTED_BAUD_RATES.contains(&baud) {
        Ok(baud)
    } else {
        Err(UnsupportedBaud { baud })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error(
    "baud rate {baud} is not supported by the LED controllers; use one of {SUPPORTED_BAUD_RATES:?}"
)]
pub struct UnsupportedBaud {
    pub baud: u32,
}

/// Nanoseconds one byte takes on the wire at `baud`.
pub fn byte_time_ns(baud: u32) -> u64 {
    (u64::from(BITS_PER_BYTE) * 1_000_000_000).div_ceil(u64::from(baud.max(1)))
}

/// Bytes a sparse step lighting `lit` channels takes inside a LOAD.
pub const fn sparse_step_bytes(lit: usize) -> usize {
    1 + ENTRY_LEN * lit
}

/// Bytes of the compact "all channels at level L" step.
pub const ALL_STEP_BYTES: usize = 3;

/// Wire bytes of one STATUS request plus its telemetry reply (one credit
/// poll). No zero-run is long enough for COBS to add
/// a byte, so this is exact.
pub const POLL_WIRE_BYTES: usize =
    (HEADER_LEN + CRC_LEN + 3) + (HEADER_LEN + TELEMETRY_LEN + CRC_LEN + 3);

/// How a bus is streamed, for the rate formulas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamShape {
    /// Most steps per LOAD frame.
    pub batch_steps: usize,
    /// Controllers the host polls in turn.
    pub controllers: usize,
    /// Steps each controller's ring holds.
    pub ring_capacity: usize,
}

impl StreamShape {
    /// The default dome's busiest bus: 58 controllers, 256-step rings,
    /// 64 steps per LOAD.
    pub const DEFAULT_DOME: Self = Self {
        batch_steps: 64,
        controllers: 58,
        ring_capacity: 256,
    };
}

/// Wire bytes per step on one bus when every step costs `step_bytes`: the
/// step, its share of its LOAD frame's overhead, and its share of the credit
/// polls (a step is loaded only once every controller confirmed it, so at
/// least one poll per controller per ring's worth of steps).
pub fn wire_bytes_per_step(step_bytes: usize, shape: StreamShape) -> f64 {
    let batch = steps_per_load(step_bytes, shape.batch_steps);
    let load = load_frame_wire_len(step_bytes * batch) as f64 / batch as f64;
    let polls = (shape.controllers * POLL_WIRE_BYTES) as f64 / shape.ring_capacity.max(1) as f64;
    load + polls
}

/// Steps of `step_bytes` one LOAD carries: `batch`, or fewer if the frame
/// would exceed [`MAX_RAW_FRAME_LEN`] or 255 steps.
pub fn steps_per_load(step_bytes: usize, batch: usize) -> usize {
    let room = (MAX_RAW_FRAME_LEN - HEADER_LEN - LOAD_HEADER_LEN - CRC_LEN) / step_bytes.max(1);
    batch.min(room).clamp(1, 255)
}

/// Highest sustained step rate on one bus at `baud` (10 bits a byte).
pub fn max_steps_per_second(baud: u32, step_bytes: usize, shape: StreamShape) -> f64 {
    f64::from(baud) / f64::from(BITS_PER_BYTE) / wire_bytes_per_step(step_bytes, shape)
}
