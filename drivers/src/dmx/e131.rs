//! ANSI E1.31 (sACN): the data packet (root, framing and DMP layers) and
//! the universe synchronization packet, encoded and decoded. Pure: no I/O.
//!
//! Byte offsets follow E1.31-2018 tables 4-1 and 4-2; `docs/protocols/dmx.md`
//! lists them.

use super::DecodeError;

/// The UDP port of E1.31.
pub const PORT: u16 = 5568;
/// Universes a data packet may carry (64214 is discovery, not data).
pub const UNIVERSES: std::ops::RangeInclusive<u16> = 1..=63999;
pub const MAX_PRIORITY: u8 = 200;
pub const DEFAULT_PRIORITY: u8 = 100;
pub const SOURCE_NAME_LEN: usize = 64;
pub const MAX_SLOTS: usize = 512;

const ACN_PACKET_IDENTIFIER: [u8; 12] = *b"ASC-E1.17\0\0\0";
const PREAMBLE_SIZE: u16 = 0x0010;
const VECTOR_ROOT_E131_DATA: u32 = 0x0000_0004;
const VECTOR_ROOT_E131_EXTENDED: u32 = 0x0000_0008;
const VECTOR_E131_DATA_PACKET: u32 = 0x0000_0002;
const VECTOR_E131_EXTENDED_SYNCHRONIZATION: u32 = 0x0000_0001;
const VECTOR_DMP_SET_PROPERTY: u8 = 0x02;
const DMP_ADDRESS_AND_DATA_TYPE: u8 = 0xa1;
const FLAGS: u16 = 0x7000;

/// Bytes before the first slot of a data packet (the start code included).
pub const DATA_HEADER_LEN: usize = 126;
/// Length of a synchronization packet.
pub const SYNC_LEN: usize = 49;

/// The framing layer's option bits.
pub mod options {
    /// For visualisers only: a receiver driving fixtures ignores the data.
    pub const PREVIEW_DATA: u8 = 0x80;
    /// The source stops sending this universe.
    pub const STREAM_TERMINATED: u8 = 0x40;
    /// Receivers act on data even when synchronization stops.
    pub const FORCE_SYNCHRONIZATION: u8 = 0x20;
}

/// An E1.31 data packet for one universe.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DataPacket {
    /// The source's component identifier (a UUID), constant per source.
    pub cid: [u8; 16],
    /// At most 63 bytes of UTF-8 (the field is null-terminated).
    pub source_name: String,
    pub priority: u8,
    /// The universe whose sync packets release this data (0: act at once).
    pub sync_address: u16,
    pub sequence: u8,
    pub options: u8,
    pub universe: u16,
    /// DMX512 start code; 0 for dimmer levels.
    pub start_code: u8,
    /// 0 to 512 slots.
    pub slots: Vec<u8>,
}

/// An E1.31 universe synchronization packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncPacket {
    pub cid: [u8; 16],
    pub sequence: u8,
    pub sync_address: u16,
}

/// Any packet this module decodes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Packet {
    Data(DataPacket),
    Sync(SyncPacket),
}

/// Why a packet cannot be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("universe {0} is outside 1..=63999")]
    Universe(u16),
    #[error("priority {0} is above 200")]
    Priority(u8),
    #[error("{0} slots; a universe has at most 512")]
    Slots(usize),
    #[error("the source name is {0} bytes of UTF-8; at most 63 fit")]
    SourceName(usize),
}

fn flags_and_length(len: usize) -> [u8; 2] {
    // Every length here is below 0x1000 (checked by the callers' bounds).
    (FLAGS | (len as u16 & 0x0fff)).to_be_bytes()
}

fn root_layer(out: &mut Vec<u8>, total_len: usize, vector: u32, cid: &[u8; 16]) {
    out.extend_from_slice(&PREAMBLE_SIZE.to_be_bytes());
    out.extend_from_slice(&0u16.to_be_bytes());
    out.extend_from_slice(&ACN_PACKET_IDENTIFIER);
    out.extend_from_slice(&flags_and_length(total_len - 16));
    out.extend_from_slice(&vector.to_be_bytes());
    out.extend_from_slice(cid);
}

