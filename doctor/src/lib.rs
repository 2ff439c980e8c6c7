//! Bring-up: what a dome needs of its machines, worked out before and at
//! a host's first take.
//!
//! [`nodes_plan`] plans capture across machines on paper: which node
//! ingests which camera and how many cameras a node of a given shape can
//! take. Pure: no I/O, no clock.
//!
//! The rest is `lightstage doctor`: the host checked against what the
//! dome and a planned take need (docs/doctor.md).
//!
//! [`checks`] holds the checks, pure functions of measured and needed
//! figures. [`host`] reads the host through the [`Host`] trait, whose
//! real implementation reads `/proc`, `/sys`, `/dev`, `/run` and `/etc`
//! under a root, so a fixture directory stands in for a host in tests.
//! [`run`] joins the two: it works out the figures the take needs and
//! asks the host for the ones it has. The CPU cost of receiving GVSP is
//! [`cpu_cost`]'s: quoted from a bench, or measured on this host through
//! the [`cpu_cost::ReceiveProbe`] trait, whose real implementation
//! ([`receive_probe::LoopbackGvsp`]) times the driver's receive path on
//! loopback (`lightstage doctor --measure`).

pub mod checks;
pub mod cpu_cost;
pub mod host;
pub mod nodes_plan;
pub mod receive_probe;

use std::collections::BTreeMap;
use std::net::Ipv4Addr;
use std::path::{Path, PathBuf};

use lightstage_drivers::uri::DeviceUri;
use lightstage_schemas::DomeCalibration;
use serde::Serialize;

pub use cpu_cost::CpuCost;
pub use host::{Host, NodeVersionProbe, RootHost};

use checks::{ClockState, FileAccess, Holder, Identity};

/// A check's outcome. Only `fail` makes `lightstage doctor` exit non-zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Ok,
    Warn,
    Fail,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Warn => "warn",
            Self::Fail => "fail",
        }
    }
}

/// One check: the JSON object of `lightstage doctor --json` (the field
/// names are a contract, docs/doctor.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub name: String,
    pub status: Status,
    /// The figure measured, with its unit.
    pub measured: String,
    /// The figure needed, with its unit and where it comes from.
    pub needed: String,
    /// The command that fixes a warn or a fail; null for ok.
    pub fix: Option<String>,
    pub detail: String,
}

