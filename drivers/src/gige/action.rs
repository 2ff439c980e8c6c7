//! GigE Vision 2.x scheduled action commands and PTP (IEEE 1588) on a
//! camera: the capability check that refuses a camera without scheduled
//! actions, action keys and the action trigger set through GenApi, PTP
//! enable, state, offset and latched time, and the ACTION_CMD sender (one
//! datagram, unicast or broadcast, acks optionally collected).
//!
//! GenApi features are preferred (SFNC names, then the legacy GigE Vision
//! ones); the bootstrap registers are the fallback where the standard
//! defines one.

use std::time::{Duration, Instant};

use super::driver::{GigeCamera, GigeError};
use super::gvcp::{self, AckPayload, ActionCommand, ActionError, Command};
use super::registers::{self as reg, capability};
use super::transport::DatagramTransport;

/// The keys a camera matches an ACTION_CMD against, and the action signal
/// (1-based, SFNC's `ActionSelector`; `TriggerSource=Action{signal}`) that
/// triggers its frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActionKeys {
    pub device_key: u32,
    pub group_key: u32,
    pub group_mask: u32,
    pub signal: u32,
}

/// A camera's PTP port as it reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PtpStatus {
    /// The port state: `Slave`, `Master`, `Listening`, ... (GenApi's entry
    /// name, or the IEEE 1588 name of the bootstrap register's value).
    pub state: String,
    /// `PtpOffsetFromMaster`; `None` when the camera has no such feature
    /// (no bootstrap register carries it).
    pub offset_from_master_ns: Option<i64>,
}

impl PtpStatus {
    /// Locked: a slave whose offset is known and within `max_offset_ns`.
    pub fn is_locked(&self, max_offset_ns: u64) -> bool {
        self.state == "Slave"
            && self
                .offset_from_master_ns
                .is_some_and(|o| o.unsigned_abs() <= max_offset_ns)
    }
}

/// The IEEE 1588 port-state names, by the value in the low bits of the
/// bootstrap 1588 status register (IEEE 1588-2008 `portState`).
pub fn ieee1588_state_name(value: u32) -> &'static str {
    match value & reg::IEEE1588_STATUS_STATE_MASK {
        1 => "Initializing",
        2 => "Faulty",
        3 => "Disabled",
        4 => "Listening",
        5 => "PreMaster",
        6 => "Master",
        7 => "Passive",
        8 => "Uncalibrated",
        9 => "Slave",
        _ => "Unknown",
    }
}

/// Device clock ticks to nanoseconds at `tick_frequency_hz` (1 GHz, the
/// identity, on a PTP camera). `None` for a zero frequency.
pub fn ticks_to_ns(ticks: u64, tick_frequency_hz: u64) -> Option<u64> {
    if tick_frequency_hz == 0 {
        return None;
    }
    // u128: ticks * 1e9 overflows u64 after 18 s at 1 GHz.
    let ns = u128::from(ticks) * 1_000_000_000 / u128::from(tick_frequency_hz);
    Some(u64::try_from(ns).unwrap_or(u64::MAX))
}

fn first_present<'a, T: DatagramTransport>(
    camera: &GigeCamera<T>,
    names: &[&'a str],
) -> Option<&'a str> {
    names.iter().copied().find(|n| camera.genapi().has(n))
}

impl<T: DatagramTransport> GigeCamera<T> {
    /// The GVCP capability register.
    pub fn gvcp_capability(&self) -> Result<u32, GigeError> {
        self.read_reg(reg::GVCP_CAPABILITY)
    }

    fn require_capability(&self, bit: u32, what: &'static str) -> Result<u32, GigeError> {
        let capability = self.gvcp_capability()?;
        if capability & bit == 0 {
            return Err(GigeError::MissingCapability {
                camera: self.name(),
                what,
                bit,
                capability,
            });
        }
        Ok(capability)
    }

    /// Refuses a camera that cannot be triggered by scheduled actions
    /// (Aravis's fake camera and our simulator lack the bit):
    /// the error names it and the register's value.
    pub fn require_scheduled_actions(&self) -> Result<u32, GigeError> {
        self.require_capability(capability::ACTION, "action commands")?;
        self.require_capability(capability::SCHEDULED_ACTION, "scheduled action commands")
    }

    /// Sets the action keys and makes action `keys.signal` the frame
    /// trigger (`TriggerSource=Action{signal}`, `TriggerMode=On`).
    pub fn configure_actions(&self, keys: &ActionKeys) -> Result<(), GigeError> {
        self.require_scheduled_actions()?;
        if self.genapi().has("ActionSelector") {
            self.write_number("ActionSelector", f64::from(keys.signal))?;
        }
        let index = keys.signal.saturating_sub(1);
        self.write_key("ActionDeviceKey", reg::ACTION_DEVICE_KEY, keys.device_key)?;
        self.write_key(
            "ActionGroupKey",
            reg::action_group_key(index),
            keys.group_key,
        )?;
        self.write_key(
            "ActionGroupMask",
            reg::action_group_mask(index),
            keys.group_mask,
        )?;
        if self.genapi().has("TriggerSelector") {
            self.write_enum("TriggerSelector", "FrameStart")?;
        }
        self.write_enum("TriggerSource", &format!("Action{}", keys.signal))?;
        self.write_enum("TriggerMode", "On")
    }

    fn write_key(&self, feature: &str, address: u32, value: u32) -> Result<(), GigeError> {
        if self.genapi().has(feature) {
            self.write_number(feature, f64::from(value))
        } else {
            self.write_reg(address, value)
        }
    }

