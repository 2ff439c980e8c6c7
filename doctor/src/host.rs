//! The host as the doctor reads it: files under a root (`/` on a real
//! host, a fixture directory in tests), the data disk, and the nodes.

use std::io::Write;
use std::net::{Ipv4Addr, ToSocketAddrs};
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::checks::{ClockState, WriteProbe};

/// A file's owner, group and mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileStat {
    pub mode: u32,
    pub uid: u32,
    pub gid: u32,
}

/// What the doctor reads of the host. Paths are absolute as on a real
/// host (`/proc/...`); an implementation may place them under a root.
pub trait Host {
    /// A file's text, or none when it cannot be read.
    fn read(&self, path: &str) -> Option<String>;
    /// Owner, group and mode of a path (not following a last symlink's
    /// target when it dangles: a fixture's `/dev` may be plain files).
    fn stat(&self, path: &str) -> Option<FileStat>;
    /// The names in a directory, sorted; empty when unreadable.
    fn list(&self, path: &str) -> Vec<String>;
    /// A symlink's target text.
    fn read_link(&self, path: &str) -> Option<String>;
    /// A device path as the kernel names it (symlinks such as
    /// `/dev/serial/by-id/...` resolved), for matching `/proc/*/fd`.
    fn canonical(&self, path: &str) -> String;
    /// Clock synchronization besides the files the doctor reads itself.
    fn clock_state(&self) -> Option<ClockState>;
    fn resolve_ipv4(&self, host: &str) -> Option<Ipv4Addr>;
    /// Free bytes of the file system holding `dir`.
    fn free_bytes(&self, dir: &Path) -> Result<u64, String>;
    /// Writes `bytes` to a scratch file in `dir`, timed, then removes it.
    fn write_probe(&self, dir: &Path, bytes: u64) -> Result<WriteProbe, String>;
    /// A node's software version from `GET /api/v1/node` (at its URL,
    /// over TLS pinned to its `tls_sha256` when it has one).
    fn node_version(
        &self,
        name: &str,
        node: &lightstage_schemas::NodeAssignment,
        token: &str,
    ) -> Result<String, String>;
}

/// Asks a node (name, its `devices.nodes` entry, token) for its software
/// version. The binary hands in its node client: the doctor speaks no HTTP
/// of its own.
pub type NodeVersionProbe =
    Box<dyn Fn(&str, &lightstage_schemas::NodeAssignment, &str) -> Result<String, String>>;

/// The real host, with `/proc`, `/sys`, `/dev`, `/run` and `/etc` read
/// under `root`.
pub struct RootHost {
    root: PathBuf,
    node_version: NodeVersionProbe,
}

impl std::fmt::Debug for RootHost {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RootHost")
            .field("root", &self.root)
            .finish_non_exhaustive()
    }
}
/// The write probe's block: a multiple of every device's logical block,
/// as O_DIRECT requires.
const PROBE_BLOCK_BYTES: usize = 4 << 20;
const PROBE_ALIGN: usize = 4096;

impl RootHost {
    pub fn new(root: &Path, node_version: NodeVersionProbe) -> Self {
        Self {
            root: root.into(),
            node_version,
        }
    }

    fn is_real_root(&self) -> bool {
        self.root == Path::new("/")
    }

    fn at(&self, path: &str) -> PathBuf {
        self.root.join(path.trim_start_matches('/'))
    }
}

impl Host for RootHost {
    fn read(&self, path: &str) -> Option<String> {
        std::fs::read_to_string(self.at(path)).ok()
    }

    fn stat(&self, path: &str) -> Option<FileStat> {
        let p = self.at(path);
        let m = std::fs::metadata(&p)
            .or_else(|_| std::fs::symlink_metadata(&p))
            .ok()?;
        Some(FileStat {
            mode: m.mode(),
            uid: m.uid(),
            gid: m.gid(),
        })
    }

