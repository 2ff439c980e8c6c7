//! GigE Vision bootstrap register addresses (GigE Vision 2.x, table 28).

pub const VERSION: u32 = 0x0000;
pub const DEVICE_MODE: u32 = 0x0004;
pub const MAC_HIGH: u32 = 0x0008;
pub const MAC_LOW: u32 = 0x000C;
pub const CURRENT_IP: u32 = 0x0024;
pub const CURRENT_SUBNET_MASK: u32 = 0x0034;
pub const CURRENT_GATEWAY: u32 = 0x0044;
pub const MANUFACTURER_NAME: u32 = 0x0048;
pub const MODEL_NAME: u32 = 0x0068;
pub const DEVICE_VERSION: u32 = 0x0088;
pub const SERIAL_NUMBER: u32 = 0x00D8;
pub const USER_DEFINED_NAME: u32 = 0x00E8;
/// First GenICam XML URL, a 512-byte NUL-terminated string.
pub const FIRST_URL: u32 = 0x0200;
pub const URL_LEN: usize = 512;
pub const SECOND_URL: u32 = 0x0400;
/// Number of action signals the device has.
pub const NUMBER_OF_ACTION_SIGNALS: u32 = 0x0908;
/// Action device key (write-only on most devices).
pub const ACTION_DEVICE_KEY: u32 = 0x090C;
pub const GVCP_CAPABILITY: u32 = 0x0934;
/// GVCP capability bits, numbered from the LSB as Aravis numbers them
/// (the spec counts from the MSB: ACTION is its bit 25).
pub mod capability {
    pub const ACTION: u32 = 0x0000_0040;
    pub const SCHEDULED_ACTION: u32 = 0x0002_0000;
    pub const IEEE1588: u32 = 0x0008_0000;
}
/// Heartbeat timeout, in ms.
pub const HEARTBEAT_TIMEOUT: u32 = 0x0938;
pub const TIMESTAMP_TICK_FREQUENCY_HIGH: u32 = 0x093C;
pub const TIMESTAMP_TICK_FREQUENCY_LOW: u32 = 0x0940;
/// Timestamp control: writing [`TIMESTAMP_CONTROL_LATCH`] copies the
/// device clock into the latched-value registers.
pub const TIMESTAMP_CONTROL: u32 = 0x0944;
pub const TIMESTAMP_CONTROL_RESET: u32 = 1 << 0;
pub const TIMESTAMP_CONTROL_LATCH: u32 = 1 << 1;
pub const TIMESTAMP_VALUE_HIGH: u32 = 0x0948;
pub const TIMESTAMP_VALUE_LOW: u32 = 0x094C;
/// GVCP configuration; [`GVCP_CONFIGURATION_IEEE1588`] enables PTP.
pub const GVCP_CONFIGURATION: u32 = 0x0954;
pub const GVCP_CONFIGURATION_IEEE1588: u32 = 0x0008_0000;
/// IEEE 1588 status: the port state in the low 4 bits.
pub const IEEE1588_STATUS: u32 = 0x096C;
pub const IEEE1588_STATUS_STATE_MASK: u32 = 0xF;
/// Depth of the scheduled-action queue.
pub const SCHEDULED_ACTION_QUEUE_SIZE: u32 = 0x0970;
/// Action group key of action signal `i` (0-based).
pub const fn action_group_key(i: u32) -> u32 {
    0x9800 + 0x10 * i
}
/// Action group mask of action signal `i` (0-based).
pub const fn action_group_mask(i: u32) -> u32 {
    0x9804 + 0x10 * i
}
/// Control channel privilege (CCP).
pub const CONTROL_CHANNEL_PRIVILEGE: u32 = 0x0A00;
pub const CCP_EXCLUSIVE: u32 = 1 << 0;
pub const CCP_CONTROL: u32 = 1 << 1;
/// Stream channel 0 port (SCP0): host port in the low 16 bits.
pub const SC0_PORT: u32 = 0x0D00;
/// Stream channel 0 packet size (SCPS0): bytes per GVSP datagram incl.
/// IP and UDP headers, low 16 bits; bit 31 fires a test packet, bit 30 is
/// do-not-fragment.
pub const SC0_PACKET_SIZE: u32 = 0x0D04;
pub const SCPS_PACKET_SIZE_MASK: u32 = 0xFFFF;
/// Stream channel 0 packet delay (SCPD0), in timestamp ticks.
pub const SC0_PACKET_DELAY: u32 = 0x0D08;
/// Stream channel 0 destination address (SCDA0).
pub const SC0_DESTINATION: u32 = 0x0D18;
/// Stream channel 0 source port (SCSP0).
pub const SC0_SOURCE_PORT: u32 = 0x0D1C;
