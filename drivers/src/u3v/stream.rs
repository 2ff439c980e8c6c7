//! The USB3 Vision stream channel: leader (`U3VL`), payload transfers,
//! trailer (`U3VT`). Pure decode/encode, little-endian.
//!
//! Both leader and trailer start with the same 16-byte header:
//! `magic u32 | reserved u16 | size u16 | block id u64`.

use thiserror::Error;

/// `U3VL` read as a little-endian u32.
pub const LEADER_MAGIC: u32 = 0x4C56_3355;
/// `U3VT` read as a little-endian u32.
pub const TRAILER_MAGIC: u32 = 0x5456_3355;
/// Leader size for the image payload types (0x0001 and 0x4001).
pub const IMAGE_LEADER_LEN: usize = 52;
/// Trailer size for the image payload type (0x0001).
pub const IMAGE_TRAILER_LEN: usize = 32;
/// Trailer size for image-extended-chunk (0x4001): adds the chunk layout id.
pub const CHUNK_TRAILER_LEN: usize = 36;
/// The generic header shared by leader and trailer.
pub const GENERIC_HEADER_LEN: usize = 16;
/// Generic leader = header + reserved u16 + payload type u16.
pub const GENERIC_LEADER_LEN: usize = 20;
/// Generic trailer = header + status u16 + reserved u16 + valid payload size u64.
pub const GENERIC_TRAILER_LEN: usize = 28;

/// Leader payload types.
pub const PAYLOAD_TYPE_IMAGE: u16 = 0x0001;
pub const PAYLOAD_TYPE_IMAGE_EXTENDED_CHUNK: u16 = 0x4001;
pub const PAYLOAD_TYPE_CHUNK: u16 = 0x4000;

/// Trailer payload status (U3V namespace). Unknown codes are kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PayloadStatus(pub u16);

impl PayloadStatus {
    pub const SUCCESS: PayloadStatus = PayloadStatus(0x0000);
    pub const DATA_DISCARDED: PayloadStatus = PayloadStatus(0xA100);
    pub const DATA_OVERRUN: PayloadStatus = PayloadStatus(0xA101);
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum StreamDecodeError {
    #[error("U3V {what} truncated: {got} bytes, need at least {needed}")]
    Truncated {
        what: &'static str,
        needed: usize,
        got: usize,
    },
    #[error("U3V {what} magic {found:#010x}, expected {expected:#010x}")]
    BadMagic {
        what: &'static str,
        found: u32,
        expected: u32,
    },
    #[error("U3V {what} declares size {declared} but the transfer has {got} bytes")]
    SizeMismatch {
        what: &'static str,
        declared: usize,
        got: usize,
    },
    #[error("U3V leader payload type {payload_type:#06x} is not an image type we implement")]
    UnsupportedPayloadType { payload_type: u16 },
}

/// An image leader (payload type 0x0001 or 0x4001).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Leader {
    pub size: u16,
    pub block_id: u64,
    pub payload_type: u16,
    /// Device ticks (see ABRM timestamp increment for their length).
    pub timestamp: u64,
    pub pixel_format: u32,
    pub width: u32,
    pub height: u32,
    pub x_offset: u32,
    pub y_offset: u32,
    pub x_padding: u16,
}

/// A trailer; `size_y` is present in image trailers, `chunk_layout_id` in
/// image-extended-chunk trailers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Trailer {
    pub size: u16,
    pub block_id: u64,
    pub status: PayloadStatus,
    pub valid_payload_size: u64,
    pub size_y: Option<u32>,
    pub chunk_layout_id: Option<u32>,
}

/// What a stream transfer is, judged by its magic and declared size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PacketKind {
    Leader,
    Trailer,
    Data,
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}
fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Classifies one bulk transfer. A transfer is a leader or trailer only when
/// its magic matches *and* its declared size equals the transfer length, so
/// payload bytes that happen to start with `U3VL` are not mistaken for one.
pub fn classify(transfer: &[u8]) -> PacketKind {
    if transfer.len() < GENERIC_HEADER_LEN {
        return PacketKind::Data;
    }
    let declared = usize::from(u16_at(transfer, 6));
    if declared != transfer.len() {
        return PacketKind::Data;
    }
    match u32_at(transfer, 0) {
        LEADER_MAGIC if declared >= GENERIC_LEADER_LEN => PacketKind::Leader,
        TRAILER_MAGIC if declared >= GENERIC_TRAILER_LEN => PacketKind::Trailer,
        _ => PacketKind::Data,
    }
}

fn check_header(
    b: &[u8],
    what: &'static str,
    magic: u32,
    min_len: usize,
) -> Result<usize, StreamDecodeError> {
    if b.len() < min_len {
        return Err(StreamDecodeError::Truncated {
            what,
            needed: min_len,
            got: b.len(),
        });
    }
    let found = u32_at(b, 0);
    if found != magic {
        return Err(StreamDecodeError::BadMagic {
            what,
            found,
            expected: magic,
        });
    }
    let declared = usize::from(u16_at(b, 6));
    if declared < min_len || declared > b.len() {
        return Err(StreamDecodeError::SizeMismatch {
            what,
            declared,
            got: b.len(),
        });
    }
    Ok(declared)
}