impl Check {
    pub fn new(
        name: &str,
        status: Status,
        measured: String,
        needed: String,
        fix: Option<String>,
        detail: String,
    ) -> Self {
        Self {
            name: name.into(),
            status,
            measured,
            needed,
            fix,
            detail,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Summary {
    pub ok: usize,
    pub warn: usize,
    pub fail: usize,
}

/// Every check and their counts, and the CPU cost `cpu.cores` used.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub checks: Vec<Check>,
    pub summary: Summary,
    pub cpu_cost: CpuCost,
}

impl Report {
    pub fn new(checks: Vec<Check>, cpu_cost: CpuCost) -> Self {
        let mut summary = Summary::default();
        for c in &checks {
            match c.status {
                Status::Ok => summary.ok += 1,
                Status::Warn => summary.warn += 1,
                Status::Fail => summary.fail += 1,
            }
        }
        Self {
            checks,
            summary,
            cpu_cost,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DoctorError {
    #[error("--cameras: camera {id} is not in the dome (ids 0..{count} exist)")]
    UnknownCamera { id: u32, count: usize },
    #[error("--cameras: the take has no cameras")]
    NoCameras,
}

/// What the doctor checks against: the dome, the planned take, and where
/// it would be written.
#[derive(Debug, Clone)]
pub struct Inputs<'a> {
    /// The calibration as the cameras deliver (the simulated dome scaled
    /// as `serve --sim` scales it).
    pub dome: &'a DomeCalibration,
    /// `--dome sim`: every device check passes.
    pub simulated: bool,
    /// The take's cameras.
    pub cameras: Vec<u32>,
    pub fps: f64,
    pub frames: u64,
    /// Where takes would be written (`--data`).
    pub data: PathBuf,
    /// The token the nodes are called with.
    pub token: String,
    /// Bytes the write probe writes; 0 skips it.
    pub write_test_bytes: u64,
    /// CPU seconds per GB the receive costs: quoted, or measured here.
    pub cpu_cost: CpuCost,
}

/// What the take needs of this host, worked out from the inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct Needs {
    /// Cameras this host ingests (those under no node).
    pub local: Vec<u32>,
    /// Bytes on this host's data disk, the capture's margin included.
    pub disk_bytes: u64,
    /// Frame bytes per second this host writes.
    pub write_bytes_per_s: f64,
    /// usbfs memory the USB3 Vision cameras' pools take, and how many.
    pub usbfs_bytes: u64,
    pub u3v_cameras: usize,
    /// CPU cores the local cameras' receive takes.
    pub cores: f64,
}

/// The figures the take needs: disk from the capture's own
/// [`lightstage_capture::planned_bytes`], pools from
/// [`lightstage_capture::rig::camera_buffers`], CPU from the GVSP receive
/// cost of `inputs.cpu_cost` (quoted, [`cpu_cost::QUOTE`], unless
/// measured on this host).
pub fn needs(inputs: &Inputs<'_>) -> Result<Needs, DoctorError> {
    let dome = inputs.dome;
    if inputs.cameras.is_empty() {
        return Err(DoctorError::NoCameras);
    }
    for id in &inputs.cameras {
        if dome.camera(*id).is_none() {
            return Err(DoctorError::UnknownCamera {
                id: *id,
                count: dome.cameras.len(),
            });
        }
    }
    let remote = lightstage_capture::remote::remote_cameras(dome);
    let local: Vec<u32> = inputs
        .cameras
        .iter()
        .copied()
        .filter(|c| !remote.contains_key(c))
        .collect();
    let planned = lightstage_capture::planned_bytes(dome, &inputs.cameras, &local, inputs.frames)
        .map_err(|_| DoctorError::NoCameras)?;
    let frame_bytes = |id: &u32| {
        dome.camera(*id)
            .map_or(0, lightstage_capture::camera_frame_bytes)
    };
    let local_frame_bytes: u64 = local.iter().map(frame_bytes).sum();
    let largest = local.iter().map(frame_bytes).max().unwrap_or(1);
    let buffers = lightstage_capture::rig::camera_buffers(local.len(), largest) as u64;
    let u3v: Vec<u32> = local
        .iter()
        .copied()
        .filter(|id| {
            dome.camera(*id)
                .is_some_and(|c| c.uri.starts_with("u3v://"))
        })
        .collect();
    let receive_bytes_per_s = local
        .iter()
        .filter(|id| {
            dome.camera(**id)
                .is_some_and(|c| !c.uri.starts_with("sim://"))
        })
        .map(frame_bytes)
        .sum::<u64>() as f64
        * inputs.fps;
    Ok(Needs {
        disk_bytes: planned.saturating_add(lightstage_capture::DISK_MARGIN_BYTES),
        write_bytes_per_s: local_frame_bytes as f64 * inputs.fps,
        usbfs_bytes: u3v.iter().map(|id| buffers * frame_bytes(id)).sum(),
        u3v_cameras: u3v.len(),
        cores: receive_bytes_per_s / 1e9 * inputs.cpu_cost.cpu_s_per_gb(),
        local,
    })
}

/// Every check, in the order they are printed.
pub fn run(host: &dyn Host, inputs: &Inputs<'_>) -> Result<Report, DoctorError> {
    let needs = needs(inputs)?;
    let id = identity(host);
    let mut out = Vec::new();
    out.extend(serial_checks(host, inputs, &id));
    out.push(hid_check(host, inputs, &id));
    out.push(usb_check(host, inputs, &needs));
    out.extend(usb_camera_checks(host, inputs, &needs, &id));
    out.extend(gige_checks(host, inputs, &needs));
    out.extend(disk_checks(host, inputs, &needs));
    out.extend(cpu_checks(host, inputs, &needs));
    out.push(clock_check(host, inputs.dome));
    out.extend(node_checks(host, inputs));
    Ok(Report::new(out, inputs.cpu_cost.clone()))
}

/// Whether a device URI is the simulator's (or the whole dome is).
fn is_sim(inputs: &Inputs<'_>, uri: &str) -> bool {
    inputs.simulated || uri.starts_with("sim://")
}

/// `Uid:`, `Gid:` and `Groups:` of `/proc/self/status`.
pub fn parse_status_ids(text: &str) -> Option<(u32, Vec<u32>)> {
    let field = |name: &str| {
        text.lines().find_map(|l| l.strip_prefix(name)).map(|rest| {
            rest.split_whitespace()
                .filter_map(|v| v.parse::<u32>().ok())
                .collect::<Vec<u32>>()
        })
    };
    // The effective ids decide access: the second of Uid's four.
    let uid = *field("Uid:")?.get(1)?;
    let mut gids = field("Groups:").unwrap_or_default();
    if let Some(&gid) = field("Gid:")?.get(1) {
        gids.push(gid);
    }
    gids.sort_unstable();
    gids.dedup();
    Some((uid, gids))
}

/// `/etc/passwd`'s name for `uid`.
pub fn passwd_name(text: &str, uid: u32) -> Option<String> {
    text.lines().find_map(|l| {
        let f: Vec<&str> = l.split(':').collect();
        (f.len() > 2 && f[2].parse() == Ok(uid)).then(|| f[0].to_string())
    })
}

/// `/etc/group`: gid to name, and the gids listing `user` as a member.
pub fn parse_groups(text: &str, user: &str) -> (BTreeMap<u32, String>, Vec<u32>) {
    let mut names = BTreeMap::new();
    let mut member = Vec::new();
    for l in text.lines() {
        let f: Vec<&str> = l.split(':').collect();
        if f.len() < 4 {
            continue;
        }
        let Ok(gid) = f[2].parse::<u32>() else {
            continue;
        };
        names.insert(gid, f[0].to_string());
        if f[3].split(',').any(|m| m.trim() == user) {
            member.push(gid);
        }
    }
    (names, member)
}

fn group_names(host: &dyn Host) -> BTreeMap<u32, String> {
    parse_groups(&host.read("/etc/group").unwrap_or_default(), "").0
}

/// Who runs the doctor, from the root's `/proc/self/status`.
fn identity(host: &dyn Host) -> Identity {
    let (uid, gids) = host
        .read("/proc/self/status")
        .and_then(|t| parse_status_ids(&t))
        .unwrap_or((u32::MAX, Vec::new()));
    let name = host
        .read("/etc/passwd")
        .and_then(|t| passwd_name(&t, uid))
        .or_else(|| std::env::var("USER").ok())
        .unwrap_or_else(|| uid.to_string());
    let (_, listed_gids) = parse_groups(&host.read("/etc/group").unwrap_or_default(), &name);
    Identity {
        uid,
        gids,
        name,
        listed_gids,
    }
}

fn access_of(host: &dyn Host, path: &str, groups: &BTreeMap<u32, String>) -> Option<FileAccess> {
    host.stat(path).map(|s| FileAccess {
        mode: s.mode,
        uid: s.uid,
        gid: s.gid,
        group: groups.get(&s.gid).cloned(),
    })
}

/// Processes with `device` open: `/proc/PID/fd/*` links to it.
fn holders(host: &dyn Host, device: &str) -> Vec<Holder> {
    let target = host.canonical(device);
    let own = std::process::id().to_string();
    let mut found = Vec::new();
    for pid in host.list("/proc") {
        if !pid.bytes().all(|b| b.is_ascii_digit()) || pid == own {
            continue;
        }
        let fds = host.list(&format!("/proc/{pid}/fd"));
        let holds = fds.iter().any(|fd| {
            host.read_link(&format!("/proc/{pid}/fd/{fd}"))
                .is_some_and(|t| t == target || t == device)
        });
        if holds {
            let comm = host
                .read(&format!("/proc/{pid}/comm"))
                .map(|c| c.trim().to_string())
                .unwrap_or_default();
            found.push(Holder {
                pid: pid.parse().unwrap_or(0),
                comm,
            });
        }
    }
    found
}

fn serial_checks(host: &dyn Host, inputs: &Inputs<'_>, id: &Identity) -> Vec<Check> {
    let buses = inputs
        .dome
        .devices
        .as_ref()
        .map(|d| d.led_buses.clone())
        .unwrap_or_default();
    if inputs.simulated {
        return vec![checks::simulated("serial")];
    }
    if buses.is_empty() {
        return vec![checks::not_needed(
            "serial",
            "no LED buses (devices.led_buses)",
        )];
    }
    let groups = group_names(host);
    buses
        .iter()
        .map(|(bus, uri)| {
            let name = format!("serial.bus.{bus}");
            if is_sim(inputs, uri) {
                return checks::simulated(&name);
            }
            match uri.parse::<DeviceUri>() {
                Ok(DeviceUri::Serial { path, .. }) => {
                    let path = path.display().to_string();
                    let access = access_of(host, &path, &groups);
                    let held = if access.is_some() {
                        holders(host, &path)
                    } else {
                        Vec::new()
                    };
                    checks::serial_port(&name, &path, access.as_ref(), &held, id)
                }
                Ok(_) => checks::bad_uri(&name, &format!("`{uri}` is not a serial:// URI")),
                Err(e) => checks::bad_uri(&name, &e.to_string()),
            }
        })
        .collect()
}

/// `HID_ID=0003:000016C0:000005DF` of a hidraw device's uevent.
pub fn uevent_vid_pid(text: &str) -> Option<(u16, u16)> {
    let id = text.lines().find_map(|l| l.strip_prefix("HID_ID="))?;
    let mut parts = id.trim().split(':').skip(1);
    let vid = u32::from_str_radix(parts.next()?, 16).ok()?;
    let pid = u32::from_str_radix(parts.next()?, 16).ok()?;
    Some((u16::try_from(vid).ok()?, u16::try_from(pid).ok()?))
}

fn hid_check(host: &dyn Host, inputs: &Inputs<'_>, id: &Identity) -> Check {
    let sync = inputs.dome.devices.as_ref().and_then(|d| d.sync.clone());
    if inputs.simulated {
        return checks::simulated("hid.sync");
    }
    let Some(uri) = sync else {
        return checks::not_needed(
            "hid.sync",
            "no sync generator (devices.sync): software-timed",
        );
    };
    if is_sim(inputs, &uri) {
        return checks::simulated("hid.sync");
    }
    let (vid, pid, serial) = match uri.parse::<DeviceUri>() {
        Ok(DeviceUri::Hid { vid, pid, serial }) => (vid, pid, serial),
        Ok(_) => return checks::bad_uri("hid.sync", &format!("`{uri}` is not a hid:// URI")),
        Err(e) => return checks::bad_uri("hid.sync", &e.to_string()),
    };
    let groups = group_names(host);
    let node = host.list("/sys/class/hidraw").into_iter().find(|n| {
        let uevent = host
            .read(&format!("/sys/class/hidraw/{n}/device/uevent"))
            .unwrap_or_default();
        let serial_ok = serial.as_ref().is_none_or(|s| {
            uevent
                .lines()
                .any(|l| l.strip_prefix("HID_UNIQ=") == Some(s.as_str()))
        });
        uevent_vid_pid(&uevent) == Some((vid, pid)) && serial_ok
    });
    let dev = node.map(|n| format!("/dev/{n}"));
    let access = dev.as_ref().and_then(|d| access_of(host, d, &groups));
    let found = dev.as_deref().zip(access.as_ref());
    checks::hid_sync("hid.sync", (vid, pid), found, id)
}

fn usb_check(host: &dyn Host, inputs: &Inputs<'_>, needs: &Needs) -> Check {
    if inputs.simulated {
        return checks::simulated("usb.usbfs_memory_mb");
    }
    if needs.u3v_cameras == 0 {
        return checks::not_needed(
            "usb.usbfs_memory_mb",
            "no USB3 Vision cameras ingested here",
        );
    }
    let limit = host
        .read("/sys/module/usbcore/parameters/usbfs_memory_mb")
        .and_then(|t| t.trim().parse().ok());
    checks::usbfs_memory(limit, needs.usbfs_bytes, needs.u3v_cameras)
}

/// Each local USB3 Vision camera's usbfs node: the USB device in
/// `/sys/bus/usb/devices` with its VID:PID and serial, at
/// `/dev/bus/usb/BUSNUM/DEVNUM`.
fn usb_camera_checks(
    host: &dyn Host,
    inputs: &Inputs<'_>,
    needs: &Needs,
    id: &Identity,
) -> Vec<Check> {
    if inputs.simulated {
        return Vec::new();
    }
    let groups = group_names(host);
    let attr = |dev: &str, name: &str| {
        host.read(&format!("/sys/bus/usb/devices/{dev}/{name}"))
            .map(|t| t.trim().to_string())
    };
    // Devices, not their interfaces (`2-1:1.0`).
    let devices: Vec<String> = host
        .list("/sys/bus/usb/devices")
        .into_iter()
        .filter(|d| !d.contains(':'))
        .collect();
    let mut out = Vec::new();
    for cam in needs.local.iter().filter_map(|c| inputs.dome.camera(*c)) {
        if !cam.uri.starts_with("u3v://") {
            continue;
        }
        let name = format!("usb.camera.{}", cam.id);
        let (vid, pid, serial) = match cam.uri.parse::<DeviceUri>() {
            Ok(DeviceUri::U3v { vid, pid, serial }) => (vid, pid, serial),
            Ok(_) => continue,
            Err(e) => {
                out.push(checks::bad_uri(&name, &e.to_string()));
                continue;
            }
        };
        let hex = |v: Option<String>| v.and_then(|t| u16::from_str_radix(&t, 16).ok());
        let node = devices.iter().find_map(|d| {
            let matches = hex(attr(d, "idVendor")) == Some(vid)
                && hex(attr(d, "idProduct")) == Some(pid)
                && attr(d, "serial").as_deref() == Some(serial.as_str());
            if !matches {
                return None;
            }
            let bus: u32 = attr(d, "busnum")?.parse().ok()?;
            let dev: u32 = attr(d, "devnum")?.parse().ok()?;
            Some(format!("/dev/bus/usb/{bus:03}/{dev:03}"))
        });
        let access = node.as_ref().and_then(|n| access_of(host, n, &groups));
        let found = node.as_deref().zip(access.as_ref());
        out.push(checks::usb_camera(&name, (vid, pid), &serial, found, id));
    }
    out
}

/// One `/proc/net/route` row: interface, destination, mask, metric.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Route {
    pub iface: String,
    pub destination: Ipv4Addr,
    pub mask: Ipv4Addr,
    pub metric: u32,
}

/// `/proc/net/route`: addresses are hex in host (little-endian) order.
pub fn parse_routes(text: &str) -> Vec<Route> {
    let hex = |s: &str| {
        u32::from_str_radix(s, 16)
            .ok()
            .map(|v| Ipv4Addr::from(v.swap_bytes()))
    };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            if f.len() < 8 {
                return None;
            }
            Some(Route {
                iface: f[0].to_string(),
                destination: hex(f[1])?,
                mask: hex(f[7])?,
                metric: f[6].parse().ok()?,
            })
        })
        .collect()
}

