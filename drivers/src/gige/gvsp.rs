//! GVSP (GigE Vision Streaming Protocol): pure encode/decode.
//!
//! Standard header (8 bytes): status u16, block id u16, then one byte of
//! `EI flag (0x80) | packet format` and a 24-bit packet id. Extended-id
//! header (20 bytes): status u16, flags u16, `0x80 | format`, 3 reserved
//! bytes, block id u64, packet id u32. The leader of an image block carries
//! timestamp, pixel format and geometry; the trailer the payload type and
//! the image height. Layouts as Aravis implements them (`arvgvspprivate.h`).

use thiserror::Error;

pub const HEADER_LEN: usize = 8;
pub const EXTENDED_HEADER_LEN: usize = 20;
/// IP (20) + UDP (8) + GVSP header (8): what SCPS includes besides data.
pub const PACKET_OVERHEAD: usize = 36;
pub const IMAGE_LEADER_LEN: usize = 36;
pub const TRAILER_LEN: usize = 8;
pub const PAYLOAD_TYPE_IMAGE: u16 = 0x0001;
const EXTENDED_ID_FLAG: u8 = 0x80;

pub mod format {
    pub const LEADER: u8 = 1;
    pub const TRAILER: u8 = 2;
    pub const PAYLOAD: u8 = 3;
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GvspError {
    #[error("GVSP packet of {len} bytes is shorter than its {needed}-byte minimum")]
    Truncated { len: usize, needed: usize },
    #[error("GVSP packet format {format} is not leader (1), trailer (2) or payload (3)")]
    UnknownFormat { format: u8 },
    #[error("GVSP payload type 0x{payload_type:04x} is not image (0x0001)")]
    UnsupportedPayloadType { payload_type: u16 },
    #[error("GVSP output buffer of {len} bytes cannot hold a {needed}-byte packet")]
    BufferTooSmall { len: usize, needed: usize },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GvspHeader {
    pub status: u16,
    pub block_id: u64,
    pub packet_id: u32,
    pub extended_ids: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageLeader {
    pub timestamp: u64,
    pub pixel_format: u32,
    pub width: u32,
    pub height: u32,
    pub x_offset: u32,
    pub y_offset: u32,
    pub x_padding: u16,
    pub y_padding: u16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Trailer {
    pub payload_type: u16,
    pub size_y: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GvspPacket<'a> {
    Leader(GvspHeader, ImageLeader),
    Payload(GvspHeader, &'a [u8]),
    Trailer(GvspHeader, Trailer),
}

impl GvspPacket<'_> {
    pub fn header(&self) -> GvspHeader {
        match self {
            GvspPacket::Leader(h, _) | GvspPacket::Payload(h, _) | GvspPacket::Trailer(h, _) => *h,
        }
    }
}

fn be16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}
fn be32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// Decodes one GVSP datagram.
pub fn decode(bytes: &[u8]) -> Result<GvspPacket<'_>, GvspError> {
    if bytes.len() < HEADER_LEN {
        return Err(GvspError::Truncated {
            len: bytes.len(),
            needed: HEADER_LEN,
        });
    }
    let status = be16(bytes, 0);
    let infos = bytes[4];
    let extended_ids = infos & EXTENDED_ID_FLAG != 0;
    let format = infos & 0x0F;
    let (header, body) = if extended_ids {
        if bytes.len() < EXTENDED_HEADER_LEN {
            return Err(GvspError::Truncated {
                len: bytes.len(),
                needed: EXTENDED_HEADER_LEN,
            });
        }
        let block_id = (u64::from(be32(bytes, 8)) << 32) | u64::from(be32(bytes, 12));
        (
            GvspHeader {
                status,
                block_id,
                packet_id: be32(bytes, 16),
                extended_ids,
            },
            &bytes[EXTENDED_HEADER_LEN..],
        )
    } else {
        (
            GvspHeader {
                status,
                block_id: u64::from(be16(bytes, 2)),
                packet_id: be32(bytes, 4) & 0x00FF_FFFF,
                extended_ids,
            },
            &bytes[HEADER_LEN..],
        )
    };
    let truncated = |needed| GvspError::Truncated {
        len: bytes.len(),
        needed,
    };
    let head_len = bytes.len() - body.len();
    match format {
        format::LEADER => {
            if body.len() < 4 {
                return Err(truncated(head_len + 4));
            }
            let payload_type = be16(body, 2);
            if payload_type != PAYLOAD_TYPE_IMAGE {
                return Err(GvspError::UnsupportedPayloadType { payload_type });
            }
            if body.len() < IMAGE_LEADER_LEN {
                return Err(truncated(head_len + IMAGE_LEADER_LEN));
            }
            Ok(GvspPacket::Leader(
                header,
                ImageLeader {
                    timestamp: (u64::from(be32(body, 4)) << 32) | u64::from(be32(body, 8)),
                    pixel_format: be32(body, 12),
                    width: be32(body, 16),
                    height: be32(body, 20),
                    x_offset: be32(body, 24),
                    y_offset: be32(body, 28),
                    x_padding: be16(body, 32),
                    y_padding: be16(body, 34),
                },
            ))
        }
        format::PAYLOAD => Ok(GvspPacket::Payload(header, body)),
        format::TRAILER => {
            if body.len() < 4 {
                return Err(truncated(head_len + 4));
            }
            let payload_type = be16(body, 2);
            // The image trailer's size_y is optional for other payload types.
            let size_y = if body.len() >= TRAILER_LEN {
                be32(body, 4)
            } else {
                0
            };
            Ok(GvspPacket::Trailer(
                header,
                Trailer {
                    payload_type,
                    size_y,
                },
            ))
        }
        format => Err(GvspError::UnknownFormat { format }),
    }
}

fn put_header(out: &mut Vec<u8>, h: &GvspHeader, format: u8) {
    out.clear();
    out.extend_from_slice(&h.status.to_be_bytes());
    if h.extended_ids {
        out.extend_from_slice(&0u16.to_be_bytes());
        out.push(EXTENDED_ID_FLAG | format);
        out.extend_from_slice(&[0, 0, 0]);
        out.extend_from_slice(&h.block_id.to_be_bytes());
        out.extend_from_slice(&h.packet_id.to_be_bytes());
    } else {
        out.extend_from_slice(&(h.block_id as u16).to_be_bytes());
        let infos = (u32::from(format) << 24) | (h.packet_id & 0x00FF_FFFF);
        out.extend_from_slice(&infos.to_be_bytes());
    }
}

/// Encodes an image leader into `out` (cleared first).
pub fn encode_leader(h: &GvspHeader, l: &ImageLeader, out: &mut Vec<u8>) {
    put_header(out, h, format::LEADER);
    out.extend_from_slice(&0u16.to_be_bytes());
    out.extend_from_slice(&PAYLOAD_TYPE_IMAGE.to_be_bytes());
    out.extend_from_slice(&((l.timestamp >> 32) as u32).to_be_bytes());
    out.extend_from_slice(&(l.timestamp as u32).to_be_bytes());
    for v in [l.pixel_format, l.width, l.height, l.x_offset, l.y_offset] {
        out.extend_from_slice(&v.to_be_bytes());
    }
    out.extend_from_slice(&l.x_padding.to_be_bytes());
    out.extend_from_slice(&l.y_padding.to_be_bytes());
}

/// Encodes a payload packet into `out` (cleared first).
pub fn encode_payload(h: &GvspHeader, data: &[u8], out: &mut Vec<u8>) {
    put_header(out, h, format::PAYLOAD);
    out.extend_from_slice(data);
}

/// Encodes an image trailer into `out` (cleared first).
pub fn encode_trailer(h: &GvspHeader, t: &Trailer, out: &mut Vec<u8>) {
    put_header(out, h, format::TRAILER);
    out.extend_from_slice(&0u16.to_be_bytes());
    out.extend_from_slice(&t.payload_type.to_be_bytes());
    out.extend_from_slice(&t.size_y.to_be_bytes());
}