/// Decodes an image leader. Never panics on any input.
pub fn decode_leader(b: &[u8]) -> Result<Leader, StreamDecodeError> {
    check_header(b, "leader", LEADER_MAGIC, GENERIC_LEADER_LEN)?;
    let payload_type = u16_at(b, 18);
    if payload_type != PAYLOAD_TYPE_IMAGE && payload_type != PAYLOAD_TYPE_IMAGE_EXTENDED_CHUNK {
        return Err(StreamDecodeError::UnsupportedPayloadType { payload_type });
    }
    let size = check_header(b, "image leader", LEADER_MAGIC, IMAGE_LEADER_LEN)?;
    Ok(Leader {
        size: size as u16,
        block_id: u64_at(b, 8),
        payload_type,
        timestamp: u64_at(b, 20),
        pixel_format: u32_at(b, 28),
        width: u32_at(b, 32),
        height: u32_at(b, 36),
        x_offset: u32_at(b, 40),
        y_offset: u32_at(b, 44),
        x_padding: u16_at(b, 48),
    })
}

/// Decodes a trailer. Never panics on any input.
pub fn decode_trailer(b: &[u8]) -> Result<Trailer, StreamDecodeError> {
    let size = check_header(b, "trailer", TRAILER_MAGIC, GENERIC_TRAILER_LEN)?;
    Ok(Trailer {
        size: size as u16,
        block_id: u64_at(b, 8),
        status: PayloadStatus(u16_at(b, 16)),
        valid_payload_size: u64_at(b, 20),
        size_y: (size >= IMAGE_TRAILER_LEN).then(|| u32_at(b, 28)),
        chunk_layout_id: (size >= CHUNK_TRAILER_LEN).then(|| u32_at(b, 32)),
    })
}

/// Encodes an image leader into its 52 bytes.
pub fn encode_leader(l: &Leader) -> [u8; IMAGE_LEADER_LEN] {
    let mut b = [0u8; IMAGE_LEADER_LEN];
    b[0..4].copy_from_slice(&LEADER_MAGIC.to_le_bytes());
    b[6..8].copy_from_slice(&(IMAGE_LEADER_LEN as u16).to_le_bytes());
    b[8..16].copy_from_slice(&l.block_id.to_le_bytes());
    b[18..20].copy_from_slice(&l.payload_type.to_le_bytes());
    b[20..28].copy_from_slice(&l.timestamp.to_le_bytes());
    b[28..32].copy_from_slice(&l.pixel_format.to_le_bytes());
    b[32..36].copy_from_slice(&l.width.to_le_bytes());
    b[36..40].copy_from_slice(&l.height.to_le_bytes());
    b[40..44].copy_from_slice(&l.x_offset.to_le_bytes());
    b[44..48].copy_from_slice(&l.y_offset.to_le_bytes());
    b[48..50].copy_from_slice(&l.x_padding.to_le_bytes());
    b
}

/// Encodes a trailer: 32 bytes, or 36 when it carries a chunk layout id.
pub fn encode_trailer(t: &Trailer, out: &mut Vec<u8>) {
    let len = if t.chunk_layout_id.is_some() {
        CHUNK_TRAILER_LEN
    } else {
        IMAGE_TRAILER_LEN
    };
    out.extend_from_slice(&TRAILER_MAGIC.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&(len as u16).to_le_bytes());
    out.extend_from_slice(&t.block_id.to_le_bytes());
    out.extend_from_slice(&t.status.0.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&t.valid_payload_size.to_le_bytes());
    out.extend_from_slice(&t.size_y.unwrap_or(0).to_le_bytes());
    if let Some(id) = t.chunk_layout_id {
        out.extend_from_slice(&id.to_le_bytes());
    }
}

/// One chunk found by walking a chunk payload from its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Chunk<'a> {
    pub id: u32,
    pub data: &'a [u8],
}

/// Walks GenICam chunk data backwards: each chunk is `data | id u32 | length
/// u32` with the tag at its end (little-endian on U3V). Stops, without
/// panicking, at the first tag that does not fit.
pub fn chunks(payload: &[u8]) -> impl Iterator<Item = Chunk<'_>> {
    let mut end = payload.len();
    std::iter::from_fn(move || {
        if end < 8 {
            return None;
        }
        let tag = &payload[end - 8..end];
        let id = u32_at(tag, 0);
        let len = u32_at(tag, 4) as usize;
        let data_end = end - 8;
        let start = data_end.checked_sub(len)?;
        let chunk = Chunk {
            id,
            data: &payload[start..data_end],
        };
        end = start;
        Some(chunk)
    })
}
