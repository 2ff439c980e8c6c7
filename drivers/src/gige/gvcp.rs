//! GVCP (GigE Vision Control Protocol, UDP 3956): pure encode/decode.
//!
//! Every field is big-endian. A command is an 8-byte header (key 0x42,
//! flags, command code, payload length, request id) and a payload; an ack
//! is an 8-byte header (status, answer code, payload length, ack id, which
//! echoes the request id) and a payload. Layouts follow the GigE Vision
//! spec as Aravis implements it (`arvgvcpprivate.h`).

use thiserror::Error;

pub const GVCP_PORT: u16 = 3956;
pub const COMMAND_KEY: u8 = 0x42;
pub const HEADER_LEN: usize = 8;
/// The flag asking the device for an acknowledge.
pub const FLAG_ACK_REQUIRED: u8 = 0x01;
/// DISCOVERY and FORCEIP: the device may broadcast its acknowledge (it may
/// sit on another subnet than the host).
pub const FLAG_ALLOW_BROADCAST_ACK: u8 = 0x10;
/// Bytes of a FORCEIP command's payload.
pub const FORCEIP_LEN: usize = 56;
/// PACKETRESEND flag: the command carries 64-bit block and 32-bit packet ids.
pub const FLAG_EXTENDED_IDS: u8 = 0x10;
/// The largest READMEM/WRITEMEM data a client sends in one command (Aravis's
/// limit; the spec caps GVCP packets at 576 bytes).
pub const MAX_MEMORY_CHUNK: usize = 512;
/// Bytes of bootstrap registers a discovery ack carries.
pub const DISCOVERY_DATA_LEN: usize = 0xF8;
/// ACTION_CMD flag: the command carries a 64-bit `action_time` and the
/// device fires at that time of its PTP clock instead of on arrival.
pub const FLAG_SCHEDULED_ACTION: u8 = 0x80;
/// Bytes of an ACTION_CMD payload: device key, group key, group mask.
pub const ACTION_LEN: usize = 12;
/// Bytes of a scheduled ACTION_CMD payload: the above and `action_time`.
pub const SCHEDULED_ACTION_LEN: usize = 20;

pub mod code {
    pub const DISCOVERY_CMD: u16 = 0x0002;
    pub const DISCOVERY_ACK: u16 = 0x0003;
    pub const FORCEIP_CMD: u16 = 0x0004;
    pub const FORCEIP_ACK: u16 = 0x0005;
    pub const PACKETRESEND_CMD: u16 = 0x0040;
    pub const READREG_CMD: u16 = 0x0080;
    pub const READREG_ACK: u16 = 0x0081;
    pub const WRITEREG_CMD: u16 = 0x0082;
    pub const WRITEREG_ACK: u16 = 0x0083;
    pub const READMEM_CMD: u16 = 0x0084;
    pub const READMEM_ACK: u16 = 0x0085;
    pub const WRITEMEM_CMD: u16 = 0x0086;
    pub const WRITEMEM_ACK: u16 = 0x0087;
    pub const PENDING_ACK: u16 = 0x0089;
    pub const ACTION_CMD: u16 = 0x0100;
    pub const ACTION_ACK: u16 = 0x0101;
}

