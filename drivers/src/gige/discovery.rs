//! GigE Vision device discovery and FORCEIP: a DISCOVERY broadcast on each
//! chosen interface, collecting acknowledges until a deadline; and a
//! FORCEIP broadcast that gives the camera with a MAC a static address,
//! for a camera on the wrong subnet. Both broadcast, so they run only when
//! asked (`devices list --discover`, `camera force-ip`), and tests run
//! them only inside a network namespace of their own.

use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::time::{Duration, Instant};

use super::gvcp::{self, AckPayload, Command, DiscoveryInfo, ForceIp, GVCP_PORT, status};

/// An IPv4 interface discovery can broadcast on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Interface {
    pub name: String,
    pub address: Ipv4Addr,
    pub netmask: Ipv4Addr,
}

impl Interface {
    /// Whether `ip` is on this interface's subnet.
    pub fn reaches(&self, ip: Ipv4Addr) -> bool {
        let mask = u32::from(self.netmask);
        u32::from(ip) & mask == u32::from(self.address) & mask
    }
}

/// Why discovery or FORCEIP could not run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DiscoveryError {
    #[error("listing the host's interfaces: {0}")]
    Interfaces(String),
    #[error("no interface named {0:?} with an IPv4 address (have: {1})")]
    NoSuchInterface(String, String),
    #[error("no IPv4 interface to broadcast on other than loopback")]
    NoInterface,
    #[error("{interface}: {message}")]
    Socket { interface: String, message: String },
    #[error("no device with MAC {mac} acknowledged FORCEIP within {timeout_ms} ms")]
    NoAck { mac: String, timeout_ms: u64 },
    #[error("the device with MAC {mac} refused FORCEIP with status 0x{status:04x}")]
    Refused { mac: String, status: u16 },
}

/// A device that answered, and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Discovered {
    /// The interface the answer came in on.
    pub interface: String,
    pub info: DiscoveryInfo,
    /// Where the ack came from.
    pub from: SocketAddrV4,
    /// Whether its current address is on that interface's subnet (if not,
    /// the host cannot reach it until it is given one: FORCEIP).
    pub reachable: bool,
}

/// The host's up, broadcast-capable IPv4 interfaces (loopback left out),
/// or only the one named.
pub fn interfaces(only: Option<&str>) -> Result<Vec<Interface>, DiscoveryError> {
    use nix::net::if_::InterfaceFlags;
    let addrs =
        nix::ifaddrs::getifaddrs().map_err(|e| DiscoveryError::Interfaces(e.to_string()))?;
    let mut all = Vec::new();
    for a in addrs {
        let (Some(addr), Some(mask)) = (
            a.address.and_then(|s| s.as_sockaddr_in().map(|s| s.ip())),
            a.netmask.and_then(|s| s.as_sockaddr_in().map(|s| s.ip())),
        ) else {
            continue;
        };
        let up = a.flags.contains(InterfaceFlags::IFF_UP);
        let loopback = a.flags.contains(InterfaceFlags::IFF_LOOPBACK);
        if up && (!loopback || only.is_some()) {
            all.push(Interface {
                name: a.interface_name,
                address: addr,
                netmask: mask,
            });
        }
    }
    match only {
        Some(name) => {
            let names: Vec<String> = all.iter().map(|i| i.name.clone()).collect();
            let chosen: Vec<Interface> = all.into_iter().filter(|i| i.name == name).collect();
            if chosen.is_empty() {
                return Err(DiscoveryError::NoSuchInterface(
                    name.into(),
                    names.join(", "),
                ));
            }
            Ok(chosen)
        }
        None if all.is_empty() => Err(DiscoveryError::NoInterface),
        None => Ok(all),
    }
}

fn broadcast_socket(iface: &Interface) -> Result<UdpSocket, DiscoveryError> {
    let fail = |e: std::io::Error| DiscoveryError::Socket {
        interface: iface.name.clone(),
        message: e.to_string(),
    };
    let socket = UdpSocket::bind(SocketAddrV4::new(iface.address, 0)).map_err(fail)?;
    socket.set_broadcast(true).map_err(fail)?;
    socket
        .set_read_timeout(Some(Duration::from_millis(20)))
        .map_err(fail)?;
    Ok(socket)
}

const BROADCAST: SocketAddrV4 = SocketAddrV4::new(Ipv4Addr::BROADCAST, GVCP_PORT);

