//! Action keys, the action trigger, PTP enable, state, offset and the
//! latched time on a camera, through the production `GigeCamera` over an
//! in-memory GVCP device (bootstrap registers, an XML file and the feature
//! registers in one memory): once through SFNC GenApi features, once
//! through the bootstrap registers a camera without them has.

use lightstage_drivers::gige::gvcp::{self, AckPacket, AckPayload, Command, status};
use lightstage_drivers::gige::registers::{self as reg, capability};
use lightstage_drivers::gige::{
    ActionKeys, DatagramTransport, GigeCamera, GigeError, GvcpConfig, TransportError,
};
use std::collections::VecDeque;

const XML_ADDRESS: u32 = 0x1_0000;
const MEMORY: usize = 0x2_0000;
// Feature registers (the XML below points at them).
const ACTION_SELECTOR: u32 = 0xA000;
const ACTION_DEVICE_KEY: u32 = 0xA004;
const ACTION_GROUP_KEY: u32 = 0xA008;
const ACTION_GROUP_MASK: u32 = 0xA00C;
const TRIGGER_SELECTOR: u32 = 0xA010;
const TRIGGER_SOURCE: u32 = 0xA014;
const TRIGGER_MODE: u32 = 0xA018;
const PTP_ENABLE: u32 = 0xA01C;
const PTP_STATUS: u32 = 0xA020;
const PTP_OFFSET: u32 = 0xA024;
const TIMESTAMP_LATCH: u32 = 0xA028;

fn int_reg(name: &str, address: u32, sign: &str) -> String {
    format!(
        r#"<IntReg Name="{name}"><Address>0x{address:x}</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort><Sign>{sign}</Sign><Endianess>BigEndian</Endianess></IntReg>"#
    )
}

fn sfnc_xml() -> String {
    let mut x = String::from(
        r#"<?xml version="1.0"?><RegisterDescription xmlns="http://www.genicam.org/GenApi/Version_1_1">"#,
    );
    for (name, address) in [
        ("ActionSelector", ACTION_SELECTOR),
        ("ActionDeviceKey", ACTION_DEVICE_KEY),
        ("ActionGroupKey", ACTION_GROUP_KEY),
        ("ActionGroupMask", ACTION_GROUP_MASK),
    ] {
        x += &int_reg(name, address, "Unsigned");
    }
    x += &int_reg("PtpOffsetFromMaster", PTP_OFFSET, "Signed");
    for (name, address) in [
        ("TriggerSelectorReg", TRIGGER_SELECTOR),
        ("TriggerSourceReg", TRIGGER_SOURCE),
        ("TriggerModeReg", TRIGGER_MODE),
        ("PtpEnableReg", PTP_ENABLE),
        ("PtpStatusReg", PTP_STATUS),
        ("TimestampLatchReg", TIMESTAMP_LATCH),
    ] {
        x += &int_reg(name, address, "Unsigned");
    }
    x += r#"<Enumeration Name="TriggerSelector"><EnumEntry Name="FrameStart"><Value>0</Value></EnumEntry><EnumEntry Name="AcquisitionStart"><Value>1</Value></EnumEntry><pValue>TriggerSelectorReg</pValue></Enumeration>"#;
    x += r#"<Enumeration Name="TriggerSource"><EnumEntry Name="Line0"><Value>0</Value></EnumEntry><EnumEntry Name="Action1"><Value>8</Value></EnumEntry><EnumEntry Name="Action2"><Value>9</Value></EnumEntry><pValue>TriggerSourceReg</pValue></Enumeration>"#;
    x += r#"<Enumeration Name="TriggerMode"><EnumEntry Name="Off"><Value>0</Value></EnumEntry><EnumEntry Name="On"><Value>1</Value></EnumEntry><pValue>TriggerModeReg</pValue></Enumeration>"#;
    x += r#"<Boolean Name="PtpEnable"><pValue>PtpEnableReg</pValue></Boolean>"#;
    x += r#"<Enumeration Name="PtpStatus"><EnumEntry Name="Listening"><Value>4</Value></EnumEntry><EnumEntry Name="Slave"><Value>9</Value></EnumEntry><pValue>PtpStatusReg</pValue></Enumeration>"#;
    x += r#"<Command Name="TimestampLatch"><pValue>TimestampLatchReg</pValue><CommandValue>1</CommandValue></Command>"#;
    x += r#"<Port Name="Device"/></RegisterDescription>"#;
    x
}