/// GVCP status codes (the ack header's first field).
pub mod status {
    pub const SUCCESS: u16 = 0x0000;
    pub const NOT_IMPLEMENTED: u16 = 0x8001;
    pub const INVALID_PARAMETER: u16 = 0x8002;
    pub const INVALID_ADDRESS: u16 = 0x8003;
    pub const WRITE_PROTECT: u16 = 0x8004;
    pub const BAD_ALIGNMENT: u16 = 0x8005;
    pub const ACCESS_DENIED: u16 = 0x8006;
    pub const BUSY: u16 = 0x8007;
    /// A scheduled action reached a device with no reference (PTP) time.
    pub const NO_REF_TIME: u16 = 0x8013;
    /// The device's scheduled-action queue is full.
    pub const OVERFLOW: u16 = 0x8015;
    /// A scheduled action's time had already passed on arrival.
    pub const ACTION_LATE: u16 = 0x8016;
    pub const ERROR: u16 = 0x8FFF;
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GvcpError {
    #[error("GVCP packet of {len} bytes is shorter than its {needed}-byte minimum")]
    Truncated { len: usize, needed: usize },
    #[error("GVCP command key 0x{key:02x} is not 0x42")]
    BadKey { key: u8 },
    #[error("GVCP header says {declared} payload bytes but {actual} follow")]
    LengthMismatch { declared: usize, actual: usize },
    #[error("GVCP code 0x{code:04x} is not one this implementation knows")]
    UnknownCode { code: u16 },
    #[error("GVCP {what} payload of {len} bytes is malformed")]
    BadPayload { what: &'static str, len: usize },
    #[error("GVCP payload of {len} bytes exceeds the {max}-byte limit")]
    TooLong { len: usize, max: usize },
}

/// A GVCP command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    Discovery,
    /// Give the device with `mac` a static address (0.0.0.0: restart its
    /// IP configuration).
    ForceIp(ForceIp),
    ReadReg {
        addresses: Vec<u32>,
    },
    WriteReg {
        writes: Vec<(u32, u32)>,
    },
    ReadMem {
        address: u32,
        count: u16,
    },
    WriteMem {
        address: u32,
        data: Vec<u8>,
    },
    PacketResend(PacketResend),
    Action(ActionCommand),
}

/// ACTION_CMD: every device whose action device key equals `device_key`,
/// and one of whose action groups has `group_key` and a mask sharing a bit
/// with `group_mask`, fires that action signal; at PTP time
/// `action_time_ns` when it is given (a scheduled action), else on arrival.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActionCommand {
    pub device_key: u32,
    pub group_key: u32,
    pub group_mask: u32,
    pub action_time_ns: Option<u64>,
}

/// FORCEIP: the device with this MAC takes this address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ForceIp {
    pub mac: [u8; 6],
    pub ip: [u8; 4],
    pub subnet_mask: [u8; 4],
    pub gateway: [u8; 4],
}

/// A request to resend packets `first_packet..=last_packet` of a block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacketResend {
    pub stream_channel: u16,
    pub block_id: u64,
    pub first_packet: u32,
    pub last_packet: u32,
    /// 64-bit block id / 32-bit packet id form (flag 0x10).
    pub extended_ids: bool,
}

/// A decoded command with its header fields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CommandPacket {
    pub flags: u8,
    pub request_id: u16,
    pub command: Command,
}

impl CommandPacket {
    pub fn ack_required(&self) -> bool {
        self.flags & FLAG_ACK_REQUIRED != 0
    }
}

/// An acknowledge payload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AckPayload {
    /// The first 0xF8 bytes of the bootstrap registers.
    Discovery(Vec<u8>),
    ReadReg {
        values: Vec<u32>,
    },
    /// `index`: how many writes succeeded.
    WriteReg {
        index: u16,
    },
    ReadMem {
        address: u32,
        data: Vec<u8>,
    },
    /// `index`: bytes written.
    WriteMem {
        index: u16,
    },
    /// FORCEIP done (no payload).
    ForceIp,
    /// The device needs `timeout_ms` more to answer.
    Pending {
        timeout_ms: u16,
    },
    /// ACTION_ACK (no payload; the status says how the action went).
    Action,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AckPacket {
    pub status: u16,
    pub ack_id: u16,
    pub payload: AckPayload,
}

fn put_header(out: &mut Vec<u8>, flags: u8, cmd: u16, len: usize, request_id: u16) {
    out.push(COMMAND_KEY);
    out.push(flags);
    out.extend_from_slice(&cmd.to_be_bytes());
    out.extend_from_slice(&(len as u16).to_be_bytes());
    out.extend_from_slice(&request_id.to_be_bytes());
}

