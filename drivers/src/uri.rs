//! Device selection at run time, by URI.
//!
//! - `serial:///dev/ttyUSB0?baud=3000000` — an LED controller bus
//! - `hid://16c0:05df[/SERIAL]` — the sync generator (VID:PID in hex)
//! - `u3v://2676:ba02/SERIAL` — a USB3 Vision camera
//! - `gige://127.0.1.5` — a GigE Vision camera
//! - `sim://dome/...` — a device of the simulated dome
//!
//! The real backend or the simulator is chosen here, never by `cfg`.

use std::fmt;
use std::path::PathBuf;

/// Baud rate of an LED bus when the URI names none.
pub const DEFAULT_BAUD: u32 = 3_000_000;

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceUri {
    Serial {
        path: PathBuf,
        baud: u32,
    },
    Hid {
        vid: u16,
        pid: u16,
        serial: Option<String>,
    },
    U3v {
        vid: u16,
        pid: u16,
        serial: String,
    },
    Gige {
        host: String,
    },
    /// Everything after `sim://`, e.g. `dome/bus/3`.
    Sim {
        path: String,
    },
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UriError {
    #[error("device URI `{uri}`: {reason}")]
    Malformed { uri: String, reason: String },
    #[error(
        "device URI `{uri}`: unknown scheme `{scheme}`; expected serial, hid, u3v, gige or sim"
    )]
    UnknownScheme { uri: String, scheme: String },
}

fn malformed(uri: &str, reason: impl Into<String>) -> UriError {
    UriError::Malformed {
        uri: uri.to_owned(),
        reason: reason.into(),
    }
}

fn parse_vid_pid(uri: &str, text: &str) -> Result<(u16, u16), UriError> {
    let (v, p) = text.split_once(':').ok_or_else(|| {
        malformed(
            uri,
            format!("`{text}` is not VID:PID (hex, e.g. 16c0:05df)"),
        )
    })?;
    let hex = |s: &str, what: &str| {
        u16::from_str_radix(s, 16)
            .map_err(|_| malformed(uri, format!("{what} `{s}` is not a 16-bit hex number")))
    };
    Ok((hex(v, "VID")?, hex(p, "PID")?))
}

impl std::str::FromStr for DeviceUri {
    type Err = UriError;

    fn from_str(uri: &str) -> Result<Self, UriError> {
        let (scheme, rest) = uri
            .split_once("://")
            .ok_or_else(|| malformed(uri, "no `scheme://`"))?;
        match scheme {
            "serial" => {
                let (path, query) = match rest.split_once('?') {
                    Some((p, q)) => (p, Some(q)),
                    None => (rest, None),
                };
                if !path.starts_with('/') {
                    return Err(malformed(
                        uri,
                        "a serial URI needs an absolute path, as serial:///dev/ttyUSB0",
                    ));
                }
                let mut baud = DEFAULT_BAUD;
                for pair in query.into_iter().flat_map(|q| q.split('&')) {
                    match pair.split_once('=') {
                        Some(("baud", v)) => {
                            baud = v.parse().ok().filter(|&b| b > 0).ok_or_else(|| {
                                malformed(uri, format!("baud `{v}` is not a positive integer"))
                            })?;
                        }
                        _ => {
                            return Err(malformed(
                                uri,
                                format!("unknown query `{pair}`; allowed: baud=N"),
                            ));
                        }
                    }
                }
                Ok(Self::Serial {
                    path: PathBuf::from(path),
                    baud,
                })
            }
            "hid" => {
                let (ids, serial) = match rest.split_once('/') {
                    Some((ids, s)) if !s.is_empty() => (ids, Some(s.to_owned())),
                    Some((ids, _)) => (ids, None),
                    None => (rest, None),
                };
                let (vid, pid) = parse_vid_pid(uri, ids)?;
                Ok(Self::Hid { vid, pid, serial })
            }
            "u3v" => {
                let (ids, serial) = rest
                    .split_once('/')
                    .filter(|(_, s)| !s.is_empty())
                    .ok_or_else(|| malformed(uri, "a u3v URI needs VID:PID/SERIAL"))?;
                let (vid, pid) = parse_vid_pid(uri, ids)?;
                Ok(Self::U3v {
                    vid,
                    pid,
                    serial: serial.to_owned(),
                })
            }
            "gige" => {
                if rest.is_empty() || rest.contains('/') {
                    return Err(malformed(uri, "a gige URI is gige://HOST"));
                }
                Ok(Self::Gige {
                    host: rest.to_owned(),
                })
            }
            "sim" => {
                if rest.is_empty() {
                    return Err(malformed(
                        uri,
                        "a sim URI names a device, as sim://dome/bus/0",
                    ));
                }
                Ok(Self::Sim {
                    path: rest.to_owned(),
                })
            }
            other => Err(UriError::UnknownScheme {
                uri: uri.to_owned(),
                scheme: other.to_owned(),
            }),
        }
    }
}

impl fmt::Display for DeviceUri {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Serial { path, baud } => write!(f, "serial://{}?baud={baud}", path.display()),
            Self::Hid {
                vid,
                pid,
                serial: Some(s),
            } => write!(f, "hid://{vid:04x}:{pid:04x}/{s}"),
            Self::Hid {
                vid,
                pid,
                serial: None,
            } => write!(f, "hid://{vid:04x}:{pid:04x}"),
            Self::U3v { vid, pid, serial } => write!(f, "u3v://{vid:04x}:{pid:04x}/{serial}"),
            Self::Gige { host } => write!(f, "gige://{host}"),
            Self::Sim { path } => write!(f, "sim://{path}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<DeviceUri, UriError> {
        s.parse()
    }

    #[test]
    fn each_scheme_parses_and_prints_back() {
        for uri in [
            "serial:///dev/ttyUSB0?baud=3000000",
            "hid://16c0:05df/SYNC01",
            "hid://16c0:05df",
            "u3v://2676:ba02/CAM123",
            "gige://127.0.1.5",
            "sim://dome/bus/3",
        ] {
            assert_eq!(parse(uri).unwrap().to_string(), uri);
        }
        assert_eq!(
            parse("serial:///dev/pts/4").unwrap(),
            DeviceUri::Serial {
                path: "/dev/pts/4".into(),
                baud: DEFAULT_BAUD
            }
        );
    }

    #[test]
    fn malformed_uris_name_the_problem() {
        let cases = [
            ("/dev/ttyUSB0", "scheme"),
            ("serial://dev/ttyUSB0", "absolute path"),
            ("serial:///dev/ttyUSB0?baud=fast", "baud `fast`"),
            ("serial:///dev/ttyUSB0?baud=0", "baud `0`"),
            ("serial:///dev/ttyUSB0?parity=odd", "unknown query"),
            ("hid://16c0", "VID:PID"),
            ("hid://16c0:zz", "PID `zz`"),
            ("u3v://2676:ba02", "VID:PID/SERIAL"),
            ("gige://", "gige://HOST"),
            ("sim://", "names a device"),
        ];
        for (uri, needle) in cases {
            let msg = parse(uri).unwrap_err().to_string();
            assert!(msg.contains(needle) && msg.contains(uri), "{uri}: {msg}");
        }
        let msg = parse("ftp://x").unwrap_err().to_string();
        assert!(msg.contains("unknown scheme `ftp`"), "{msg}");
    }
}
