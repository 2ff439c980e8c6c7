//! The U3V bootstrap register maps: ABRM (technology-agnostic, at address
//! 0), SBRM (technology-specific, address read from ABRM) and SIRM
//! (streaming interface, address read from SBRM). Offsets are relative to
//! each map's base; all registers are little-endian.

/// ABRM offsets (GenCP).
pub mod abrm {
    pub const GENCP_VERSION: u64 = 0x0000;
    pub const MANUFACTURER_NAME: u64 = 0x0004;
    pub const MODEL_NAME: u64 = 0x0044;
    pub const FAMILY_NAME: u64 = 0x0084;
    pub const DEVICE_VERSION: u64 = 0x00C4;
    pub const MANUFACTURER_INFO: u64 = 0x0104;
    pub const SERIAL_NUMBER: u64 = 0x0144;
    pub const USER_DEFINED_NAME: u64 = 0x0184;
    pub const DEVICE_CAPABILITY: u64 = 0x01C4;
    pub const MAX_DEVICE_RESPONSE_TIME: u64 = 0x01CC;
    pub const MANIFEST_TABLE_ADDRESS: u64 = 0x01D0;
    pub const SBRM_ADDRESS: u64 = 0x01D8;
    pub const DEVICE_CONFIGURATION: u64 = 0x01E0;
    pub const HEARTBEAT_TIMEOUT: u64 = 0x01E8;
    pub const MESSAGE_CHANNEL_ID: u64 = 0x01EC;
    pub const TIMESTAMP: u64 = 0x01F0;
    pub const TIMESTAMP_LATCH: u64 = 0x01F8;
    pub const TIMESTAMP_INCREMENT: u64 = 0x01FC;
    /// Strings are fixed 64-byte fields, NUL-padded.
    pub const STRING_LEN: usize = 64;
    /// Bytes from the map start through the timestamp increment.
    pub const BOOTSTRAP_LEN: usize = 0x0204;
}

/// SBRM offsets (USB3 Vision).
pub mod sbrm {
    pub const U3V_VERSION: u64 = 0x00;
    pub const U3VCP_CAPABILITY: u64 = 0x04;
    pub const U3VCP_CONFIGURATION: u64 = 0x0C;
    pub const MAX_CMD_TRANSFER_LEN: u64 = 0x14;
    pub const MAX_ACK_TRANSFER_LEN: u64 = 0x18;
    pub const NUM_STREAM_CHANNELS: u64 = 0x1C;
    pub const SIRM_ADDRESS: u64 = 0x20;
    pub const SIRM_LENGTH: u64 = 0x28;
    pub const EIRM_ADDRESS: u64 = 0x2C;
    pub const EIRM_LENGTH: u64 = 0x34;
    pub const IIDC2_ADDRESS: u64 = 0x38;
    pub const CURRENT_SPEED: u64 = 0x40;
    pub const LEN: usize = 0x44;
}

/// SIRM offsets (USB3 Vision streaming interface).
pub mod sirm {
    pub const SI_INFO: u64 = 0x00;
    pub const SI_CONTROL: u64 = 0x04;
    pub const REQUIRED_PAYLOAD_SIZE: u64 = 0x08;
    pub const REQUIRED_LEADER_SIZE: u64 = 0x10;
    pub const REQUIRED_TRAILER_SIZE: u64 = 0x14;
    pub const MAX_LEADER_SIZE: u64 = 0x18;
    pub const PAYLOAD_TRANSFER_SIZE: u64 = 0x1C;
    pub const PAYLOAD_TRANSFER_COUNT: u64 = 0x20;
    pub const PAYLOAD_FINAL_TRANSFER1_SIZE: u64 = 0x24;
    pub const PAYLOAD_FINAL_TRANSFER2_SIZE: u64 = 0x28;
    pub const MAX_TRAILER_SIZE: u64 = 0x2C;
    pub const LEN: usize = 0x30;
    /// SI control bit 0: stream enable.
    pub const CONTROL_STREAM_ENABLE: u32 = 1;
    /// SI info bits 24..32: log2 of the required payload alignment.
    pub const INFO_ALIGNMENT_SHIFT: u32 = 24;
}