/// Encodes `command` into `out` (cleared first).
pub fn encode_command(
    command: &Command,
    request_id: u16,
    ack_required: bool,
    out: &mut Vec<u8>,
) -> Result<(), GvcpError> {
    out.clear();
    let ack = if ack_required { FLAG_ACK_REQUIRED } else { 0 };
    match command {
        Command::Discovery => put_header(
            out,
            ack | FLAG_ALLOW_BROADCAST_ACK,
            code::DISCOVERY_CMD,
            0,
            request_id,
        ),
        Command::ForceIp(f) => {
            let flags = ack | FLAG_ALLOW_BROADCAST_ACK;
            put_header(out, flags, code::FORCEIP_CMD, FORCEIP_LEN, request_id);
            let mut body = [0u8; FORCEIP_LEN];
            body[2..8].copy_from_slice(&f.mac);
            body[20..24].copy_from_slice(&f.ip);
            body[36..40].copy_from_slice(&f.subnet_mask);
            body[52..56].copy_from_slice(&f.gateway);
            out.extend_from_slice(&body);
        }
        Command::ReadReg { addresses } => {
            let len = addresses.len() * 4;
            check_len(len)?;
            put_header(out, ack, code::READREG_CMD, len, request_id);
            for a in addresses {
                out.extend_from_slice(&a.to_be_bytes());
            }
        }
        Command::WriteReg { writes } => {
            let len = writes.len() * 8;
            check_len(len)?;
            put_header(out, ack, code::WRITEREG_CMD, len, request_id);
            for (a, v) in writes {
                out.extend_from_slice(&a.to_be_bytes());
                out.extend_from_slice(&v.to_be_bytes());
            }
        }
        Command::ReadMem { address, count } => {
            put_header(out, ack, code::READMEM_CMD, 8, request_id);
            out.extend_from_slice(&address.to_be_bytes());
            out.extend_from_slice(&0u16.to_be_bytes());
            out.extend_from_slice(&count.to_be_bytes());
        }
        Command::WriteMem { address, data } => {
            check_len(data.len() + 4)?;
            put_header(out, ack, code::WRITEMEM_CMD, 4 + data.len(), request_id);
            out.extend_from_slice(&address.to_be_bytes());
            out.extend_from_slice(data);
        }
        Command::PacketResend(r) => {
            let flags = if r.extended_ids { FLAG_EXTENDED_IDS } else { 0 };
            let len = if r.extended_ids { 20 } else { 12 };
            // PACKETRESEND is never acknowledged.
            put_header(out, flags, code::PACKETRESEND_CMD, len, request_id);
            out.extend_from_slice(&r.stream_channel.to_be_bytes());
            if r.extended_ids {
                out.extend_from_slice(&0u16.to_be_bytes());
                out.extend_from_slice(&r.first_packet.to_be_bytes());
                out.extend_from_slice(&r.last_packet.to_be_bytes());
                out.extend_from_slice(&r.block_id.to_be_bytes());
            } else {
                out.extend_from_slice(&(r.block_id as u16).to_be_bytes());
                out.extend_from_slice(&(r.first_packet & 0x00FF_FFFF).to_be_bytes());
                out.extend_from_slice(&(r.last_packet & 0x00FF_FFFF).to_be_bytes());
            }
        }
        Command::Action(a) => encode_action(a, ack, request_id, out),
    }
    Ok(())
}

fn encode_action(a: &ActionCommand, ack: u8, request_id: u16, out: &mut Vec<u8>) {
    let (flags, len) = match a.action_time_ns {
        Some(_) => (ack | FLAG_SCHEDULED_ACTION, SCHEDULED_ACTION_LEN),
        None => (ack, ACTION_LEN),
    };
    put_header(out, flags, code::ACTION_CMD, len, request_id);
    out.extend_from_slice(&a.device_key.to_be_bytes());
    out.extend_from_slice(&a.group_key.to_be_bytes());
    out.extend_from_slice(&a.group_mask.to_be_bytes());
    if let Some(t) = a.action_time_ns {
        out.extend_from_slice(&t.to_be_bytes());
    }
}