/// The interface a packet to `ip` leaves by: the longest matching prefix,
/// then the lowest metric. Loopback addresses leave by `lo`, which the
/// main table does not list.
pub fn route_interface(routes: &[Route], ip: Ipv4Addr) -> Option<String> {
    if ip.is_loopback() {
        return Some("lo".into());
    }
    routes
        .iter()
        .filter(|r| u32::from(ip) & u32::from(r.mask) == u32::from(r.destination))
        .max_by_key(|r| (u32::from(r.mask).count_ones(), std::cmp::Reverse(r.metric)))
        .map(|r| r.iface.clone())
}

fn read_num<T: std::str::FromStr>(host: &dyn Host, path: &str) -> Option<T> {
    host.read(path).and_then(|t| t.trim().parse().ok())
}

fn gige_checks(host: &dyn Host, inputs: &Inputs<'_>, needs: &Needs) -> Vec<Check> {
    let dome = inputs.dome;
    let gige: Vec<&lightstage_schemas::Camera> = needs
        .local
        .iter()
        .filter_map(|id| dome.camera(*id))
        .filter(|c| c.uri.starts_with("gige://"))
        .collect();
    if inputs.simulated {
        return vec![checks::simulated("gige")];
    }
    if gige.is_empty() {
        return vec![checks::not_needed(
            "gige",
            "no GigE Vision cameras ingested here",
        )];
    }
    let routes = parse_routes(&host.read("/proc/net/route").unwrap_or_default());
    let mut out = Vec::new();
    // Interface to its cameras' frame bytes.
    let mut per_iface: BTreeMap<String, (usize, u64)> = BTreeMap::new();
    for cam in gige {
        let name = format!("gige.camera.{}", cam.id);
        let host_name = match cam.uri.parse::<DeviceUri>() {
            Ok(DeviceUri::Gige { host }) => host,
            Ok(_) => continue,
            Err(e) => {
                out.push(checks::bad_uri(&name, &e.to_string()));
                continue;
            }
        };
        let iface = host
            .resolve_ipv4(&host_name)
            .and_then(|ip| route_interface(&routes, ip));
        if iface.is_none() {
            out.push(checks::gige_route(&name, &host_name, None));
        }
        if let Some(i) = iface {
            let e = per_iface.entry(i).or_default();
            e.0 += 1;
            e.1 += lightstage_capture::camera_frame_bytes(cam);
        }
    }
    let packet = lightstage_capture::cameras::GIGE_PACKET_BYTES;
    for (iface, (_, frame_bytes)) in &per_iface {
        let net = format!("/sys/class/net/{iface}");
        out.push(checks::gige_mtu(
            iface,
            read_num(host, &format!("{net}/mtu")),
            packet,
        ));
        let wire_bits = *frame_bytes as f64 * inputs.fps * 8.0
            / crate::nodes_plan::capacity::gvsp_payload_fraction();
        // Loopback (the simulator's GigE cameras) has no link to fill
        // and no reverse path to filter.
        if iface == "lo" {
            continue;
        }
        out.push(checks::gige_speed(
            iface,
            read_num(host, &format!("{net}/speed")),
            wire_bits,
        ));
        out.push(checks::rp_filter(
            iface,
            read_num(host, "/proc/sys/net/ipv4/conf/all/rp_filter"),
            read_num(host, &format!("/proc/sys/net/ipv4/conf/{iface}/rp_filter")),
        ));
    }
    out.push(checks::rmem_max(
        read_num(host, "/proc/sys/net/core/rmem_max"),
        lightstage_capture::cameras::GIGE_RECV_BUFFER_BYTES as u64,
    ));
    out
}