/// Broadcasts DISCOVERY on every interface of `on` and collects the
/// acknowledges that arrive within `timeout`, one per device and interface.
pub fn discover(on: &[Interface], timeout: Duration) -> Result<Vec<Discovered>, DiscoveryError> {
    let mut request = Vec::new();
    gvcp::encode_command(&Command::Discovery, 1, true, &mut request)
        .expect("DISCOVERY always encodes");
    let sockets: Vec<(Interface, UdpSocket)> = on
        .iter()
        .map(|i| broadcast_socket(i).map(|s| (i.clone(), s)))
        .collect::<Result<_, _>>()?;
    for (iface, socket) in &sockets {
        socket
            .send_to(&request, BROADCAST)
            .map_err(|e| DiscoveryError::Socket {
                interface: iface.name.clone(),
                message: e.to_string(),
            })?;
    }
    let found = std::thread::scope(|scope| {
        let listeners: Vec<_> = sockets
            .iter()
            .map(|(iface, socket)| scope.spawn(move || collect_acks(iface, socket, timeout)))
            .collect();
        listeners
            .into_iter()
            .flat_map(|l| l.join().unwrap_or_default())
            .collect()
    });
    Ok(found)
}

fn collect_acks(iface: &Interface, socket: &UdpSocket, timeout: Duration) -> Vec<Discovered> {
    let deadline = Instant::now() + timeout;
    let mut found: Vec<Discovered> = Vec::new();
    let mut buf = [0u8; 1500];
    while Instant::now() < deadline {
        let Ok((n, std::net::SocketAddr::V4(from))) = socket.recv_from(&mut buf) else {
            continue;
        };
        let Ok(ack) = gvcp::decode_ack(&buf[..n]) else {
            continue;
        };
        let AckPayload::Discovery(data) = ack.payload else {
            continue;
        };
        let Ok(info) = DiscoveryInfo::parse(&data) else {
            continue;
        };
        if found.iter().any(|d| d.info.mac == info.mac) {
            continue;
        }
        found.push(Discovered {
            interface: iface.name.clone(),
            reachable: iface.reaches(Ipv4Addr::from(info.current_ip)),
            from,
            info,
        });
    }
    found
}

/// `aa:bb:cc:dd:ee:ff`.
pub fn format_mac(mac: &[u8; 6]) -> String {
    mac.iter()
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(":")
}

/// Parses `aa:bb:cc:dd:ee:ff` (or with `-`).
pub fn parse_mac(text: &str) -> Option<[u8; 6]> {
    let parts: Vec<&str> = text.split([':', '-']).collect();
    if parts.len() != 6 {
        return None;
    }
    let mut mac = [0u8; 6];
    for (m, p) in mac.iter_mut().zip(parts) {
        if p.len() != 2 {
            return None;
        }
        *m = u8::from_str_radix(p, 16).ok()?;
    }
    Some(mac)
}

/// Broadcasts FORCEIP on `on` and waits up to `timeout` for the device's
/// acknowledge.
pub fn force_ip(on: &Interface, request: ForceIp, timeout: Duration) -> Result<(), DiscoveryError> {
    let socket = broadcast_socket(on)?;
    let mut bytes = Vec::new();
    gvcp::encode_command(&Command::ForceIp(request), 2, true, &mut bytes)
        .expect("FORCEIP always encodes");
    socket
        .send_to(&bytes, BROADCAST)
        .map_err(|e| DiscoveryError::Socket {
            interface: on.name.clone(),
            message: e.to_string(),
        })?;
    let mac = format_mac(&request.mac);
    let deadline = Instant::now() + timeout;
    let mut buf = [0u8; 1500];
    while Instant::now() < deadline {
        let Ok(n) = socket.recv(&mut buf) else {
            continue;
        };
        match gvcp::decode_ack(&buf[..n]) {
            Ok(ack) if ack.payload == AckPayload::ForceIp && ack.ack_id == 2 => {
                if ack.status != status::SUCCESS {
                    return Err(DiscoveryError::Refused {
                        mac,
                        status: ack.status,
                    });
                }
                return Ok(());
            }
            _ => {}
        }
    }
    Err(DiscoveryError::NoAck {
        mac,
        timeout_ms: timeout.as_millis() as u64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn macs_parse_and_print() {
        let mac = parse_mac("00:02:6C:73:00:0a").unwrap();
        assert_eq!(mac, [0x00, 0x02, 0x6c, 0x73, 0x00, 0x0a]);
        assert_eq!(format_mac(&mac), "00:02:6c:73:00:0a");
        assert_eq!(parse_mac("00-02-6c-73-00-0a"), Some(mac));
        for bad in [
            "",
            "00:02:6c:73:00",
            "00:02:6c:73:00:0a:01",
            "0:02:6c:73:00:0a",
            "zz:02:6c:73:00:0a",
        ] {
            assert_eq!(parse_mac(bad), None, "{bad}");
        }
    }

    #[test]
    fn reachability_is_the_interfaces_subnet() {
        let i = Interface {
            name: "veth0".into(),
            address: Ipv4Addr::new(192, 0, 2, 1),
            netmask: Ipv4Addr::new(255, 255, 255, 0),
        };
        assert!(i.reaches(Ipv4Addr::new(192, 0, 2, 11)));
        assert!(!i.reaches(Ipv4Addr::new(169, 254, 3, 4)));
    }
}
