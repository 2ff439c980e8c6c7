//! GenCP over USB3 Vision: the control channel's command and acknowledge
//! packets (READMEM, WRITEMEM, PENDING). Pure encode/decode, little-endian.
//!
//! Packet = 12-byte prefix + SCD (command-specific data):
//! `magic u32 | flags-or-status u16 | command id u16 | scd length u16 | request id u16`.

use thiserror::Error;

/// `U3VC` read as a little-endian u32.
pub const PREFIX_MAGIC: u32 = 0x4356_3355;
/// Bytes in the common prefix of every command and acknowledge.
pub const PREFIX_LEN: usize = 12;
/// Bytes in a READMEM command: prefix + address u64 + reserved u16 + length u16.
pub const READMEM_CMD_LEN: usize = PREFIX_LEN + 12;
/// Bytes in a WRITEMEM command before its data: prefix + address u64.
pub const WRITEMEM_CMD_HEADER_LEN: usize = PREFIX_LEN + 8;

pub const READMEM_CMD: u16 = 0x0800;
pub const READMEM_ACK: u16 = 0x0801;
pub const WRITEMEM_CMD: u16 = 0x0802;
pub const WRITEMEM_ACK: u16 = 0x0803;
pub const PENDING_ACK: u16 = 0x0805;

/// Command flag: the device must acknowledge.
pub const FLAG_REQUEST_ACK: u16 = 0x4000;

/// An acknowledge's status code (GenCP namespace `0x8xxx`, U3V `0xAxxx`).
/// Unknown codes are kept as they are: a device may define its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Status(pub u16);

impl Status {
    pub const SUCCESS: Status = Status(0x0000);
    pub const NOT_IMPLEMENTED: Status = Status(0x8001);
    pub const INVALID_PARAMETER: Status = Status(0x8002);
    pub const INVALID_ADDRESS: Status = Status(0x8003);
    pub const WRITE_PROTECT: Status = Status(0x8004);
    pub const BAD_ALIGNMENT: Status = Status(0x8005);
    pub const ACCESS_DENIED: Status = Status(0x8006);
    pub const BUSY: Status = Status(0x8007);
    pub const MSG_TIMEOUT: Status = Status(0x800B);
    pub const INVALID_HEADER: Status = Status(0x800E);
    pub const WRONG_CONFIG: Status = Status(0x800F);
    pub const GENERIC_ERROR: Status = Status(0x8FFF);
    pub const RESEND_NOT_SUPPORTED: Status = Status(0xA001);
    pub const STREAM_ENDPOINT_HALTED: Status = Status(0xA002);
    pub const PAYLOAD_SIZE_NOT_ALIGNED: Status = Status(0xA003);
    pub const INVALID_SI_STATE: Status = Status(0xA004);
    pub const EVENT_ENDPOINT_HALTED: Status = Status(0xA005);

    pub fn is_success(self) -> bool {
        self == Self::SUCCESS
    }

    /// A name for logs and error messages.
    pub fn name(self) -> &'static str {
        match self.0 {
            0x0000 => "success",
            0x8001 => "not implemented",
            0x8002 => "invalid parameter",
            0x8003 => "invalid address",
            0x8004 => "write protect",
            0x8005 => "bad alignment",
            0x8006 => "access denied",
            0x8007 => "busy",
            0x800B => "message timeout",
            0x800E => "invalid header",
            0x800F => "wrong config",
            0x8FFF => "generic error",
            0xA001 => "resend not supported",
            0xA002 => "stream endpoint halted",
            0xA003 => "payload size not aligned",
            0xA004 => "invalid SI state",
            0xA005 => "event endpoint halted",
            _ => "device-specific status",
        }
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#06x} ({})", self.0, self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GenCpError {
    #[error("GenCP packet truncated: {got} bytes, need at least {needed}")]
    Truncated { needed: usize, got: usize },
    #[error("GenCP prefix magic {found:#010x}, expected {PREFIX_MAGIC:#010x} (U3VC)")]
    BadMagic { found: u32 },
    #[error("GenCP command id {id:#06x} is not one we implement")]
    UnknownCommand { id: u16 },
    #[error("GenCP SCD length {declared} exceeds the {available} bytes after the prefix")]
    ScdLength { declared: usize, available: usize },
    #[error("GenCP {what} SCD is {got} bytes, expected {expected}")]
    ScdSize {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("GenCP WRITEMEM data of {len} bytes exceeds the u16 SCD length limit")]
    TooLong { len: usize },
}