fn bare_xml() -> String {
    let mut x = String::from(
        r#"<?xml version="1.0"?><RegisterDescription xmlns="http://www.genicam.org/GenApi/Version_1_1">"#,
    );
    x += &int_reg("TriggerSourceReg", TRIGGER_SOURCE, "Unsigned");
    x += &int_reg("TriggerModeReg", TRIGGER_MODE, "Unsigned");
    x += r#"<Enumeration Name="TriggerSource"><EnumEntry Name="Line0"><Value>0</Value></EnumEntry><EnumEntry Name="Action2"><Value>9</Value></EnumEntry><pValue>TriggerSourceReg</pValue></Enumeration>"#;
    x += r#"<Enumeration Name="TriggerMode"><EnumEntry Name="Off"><Value>0</Value></EnumEntry><EnumEntry Name="On"><Value>1</Value></EnumEntry><pValue>TriggerModeReg</pValue></Enumeration>"#;
    x += r#"<Port Name="Device"/></RegisterDescription>"#;
    x
}

/// A GVCP device over one memory; a
/// latch (GenApi's register or bootstrap 0x0944) copies `clock_ticks`
/// into 0x0948/0x094C.
struct Device {
    memory: Vec<u8>,
    clock_ticks: u64,
    inbox: VecDeque<Vec<u8>>,
}

impl Device {
    fn new(xml: &str, capability_bits: u32) -> Device {
        let mut d = Device {
            memory: vec![0; MEMORY],
            clock_ticks: 0x1790_0000_0000_0123, // about 1.7e18: not exact in an f64
            inbox: VecDeque::new(),
        };
        d.memory[0xD8..0xDF].copy_from_slice(b"PTPCAM7");
        d.memory[0x24..0x28].copy_from_slice(&[192, 0, 2, 7]);
        let url = format!("Local:cam.xml;{XML_ADDRESS:x};{:x}", xml.len());
        let at = reg::FIRST_URL as usize;
        d.memory[at..at + url.len()].copy_from_slice(url.as_bytes());
        let at = XML_ADDRESS as usize;
        d.memory[at..at + xml.len()].copy_from_slice(xml.as_bytes());
        d.put(reg::GVCP_CAPABILITY, capability_bits);
        d.put(reg::HEARTBEAT_TIMEOUT, 3000);
        d.put(reg::TIMESTAMP_TICK_FREQUENCY_LOW, 1_000_000_000);
        d
    }
    fn put(&mut self, a: u32, v: u32) {
        self.memory[a as usize..a as usize + 4].copy_from_slice(&v.to_be_bytes());
    }
    fn get(&self, a: u32) -> u32 {
        let a = a as usize;
        u32::from_be_bytes(self.memory[a..a + 4].try_into().unwrap())
    }
    fn write(&mut self, a: u32, v: u32) {
        self.put(a, v);
        let latched = (a == reg::TIMESTAMP_CONTROL && v & reg::TIMESTAMP_CONTROL_LATCH != 0)
            || (a == TIMESTAMP_LATCH && v == 1);
        if latched {
            self.put(reg::TIMESTAMP_VALUE_HIGH, (self.clock_ticks >> 32) as u32);
            self.put(reg::TIMESTAMP_VALUE_LOW, self.clock_ticks as u32);
        }
    }
    fn answer(&mut self, command: &Command) -> AckPayload {
        match command {
            Command::Discovery => AckPayload::Discovery(self.memory[..0xF8].to_vec()),
            Command::ReadReg { addresses } => AckPayload::ReadReg {
                values: addresses.iter().map(|&a| self.get(a)).collect(),
            },
            Command::WriteReg { writes } => {
                for &(a, v) in writes {
                    self.write(a, v);
                }
                AckPayload::WriteReg {
                    index: writes.len() as u16,
                }
            }
            Command::ReadMem { address, count } => {
                let a = *address as usize;
                AckPayload::ReadMem {
                    address: *address,
                    data: self.memory[a..a + usize::from(*count)].to_vec(),
                }
            }
            other => panic!("the driver sent {other:?}"),
        }
    }
}

impl DatagramTransport for Device {
    fn send(&mut self, data: &[u8]) -> Result<(), TransportError> {
        let cmd = gvcp::decode_command(data).expect("valid GVCP");
        let payload = self.answer(&cmd.command);
        let mut out = Vec::new();
        gvcp::encode_ack(
            &AckPacket {
                status: status::SUCCESS,
                ack_id: cmd.request_id,
                payload,
            },
            &mut out,
        );
        self.inbox.push_back(out);
        Ok(())
    }
    fn recv(&mut self, buf: &mut [u8], _: u32) -> Result<Option<usize>, TransportError> {
        Ok(self.inbox.pop_front().map(|d| {
            buf[..d.len()].copy_from_slice(&d);
            d.len()
        }))
    }
}

const ALL: u32 = capability::ACTION | capability::SCHEDULED_ACTION | capability::IEEE1588;

fn keys(signal: u32) -> ActionKeys {
    ActionKeys {
        device_key: 0x1122_3344,
        group_key: 0x24,
        group_mask: 0x8000_0001,
        signal,
    }
}

/// Reads a memory word back through the camera (its bootstrap read).
fn word(camera: &GigeCamera<Device>, address: u32) -> u32 {
    camera.read_reg(address).unwrap()
}

