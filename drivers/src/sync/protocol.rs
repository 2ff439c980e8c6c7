//! Pure encode/decode of the sync generator's HID reports.
//!
//! Every report is [`REPORT_LEN`] bytes: byte 0 is the report id, the rest
//! is the body, little-endian, zero-padded. The layouts are in
//! `docs/protocols/sync-hid.md`; the golden fixtures in the tests below were
//! written by hand from that document, not produced by the encoder.

/// Bytes in every report, report id included (one full-speed interrupt packet).
pub const REPORT_LEN: usize = 64;

/// Shortest accepted period: 10 kHz.
pub const MIN_PERIOD_NS: u32 = 100_000;
/// Longest accepted period: 1 Hz.
pub const MAX_PERIOD_NS: u32 = 1_000_000_000;
/// Shortest pulse a trigger input reliably sees.
pub const MIN_PULSE_WIDTH_NS: u32 = 1_000;

/// Report ids: host to device.
pub mod report_id {
    pub const CONFIGURE: u8 = 0x01;
    pub const START: u8 = 0x02;
    pub const STOP: u8 = 0x03;
    pub const TIME_QUERY: u8 = 0x04;
    pub const STATUS_QUERY: u8 = 0x05;
    /// Device to host: one per pulse fired.
    pub const TRIGGER: u8 = 0x81;
    pub const TIME_REPLY: u8 = 0x82;
    pub const ACK: u8 = 0x83;
    pub const STATUS: u8 = 0x84;
}

/// The pulse train the generator is asked to produce.
///
/// Pulse `i`'s LED output rises at `start + i * period_ns`; its camera output
/// rises `led_lead_ns` later, and both stay high for `pulse_width_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncConfig {
    pub period_ns: u32,
    pub pulse_width_ns: u32,
    /// Pulses to fire before stopping by itself; 0 means endless.
    pub pulse_count: u32,
    /// How long the LED trigger output fires before the camera output.
    pub led_lead_ns: u32,
}

/// A configuration value outside what the generator accepts.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    #[error("sync config: {field} = {value} ns is out of range {min}..={max} ns")]
    OutOfRange {
        field: &'static str,
        value: u64,
        min: u64,
        max: u64,
    },
}

impl SyncConfig {
    /// Checks every range, naming the field and its limit.
    ///
    /// The limits that depend on other fields: `pulse_width_ns < period_ns`,
    /// and `led_lead_ns + pulse_width_ns < period_ns` so the camera pulse of
    /// one period ends before the LED pulse of the next begins.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let range = |field, value: u32, min: u32, max: u32| {
            if (min..=max).contains(&value) {
                Ok(())
            } else {
                Err(ConfigError::OutOfRange {
                    field,
                    value: value.into(),
                    min: min.into(),
                    max: max.into(),
                })
            }
        };
        range("period_ns", self.period_ns, MIN_PERIOD_NS, MAX_PERIOD_NS)?;
        range(
            "pulse_width_ns",
            self.pulse_width_ns,
            MIN_PULSE_WIDTH_NS,
            self.period_ns - 1,
        )?;
        // width < period holds, so this does not underflow.
        range(
            "led_lead_ns",
            self.led_lead_ns,
            0,
            self.period_ns - self.pulse_width_ns - 1,
        )
    }
}

/// Host-to-device reports. `seq` is echoed by the device's reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputReport {
    Configure {
        seq: u16,
        config: SyncConfig,
    },
    Start {
        seq: u16,
    },
    Stop {
        seq: u16,
    },
    /// Asks for the device clock now; the reply echoes `seq` so the host can
    /// pair it with the request's send time.
    TimeQuery {
        seq: u16,
    },
    StatusQuery {
        seq: u16,
    },
}

impl OutputReport {
    pub fn seq(&self) -> u16 {
        match *self {
            Self::Configure { seq, .. }
            | Self::Start { seq }
            | Self::Stop { seq }
            | Self::TimeQuery { seq }
            | Self::StatusQuery { seq } => seq,
        }
    }