    /// Turns the camera's PTP port on (`PtpEnable`, legacy `GevIEEE1588`,
    /// else the GVCP configuration register's 1588 bit).
    pub fn enable_ptp(&self) -> Result<(), GigeError> {
        self.require_capability(capability::IEEE1588, "IEEE 1588 (PTP)")?;
        if let Some(name) = first_present(self, &["PtpEnable", "GevIEEE1588"]) {
            return self.write_number(name, 1.0);
        }
        let config = self.read_reg(reg::GVCP_CONFIGURATION)?;
        self.write_reg(
            reg::GVCP_CONFIGURATION,
            config | reg::GVCP_CONFIGURATION_IEEE1588,
        )
    }

    /// The PTP port state and offset from the master.
    pub fn ptp_status(&self) -> Result<PtpStatus, GigeError> {
        let state = match first_present(self, &["PtpStatus", "GevIEEE1588Status"]) {
            Some(name) => self.read_enum(name)?,
            None => ieee1588_state_name(self.read_reg(reg::IEEE1588_STATUS)?).to_string(),
        };
        let offset_from_master_ns = match first_present(self, &["PtpOffsetFromMaster"]) {
            Some(name) => Some(self.read_number(name)?.round() as i64),
            None => None,
        };
        Ok(PtpStatus {
            state,
            offset_from_master_ns,
        })
    }

    /// The device timestamp tick frequency (bootstrap 0x093C/0x0940).
    pub fn timestamp_tick_frequency_hz(&self) -> Result<u64, GigeError> {
        let high = self.read_reg(reg::TIMESTAMP_TICK_FREQUENCY_HIGH)?;
        let low = self.read_reg(reg::TIMESTAMP_TICK_FREQUENCY_LOW)?;
        Ok((u64::from(high) << 32) | u64::from(low))
    }

    /// Latches the device clock and reads it, in ns (PTP time on a camera
    /// whose PTP port is on). The latch goes through GenApi when the XML
    /// has it (`TimestampLatch`, legacy `GevTimestampControlLatch`), else
    /// bootstrap 0x0944; the value is always read from 0x0948/0x094C, the
    /// bootstrap registers GenApi's `TimestampLatchValue` stands for on a
    /// GigE camera, because GenApi values pass through f64 here, which
    /// rounds a present-day PTP time (about 1.7e18 ns) to 256 ns.
    pub fn latch_timestamp_ns(&self) -> Result<u64, GigeError> {
        match first_present(self, &["TimestampLatch", "GevTimestampControlLatch"]) {
            Some(latch) => self.execute_command(latch)?,
            None => self.write_reg(reg::TIMESTAMP_CONTROL, reg::TIMESTAMP_CONTROL_LATCH)?,
        }
        let high = self.read_reg(reg::TIMESTAMP_VALUE_HIGH)?;
        let low = self.read_reg(reg::TIMESTAMP_VALUE_LOW)?;
        self.ticks_to_ns((u64::from(high) << 32) | u64::from(low))
    }

    /// A GVSP leader timestamp (`Frame::device_timestamp`) in ns.
    pub fn ticks_to_ns(&self, ticks: u64) -> Result<u64, GigeError> {
        let hz = self.timestamp_tick_frequency_hz()?;
        ticks_to_ns(ticks, hz).ok_or_else(|| GigeError::NoTickFrequency {
            camera: self.name(),
        })
    }
}

/// What came back for one ACTION_CMD.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ActionAcks {
    /// Acks with status SUCCESS.
    pub acknowledged: usize,
    /// The typed error of every other ack, in arrival order.
    pub refused: Vec<ActionError>,
}

/// Sends ACTION_CMD datagrams on a transport pointed at one camera or at a
/// broadcast address (`UdpTransport::bind_broadcast`).
#[derive(Debug)]
pub struct ActionSender<T> {
    transport: T,
    next_id: u16,
    tx: Vec<u8>,
    rx: Vec<u8>,
}

impl<T: DatagramTransport> ActionSender<T> {
    pub fn new(transport: T) -> ActionSender<T> {
        ActionSender {
            transport,
            next_id: 0,
            tx: Vec::with_capacity(gvcp::HEADER_LEN + gvcp::SCHEDULED_ACTION_LEN),
            rx: vec![0; 1500],
        }
    }

    /// The transport back (a test reads what was sent).
    pub fn into_inner(self) -> T {
        self.transport
    }

    /// Sends `action` once, never resent: a resent immediate action would
    /// fire twice on every camera that got the first. With `expect_acks`
    /// set, asks for acks and collects them until that many arrived or
    /// `timeout_ms` passed; acks of earlier commands are dropped.
    pub fn send(
        &mut self,
        action: &ActionCommand,
        expect_acks: Option<usize>,
        timeout_ms: u32,
    ) -> Result<ActionAcks, GigeError> {
        // 0 is reserved: ids run 1..=0xFFFF.
        self.next_id = self.next_id.wrapping_add(1).max(1);
        let id = self.next_id;
        gvcp::encode_command(
            &Command::Action(*action),
            id,
            expect_acks.is_some(),
            &mut self.tx,
        )?;
        self.transport.send(&self.tx)?;
        let mut acks = ActionAcks::default();
        let Some(expected) = expect_acks else {
            return Ok(acks);
        };
        let deadline = Instant::now() + Duration::from_millis(u64::from(timeout_ms));
        while acks.acknowledged + acks.refused.len() < expected {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            let wait_ms = left.as_millis().max(1) as u32;
            let Some(n) = self.transport.recv(&mut self.rx, wait_ms)? else {
                break;
            };
            match gvcp::decode_ack(&self.rx[..n]) {
                Ok(ack) if ack.ack_id == id && ack.payload == AckPayload::Action => {
                    match ActionError::from_status(ack.status) {
                        None => acks.acknowledged += 1,
                        Some(e) => acks.refused.push(e),
                    }
                }
                _ => {}
            }
        }
        Ok(acks)
    }
}