/// `dir`, or its nearest existing ancestor (the data directory may not
/// exist before the first take).
fn existing_ancestor(dir: &Path) -> Option<PathBuf> {
    let absolute = std::path::absolute(dir).ok()?;
    absolute
        .ancestors()
        .find(|p| p.is_dir())
        .map(Path::to_path_buf)
}

fn disk_checks(host: &dyn Host, inputs: &Inputs<'_>, needs: &Needs) -> Vec<Check> {
    let data = inputs.data.display().to_string();
    let Some(dir) = existing_ancestor(&inputs.data) else {
        return vec![checks::disk_free(
            &data,
            Err(format!("{data}: no existing directory on its path")),
            needs.disk_bytes,
        )];
    };
    let mut free = checks::disk_free(&data, host.free_bytes(&dir), needs.disk_bytes);
    let probe =
        (inputs.write_test_bytes > 0).then(|| host.write_probe(&dir, inputs.write_test_bytes));
    let mut rate = checks::disk_write(probe, needs.write_bytes_per_s);
    if dir != std::path::absolute(&inputs.data).unwrap_or_default() {
        let note = format!("{data} does not exist yet; measured on {}", dir.display());
        for c in [&mut free, &mut rate] {
            c.detail = if c.detail.is_empty() {
                note.clone()
            } else {
                format!("{}; {note}", c.detail)
            };
        }
    }
    vec![free, rate]
}

