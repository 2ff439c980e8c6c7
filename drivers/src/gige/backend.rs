//! `std::net::UdpSocket` as a [`DatagramTransport`]: no logic here.

use std::io::{ErrorKind, IoSliceMut};
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Duration;

use nix::errno::Errno;
use nix::sys::socket::{MsgFlags, MultiHeaders, recvmmsg};

use super::transport::{DatagramTransport, ScatterSlot, TransportError};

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

    /// As [`UdpTransport::bind`], allowed to send to a broadcast `peer`
    /// (SO_BROADCAST): one ACTION_CMD for every camera of a subnet.
    pub fn bind_broadcast(
        local: Ipv4Addr,
        peer: SocketAddr,
    ) -> Result<UdpTransport, TransportError> {
        let t = UdpTransport::bind(local, peer)?;
        t.socket.set_broadcast(true).map_err(io)?;
        Ok(t)
    }

    /// Asks for a `bytes` kernel receive buffer (capped by the system's
    /// rmem_max): a frame arrives as a burst faster than a thread is woken.
    pub fn set_recv_buffer(&self, bytes: usize) -> Result<(), TransportError> {
        socket2::SockRef::from(&self.socket)
            .set_recv_buffer_size(bytes)
            .map_err(io)
    }

    /// The kernel receive buffer the socket has (Linux reports twice the
    /// size asked for, its bookkeeping included).
    pub fn recv_buffer(&self) -> Result<usize, TransportError> {
        socket2::SockRef::from(&self.socket)
            .recv_buffer_size()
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

    fn set_timeout(&mut self, timeout_ms: u32) -> Result<(), TransportError> {
        if timeout_ms != self.timeout_ms {
            let t = Duration::from_millis(u64::from(timeout_ms.max(1)));
            self.socket.set_read_timeout(Some(t)).map_err(io)?;
            self.timeout_ms = timeout_ms;
        }
        Ok(())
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
        self.set_timeout(timeout_ms)?;
        match self.socket.recv_from(buf) {
            Ok((n, _)) => Ok(Some(n)),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(None),
            // Linux reports an ICMP port-unreachable on the next receive.
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => Ok(None),
            Err(e) => Err(io(e)),
        }
    }

    /// `recvmmsg` with MSG_WAITFORONE: blocks (SO_RCVTIMEO) for the first
    /// datagram only, then takes what is queued, in one system call.
    fn recv_scatter(
        &mut self,
        slots: &mut [ScatterSlot<'_>],
        timeout_ms: u32,
    ) -> Result<usize, TransportError> {
        if slots.is_empty() {
            return Ok(0);
        }
        self.set_timeout(timeout_ms)?;
        // Allocated per batch (two small arrays) so the transport stays Send.
        let mut headers = MultiHeaders::<()>::preallocate(slots.len(), None);
        let mut iovs: Vec<[IoSliceMut<'_>; 3]> = slots
            .iter_mut()
            .map(|s| {
                [
                    IoSliceMut::new(s.head),
                    IoSliceMut::new(s.body),
                    IoSliceMut::new(s.tail),
                ]
            })
            .collect();
        let received: Vec<(usize, bool)> = match recvmmsg(
            self.socket.as_raw_fd(),
            &mut headers,
            iovs.iter_mut(),
            MsgFlags::MSG_WAITFORONE,
            None,
        ) {
            Ok(results) => results
                .map(|m| (m.bytes, m.flags.contains(MsgFlags::MSG_TRUNC)))
                .collect(),
            Err(Errno::EAGAIN | Errno::ETIMEDOUT | Errno::ECONNREFUSED | Errno::EINTR) => {
                return Ok(0);
            }
            Err(e) => {
                return Err(TransportError::Io {
                    message: e.desc().into(),
                });
            }
        };
        for (slot, (len, truncated)) in slots.iter_mut().zip(&received) {
            slot.len = *len;
            slot.truncated = *truncated;
        }
        Ok(received.len())
    }
}
