//! `std::net::UdpSocket` as a [`DatagramTransport`]: no logic here.

use std::io::ErrorKind;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::time::Duration;

use super::transport::{DatagramTransport, TransportError};

fn io(e: std::io::Error) -> TransportError {
    TransportError::Io {
        message: e.to_string(),
    }
}

#[derive(Debug)]
pub struct UdpTransport {
    socket: UdpSocket,
    peer: SocketAddr,
    timeout_ms: u32,
}

impl UdpTransport {
    /// A socket on `local` (port 0: any) sending to `peer`.
    pub fn bind(local: Ipv4Addr, peer: SocketAddr) -> Result<UdpTransport, TransportError> {
        let socket = UdpSocket::bind(SocketAddrV4::new(local, 0)).map_err(io)?;
        Ok(UdpTransport {
            socket,
            peer,
            timeout_ms: 0,
        })
    }

    /// Asks for a `bytes` kernel receive buffer (capped by the system's
    /// rmem_max): a frame arrives as a burst faster than a thread is woken.
    pub fn set_recv_buffer(&self, bytes: usize) -> Result<(), TransportError> {
        socket2::SockRef::from(&self.socket)
            .set_recv_buffer_size(bytes)
            .map_err(io)
    }

    pub fn local_addr(&self) -> Result<SocketAddrV4, TransportError> {
        match self.socket.local_addr().map_err(io)? {
            SocketAddr::V4(a) => Ok(a),
            SocketAddr::V6(_) => Err(TransportError::Io {
                message: "IPv6 socket".into(),
            }),
        }
    }

    pub fn try_clone(&self) -> Result<UdpTransport, TransportError> {
        Ok(UdpTransport {
            socket: self.socket.try_clone().map_err(io)?,
            peer: self.peer,
            timeout_ms: 0,
        })
    }
}

impl DatagramTransport for UdpTransport {
    fn send(&mut self, data: &[u8]) -> Result<(), TransportError> {
        self.socket.send_to(data, self.peer).map(|_| ()).map_err(io)
    }

    fn recv(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<Option<usize>, TransportError> {
        if timeout_ms != self.timeout_ms {
            let t = Duration::from_millis(u64::from(timeout_ms.max(1)));
            self.socket.set_read_timeout(Some(t)).map_err(io)?;
            self.timeout_ms = timeout_ms;
        }
        match self.socket.recv_from(buf) {
            Ok((n, _)) => Ok(Some(n)),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(None),
            // Linux reports an ICMP port-unreachable on the next receive.
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => Ok(None),
            Err(e) => Err(io(e)),
        }
    }
}