fn decode_action(flags: u8, p: &[u8]) -> Result<ActionCommand, GvcpError> {
    // The flag, not the length, says whether the time is there: a 20-byte
    // payload without it is malformed rather than a time to guess at.
    let scheduled = flags & FLAG_SCHEDULED_ACTION != 0;
    let want = if scheduled {
        SCHEDULED_ACTION_LEN
    } else {
        ACTION_LEN
    };
    if p.len() != want {
        return Err(GvcpError::BadPayload {
            what: "ACTION",
            len: p.len(),
        });
    }
    Ok(ActionCommand {
        device_key: be32(p, 0),
        group_key: be32(p, 4),
        group_mask: be32(p, 8),
        action_time_ns: scheduled.then(|| be64(p, 12)),
    })
}

fn check_len(len: usize) -> Result<(), GvcpError> {
    // 576-byte GVCP datagram minus IP (20), UDP (8) and GVCP (8) headers.
    const MAX: usize = 540;
    if len > MAX {
        return Err(GvcpError::TooLong { len, max: MAX });
    }
    Ok(())
}

fn be16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}
fn be32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}
fn be64(b: &[u8], at: usize) -> u64 {
    (u64::from(be32(b, at)) << 32) | u64::from(be32(b, at + 4))
}

fn split_header(bytes: &[u8]) -> Result<(&[u8], &[u8]), GvcpError> {
    if bytes.len() < HEADER_LEN {
        return Err(GvcpError::Truncated {
            len: bytes.len(),
            needed: HEADER_LEN,
        });
    }
    let (header, rest) = bytes.split_at(HEADER_LEN);
    let declared = usize::from(be16(header, 4));
    // Devices may pad datagrams; fewer bytes than declared is an error.
    if rest.len() < declared {
        return Err(GvcpError::LengthMismatch {
            declared,
            actual: rest.len(),
        });
    }
    Ok((header, &rest[..declared]))
}

/// Decodes a command (the device side, e.g. the simulator).
pub fn decode_command(bytes: &[u8]) -> Result<CommandPacket, GvcpError> {
    let (h, p) = split_header(bytes)?;
    if h[0] != COMMAND_KEY {
        return Err(GvcpError::BadKey { key: h[0] });
    }
    let flags = h[1];
    let cmd = be16(h, 2);
    let request_id = be16(h, 6);
    let bad = |what| GvcpError::BadPayload { what, len: p.len() };
    let command = match cmd {
        code::DISCOVERY_CMD => Command::Discovery,
        code::FORCEIP_CMD => {
            if p.len() < FORCEIP_LEN {
                return Err(bad("FORCEIP"));
            }
            let four = |at: usize| [p[at], p[at + 1], p[at + 2], p[at + 3]];
            let mut mac = [0u8; 6];
            mac.copy_from_slice(&p[2..8]);
            Command::ForceIp(ForceIp {
                mac,
                ip: four(20),
                subnet_mask: four(36),
                gateway: four(52),
            })
        }
        code::READREG_CMD => {
            if p.is_empty() || p.len() % 4 != 0 {
                return Err(bad("READREG"));
            }
            Command::ReadReg {
                addresses: p.chunks_exact(4).map(|c| be32(c, 0)).collect(),
            }
        }
        code::WRITEREG_CMD => {
            if p.is_empty() || p.len() % 8 != 0 {
                return Err(bad("WRITEREG"));
            }
            Command::WriteReg {
                writes: p
                    .chunks_exact(8)
                    .map(|c| (be32(c, 0), be32(c, 4)))
                    .collect(),
            }
        }
        code::READMEM_CMD => {
            if p.len() != 8 {
                return Err(bad("READMEM"));
            }
            Command::ReadMem {
                address: be32(p, 0),
                count: be16(p, 6),
            }
        }
        code::WRITEMEM_CMD => {
            if p.len() < 4 {
                return Err(bad("WRITEMEM"));
            }
            Command::WriteMem {
                address: be32(p, 0),
                data: p[4..].to_vec(),
            }
        }
        code::PACKETRESEND_CMD => {
            let extended_ids = flags & FLAG_EXTENDED_IDS != 0;
            if extended_ids {
                if p.len() != 20 {
                    return Err(bad("PACKETRESEND"));
                }
                Command::PacketResend(PacketResend {
                    stream_channel: be16(p, 0),
                    block_id: be64(p, 12),
                    first_packet: be32(p, 4),
                    last_packet: be32(p, 8),
                    extended_ids,
                })
            } else {
                if p.len() != 12 {
                    return Err(bad("PACKETRESEND"));
                }
                Command::PacketResend(PacketResend {
                    stream_channel: be16(p, 0),
                    block_id: u64::from(be16(p, 2)),
                    first_packet: be32(p, 4) & 0x00FF_FFFF,
                    last_packet: be32(p, 8) & 0x00FF_FFFF,
                    extended_ids,
                })
            }
        }
        code::ACTION_CMD => Command::Action(decode_action(flags, p)?),
        code => return Err(GvcpError::UnknownCode { code }),
    };
    Ok(CommandPacket {
        flags,
        request_id,
        command,
    })
}