#[test]
fn genapi_features_configure_actions_and_report_ptp() {
    let mut device = Device::new(&sfnc_xml(), ALL);
    device.put(PTP_STATUS, 9);
    device.put(PTP_OFFSET, (-740i32) as u32);
    let camera = GigeCamera::open(device, GvcpConfig::default()).unwrap();
    assert_eq!(camera.require_scheduled_actions().unwrap(), ALL);
    camera.configure_actions(&keys(1)).unwrap();
    assert_eq!(word(&camera, ACTION_SELECTOR), 1);
    assert_eq!(word(&camera, ACTION_DEVICE_KEY), 0x1122_3344);
    assert_eq!(word(&camera, ACTION_GROUP_KEY), 0x24);
    assert_eq!(word(&camera, ACTION_GROUP_MASK), 0x8000_0001);
    assert_eq!(word(&camera, TRIGGER_SELECTOR), 0, "FrameStart");
    assert_eq!(word(&camera, TRIGGER_SOURCE), 8, "Action1");
    assert_eq!(word(&camera, TRIGGER_MODE), 1, "On");
    // The bootstrap action registers were left alone.
    assert_eq!(word(&camera, reg::action_group_key(0)), 0);
    camera.enable_ptp().unwrap();
    assert_eq!(word(&camera, PTP_ENABLE), 1);
    assert_eq!(word(&camera, reg::GVCP_CONFIGURATION), 0);
    let ptp = camera.ptp_status().unwrap();
    assert_eq!(ptp.state, "Slave");
    assert_eq!(ptp.offset_from_master_ns, Some(-740));
    assert!(ptp.is_locked(1000) && !ptp.is_locked(500));
    // Latched through the GenApi command, read exactly (not via an f64).
    assert_eq!(camera.latch_timestamp_ns().unwrap(), 0x1790_0000_0000_0123);
    assert_eq!(word(&camera, reg::TIMESTAMP_CONTROL), 0);
}

#[test]
fn bootstrap_registers_stand_in_for_missing_features() {
    let mut device = Device::new(&bare_xml(), ALL);
    device.put(reg::IEEE1588_STATUS, 4);
    device.put(reg::GVCP_CONFIGURATION, 0x0000_0002);
    let camera = GigeCamera::open(device, GvcpConfig::default()).unwrap();
    camera.configure_actions(&keys(2)).unwrap();
    assert_eq!(word(&camera, reg::ACTION_DEVICE_KEY), 0x1122_3344);
    // Signal 2 is the second group: 0x9810 / 0x9814.
    assert_eq!(word(&camera, 0x9810), 0x24);
    assert_eq!(word(&camera, 0x9814), 0x8000_0001);
    assert_eq!(word(&camera, reg::action_group_key(0)), 0);
    assert_eq!(word(&camera, TRIGGER_SOURCE), 9, "Action2");
    assert_eq!(word(&camera, TRIGGER_MODE), 1);
    camera.enable_ptp().unwrap();
    // The 1588 bit is set, the other configuration bits kept.
    assert_eq!(word(&camera, reg::GVCP_CONFIGURATION), 0x0008_0002);
    let ptp = camera.ptp_status().unwrap();
    assert_eq!(ptp.state, "Listening");
    assert_eq!(ptp.offset_from_master_ns, None);
    assert!(!ptp.is_locked(u64::MAX));
    assert_eq!(camera.latch_timestamp_ns().unwrap(), 0x1790_0000_0000_0123);
    assert_eq!(
        word(&camera, reg::TIMESTAMP_CONTROL),
        reg::TIMESTAMP_CONTROL_LATCH
    );
}

#[test]
fn a_camera_without_scheduled_actions_or_ptp_is_refused_before_any_write() {
    // Immediate actions only, as many GigE Vision 1.x-era cameras.
    let camera = GigeCamera::open(
        Device::new(&sfnc_xml(), capability::ACTION),
        GvcpConfig::default(),
    )
    .unwrap();
    let err = camera.configure_actions(&keys(1)).unwrap_err();
    assert_eq!(
        err,
        GigeError::MissingCapability {
            camera: "gige://192.0.2.7 (serial \"PTPCAM7\")".into(),
            what: "scheduled action commands",
            bit: capability::SCHEDULED_ACTION,
            capability: capability::ACTION,
        }
    );
    assert!(
        err.to_string()
            .contains("gige://192.0.2.7 (serial \"PTPCAM7\") lacks scheduled action commands"),
        "{err}"
    );
    assert!(matches!(
        camera.enable_ptp(),
        Err(GigeError::MissingCapability { bit, .. }) if bit == capability::IEEE1588
    ));
    assert_eq!(word(&camera, ACTION_DEVICE_KEY), 0);
    assert_eq!(word(&camera, TRIGGER_SOURCE), 0);
    assert_eq!(word(&camera, PTP_ENABLE), 0);
}