fn u32_at(b: &[u8], at: u64) -> u32 {
    let at = at as usize;
    b.get(at..at + 4)
        .map_or(0, |s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}
fn u64_at(b: &[u8], at: u64) -> u64 {
    let at = at as usize;
    b.get(at..at + 8).map_or(0, |s| {
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        u64::from_le_bytes(a)
    })
}

/// A 64-byte NUL-padded ABRM string; invalid UTF-8 is replaced, not fatal.
pub fn string_at(b: &[u8], at: u64) -> String {
    let at = at as usize;
    let field = b
        .get(at..(at + abrm::STRING_LEN).min(b.len()))
        .unwrap_or(&[]);
    let end = field.iter().position(|&c| c == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

/// What bootstrap reads from the ABRM.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Abrm {
    pub gencp_version: u32,
    pub manufacturer_name: String,
    pub model_name: String,
    pub family_name: String,
    pub device_version: String,
    pub serial_number: String,
    pub user_defined_name: String,
    pub device_capability: u64,
    pub max_device_response_time_ms: u32,
    pub manifest_table_address: u64,
    pub sbrm_address: u64,
    pub timestamp_increment: u64,
}

impl Abrm {
    /// Parses the first [`abrm::BOOTSTRAP_LEN`] bytes of the ABRM; missing
    /// bytes read as zero.
    pub fn parse(b: &[u8]) -> Abrm {
        Abrm {
            gencp_version: u32_at(b, abrm::GENCP_VERSION),
            manufacturer_name: string_at(b, abrm::MANUFACTURER_NAME),
            model_name: string_at(b, abrm::MODEL_NAME),
            family_name: string_at(b, abrm::FAMILY_NAME),
            device_version: string_at(b, abrm::DEVICE_VERSION),
            serial_number: string_at(b, abrm::SERIAL_NUMBER),
            user_defined_name: string_at(b, abrm::USER_DEFINED_NAME),
            device_capability: u64_at(b, abrm::DEVICE_CAPABILITY),
            max_device_response_time_ms: u32_at(b, abrm::MAX_DEVICE_RESPONSE_TIME),
            manifest_table_address: u64_at(b, abrm::MANIFEST_TABLE_ADDRESS),
            sbrm_address: u64_at(b, abrm::SBRM_ADDRESS),
            timestamp_increment: u64_at(b, abrm::TIMESTAMP_INCREMENT),
        }
    }
}

/// What bootstrap reads from the SBRM.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sbrm {
    pub u3v_version: u32,
    pub u3vcp_capability: u64,
    pub max_cmd_transfer_len: u32,
    pub max_ack_transfer_len: u32,
    pub num_stream_channels: u32,
    pub sirm_address: u64,
    pub sirm_length: u32,
    pub eirm_address: u64,
    pub current_speed: u32,
}

impl Sbrm {
    pub fn parse(b: &[u8]) -> Sbrm {
        Sbrm {
            u3v_version: u32_at(b, sbrm::U3V_VERSION),
            u3vcp_capability: u64_at(b, sbrm::U3VCP_CAPABILITY),
            max_cmd_transfer_len: u32_at(b, sbrm::MAX_CMD_TRANSFER_LEN),
            max_ack_transfer_len: u32_at(b, sbrm::MAX_ACK_TRANSFER_LEN),
            num_stream_channels: u32_at(b, sbrm::NUM_STREAM_CHANNELS),
            sirm_address: u64_at(b, sbrm::SIRM_ADDRESS),
            sirm_length: u32_at(b, sbrm::SIRM_LENGTH),
            eirm_address: u64_at(b, sbrm::EIRM_ADDRESS),
            current_speed: u32_at(b, sbrm::CURRENT_SPEED),
        }
    }
}

/// The SIRM's contents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Sirm {
    pub si_info: u32,
    pub si_control: u32,
    pub required_payload_size: u64,
    pub required_leader_size: u32,
    pub required_trailer_size: u32,
    pub max_leader_size: u32,
    pub payload_transfer_size: u32,
    pub payload_transfer_count: u32,
    pub payload_final_transfer1_size: u32,
    pub payload_final_transfer2_size: u32,
    pub max_trailer_size: u32,
}

impl Sirm {
    pub fn parse(b: &[u8]) -> Sirm {
        Sirm {
            si_info: u32_at(b, sirm::SI_INFO),
            si_control: u32_at(b, sirm::SI_CONTROL),
            required_payload_size: u64_at(b, sirm::REQUIRED_PAYLOAD_SIZE),
            required_leader_size: u32_at(b, sirm::REQUIRED_LEADER_SIZE),
            required_trailer_size: u32_at(b, sirm::REQUIRED_TRAILER_SIZE),
            max_leader_size: u32_at(b, sirm::MAX_LEADER_SIZE),
            payload_transfer_size: u32_at(b, sirm::PAYLOAD_TRANSFER_SIZE),
            payload_transfer_count: u32_at(b, sirm::PAYLOAD_TRANSFER_COUNT),
            payload_final_transfer1_size: u32_at(b, sirm::PAYLOAD_FINAL_TRANSFER1_SIZE),
            payload_final_transfer2_size: u32_at(b, sirm::PAYLOAD_FINAL_TRANSFER2_SIZE),
            max_trailer_size: u32_at(b, sirm::MAX_TRAILER_SIZE),
        }
    }

    /// Payload alignment in bytes, from SI info bits 24..32 (log2).
    pub fn alignment(&self) -> u64 {
        1u64 << ((self.si_info >> sirm::INFO_ALIGNMENT_SHIFT) & 0x1F)
    }
}

/// Rounds `value` up to a multiple of `alignment` (a power of two).
pub fn align_up(value: u64, alignment: u64) -> u64 {
    let mask = alignment.max(1) - 1;
    value.saturating_add(mask) & !mask
}

/// How the host splits one payload into bulk transfers: `count` transfers of
/// `transfer_size`, then at most two final transfers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TransferPlan {
    pub transfer_size: u32,
    pub transfer_count: u32,
    pub final1_size: u32,
    pub final2_size: u32,
}

impl TransferPlan {
    /// Splits `payload_size` into transfers of at most `max_transfer_size`,
    /// each a multiple of `alignment` except that the final one is padded up
    /// to it (the device sends a short packet there).
    pub fn new(payload_size: u64, max_transfer_size: u32, alignment: u64) -> TransferPlan {
        let size = align_up(u64::from(max_transfer_size.max(1)), alignment)
            .min(u64::from(u32::MAX) & !(alignment.max(1) - 1))
            .max(alignment.max(1));
        let count = payload_size / size;
        let rest = payload_size - count * size;
        TransferPlan {
            transfer_size: size as u32,
            transfer_count: u32::try_from(count).unwrap_or(u32::MAX),
            final1_size: align_up(rest, alignment) as u32,
            final2_size: 0,
        }
    }

    /// The length of transfer `index` (0-based), or `None` past the last.
    pub fn transfer_len(&self, index: u32) -> Option<u32> {
        if index < self.transfer_count {
            Some(self.transfer_size)
        } else if index == self.transfer_count && self.final1_size > 0 {
            Some(self.final1_size)
        } else if index == self.transfer_count + u32::from(self.final1_size > 0)
            && self.final2_size > 0
        {
            Some(self.final2_size)
        } else {
            None
        }
    }
}
