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
pub const GVCP_CAPABILITY: u32 = 0x0934;
/// Heartbeat timeout, in ms.
pub const HEARTBEAT_TIMEOUT: u32 = 0x0938;
pub const TIMESTAMP_TICK_FREQUENCY_HIGH: u32 = 0x093C;
pub const TIMESTAMP_TICK_FREQUENCY_LOW: u32 = 0x0940;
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