/// `/sys/devices/system/cpu/online`: ranges such as `0-3,8-11`.
pub fn count_cpus(text: &str) -> Option<usize> {
    let mut n = 0;
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        n += match part.split_once('-') {
            Some((a, b)) => b.parse::<usize>().ok()?.checked_sub(a.parse().ok()?)? + 1,
            None => {
                part.parse::<usize>().ok()?;
                1
            }
        };
    }
    (n > 0).then_some(n)
}

fn cpu_checks(host: &dyn Host, inputs: &Inputs<'_>, needs: &Needs) -> Vec<Check> {
    let cores = if inputs.simulated {
        checks::simulated("cpu.cores")
    } else {
        checks::cpu_cores(
            host.read("/sys/devices/system/cpu/online")
                .and_then(|t| count_cpus(&t)),
            needs.cores,
            &inputs.cpu_cost,
        )
    };
    let governors: Vec<(String, String)> = host
        .list("/sys/devices/system/cpu")
        .into_iter()
        .filter(|n| {
            n.strip_prefix("cpu")
                .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
        })
        .filter_map(|n| {
            let g = host.read(&format!(
                "/sys/devices/system/cpu/{n}/cpufreq/scaling_governor"
            ))?;
            Some((n, g.trim().to_string()))
        })
        .collect();
    vec![cores, checks::cpu_governor(&governors)]
}