/// Encodes an ack into `out` (cleared first).
pub fn encode_ack(ack: &AckPacket, out: &mut Vec<u8>) {
    out.clear();
    let (answer, len) = match &ack.payload {
        AckPayload::Discovery(d) => (code::DISCOVERY_ACK, d.len()),
        AckPayload::ForceIp => (code::FORCEIP_ACK, 0),
        AckPayload::ReadReg { values } => (code::READREG_ACK, values.len() * 4),
        AckPayload::WriteReg { .. } => (code::WRITEREG_ACK, 4),
        AckPayload::ReadMem { data, .. } => (code::READMEM_ACK, 4 + data.len()),
        AckPayload::WriteMem { .. } => (code::WRITEMEM_ACK, 4),
        AckPayload::Pending { .. } => (code::PENDING_ACK, 4),
        AckPayload::Action => (code::ACTION_ACK, 0),
    };
    out.extend_from_slice(&ack.status.to_be_bytes());
    out.extend_from_slice(&answer.to_be_bytes());
    out.extend_from_slice(&(len as u16).to_be_bytes());
    out.extend_from_slice(&ack.ack_id.to_be_bytes());
    match &ack.payload {
        AckPayload::Discovery(d) => out.extend_from_slice(d),
        AckPayload::ForceIp | AckPayload::Action => {}
        AckPayload::ReadReg { values } => {
            for v in values {
                out.extend_from_slice(&v.to_be_bytes());
            }
        }
        AckPayload::WriteReg { index } | AckPayload::WriteMem { index } => {
            out.extend_from_slice(&0u16.to_be_bytes());
            out.extend_from_slice(&index.to_be_bytes());
        }
        AckPayload::ReadMem { address, data } => {
            out.extend_from_slice(&address.to_be_bytes());
            out.extend_from_slice(data);
        }
        AckPayload::Pending { timeout_ms } => {
            out.extend_from_slice(&0u16.to_be_bytes());
            out.extend_from_slice(&timeout_ms.to_be_bytes());
        }
    }
}