impl DataPacket {
    /// Checks the fields against the standard's ranges.
    pub fn check(&self) -> Result<(), EncodeError> {
        if !UNIVERSES.contains(&self.universe) {
            return Err(EncodeError::Universe(self.universe));
        }
        if self.priority > MAX_PRIORITY {
            return Err(EncodeError::Priority(self.priority));
        }
        if self.slots.len() > MAX_SLOTS {
            return Err(EncodeError::Slots(self.slots.len()));
        }
        if self.source_name.len() >= SOURCE_NAME_LEN {
            return Err(EncodeError::SourceName(self.source_name.len()));
        }
        Ok(())
    }

    /// Appends the packet's bytes to `out` (cleared first).
    pub fn encode_into(&self, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        self.check()?;
        let total = DATA_HEADER_LEN + self.slots.len();
        out.clear();
        out.reserve(total);
        root_layer(out, total, VECTOR_ROOT_E131_DATA, &self.cid);
        // Framing layer, from octet 38.
        out.extend_from_slice(&flags_and_length(total - 38));
        out.extend_from_slice(&VECTOR_E131_DATA_PACKET.to_be_bytes());
        let mut name = [0u8; SOURCE_NAME_LEN];
        name[..self.source_name.len()].copy_from_slice(self.source_name.as_bytes());
        out.extend_from_slice(&name);
        out.push(self.priority);
        out.extend_from_slice(&self.sync_address.to_be_bytes());
        out.push(self.sequence);
        out.push(self.options);
        out.extend_from_slice(&self.universe.to_be_bytes());
        // DMP layer, from octet 115.
        out.extend_from_slice(&flags_and_length(total - 115));
        out.push(VECTOR_DMP_SET_PROPERTY);
        out.push(DMP_ADDRESS_AND_DATA_TYPE);
        out.extend_from_slice(&0u16.to_be_bytes());
        out.extend_from_slice(&1u16.to_be_bytes());
        out.extend_from_slice(&(self.slots.len() as u16 + 1).to_be_bytes());
        out.push(self.start_code);
        out.extend_from_slice(&self.slots);
        Ok(())
    }

    pub fn encode(&self) -> Result<Vec<u8>, EncodeError> {
        let mut out = Vec::new();
        self.encode_into(&mut out)?;
        Ok(out)
    }
}

impl SyncPacket {
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(SYNC_LEN);
        self.encode_into(&mut out);
        out
    }

    /// Writes the packet's bytes into `out` (cleared first).
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        out.clear();
        root_layer(out, SYNC_LEN, VECTOR_ROOT_E131_EXTENDED, &self.cid);
        out.extend_from_slice(&flags_and_length(SYNC_LEN - 38));
        out.extend_from_slice(&VECTOR_E131_EXTENDED_SYNCHRONIZATION.to_be_bytes());
        out.push(self.sequence);
        out.extend_from_slice(&self.sync_address.to_be_bytes());
        out.extend_from_slice(&[0, 0]);
    }
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// Checks a layer's flags and that its length runs exactly to the end.
fn check_pdu(b: &[u8], at: usize, layer: &'static str) -> Result<(), DecodeError> {
    let v = u16_at(b, at);
    if v & 0xf000 != FLAGS {
        return Err(DecodeError::Field {
            field: layer,
            message: format!("flags {:#x}, expected 0x7", v >> 12),
        });
    }
    let len = usize::from(v & 0x0fff);
    if len != b.len() - at {
        return Err(DecodeError::Field {
            field: layer,
            message: format!("length {len}, but {} bytes follow", b.len() - at),
        });
    }
    Ok(())
}

