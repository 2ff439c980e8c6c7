//! Art-Net 4: ArtDmx (levels for one Port-Address) and ArtSync (release
//! every universe at once), encoded and decoded. Pure: no I/O.

use super::DecodeError;

/// The UDP port of Art-Net.
pub const PORT: u16 = 6454;
/// The highest 15-bit Port-Address (Net, Sub-Net, Universe).
pub const MAX_PORT_ADDRESS: u16 = 0x7fff;
pub const MAX_SLOTS: usize = 512;
pub const PROTOCOL_VERSION: u16 = 14;

const ID: [u8; 8] = *b"Art-Net\0";
const OP_DMX: u16 = 0x5000;
const OP_SYNC: u16 = 0x5200;
/// Bytes before the first slot of an ArtDmx.
pub const DMX_HEADER_LEN: usize = 18;
pub const SYNC_LEN: usize = 14;

/// Levels for one Port-Address.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ArtDmx {
    /// 1 to 255, wrapping past 0; 0 disables re-ordering at the receiver.
    pub sequence: u8,
    /// The physical input port, informational.
    pub physical: u8,
    pub port_address: u16,
    /// 2 to 512 slots, an even number.
    pub slots: Vec<u8>,
}

/// Any packet this module decodes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Packet {
    Dmx(ArtDmx),
    Sync,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("Port-Address {0} is above 32767")]
    PortAddress(u16),
    #[error("{0} slots; ArtDmx carries an even number from 2 to 512")]
    Slots(usize),
}

fn header(out: &mut Vec<u8>, opcode: u16) {
    out.extend_from_slice(&ID);
    out.extend_from_slice(&opcode.to_le_bytes());
    out.extend_from_slice(&PROTOCOL_VERSION.to_be_bytes());
}

impl ArtDmx {
    pub fn check(&self) -> Result<(), EncodeError> {
        if self.port_address > MAX_PORT_ADDRESS {
            return Err(EncodeError::PortAddress(self.port_address));
        }
        let n = self.slots.len();
        if !(2..=MAX_SLOTS).contains(&n) || !n.is_multiple_of(2) {
            return Err(EncodeError::Slots(n));
        }
        Ok(())
    }

    /// Writes the packet's bytes into `out` (cleared first).
    pub fn encode_into(&self, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        self.check()?;
        out.clear();
        out.reserve(DMX_HEADER_LEN + self.slots.len());
        header(out, OP_DMX);
        out.push(self.sequence);
        out.push(self.physical);
        // SubUni (Sub-Net and Universe), then Net.
        out.push((self.port_address & 0xff) as u8);
        out.push((self.port_address >> 8) as u8);
        out.extend_from_slice(&(self.slots.len() as u16).to_be_bytes());
        out.extend_from_slice(&self.slots);
        Ok(())
    }

    pub fn encode(&self) -> Result<Vec<u8>, EncodeError> {
        let mut out = Vec::new();
        self.encode_into(&mut out)?;
        Ok(out)
    }
}

/// ArtSync: every node outputs the ArtDmx it holds now.
pub fn encode_sync() -> Vec<u8> {
    let mut out = Vec::with_capacity(SYNC_LEN);
    encode_sync_into(&mut out);
    out
}

/// ArtSync into `out` (cleared first).
pub fn encode_sync_into(out: &mut Vec<u8>) {
    out.clear();
    header(out, OP_SYNC);
    out.extend_from_slice(&[0, 0]); // Aux1, Aux2
}

/// Decodes one UDP payload. Never panics, whatever the bytes.
pub fn decode(b: &[u8]) -> Result<Packet, DecodeError> {
    if b.len() < 12 || b[..8] != ID {
        return Err(DecodeError::NotThisProtocol("Art-Net"));
    }
    let opcode = u16::from_le_bytes([b[8], b[9]]);
    let version = u16::from_be_bytes([b[10], b[11]]);
    if version < PROTOCOL_VERSION {
        return Err(DecodeError::Field {
            field: "ProtVer",
            message: format!("{version}, expected at least {PROTOCOL_VERSION}"),
        });
    }
    match opcode {
        OP_SYNC if b.len() >= SYNC_LEN => Ok(Packet::Sync),
        OP_DMX => decode_dmx(b).map(Packet::Dmx),
        OP_SYNC => Err(DecodeError::Short {
            len: b.len(),
            need: SYNC_LEN,
        }),
        other => Err(DecodeError::Field {
            field: "OpCode",
            message: format!("{other:#06x} is not ArtDmx or ArtSync"),
        }),
    }
}

fn decode_dmx(b: &[u8]) -> Result<ArtDmx, DecodeError> {
    if b.len() < DMX_HEADER_LEN {
        return Err(DecodeError::Short {
            len: b.len(),
            need: DMX_HEADER_LEN,
        });
    }
    let net = b[15];
    if net > 0x7f {
        return Err(DecodeError::Field {
            field: "Net",
            message: format!("{net} is above 127"),
        });
    }
    let len = usize::from(u16::from_be_bytes([b[16], b[17]]));
    if !(2..=MAX_SLOTS).contains(&len) || !len.is_multiple_of(2) || b.len() < DMX_HEADER_LEN + len {
        return Err(DecodeError::Field {
            field: "Length",
            message: format!("{len} for {} bytes of data", b.len() - DMX_HEADER_LEN),
        });
    }
    Ok(ArtDmx {
        sequence: b[12],
        physical: b[13],
        port_address: u16::from(net) << 8 | u16::from(b[14]),
        slots: b[DMX_HEADER_LEN..DMX_HEADER_LEN + len].to_vec(),
    })
}