/// Decodes an ack (the host side). A non-success status with an empty
/// payload decodes as the payload kind its answer code names, empty.
pub fn decode_ack(bytes: &[u8]) -> Result<AckPacket, GvcpError> {
    let (h, p) = split_header(bytes)?;
    let status = be16(h, 0);
    let answer = be16(h, 2);
    let ack_id = be16(h, 6);
    let bad = |what| GvcpError::BadPayload { what, len: p.len() };
    let payload = match answer {
        code::DISCOVERY_ACK => AckPayload::Discovery(p.to_vec()),
        code::FORCEIP_ACK => AckPayload::ForceIp,
        code::READREG_ACK => {
            if p.len() % 4 != 0 {
                return Err(bad("READREG ack"));
            }
            AckPayload::ReadReg {
                values: p.chunks_exact(4).map(|c| be32(c, 0)).collect(),
            }
        }
        code::WRITEREG_ACK | code::WRITEMEM_ACK => {
            let index = match p.len() {
                0 => 0,
                4 => be16(p, 2),
                _ => return Err(bad("WRITE ack")),
            };
            if answer == code::WRITEREG_ACK {
                AckPayload::WriteReg { index }
            } else {
                AckPayload::WriteMem { index }
            }
        }
        code::READMEM_ACK => {
            if p.len() < 4 {
                if status != status::SUCCESS && p.is_empty() {
                    AckPayload::ReadMem {
                        address: 0,
                        data: Vec::new(),
                    }
                } else {
                    return Err(bad("READMEM ack"));
                }
            } else {
                AckPayload::ReadMem {
                    address: be32(p, 0),
                    data: p[4..].to_vec(),
                }
            }
        }
        code::PENDING_ACK => {
            if p.len() != 4 {
                return Err(bad("PENDING ack"));
            }
            AckPayload::Pending {
                timeout_ms: be16(p, 2),
            }
        }
        code::ACTION_ACK => {
            if !p.is_empty() {
                return Err(bad("ACTION ack"));
            }
            AckPayload::Action
        }
        code => return Err(GvcpError::UnknownCode { code }),
    };
    Ok(AckPacket {
        status,
        ack_id,
        payload,
    })
}

/// How a device answered an ACTION_CMD, when it did not succeed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum ActionError {
    #[error("the device has no PTP reference time for a scheduled action (NO_REF_TIME 0x8013)")]
    NoRefTime,
    #[error("the device's scheduled-action queue is full (OVERFLOW 0x8015)")]
    Overflow,
    #[error("the action time had passed when the device got the command (ACTION_LATE 0x8016)")]
    Late,
    #[error("the device refused the action with status 0x{status:04x}")]
    Refused { status: u16 },
}

impl ActionError {
    /// The error an ACTION_ACK's `status` means; `None` for success.
    pub fn from_status(status: u16) -> Option<ActionError> {
        match status {
            status::SUCCESS => None,
            status::NO_REF_TIME => Some(ActionError::NoRefTime),
            status::OVERFLOW => Some(ActionError::Overflow),
            status::ACTION_LATE => Some(ActionError::Late),
            status => Some(ActionError::Refused { status }),
        }
    }

    /// The status code this error stands for.
    pub fn status(self) -> u16 {
        match self {
            ActionError::NoRefTime => status::NO_REF_TIME,
            ActionError::Overflow => status::OVERFLOW,
            ActionError::Late => status::ACTION_LATE,
            ActionError::Refused { status } => status,
        }
    }
}

/// The identity fields of a discovery ack.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DiscoveryInfo {
    pub spec_version_major: u16,
    pub spec_version_minor: u16,
    pub mac: [u8; 6],
    pub current_ip: [u8; 4],
    pub subnet_mask: [u8; 4],
    pub gateway: [u8; 4],
    pub manufacturer: String,
    pub model: String,
    pub device_version: String,
    pub serial: String,
    pub user_name: String,
}

fn c_string(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

impl DiscoveryInfo {
    /// Parses the bootstrap block of a discovery ack.
    pub fn parse(data: &[u8]) -> Result<DiscoveryInfo, GvcpError> {
        if data.len() < DISCOVERY_DATA_LEN {
            return Err(GvcpError::BadPayload {
                what: "DISCOVERY ack",
                len: data.len(),
            });
        }
        let mut mac = [0u8; 6];
        mac.copy_from_slice(&data[0x0A..0x10]);
        let four = |at: usize| [data[at], data[at + 1], data[at + 2], data[at + 3]];
        Ok(DiscoveryInfo {
            spec_version_major: be16(data, 0),
            spec_version_minor: be16(data, 2),
            mac,
            current_ip: four(0x24),
            subnet_mask: four(0x34),
            gateway: four(0x44),
            manufacturer: c_string(&data[0x48..0x68]),
            model: c_string(&data[0x68..0x88]),
            device_version: c_string(&data[0x88..0xA8]),
            serial: c_string(&data[0xD8..0xE8]),
            user_name: c_string(&data[0xE8..0xF8]),
        })
    }
}