/// The file systemd-timesyncd touches once the clock is synchronized.
pub const TIMESYNC_FILE: &str = "/run/systemd/timesync/synchronized";

fn clock_check(host: &dyn Host, dome: &DomeCalibration) -> Check {
    let nodes = dome.devices.as_ref().map_or(0, |d| d.nodes.len());
    let state = if host.stat(TIMESYNC_FILE).is_some() {
        ClockState::Synchronized(format!("{TIMESYNC_FILE} exists (systemd-timesyncd)"))
    } else {
        host.clock_state().unwrap_or_else(|| {
            ClockState::Unknown(format!(
                "no {TIMESYNC_FILE}, and timedatectl gave no answer (asked only with --root /)"
            ))
        })
    };
    checks::clock(nodes, &state)
}

fn node_checks(host: &dyn Host, inputs: &Inputs<'_>) -> Vec<Check> {
    let nodes = inputs
        .dome
        .devices
        .as_ref()
        .map(|d| d.nodes.clone())
        .unwrap_or_default();
    if nodes.is_empty() {
        return vec![checks::not_needed(
            "nodes",
            "no capture nodes (devices.nodes)",
        )];
    }
    let ours = format!("lightstage {}", env!("CARGO_PKG_VERSION"));
    nodes
        .iter()
        .map(|(name, n)| {
            let answer = host.node_version(name, n, &inputs.token);
            checks::node(name, &n.url, answer, &ours)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proc_status_gives_the_effective_ids_and_groups() {
        let text =
            "Name:\tx\nUid:\t1000\t1001\t1000\t1000\nGid:\t100\t100\t100\t100\nGroups:\t20 27 \n";
        assert_eq!(parse_status_ids(text), Some((1001, vec![20, 27, 100])));
    }

    #[test]
    fn group_file_lists_members() {
        let (names, member) = parse_groups(
            "dialout:x:20:eng,other\nroot:x:0:\nplugdev:x:46:other\n",
            "eng",
        );
        assert_eq!(names.get(&20).map(String::as_str), Some("dialout"));
        assert_eq!(member, vec![20]);
    }

    #[test]
    fn routes_pick_the_longest_prefix() {
        let text = "Iface\tDestination\tGateway\tFlags\tRefCnt\tUse\tMetric\tMask\tMTU\tWindow\tIRTT\n\
            eth0\t00000000\t0102A8C0\t0003\t0\t0\t100\t00000000\t0\t0\t0\n\
            eth1\t0000A8C0\t00000000\t0001\t0\t0\t0\t0000FFFF\t0\t0\t0\n\
            eth2\t000AA8C0\t00000000\t0001\t0\t0\t0\t00FFFFFF\t0\t0\t0\n";
        let routes = parse_routes(text);
        assert_eq!(routes.len(), 3);
        assert_eq!(routes[2].destination, Ipv4Addr::new(192, 168, 10, 0));
        let at = |s: &str| route_interface(&routes, s.parse().unwrap());
        assert_eq!(at("192.168.10.5").as_deref(), Some("eth2"));
        assert_eq!(at("192.168.11.5").as_deref(), Some("eth1"));
        assert_eq!(at("10.0.0.1").as_deref(), Some("eth0"));
        assert_eq!(at("127.0.1.3").as_deref(), Some("lo"));
        assert_eq!(
            route_interface(&routes[1..], "10.0.0.1".parse().unwrap()),
            None
        );
    }

    #[test]
    fn uevent_and_cpu_lists_parse() {
        assert_eq!(
            uevent_vid_pid("DRIVER=hid-generic\nHID_ID=0003:000016C0:000005DF\nHID_NAME=x\n"),
            Some((0x16c0, 0x05df))
        );
        assert_eq!(uevent_vid_pid("HID_NAME=x\n"), None);
        assert_eq!(count_cpus("0-3,8-11\n"), Some(8));
        assert_eq!(count_cpus("0\n"), Some(1));
        assert_eq!(count_cpus("3-1"), None);
    }
}
