//! The UDP backend: a socket connected to the output's receiver.

use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

use super::transport::DatagramTransport;

/// A connected UDP socket; the OS picks the source port.
#[derive(Debug)]
pub struct UdpTransport {
    socket: UdpSocket,
    peer: SocketAddr,
}

impl UdpTransport {
    /// Resolves `host:port` and connects to it. Binds the unspecified
    /// address of the peer's family, so the route decides the interface.
    pub fn connect(host: &str, port: u16) -> std::io::Result<Self> {
        let peer = (host, port).to_socket_addrs()?.next().ok_or_else(|| {
            std::io::Error::new(std::io::ErrorKind::NotFound, format!("{host}: no address"))
        })?;
        let bind: SocketAddr = if peer.is_ipv4() {
            "0.0.0.0:0".parse().expect("a literal address")
        } else {
            "[::]:0".parse().expect("a literal address")
        };
        let socket = UdpSocket::bind(bind)?;
        socket.connect(peer)?;
        Ok(Self { socket, peer })
    }
}

impl DatagramTransport for UdpTransport {
    fn send(&mut self, datagram: &[u8]) -> std::io::Result<()> {
        self.socket.send(datagram).map(|_| ())
    }
    fn peer(&self) -> String {
        self.peer.to_string()
    }
}