    pub fn id(&self) -> u8 {
        match self {
            Self::Configure { .. } => report_id::CONFIGURE,
            Self::Start { .. } => report_id::START,
            Self::Stop { .. } => report_id::STOP,
            Self::TimeQuery { .. } => report_id::TIME_QUERY,
            Self::StatusQuery { .. } => report_id::STATUS_QUERY,
        }
    }
}

/// What the device answers to a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AckCode {
    Ok,
    /// A configure field out of range; `detail` names it ([`ConfigField`]).
    InvalidConfig,
    /// Configure while running.
    Busy,
    /// Start before any valid configure.
    NotConfigured,
    /// Start while already running.
    AlreadyRunning,
    /// A report id the firmware does not know.
    UnknownReport,
}

impl AckCode {
    pub fn to_byte(self) -> u8 {
        match self {
            Self::Ok => 0,
            Self::InvalidConfig => 1,
            Self::Busy => 2,
            Self::NotConfigured => 3,
            Self::AlreadyRunning => 4,
            Self::UnknownReport => 5,
        }
    }

    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0 => Self::Ok,
            1 => Self::InvalidConfig,
            2 => Self::Busy,
            3 => Self::NotConfigured,
            4 => Self::AlreadyRunning,
            5 => Self::UnknownReport,
            _ => return None,
        })
    }
}

/// Which configure field an `InvalidConfig` ack blames (the ack's detail byte).
pub fn config_field_name(detail: u8) -> &'static str {
    match detail {
        1 => "period_ns",
        2 => "pulse_width_ns",
        3 => "pulse_count",
        4 => "led_lead_ns",
        _ => "unknown field",
    }
}

/// The detail byte for a configure field name (inverse of [`config_field_name`]).
pub fn config_field_code(field: &str) -> u8 {
    match field {
        "period_ns" => 1,
        "pulse_width_ns" => 2,
        "pulse_count" => 3,
        "led_lead_ns" => 4,
        _ => 0,
    }
}

/// The generator's run state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunState {
    /// Powered up, never configured.
    Unconfigured,
    /// Configured and not firing.
    Stopped,
    Running,
    /// Fired its `pulse_count` pulses and stopped by itself.
    Finished,
}

impl RunState {
    pub fn to_byte(self) -> u8 {
        match self {
            Self::Unconfigured => 0,
            Self::Stopped => 1,
            Self::Running => 2,
            Self::Finished => 3,
        }
    }

    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0 => Self::Unconfigured,
            1 => Self::Stopped,
            2 => Self::Running,
            3 => Self::Finished,
            _ => return None,
        })
    }
}

/// Bits of the status report's error flags.
pub mod error_flag {
    /// A pulse fired later than its deadline (counted in `late_pulses`).
    pub const LATE_PULSE: u8 = 1 << 0;
    /// A pulse was not fired at all (counted in `missed_pulses`).
    pub const MISSED_PULSE: u8 = 1 << 1;
    /// An output driver reports a short or open line.
    pub const OUTPUT_FAULT: u8 = 1 << 2;
    /// The device's input queue overflowed and reports were lost.
    pub const REPORT_OVERFLOW: u8 = 1 << 3;
    /// Every defined bit; others are reserved and must be zero.
    pub const ALL: u8 = LATE_PULSE | MISSED_PULSE | OUTPUT_FAULT | REPORT_OVERFLOW;
}

/// The device's status, answered to a status query.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceStatus {
    pub seq: u16,
    pub state: RunState,
    pub error_flags: u8,
    /// The configuration in force (all zero when unconfigured).
    pub config: SyncConfig,
    /// Pulses scheduled since start, fired or missed: the next pulse's index.
    pub pulse_counter: u64,
    pub missed_pulses: u32,
    pub late_pulses: u32,
    pub device_time_ns: u64,
}