/// Decodes one UDP payload. Never panics, whatever the bytes.
pub fn decode(b: &[u8]) -> Result<Packet, DecodeError> {
    if b.len() < SYNC_LEN {
        return Err(DecodeError::Short {
            len: b.len(),
            need: SYNC_LEN,
        });
    }
    if u16_at(b, 0) != PREAMBLE_SIZE || u16_at(b, 2) != 0 || b[4..16] != ACN_PACKET_IDENTIFIER {
        return Err(DecodeError::NotThisProtocol("E1.31"));
    }
    check_pdu(b, 16, "root layer")?;
    let mut cid = [0u8; 16];
    cid.copy_from_slice(&b[22..38]);
    check_pdu(b, 38, "framing layer")?;
    match (u32_at(b, 18), u32_at(b, 40)) {
        (VECTOR_ROOT_E131_EXTENDED, VECTOR_E131_EXTENDED_SYNCHRONIZATION) => {
            if b.len() != SYNC_LEN {
                return Err(DecodeError::Field {
                    field: "sync packet",
                    message: format!("{} bytes, expected {SYNC_LEN}", b.len()),
                });
            }
            Ok(Packet::Sync(SyncPacket {
                cid,
                sequence: b[44],
                sync_address: u16_at(b, 45),
            }))
        }
        (VECTOR_ROOT_E131_DATA, VECTOR_E131_DATA_PACKET) => decode_data(b, cid).map(Packet::Data),
        (root, framing) => Err(DecodeError::Field {
            field: "vector",
            message: format!("root {root:#x} with framing {framing:#x} is not data or sync"),
        }),
    }
}

fn decode_data(b: &[u8], cid: [u8; 16]) -> Result<DataPacket, DecodeError> {
    if b.len() < DATA_HEADER_LEN {
        return Err(DecodeError::Short {
            len: b.len(),
            need: DATA_HEADER_LEN,
        });
    }
    let field = |field: &'static str, message: String| DecodeError::Field { field, message };
    let name_bytes = &b[44..108];
    let name_end = name_bytes
        .iter()
        .position(|c| *c == 0)
        .ok_or_else(|| field("source_name", "not null-terminated".into()))?;
    let source_name = std::str::from_utf8(&name_bytes[..name_end])
        .map_err(|e| field("source_name", e.to_string()))?
        .to_owned();
    let priority = b[108];
    if priority > MAX_PRIORITY {
        return Err(field("priority", format!("{priority} is above 200")));
    }
    let universe = u16_at(b, 113);
    if !UNIVERSES.contains(&universe) {
        return Err(field(
            "universe",
            format!("{universe} is outside 1..=63999"),
        ));
    }
    check_pdu(b, 115, "DMP layer")?;
    if b[117] != VECTOR_DMP_SET_PROPERTY || b[118] != DMP_ADDRESS_AND_DATA_TYPE {
        return Err(field("DMP vector", format!("{:#x} {:#x}", b[117], b[118])));
    }
    if u16_at(b, 119) != 0 || u16_at(b, 121) != 1 {
        return Err(field("DMP address", "first 0, increment 1 expected".into()));
    }
    let count = usize::from(u16_at(b, 123));
    if count == 0 || count > MAX_SLOTS + 1 || count != b.len() - 125 {
        return Err(field(
            "property value count",
            format!("{count} for {} bytes of values", b.len() - 125),
        ));
    }
    Ok(DataPacket {
        cid,
        source_name,
        priority,
        sync_address: u16_at(b, 109),
        sequence: b[111],
        options: b[112],
        universe,
        start_code: b[125],
        slots: b[126..].to_vec(),
    })
}

/// Whether a packet with sequence `new` follows `last` for the same
/// universe (E1.31 6.7.2: a step of 0 to -19 is out of order).
pub fn sequence_is_new(last: u8, new: u8) -> bool {
    let diff = new.wrapping_sub(last) as i8;
    !(-19..=0).contains(&diff)
}