/// A decoded acknowledge, borrowing its data from the packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack<'a> {
    pub status: Status,
    pub request_id: u16,
    pub kind: AckKind<'a>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AckKind<'a> {
    /// READMEM_ACK: the bytes read (empty when the status is an error).
    ReadMem { data: &'a [u8] },
    /// WRITEMEM_ACK: how many bytes the device wrote.
    WriteMem { length_written: u16 },
    /// PENDING_ACK: the device needs up to `timeout_ms` more to answer.
    Pending { timeout_ms: u16 },
}

/// A decoded command (the device side; used by the simulator).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Command<'a> {
    pub flags: u16,
    pub request_id: u16,
    pub kind: CommandKind<'a>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandKind<'a> {
    ReadMem { address: u64, length: u16 },
    WriteMem { address: u64, data: &'a [u8] },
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

/// Splits a packet into (word at offset 4, command id, request id, scd).
fn split_prefix(packet: &[u8]) -> Result<(u16, u16, u16, &[u8]), GenCpError> {
    if packet.len() < PREFIX_LEN {
        return Err(GenCpError::Truncated {
            needed: PREFIX_LEN,
            got: packet.len(),
        });
    }
    let magic = u32_at(packet, 0);
    if magic != PREFIX_MAGIC {
        return Err(GenCpError::BadMagic { found: magic });
    }
    let word = u16_at(packet, 4);
    let id = u16_at(packet, 6);
    let scd_len = usize::from(u16_at(packet, 8));
    let request_id = u16_at(packet, 10);
    let rest = &packet[PREFIX_LEN..];
    if scd_len > rest.len() {
        return Err(GenCpError::ScdLength {
            declared: scd_len,
            available: rest.len(),
        });
    }
    Ok((word, id, request_id, &rest[..scd_len]))
}

fn put_prefix(out: &mut Vec<u8>, word: u16, id: u16, scd_len: u16, request_id: u16) {
    out.extend_from_slice(&PREFIX_MAGIC.to_le_bytes());
    out.extend_from_slice(&word.to_le_bytes());
    out.extend_from_slice(&id.to_le_bytes());
    out.extend_from_slice(&scd_len.to_le_bytes());
    out.extend_from_slice(&request_id.to_le_bytes());
}

/// Appends a READMEM command to `out`.
pub fn encode_read_mem(out: &mut Vec<u8>, request_id: u16, address: u64, length: u16) {
    put_prefix(out, FLAG_REQUEST_ACK, READMEM_CMD, 12, request_id);
    out.extend_from_slice(&address.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&length.to_le_bytes());
}

/// Appends a WRITEMEM command to `out`.
pub fn encode_write_mem(
    out: &mut Vec<u8>,
    request_id: u16,
    address: u64,
    data: &[u8],
) -> Result<(), GenCpError> {
    let scd_len =
        u16::try_from(data.len() + 8).map_err(|_| GenCpError::TooLong { len: data.len() })?;
    put_prefix(out, FLAG_REQUEST_ACK, WRITEMEM_CMD, scd_len, request_id);
    out.extend_from_slice(&address.to_le_bytes());
    out.extend_from_slice(data);
    Ok(())
}

/// Decodes a command (device side).
pub fn decode_command(packet: &[u8]) -> Result<Command<'_>, GenCpError> {
    let (flags, id, request_id, scd) = split_prefix(packet)?;
    let kind = match id {
        READMEM_CMD => {
            if scd.len() != 12 {
                return Err(GenCpError::ScdSize {
                    what: "READMEM command",
                    expected: 12,
                    got: scd.len(),
                });
            }
            CommandKind::ReadMem {
                address: u64_at(scd, 0),
                length: u16_at(scd, 10),
            }
        }
        WRITEMEM_CMD => {
            if scd.len() < 8 {
                return Err(GenCpError::ScdSize {
                    what: "WRITEMEM command",
                    expected: 8,
                    got: scd.len(),
                });
            }
            CommandKind::WriteMem {
                address: u64_at(scd, 0),
                data: &scd[8..],
            }
        }
        other => return Err(GenCpError::UnknownCommand { id: other }),
    };
    Ok(Command {
        flags,
        request_id,
        kind,
    })
}

/// Decodes an acknowledge (host side). Never panics on any input.
pub fn decode_ack(packet: &[u8]) -> Result<Ack<'_>, GenCpError> {
    let (status, id, request_id, scd) = split_prefix(packet)?;
    let status = Status(status);
    let kind = match id {
        READMEM_ACK => AckKind::ReadMem { data: scd },
        WRITEMEM_ACK => {
            // A failed WRITEMEM may carry no SCD at all.
            if scd.is_empty() && !status.is_success() {
                AckKind::WriteMem { length_written: 0 }
            } else if scd.len() != 4 {
                return Err(GenCpError::ScdSize {
                    what: "WRITEMEM ack",
                    expected: 4,
                    got: scd.len(),
                });
            } else {
                AckKind::WriteMem {
                    length_written: u16_at(scd, 2),
                }
            }
        }
        PENDING_ACK => {
            if scd.len() != 4 {
                return Err(GenCpError::ScdSize {
                    what: "PENDING ack",
                    expected: 4,
                    got: scd.len(),
                });
            }
            AckKind::Pending {
                timeout_ms: u16_at(scd, 2),
            }
        }
        other => return Err(GenCpError::UnknownCommand { id: other }),
    };
    Ok(Ack {
        status,
        request_id,
        kind,
    })
}

/// Appends an acknowledge to `out` (device side).
pub fn encode_ack(out: &mut Vec<u8>, ack: &Ack<'_>) -> Result<(), GenCpError> {
    match ack.kind {
        AckKind::ReadMem { data } => {
            let len =
                u16::try_from(data.len()).map_err(|_| GenCpError::TooLong { len: data.len() })?;
            put_prefix(out, ack.status.0, READMEM_ACK, len, ack.request_id);
            out.extend_from_slice(data);
        }
        AckKind::WriteMem { length_written } => {
            put_prefix(out, ack.status.0, WRITEMEM_ACK, 4, ack.request_id);
            out.extend_from_slice(&0u16.to_le_bytes());
            out.extend_from_slice(&length_written.to_le_bytes());
        }
        AckKind::Pending { timeout_ms } => {
            put_prefix(out, ack.status.0, PENDING_ACK, 4, ack.request_id);
            out.extend_from_slice(&0u16.to_le_bytes());
            out.extend_from_slice(&timeout_ms.to_le_bytes());
        }
    }
    Ok(())
}

/// The next request id: wraps past 0xFFFF to 1, because 0 is reserved
/// (Aravis and cameleon both skip it).
pub fn next_request_id(id: u16) -> u16 {
    if id == u16::MAX { 1 } else { id + 1 }
}