/// Device-to-host reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputReport {
    /// Sent once per pulse fired. `device_time_ns` is the camera edge.
    Trigger {
        index: u64,
        device_time_ns: u64,
    },
    TimeReply {
        seq: u16,
        device_time_ns: u64,
    },
    Ack {
        seq: u16,
        command: u8,
        code: AckCode,
        detail: u8,
    },
    Status(DeviceStatus),
}

/// Bytes that are not a report this protocol defines. Never a panic.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("HID report of {len} bytes; a report id {id:#04x} needs at least {need}")]
    TooShort { id: u8, len: usize, need: usize },
    #[error("empty HID report")]
    Empty,
    #[error("unknown HID report id {0:#04x}")]
    UnknownId(u8),
    #[error("HID report {id:#04x}: {field} = {value} is not a defined value")]
    BadField {
        id: u8,
        field: &'static str,
        value: u64,
    },
}

// Body lengths, report id included; the rest of the 64 bytes is padding.
const CONFIGURE_LEN: usize = 19;
const SEQ_ONLY_LEN: usize = 3;
const TRIGGER_LEN: usize = 17;
const TIME_REPLY_LEN: usize = 11;
const ACK_LEN: usize = 6;
const STATUS_LEN: usize = 45;

fn put_u16(buf: &mut [u8], at: usize, v: u16) {
    buf[at..at + 2].copy_from_slice(&v.to_le_bytes());
}
fn put_u32(buf: &mut [u8], at: usize, v: u32) {
    buf[at..at + 4].copy_from_slice(&v.to_le_bytes());
}
fn put_u64(buf: &mut [u8], at: usize, v: u64) {
    buf[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

// Callers have checked the length first, so these slices are in bounds; the
// fallbacks exist only to keep the decoder free of panicking paths.
fn get_u16(buf: &[u8], at: usize) -> u16 {
    buf.get(at..at + 2)
        .and_then(|s| s.try_into().ok())
        .map_or(0, u16::from_le_bytes)
}
fn get_u32(buf: &[u8], at: usize) -> u32 {
    buf.get(at..at + 4)
        .and_then(|s| s.try_into().ok())
        .map_or(0, u32::from_le_bytes)
}
fn get_u64(buf: &[u8], at: usize) -> u64 {
    buf.get(at..at + 8)
        .and_then(|s| s.try_into().ok())
        .map_or(0, u64::from_le_bytes)
}

fn put_config(buf: &mut [u8], at: usize, c: &SyncConfig) {
    put_u32(buf, at, c.period_ns);
    put_u32(buf, at + 4, c.pulse_width_ns);
    put_u32(buf, at + 8, c.pulse_count);
    put_u32(buf, at + 12, c.led_lead_ns);
}

fn get_config(buf: &[u8], at: usize) -> SyncConfig {
    SyncConfig {
        period_ns: get_u32(buf, at),
        pulse_width_ns: get_u32(buf, at + 4),
        pulse_count: get_u32(buf, at + 8),
        led_lead_ns: get_u32(buf, at + 12),
    }
}

fn need(buf: &[u8], len: usize) -> Result<u8, DecodeError> {
    let id = *buf.first().ok_or(DecodeError::Empty)?;
    if buf.len() < len {
        return Err(DecodeError::TooShort {
            id,
            len: buf.len(),
            need: len,
        });
    }
    Ok(id)
}

impl OutputReport {
    /// The report as written to the device, report id first.
    pub fn encode(&self) -> [u8; REPORT_LEN] {
        let mut buf = [0u8; REPORT_LEN];
        buf[0] = self.id();
        put_u16(&mut buf, 1, self.seq());
        if let Self::Configure { config, .. } = self {
            put_config(&mut buf, 3, config);
        }
        buf
    }

    /// Decodes a report as the device receives it. Ranges are not checked
    /// here: that is [`SyncConfig::validate`]'s job, on both sides.
    pub fn decode(buf: &[u8]) -> Result<Self, DecodeError> {
        let id = *buf.first().ok_or(DecodeError::Empty)?;
        let seq_only = |buf: &[u8]| need(buf, SEQ_ONLY_LEN).map(|_| get_u16(buf, 1));
        Ok(match id {
            report_id::CONFIGURE => {
                need(buf, CONFIGURE_LEN)?;
                Self::Configure {
                    seq: get_u16(buf, 1),
                    config: get_config(buf, 3),
                }
            }
            report_id::START => Self::Start {
                seq: seq_only(buf)?,
            },
            report_id::STOP => Self::Stop {
                seq: seq_only(buf)?,
            },
            report_id::TIME_QUERY => Self::TimeQuery {
                seq: seq_only(buf)?,
            },
            report_id::STATUS_QUERY => Self::StatusQuery {
                seq: seq_only(buf)?,
            },
            other => return Err(DecodeError::UnknownId(other)),
        })
    }
}

impl InputReport {
    pub fn encode(&self) -> [u8; REPORT_LEN] {
        let mut buf = [0u8; REPORT_LEN];
        match *self {
            Self::Trigger {
                index,
                device_time_ns,
            } => {
                buf[0] = report_id::TRIGGER;
                put_u64(&mut buf, 1, index);
                put_u64(&mut buf, 9, device_time_ns);
            }
            Self::TimeReply {
                seq,
                device_time_ns,
            } => {
                buf[0] = report_id::TIME_REPLY;
                put_u16(&mut buf, 1, seq);
                put_u64(&mut buf, 3, device_time_ns);
            }
            Self::Ack {
                seq,
                command,
                code,
                detail,
            } => {
                buf[0] = report_id::ACK;
                put_u16(&mut buf, 1, seq);
                buf[3] = command;
                buf[4] = code.to_byte();
                buf[5] = detail;
            }
            Self::Status(ref s) => {
                buf[0] = report_id::STATUS;
                put_u16(&mut buf, 1, s.seq);
                buf[3] = s.state.to_byte();
                buf[4] = s.error_flags;
                put_config(&mut buf, 5, &s.config);
                put_u64(&mut buf, 21, s.pulse_counter);
                put_u32(&mut buf, 29, s.missed_pulses);
                put_u32(&mut buf, 33, s.late_pulses);
                put_u64(&mut buf, 37, s.device_time_ns);
            }
        }
        buf
    }

    /// Decodes a report as the host reads it. Total: any bytes give a report
    /// or a [`DecodeError`].
    pub fn decode(buf: &[u8]) -> Result<Self, DecodeError> {
        let id = *buf.first().ok_or(DecodeError::Empty)?;
        Ok(match id {
            report_id::TRIGGER => {
                need(buf, TRIGGER_LEN)?;
                Self::Trigger {
                    index: get_u64(buf, 1),
                    device_time_ns: get_u64(buf, 9),
                }
            }
            report_id::TIME_REPLY => {
                need(buf, TIME_REPLY_LEN)?;
                Self::TimeReply {
                    seq: get_u16(buf, 1),
                    device_time_ns: get_u64(buf, 3),
                }
            }
            report_id::ACK => {
                need(buf, ACK_LEN)?;
                let code = AckCode::from_byte(buf[4]).ok_or(DecodeError::BadField {
                    id,
                    field: "ack code",
                    value: buf[4].into(),
                })?;
                Self::Ack {
                    seq: get_u16(buf, 1),
                    command: buf[3],
                    code,
                    detail: buf[5],
                }
            }
            report_id::STATUS => {
                need(buf, STATUS_LEN)?;
                let state = RunState::from_byte(buf[3]).ok_or(DecodeError::BadField {
                    id,
                    field: "run state",
                    value: buf[3].into(),
                })?;
                if buf[4] & !error_flag::ALL != 0 {
                    return Err(DecodeError::BadField {
                        id,
                        field: "error flags",
                        value: buf[4].into(),
                    });
                }
                Self::Status(DeviceStatus {
                    seq: get_u16(buf, 1),
                    state,
                    error_flags: buf[4],
                    config: get_config(buf, 5),
                    pulse_counter: get_u64(buf, 21),
                    missed_pulses: get_u32(buf, 29),
                    late_pulses: get_u32(buf, 33),
                    device_time_ns: get_u64(buf, 37),
                })
            }
            other => return Err(DecodeError::UnknownId(other)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn padded(head: &[u8]) -> [u8; REPORT_LEN] {
        let mut buf = [0u8; REPORT_LEN];
        buf[..head.len()].copy_from_slice(head);
        buf
    }

    const CONFIG_90FPS: SyncConfig = SyncConfig {
        period_ns: 11_111_111,     // 0x00A98AC7
        pulse_width_ns: 1_000_000, // 0x000F4240
        pulse_count: 0,
        led_lead_ns: 200_000, // 0x00030D40
    };

    #[test]
    fn configure_matches_hand_written_bytes() {
        let golden = padded(&[
            0x01, 0x34, 0x12, // id, seq 0x1234
            0xC7, 0x8A, 0xA9, 0x00, // period
            0x40, 0x42, 0x0F, 0x00, // width
            0x00, 0x00, 0x00, 0x00, // count: endless
            0x40, 0x0D, 0x03, 0x00, // lead
        ]);
        let report = OutputReport::Configure {
            seq: 0x1234,
            config: CONFIG_90FPS,
        };
        assert_eq!(report.encode(), golden);
        assert_eq!(OutputReport::decode(&golden), Ok(report));
    }

    #[test]
    fn short_commands_match_hand_written_bytes() {
        let cases = [
            (OutputReport::Start { seq: 1 }, [0x02, 0x01, 0x00]),
            (OutputReport::Stop { seq: 0xFFFF }, [0x03, 0xFF, 0xFF]),
            (OutputReport::TimeQuery { seq: 0x0A0B }, [0x04, 0x0B, 0x0A]),
            (
                OutputReport::StatusQuery { seq: 0x0100 },
                [0x05, 0x00, 0x01],
            ),
        ];
        for (report, head) in cases {
            assert_eq!(report.encode(), padded(&head), "{report:?}");
            assert_eq!(OutputReport::decode(&head), Ok(report));
        }
    }

    #[test]
    fn input_reports_match_hand_written_bytes() {
        let trigger = padded(&[
            0x81, 0x05, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // index 5
            0x00, 0xCA, 0x9A, 0x3B, 0x00, 0x00, 0x00, 0x00, // 1e9 ns
        ]);
        let r = InputReport::Trigger {
            index: 5,
            device_time_ns: 1_000_000_000,
        };
        assert_eq!(r.encode(), trigger);
        assert_eq!(InputReport::decode(&trigger), Ok(r));

        let reply = padded(&[
            0x82, 0x07, 0x00, // seq 7
            0x08, 0x07, 0x06, 0x05, 0x04, 0x03, 0x02, 0x01,
        ]);
        let r = InputReport::TimeReply {
            seq: 7,
            device_time_ns: 0x0102_0304_0506_0708,
        };
        assert_eq!(r.encode(), reply);
        assert_eq!(InputReport::decode(&reply), Ok(r));

        let ack = padded(&[0x83, 0x09, 0x00, 0x01, 0x01, 0x02]);
        let r = InputReport::Ack {
            seq: 9,
            command: report_id::CONFIGURE,
            code: AckCode::InvalidConfig,
            detail: 2,
        };
        assert_eq!(r.encode(), ack);
        assert_eq!(InputReport::decode(&ack), Ok(r));
        assert_eq!(config_field_name(2), "pulse_width_ns");
    }

    #[test]
    fn status_matches_hand_written_bytes() {
        let golden = padded(&[
            0x84, 0x02, 0x01, // seq 0x0102
            0x02, // running
            0x03, // late | missed
            0xC7, 0x8A, 0xA9, 0x00, 0x40, 0x42, 0x0F, 0x00, // period, width
            0x64, 0x00, 0x00, 0x00, 0x40, 0x0D, 0x03, 0x00, // count 100, lead
            0x2A, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // counter 42
            0x02, 0x00, 0x00, 0x00, // missed 2
            0x01, 0x00, 0x00, 0x00, // late 1
            0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, // 2^32 ns
        ]);
        let status = DeviceStatus {
            seq: 0x0102,
            state: RunState::Running,
            error_flags: error_flag::LATE_PULSE | error_flag::MISSED_PULSE,
            config: SyncConfig {
                pulse_count: 100,
                ..CONFIG_90FPS
            },
            pulse_counter: 42,
            missed_pulses: 2,
            late_pulses: 1,
            device_time_ns: 1 << 32,
        };
        assert_eq!(InputReport::Status(status).encode(), golden);
        assert_eq!(
            InputReport::decode(&golden),
            Ok(InputReport::Status(status))
        );
    }

    #[test]
    fn malformed_reports_are_typed_errors() {
        assert_eq!(InputReport::decode(&[]), Err(DecodeError::Empty));
        assert_eq!(
            InputReport::decode(&[0x81, 0, 0]),
            Err(DecodeError::TooShort {
                id: 0x81,
                len: 3,
                need: 17
            })
        );
        assert_eq!(
            InputReport::decode(&[0x01; 64]),
            Err(DecodeError::UnknownId(0x01))
        );
        assert_eq!(
            OutputReport::decode(&[0x81; 64]),
            Err(DecodeError::UnknownId(0x81))
        );
        let mut ack = padded(&[0x83, 0, 0, 1, 9]);
        assert!(matches!(
            InputReport::decode(&ack),
            Err(DecodeError::BadField {
                field: "ack code",
                value: 9,
                ..
            })
        ));
        ack[4] = 0;
        assert!(InputReport::decode(&ack).is_ok());
        let mut status = InputReport::Status(DeviceStatus {
            seq: 0,
            state: RunState::Stopped,
            error_flags: 0,
            config: CONFIG_90FPS,
            pulse_counter: 0,
            missed_pulses: 0,
            late_pulses: 0,
            device_time_ns: 0,
        })
        .encode();
        status[4] = 0x80;
        assert!(matches!(
            InputReport::decode(&status),
            Err(DecodeError::BadField {
                field: "error flags",
                ..
            })
        ));
        status[4] = 0;
        status[3] = 7;
        assert!(matches!(
            InputReport::decode(&status),
            Err(DecodeError::BadField {
                field: "run state",
                ..
            })
        ));
    }

    #[test]
    fn validation_names_the_field_and_limit() {
        assert_eq!(CONFIG_90FPS.validate(), Ok(()));
        let bad = |c: SyncConfig| c.validate().unwrap_err().to_string();
        let msg = bad(SyncConfig {
            period_ns: 99_999,
            ..CONFIG_90FPS
        });
        assert!(
            msg.contains("period_ns = 99999") && msg.contains("100000..=1000000000"),
            "{msg}"
        );
        let msg = bad(SyncConfig {
            period_ns: 1_000_000_001,
            ..CONFIG_90FPS
        });
        assert!(msg.contains("period_ns"), "{msg}");
        let msg = bad(SyncConfig {
            pulse_width_ns: CONFIG_90FPS.period_ns,
            ..CONFIG_90FPS
        });
        assert!(
            msg.contains("pulse_width_ns = 11111111") && msg.contains("..=11111110"),
            "{msg}"
        );
        let msg = bad(SyncConfig {
            pulse_width_ns: 999,
            ..CONFIG_90FPS
        });
        assert!(
            msg.contains("pulse_width_ns = 999") && msg.contains("1000..="),
            "{msg}"
        );
        let msg = bad(SyncConfig {
            led_lead_ns: 10_111_111,
            ..CONFIG_90FPS
        });
        assert!(
            msg.contains("led_lead_ns = 10111111") && msg.contains("0..=10111110"),
            "{msg}"
        );
        // The largest lead that still fits.
        assert_eq!(
            SyncConfig {
                led_lead_ns: 10_111_110,
                ..CONFIG_90FPS
            }
            .validate(),
            Ok(())
        );
    }
}