    fn list(&self, path: &str) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(self.at(path))
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
    }

    fn read_link(&self, path: &str) -> Option<String> {
        std::fs::read_link(self.at(path))
            .ok()
            .map(|t| t.to_string_lossy().into_owned())
    }

    fn canonical(&self, path: &str) -> String {
        // Under a fixture root, symlinks would point outside it.
        if !self.is_real_root() {
            return path.into();
        }
        std::fs::canonicalize(path).map_or_else(|_| path.into(), |p| p.display().to_string())
    }

    fn clock_state(&self) -> Option<ClockState> {
        // Only for the real root: systemd's view of the kernel's
        // STA_UNSYNC flag, whichever daemon (chronyd, ntpd, timesyncd,
        // phc2sys) disciplines the clock.
        if !self.is_real_root() {
            return None;
        }
        let out = std::process::Command::new("timedatectl")
            .args(["show", "--property=NTPSynchronized", "--value"])
            .output()
            .ok()?;
        let text = String::from_utf8_lossy(&out.stdout).trim().to_string();
        let how = "timedatectl show --property=NTPSynchronized (the kernel's STA_UNSYNC)".into();
        match text.as_str() {
            "yes" => Some(ClockState::Synchronized(how)),
            "no" => Some(ClockState::Unsynchronized(how)),
            _ => None,
        }
    }

    fn resolve_ipv4(&self, host: &str) -> Option<Ipv4Addr> {
        if let Ok(ip) = host.parse() {
            return Some(ip);
        }
        (host, 0)
            .to_socket_addrs()
            .ok()?
            .find_map(|a| match a.ip() {
                std::net::IpAddr::V4(ip) => Some(ip),
                std::net::IpAddr::V6(_) => None,
            })
    }

    fn free_bytes(&self, dir: &Path) -> Result<u64, String> {
        lightstage_take::free_bytes(dir).map_err(|e| e.to_string())
    }

    fn write_probe(&self, dir: &Path, bytes: u64) -> Result<WriteProbe, String> {
        let path = dir.join(format!(".lightstage-doctor-{}.tmp", std::process::id()));
        let result = timed_write(&path, bytes);
        // The scratch file goes whatever happened.
        let _ = std::fs::remove_file(&path);
        result
    }

    fn node_version(
        &self,
        name: &str,
        node: &lightstage_schemas::NodeAssignment,
        token: &str,
    ) -> Result<String, String> {
        (self.node_version)(name, node, token)
    }
}

/// Opens `path` new, with O_DIRECT when the file system allows it (tmpfs
/// and some others refuse it with EINVAL).
fn open_scratch(path: &Path) -> Result<(std::fs::File, bool, String), String> {
    let open = |flags: i32| {
        std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .custom_flags(flags)
            .open(path)
    };
    match open(nix::libc::O_DIRECT) {
        Ok(f) => Ok((f, true, String::new())),
        Err(e) => {
            let _ = std::fs::remove_file(path);
            let f = open(0).map_err(|e| format!("{}: {e}", path.display()))?;
            Ok((f, false, format!("O_DIRECT refused ({e})")))
        }
    }
}

fn timed_write(path: &Path, bytes: u64) -> Result<WriteProbe, String> {
    let (mut file, mut direct, mut note) = open_scratch(path)?;
    // O_DIRECT needs an aligned buffer: take an aligned window of a
    // larger one. Non-zero bytes, so no file system can skip them.
    let raw: Vec<u8> = (0..PROBE_BLOCK_BYTES + PROBE_ALIGN)
        .map(|i| (i % 251) as u8 | 1)
        .collect();
    let start = raw.as_ptr().align_offset(PROBE_ALIGN).min(PROBE_ALIGN);
    let block = &raw[start..start + PROBE_BLOCK_BYTES];
    let blocks = bytes.div_ceil(PROBE_BLOCK_BYTES as u64).max(1);
    let began = Instant::now();
    let mut written = 0u64;
    for _ in 0..blocks {
        match file.write_all(block) {
            Ok(()) => {}
            // A file system may accept O_DIRECT at open and refuse the write.
            Err(e) if direct && written == 0 && e.raw_os_error() == Some(nix::libc::EINVAL) => {
                drop(file);
                let _ = std::fs::remove_file(path);
                let f = std::fs::OpenOptions::new()
                    .write(true)
                    .create_new(true)
                    .open(path)
                    .map_err(|e| format!("{}: {e}", path.display()))?;
                file = f;
                direct = false;
                note = format!("O_DIRECT write refused ({e})");
                file.write_all(block)
                    .map_err(|e| format!("{}: {e}", path.display()))?;
            }
            Err(e) => return Err(format!("{}: {e}", path.display())),
        }
        written += PROBE_BLOCK_BYTES as u64;
    }
    file.sync_all()
        .map_err(|e| format!("{}: fsync: {e}", path.display()))?;
    let seconds = began.elapsed().as_secs_f64().max(1e-9);
    Ok(WriteProbe {
        bytes: written,
        bytes_per_s: written as f64 / seconds,
        direct,
        note,
    })
}
