//! systemd's notification protocol (`sd_notify(3)`) without libsystemd:
//! one datagram of `KEY=VALUE` lines to the Unix socket `$NOTIFY_SOCKET`
//! names (a path, or an abstract name written with a leading `@`).
//!
//! Outside systemd (`$NOTIFY_SOCKET` unset) every call does nothing. A
//! send that fails is logged once and otherwise ignored: systemd's
//! watchdog, not our logs, is what notices a daemon that stops pinging.

use std::os::unix::net::UnixDatagram;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Where and how often to notify, from the environment systemd sets.
#[derive(Debug)]
pub struct Notifier {
    socket: Option<(UnixDatagram, NotifyAddress)>,
    watchdog: Option<Duration>,
    warned: AtomicBool,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum NotifyAddress {
    Path(std::path::PathBuf),
    Abstract(Vec<u8>),
}

impl Notifier {
    /// From `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID` of this
    /// process's environment.
    pub fn from_env() -> Self {
        let var = |k: &str| std::env::var(k).ok();
        Self::new(
            var("NOTIFY_SOCKET").as_deref(),
            var("WATCHDOG_USEC").as_deref(),
            var("WATCHDOG_PID").as_deref(),
            std::process::id(),
        )
    }

    /// As [`Notifier::from_env`], from the given values. The watchdog is
    /// this process's only if `WATCHDOG_PID` is unset or names `pid`.
    pub fn new(
        notify_socket: Option<&str>,
        watchdog_usec: Option<&str>,
        watchdog_pid: Option<&str>,
        pid: u32,
    ) -> Self {
        let address = notify_socket.and_then(parse_address);
        let socket = address.and_then(|a| UnixDatagram::unbound().ok().map(|s| (s, a)));
        let ours = watchdog_pid.is_none_or(|p| p.trim().parse::<u32>() == Ok(pid));
        let watchdog = watchdog_usec
            .and_then(|u| u.trim().parse::<u64>().ok())
            .filter(|&us| us > 0 && ours)
            .map(Duration::from_micros);
        Self {
            socket,
            watchdog,
            warned: AtomicBool::new(false),
        }
    }

    /// Whether a service manager listens.
    pub fn enabled(&self) -> bool {
        self.socket.is_some()
    }

    /// How often to send `WATCHDOG=1`: half of `WatchdogSec`, as
    /// `sd_watchdog_enabled(3)` advises. `None` without a watchdog.
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog.map(|w| w / 2)
    }

    /// `READY=1` with a status line.
    pub fn ready(&self, status: &str) {
        self.send(&format!("READY=1\nSTATUS={}", one_line(status)));
    }

    /// A `STATUS=` line (what `systemctl status` shows).
    pub fn status(&self, status: &str) {
        self.send(&format!("STATUS={}", one_line(status)));
    }

    /// `WATCHDOG=1`, if systemd asked for it.
    pub fn watchdog(&self) {
        if self.watchdog.is_some() {
            self.send("WATCHDOG=1");
        }
    }

    /// `STOPPING=1`.
    pub fn stopping(&self) {
        self.send("STOPPING=1");
    }

    fn send(&self, message: &str) {
        let Some((socket, address)) = &self.socket else {
            return;
        };
        let sent = match address {
            NotifyAddress::Path(p) => socket.send_to(message.as_bytes(), p),
            NotifyAddress::Abstract(name) => {
                abstract_addr(name).and_then(|a| socket.send_to_addr(message.as_bytes(), &a))
            }
        };
        if let Err(e) = sent
            && !self.warned.swap(true, Ordering::Relaxed)
        {
            crate::log::warn(
                "lightstage",
                format!("NOTIFY_SOCKET: cannot notify the service manager: {e}"),
            );
        }
    }
}

fn parse_address(text: &str) -> Option<NotifyAddress> {
    match text.strip_prefix('@') {
        Some(name) if !name.is_empty() => Some(NotifyAddress::Abstract(name.as_bytes().to_vec())),
        Some(_) => None,
        None if text.starts_with('/') => Some(NotifyAddress::Path(text.into())),
        // Relative paths and vsock addresses are not for us.
        None => None,
    }
}

fn abstract_addr(name: &[u8]) -> std::io::Result<std::os::unix::net::SocketAddr> {
    use std::os::linux::net::SocketAddrExt;
    std::os::unix::net::SocketAddr::from_abstract_name(name)
}

/// A status is one line: the protocol separates assignments by newlines.
fn one_line(s: &str) -> String {
    s.replace(['\n', '\r'], " ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_and_the_watchdog_come_from_the_environment() {
        assert_eq!(
            parse_address("/run/systemd/notify"),
            Some(NotifyAddress::Path("/run/systemd/notify".into()))
        );
        assert_eq!(
            parse_address("@sd"),
            Some(NotifyAddress::Abstract(b"sd".to_vec()))
        );
        assert_eq!(parse_address("relative"), None);
        assert_eq!(parse_address("@"), None);
        let n = Notifier::new(None, Some("30000000"), None, 7);
        assert!(!n.enabled());
        assert_eq!(n.watchdog_interval(), Some(Duration::from_secs(15)));
        // Another process's watchdog (a parent that forked us) is not ours.
        let n = Notifier::new(None, Some("30000000"), Some("8"), 7);
        assert_eq!(n.watchdog_interval(), None);
        assert_eq!(
            Notifier::new(None, Some("0"), None, 7).watchdog_interval(),
            None
        );
    }

    #[test]
    fn messages_arrive_on_the_socket_one_line_each() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let listener = UnixDatagram::bind(&path).unwrap();
        let n = Notifier::new(path.to_str(), Some("2000000"), None, 1);
        n.ready("8 buses\npresent");
        n.watchdog();
        let mut buf = [0u8; 256];
        let len = listener.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"READY=1\nSTATUS=8 buses present");
        let len = listener.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"WATCHDOG=1");
    }

    #[test]
    fn an_abstract_socket_is_reached_by_its_name() {
        use std::os::linux::net::SocketAddrExt;
        let name = format!("lightstage-notify-test-{}", std::process::id());
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let listener = UnixDatagram::bind_addr(&addr).unwrap();
        let n = Notifier::new(Some(&format!("@{name}")), None, None, 1);
        n.status("idle");
        let mut buf = [0u8; 64];
        let len = listener.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"STATUS=idle");
    }
}
