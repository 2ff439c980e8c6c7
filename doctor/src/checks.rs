//! The checks themselves: pure functions of what was measured and what is
//! needed, each giving one [`Check`]. No I/O here; [`super::gather`] reads
//! the host and calls these.

use super::{Check, CpuCost, Status};

/// The highest fraction of a link or of the CPUs a take may fill before
/// the check warns: the same headroom the node planner keeps
/// (`nodes_plan::capacity::FILL_FRACTION`).
pub const FILL_FRACTION: f64 = crate::nodes_plan::capacity::FILL_FRACTION;

/// A device node's owner, group and mode bits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileAccess {
    pub mode: u32,
    pub uid: u32,
    pub gid: u32,
    /// The group's name (`/etc/group`), when known.
    pub group: Option<String>,
}

/// Who runs the doctor: the process's ids (`/proc/self/status`) and the
/// groups `/etc/group` lists the user in (which a new login would have).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    pub uid: u32,
    pub gids: Vec<u32>,
    pub name: String,
    pub listed_gids: Vec<u32>,
}

/// A process holding a device open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Holder {
    pub pid: u32,
    pub comm: String,
}

/// Whether `id` may open a file of `access` for reading and writing, by
/// the kernel's rule: the owner's bits for the owner, else the group's for
/// a member, else the others'. Root may always.
pub fn may_read_write(access: &FileAccess, id: &Identity) -> bool {
    let rw = if id.uid == 0 {
        return true;
    } else if access.uid == id.uid {
        0o600
    } else if id.gids.contains(&access.gid) {
        0o060
    } else {
        0o006
    };
    access.mode & rw == rw
}

fn mode_text(a: &FileAccess) -> String {
    format!(
        "mode {:04o} owner {} group {}",
        a.mode & 0o7777,
        a.uid,
        a.group.clone().unwrap_or_else(|| a.gid.to_string())
    )
}

/// The command that gives `id` access to a node of `access`: join its
/// group when the group may read and write, else a udev rule (`match_` is
/// the rule's device match) that makes it so for group `group`.
fn access_fix(access: &FileAccess, id: &Identity, udev_match: &str, group: &str) -> String {
    let group_rw = access.mode & 0o060 == 0o060 && access.gid != 0;
    match (&access.group, group_rw) {
        (Some(name), true) if id.listed_gids.contains(&access.gid) => format!(
            "log in again (or `newgrp {name}`): /etc/group lists {} in {name}, this session lacks it",
            id.name
        ),
        (Some(name), true) => format!("sudo usermod -aG {name} {} && log in again", id.name),
        _ => format!(
            "echo '{udev_match}, GROUP=\"{group}\", MODE=\"0660\"' | sudo tee /etc/udev/rules.d/70-lightstage.rules && sudo udevadm control --reload && sudo udevadm trigger && sudo usermod -aG {group} {}",
            id.name
        ),
    }
}

fn ok(name: &str, measured: String, needed: String, detail: String) -> Check {
    Check::new(name, Status::Ok, measured, needed, None, detail)
}

/// A device check on the simulated dome: there is no device to check.
pub fn simulated(name: &str) -> Check {
    ok(
        name,
        "simulated".into(),
        "-".into(),
        "the simulated dome has no real device".into(),
    )
}

/// A check with nothing to check on this rig (`why` says what is absent).
pub fn not_needed(name: &str, why: &str) -> Check {
    ok(name, "none".into(), "-".into(), why.into())
}

/// A device URI of the calibration that does not parse.
pub fn bad_uri(name: &str, error: &str) -> Check {
    Check::new(
        name,
        Status::Fail,
        "unparsable URI".into(),
        "a device URI (drivers/src/uri.rs)".into(),
        Some("correct the URI in the calibration file".into()),
        error.into(),
    )
}

/// An LED bus's serial port: it exists, `id` may open it for reading and
/// writing, and no process holds it (the serial transport opens it
/// exclusively, so any other holder makes the open fail).
pub fn serial_port(
    name: &str,
    path: &str,
    access: Option<&FileAccess>,
    holders: &[Holder],
    id: &Identity,
) -> Check {
    let needed = "present, read-write for this user, held by no process".to_string();
    let Some(access) = access else {
        return Check::new(
            name,
            Status::Fail,
            format!("{path} absent"),
            needed,
            Some(format!(
                "plug in the bus's USB-RS485 adapter, then `ls -l /dev/serial/by-id/` and put that path in devices.led_buses ({path} today)"
            )),
            String::new(),
        );
    };
    if !may_read_write(access, id) {
        let kernel = path.rsplit('/').next().unwrap_or(path);
        return Check::new(
            name,
            Status::Fail,
            format!(
                "{path} {} not read-write for {}",
                mode_text(access),
                id.name
            ),
            needed,
            Some(access_fix(
                access,
                id,
                &format!("KERNEL==\"{kernel}\""),
                "dialout",
            )),
            String::new(),
        );
    }
    if let Some(h) = holders.first() {
        let fix = if h.comm == "ModemManager" {
            "sudo systemctl disable --now ModemManager".to_string()
        } else {
            format!("kill {}", h.pid)
        };
        return Check::new(
            name,
            Status::Fail,
            format!("{path} held open by pid {} ({})", h.pid, h.comm),
            needed,
            Some(fix),
            "the serial transport opens the port exclusively (TIOCEXCL)".into(),
        );
    }
    ok(
        name,
        format!("{path} {}", mode_text(access)),
        needed,
        String::new(),
    )
}

/// The sync generator's hidraw node (`found`: the node and its access, or
/// none when no hidraw device has the URI's VID:PID).
pub fn hid_sync(
    name: &str,
    vid_pid: (u16, u16),
    found: Option<(&str, &FileAccess)>,
    id: &Identity,
) -> Check {
    let (vid, pid) = vid_pid;
    let absent = Absent {
        measured: format!("no hidraw device {vid:04x}:{pid:04x}"),
        fix: format!("plug in the sync generator and check `lsusb -d {vid:04x}:{pid:04x}`"),
        looked: "looked in /sys/class/hidraw/*/device/uevent (HID_ID)",
    };
    device_node(
        name,
        format!("a hidraw node for {vid:04x}:{pid:04x}, read-write for this user"),
        found.ok_or(absent),
        id,
        &format!(
            "KERNEL==\"hidraw*\", ATTRS{{idVendor}}==\"{vid:04x}\", ATTRS{{idProduct}}==\"{pid:04x}\""
        ),
    )
}

/// A USB3 Vision camera's usbfs node (`found`: `/dev/bus/usb/BBB/DDD`
/// and its access, or none when no USB device has the URI's VID:PID and
/// serial). rusb opens the node read-write.
pub fn usb_camera(
    name: &str,
    vid_pid: (u16, u16),
    serial: &str,
    found: Option<(&str, &FileAccess)>,
    id: &Identity,
) -> Check {
    let (vid, pid) = vid_pid;
    let absent = Absent {
        measured: format!("no USB device {vid:04x}:{pid:04x} serial {serial}"),
        fix: format!(
            "plug in the camera and check `lsusb -v -d {vid:04x}:{pid:04x} | grep iSerial`"
        ),
        looked: "looked in /sys/bus/usb/devices/*/{idVendor,idProduct,serial}",
    };
    device_node(
        name,
        format!("a USB device {vid:04x}:{pid:04x} serial {serial}, read-write for this user"),
        found.ok_or(absent),
        id,
        &format!(
            "SUBSYSTEM==\"usb\", ATTRS{{idVendor}}==\"{vid:04x}\", ATTRS{{idProduct}}==\"{pid:04x}\""
        ),
    )
}

/// What a device check reports when no node matches.
struct Absent {
    measured: String,
    fix: String,
    looked: &'static str,
}

/// A device node the daemon opens read-write: failing when absent or not
/// read-write for `id` (the fix is a udev rule matching `udev_match`).
fn device_node(
    name: &str,
    needed: String,
    found: Result<(&str, &FileAccess), Absent>,
    id: &Identity,
    udev_match: &str,
) -> Check {
    let (node, access) = match found {
        Ok(found) => found,
        Err(a) => {
            return Check::new(
                name,
                Status::Fail,
                a.measured,
                needed,
                Some(a.fix),
                a.looked.into(),
            );
        }
    };
    if !may_read_write(access, id) {
        let measured = format!(
            "{node} {} not read-write for {}",
            mode_text(access),
            id.name
        );
        let fix = access_fix(access, id, udev_match, "lightstage");
        return Check::new(
            name,
            Status::Fail,
            measured,
            needed,
            Some(fix),
            String::new(),
        );
    }
    ok(
        name,
        format!("{node} {}", mode_text(access)),
        needed,
        String::new(),
    )
}

const MIB: u64 = 1 << 20;

/// usbfs's memory cap (`usbfs_memory_mb`; 0 is unlimited, none when the
/// parameter is absent) against the USB3 Vision cameras' pools.
pub fn usbfs_memory(limit_mb: Option<u64>, needed_bytes: u64, cameras: usize) -> Check {
    let needed_mb = needed_bytes.div_ceil(MIB);
    let needed = format!("{needed_mb} MB (USB3 Vision cameras: {cameras}, x pool buffers x frame)");
    let fix = Some(format!(
        "echo {needed_mb} | sudo tee /sys/module/usbcore/parameters/usbfs_memory_mb (and usbcore.usbfs_memory_mb={needed_mb} on the kernel command line)"
    ));
    match limit_mb {
        None => Check::new(
            "usb.usbfs_memory_mb",
            Status::Warn,
            "absent".into(),
            needed,
            None,
            "/sys/module/usbcore/parameters/usbfs_memory_mb is missing: is usbcore loaded?".into(),
        ),
        Some(0) => ok(
            "usb.usbfs_memory_mb",
            "0 (unlimited)".into(),
            needed,
            String::new(),
        ),
        Some(mb) if mb >= needed_mb => ok(
            "usb.usbfs_memory_mb",
            format!("{mb} MB"),
            needed,
            String::new(),
        ),
        Some(mb) => Check::new(
            "usb.usbfs_memory_mb",
            Status::Fail,
            format!("{mb} MB"),
            needed,
            fix,
            String::new(),
        ),
    }
}

/// A GigE camera with no route (`iface` none) or its interface.
pub fn gige_route(name: &str, host: &str, iface: Option<&str>) -> Check {
    match iface {
        Some(i) => ok(
            name,
            format!("{host} via {i}"),
            "a route".into(),
            String::new(),
        ),
        None => Check::new(
            name,
            Status::Fail,
            format!("no route to {host}"),
            "a route".into(),
            Some(format!(
                "sudo ip addr add <an address in the camera's subnet>/24 dev <the camera's interface>  (then `ip route get {host}`)"
            )),
            "looked up in /proc/net/route".into(),
        ),
    }
}

/// An interface's MTU against the GVSP packet size the driver asks for.
pub fn gige_mtu(iface: &str, mtu: Option<u32>, packet_bytes: u32) -> Check {
    let name = format!("gige.{iface}.mtu");
    let needed = format!("{packet_bytes} bytes (GVSP packet size)");
    match mtu {
        Some(m) if m >= packet_bytes => ok(&name, format!("{m} bytes"), needed, String::new()),
        measured => Check::new(
            &name,
            Status::Fail,
            measured.map_or("unreadable".into(), |m| format!("{m} bytes")),
            needed,
            Some(format!("sudo ip link set dev {iface} mtu {packet_bytes}")),
            "every switch on the path needs jumbo frames too".into(),
        ),
    }
}

/// An interface's link speed (Mb/s, `/sys/class/net/IF/speed`; negative or
/// none when the driver does not say) against its cameras' wire rate.
pub fn gige_speed(iface: &str, speed_mbps: Option<i64>, needed_bits_per_s: f64) -> Check {
    let name = format!("gige.{iface}.speed");
    let needed_mbps = needed_bits_per_s / 1e6;
    let needed = format!("{needed_mbps:.0} Mb/s (its cameras' GVSP wire rate)");
    let Some(speed) = speed_mbps.filter(|s| *s > 0) else {
        return Check::new(
            &name,
            Status::Warn,
            "unknown".into(),
            needed,
            Some(format!("ethtool {iface}")),
            "the driver reports no link speed (link down, or a virtual interface)".into(),
        );
    };
    let speed_f = speed as f64;
    let measured = format!("{speed} Mb/s");
    if needed_mbps > speed_f {
        Check::new(
            &name,
            Status::Fail,
            measured,
            needed,
            Some(
                "move cameras to another interface or a capture node (`lightstage nodes plan`), or lower --fps"
                    .into(),
            ),
            String::new(),
        )
    } else if needed_mbps > FILL_FRACTION * speed_f {
        Check::new(
            &name,
            Status::Warn,
            measured,
            needed,
            Some(
                "move cameras to another interface or a capture node (`lightstage nodes plan`)"
                    .into(),
            ),
            format!("above {:.0} % of the link", FILL_FRACTION * 100.0),
        )
    } else {
        ok(&name, measured, needed, String::new())
    }
}

/// `net.core.rmem_max` against the receive buffer each GVSP socket asks for.
pub fn rmem_max(value: Option<u64>, needed_bytes: u64) -> Check {
    let needed = format!("{needed_bytes} bytes (each GVSP socket's SO_RCVBUF)");
    match value {
        Some(v) if v >= needed_bytes => {
            ok("gige.rmem_max", format!("{v} bytes"), needed, String::new())
        }
        measured => Check::new(
            "gige.rmem_max",
            Status::Fail,
            measured.map_or("unreadable".into(), |v| format!("{v} bytes")),
            needed,
            Some(format!(
                "sudo sysctl -w net.core.rmem_max={needed_bytes} (persist it in /etc/sysctl.d/)"
            )),
            "the kernel caps the socket's buffer at rmem_max; a frame's burst then overflows it"
                .into(),
        ),
    }
}

/// Reverse-path filtering on a camera interface: the kernel uses the
/// larger of `conf/all` and `conf/IF`; 1 (strict) drops a camera's packets
/// whose source would route out of another interface (discovery answers
/// from a camera with a link-local or misconfigured address, a second NIC
/// in the same subnet).
pub fn rp_filter(iface: &str, all: Option<u32>, on_iface: Option<u32>) -> Check {
    let name = format!("gige.{iface}.rp_filter");
    let effective = all.unwrap_or(0).max(on_iface.unwrap_or(0));
    let measured = format!(
        "{effective} (all {}, {iface} {})",
        all.map_or("?".into(), |v| v.to_string()),
        on_iface.map_or("?".into(), |v| v.to_string())
    );
    let needed = "0 (off) or 2 (loose)".to_string();
    if effective == 1 {
        Check::new(
            &name,
            Status::Warn,
            measured,
            needed,
            Some(format!(
                "sudo sysctl -w net.ipv4.conf.all.rp_filter=2 net.ipv4.conf.{iface}.rp_filter=2"
            )),
            "strict filtering drops packets from cameras reached by another route".into(),
        )
    } else {
        ok(&name, measured, needed, String::new())
    }
}

fn gb(bytes: u64) -> String {
    format!("{:.2} GB", bytes as f64 / 1e9)
}

/// Free space on the data directory's file system against the take's
/// planned bytes plus the capture's margin.
pub fn disk_free(dir: &str, free: Result<u64, String>, needed_bytes: u64) -> Check {
    let needed = format!("{} (the planned take and its margin)", gb(needed_bytes));
    match free {
        Ok(f) if f >= needed_bytes => ok("disk.free", gb(f), needed, format!("on {dir}")),
        Ok(f) => Check::new(
            "disk.free",
            Status::Fail,
            gb(f),
            needed,
            Some(format!(
                "free space on {dir}, point --data at a larger disk, or plan a shorter take (--seconds)"
            )),
            format!("on {dir}"),
        ),
        Err(e) => Check::new(
            "disk.free",
            Status::Fail,
            "unreadable".into(),
            needed,
            Some(format!("mkdir -p {dir}")),
            e,
        ),
    }
}

/// What the write probe measured.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteProbe {
    pub bytes: u64,
    pub bytes_per_s: f64,
    /// Whether it was written with O_DIRECT (else buffered, then fsync).
    pub direct: bool,
    pub note: String,
}

fn rate(bytes_per_s: f64) -> String {
    format!("{:.0} MB/s", bytes_per_s / 1e6)
}

/// The measured write rate against the take's frame rate in bytes.
pub fn disk_write(probe: Option<Result<WriteProbe, String>>, needed_bytes_per_s: f64) -> Check {
    let needed = format!("{} (the take's frames)", rate(needed_bytes_per_s));
    let probe = match probe {
        None => {
            return Check::new(
                "disk.write_rate",
                Status::Warn,
                "not measured".into(),
                needed,
                Some("run without --write-test-mib 0".into()),
                String::new(),
            );
        }
        Some(Err(e)) => {
            return Check::new(
                "disk.write_rate",
                Status::Fail,
                "write failed".into(),
                needed,
                Some("check the data directory's permissions and disk".into()),
                e,
            );
        }
        Some(Ok(p)) => p,
    };
    let mut detail = format!(
        "{} MiB {}",
        probe.bytes >> 20,
        if probe.direct {
            "with O_DIRECT"
        } else {
            "buffered, then fsync"
        }
    );
    if !probe.note.is_empty() {
        detail = format!("{detail}; {}", probe.note);
    }
    let measured = rate(probe.bytes_per_s);
    let fix = Some(
        "point --data at a faster disk (NVMe, RAID 0), or move cameras to capture nodes".into(),
    );
    if probe.bytes_per_s < needed_bytes_per_s {
        Check::new(
            "disk.write_rate",
            Status::Fail,
            measured,
            needed,
            fix,
            detail,
        )
    } else if needed_bytes_per_s > FILL_FRACTION * probe.bytes_per_s {
        Check::new(
            "disk.write_rate",
            Status::Warn,
            measured,
            needed,
            fix,
            format!(
                "{detail}; above {:.0} % of the measured rate",
                FILL_FRACTION * 100.0
            ),
        )
    } else {
        ok("disk.write_rate", measured, needed, detail)
    }
}

/// Online CPUs against the cores the local cameras' receive costs at
/// `cost` (its source in the needed figure and the detail).
pub fn cpu_cores(cores: Option<usize>, needed_cores: f64, cost: &CpuCost) -> Check {
    let needed = format!(
        "{needed_cores:.2} cores (receive at {} CPU s/GB, {})",
        match cost {
            CpuCost::Quoted(q) => format!("{}", q.cpu_s_per_gb),
            CpuCost::Measured(m) => format!("{:.3}", m.cpu_s_per_gb),
        },
        cost.source()
    );
    let Some(cores) = cores else {
        return Check::new(
            "cpu.cores",
            Status::Warn,
            "unknown".into(),
            needed,
            None,
            "/sys/devices/system/cpu/online is unreadable".into(),
        );
    };
    let have = cores as f64;
    let fix = Some("move cameras to capture nodes (`lightstage nodes plan`)".into());
    let detail = format!(
        "{}; a floor: a real NIC's interrupts and the writers cost more",
        cost.describe()
    );
    if needed_cores > have {
        Check::new(
            "cpu.cores",
            Status::Fail,
            format!("{cores}"),
            needed,
            fix,
            detail,
        )
    } else if needed_cores > FILL_FRACTION * have {
        Check::new(
            "cpu.cores",
            Status::Warn,
            format!("{cores}"),
            needed,
            fix,
            detail,
        )
    } else {
        ok("cpu.cores", format!("{cores}"), needed, detail)
    }
}

/// Each CPU's frequency governor (`cpu_n`, governor): anything but
/// `performance` lets a core clock down between frames and wake late.
pub fn cpu_governor(governors: &[(String, String)]) -> Check {
    let needed = "performance on every CPU".to_string();
    if governors.is_empty() {
        return ok(
            "cpu.governor",
            "no cpufreq".into(),
            needed,
            "no scaling_governor: fixed frequency, or a VM".into(),
        );
    }
    let others: Vec<String> = governors
        .iter()
        .filter(|(_, g)| g != "performance")
        .map(|(cpu, g)| format!("{cpu} {g}"))
        .collect();
    if others.is_empty() {
        ok(
            "cpu.governor",
            "performance".into(),
            needed,
            format!("{} CPUs", governors.len()),
        )
    } else {
        Check::new(
            "cpu.governor",
            Status::Warn,
            others.join(", "),
            needed,
            Some(
                "echo performance | sudo tee /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor"
                    .into(),
            ),
            String::new(),
        )
    }
}

/// Whether the host's clock is synchronized, and by what evidence.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ClockState {
    Synchronized(String),
    Unsynchronized(String),
    Unknown(String),
}

/// The clock's synchronization, which a rig with capture nodes needs: the
/// nodes' frames are matched to the controller's by clock offsets.
pub fn clock(nodes: usize, state: &ClockState) -> Check {
    if nodes == 0 {
        return not_needed("clock.sync", "no capture nodes (devices.nodes)");
    }
    let needed = format!("synchronized (NTP or PTP; capture nodes: {nodes})");
    let fix = Some("sudo timedatectl set-ntp true (or run chronyd, or ptp4l and phc2sys)".into());
    match state {
        ClockState::Synchronized(how) => {
            ok("clock.sync", "synchronized".into(), needed, how.clone())
        }
        ClockState::Unsynchronized(how) => Check::new(
            "clock.sync",
            Status::Warn,
            "unsynchronized".into(),
            needed,
            fix,
            how.clone(),
        ),
        ClockState::Unknown(how) => Check::new(
            "clock.sync",
            Status::Warn,
            "unknown".into(),
            needed,
            fix,
            how.clone(),
        ),
    }
}

/// A capture node's answer to `GET /api/v1/node`: its software version,
/// or why it did not answer.
pub fn node(name: &str, url: &str, answer: Result<String, String>, ours: &str) -> Check {
    let check_name = format!("node.{name}");
    let needed = format!("answers at {url} with {ours}");
    match answer {
        Ok(v) if v == ours => ok(&check_name, v, needed, String::new()),
        Ok(v) => Check::new(
            &check_name,
            Status::Warn,
            v,
            needed,
            Some(format!("install {ours} on node {name}")),
            "the node runs another version".into(),
        ),
        Err(e) => Check::new(
            &check_name,
            Status::Fail,
            "no answer".into(),
            needed,
            Some(format!(
                "start `lightstage node serve` on {name} with the controller's token (LIGHTSTAGE_TOKEN)"
            )),
            e,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn user(gids: &[u32], listed: &[u32]) -> Identity {
        Identity {
            uid: 1000,
            gids: gids.to_vec(),
            name: "eng".into(),
            listed_gids: listed.to_vec(),
        }
    }

    fn dev(mode: u32, gid: u32, group: &str) -> FileAccess {
        FileAccess {
            mode,
            uid: 0,
            gid,
            group: Some(group.into()),
        }
    }

    #[test]
    fn group_members_may_open_a_0660_node_others_may_not() {
        let tty = dev(0o660, 20, "dialout");
        assert!(may_read_write(&tty, &user(&[1000, 20], &[20])));
        assert!(!may_read_write(&tty, &user(&[1000], &[])));
        // The owner's bits decide for the owner, even when others' allow.
        let own = FileAccess {
            mode: 0o066,
            uid: 1000,
            gid: 5,
            group: None,
        };
        assert!(!may_read_write(&own, &user(&[5], &[])));
        let root = Identity {
            uid: 0,
            ..user(&[], &[])
        };
        assert!(may_read_write(&dev(0o000, 0, "root"), &root));
    }

    #[test]
    fn serial_fix_names_the_group_or_asks_for_a_new_login() {
        let tty = dev(0o660, 20, "dialout");
        let c = serial_port(
            "serial.bus.0",
            "/dev/ttyUSB0",
            Some(&tty),
            &[],
            &user(&[1000], &[]),
        );
        assert_eq!(c.status, Status::Fail);
        assert_eq!(
            c.fix.as_deref(),
            Some("sudo usermod -aG dialout eng && log in again")
        );
        let c = serial_port(
            "serial.bus.0",
            "/dev/ttyUSB0",
            Some(&tty),
            &[],
            &user(&[1000], &[20]),
        );
        assert!(c.fix.unwrap().starts_with("log in again"));
        let c = serial_port(
            "serial.bus.0",
            "/dev/ttyUSB0",
            Some(&tty),
            &[],
            &user(&[20], &[20]),
        );
        assert_eq!(c.status, Status::Ok);
    }

    #[test]
    fn a_root_only_hidraw_node_gets_a_udev_rule() {
        let node = dev(0o600, 0, "root");
        let c = hid_sync(
            "hid.sync",
            (0x16c0, 0x05df),
            Some(("/dev/hidraw0", &node)),
            &user(&[1000], &[]),
        );
        assert_eq!(c.status, Status::Fail);
        let fix = c.fix.unwrap();
        assert!(fix.contains("ATTRS{idVendor}==\"16c0\""), "{fix}");
        assert!(fix.contains("udevadm trigger"), "{fix}");
    }

    #[test]
    fn a_held_serial_port_fails_and_names_the_holder() {
        let tty = dev(0o666, 20, "dialout");
        let holder = Holder {
            pid: 77,
            comm: "ModemManager".into(),
        };
        let c = serial_port(
            "serial.bus.0",
            "/dev/ttyUSB0",
            Some(&tty),
            &[holder],
            &user(&[], &[]),
        );
        assert_eq!(c.status, Status::Fail);
        assert!(c.measured.contains("pid 77"));
        assert_eq!(
            c.fix.as_deref(),
            Some("sudo systemctl disable --now ModemManager")
        );
    }

    #[test]
    fn usbfs_zero_is_unlimited_and_a_cap_below_the_pools_fails() {
        assert_eq!(usbfs_memory(Some(0), 1 << 40, 4).status, Status::Ok);
        assert_eq!(usbfs_memory(Some(16), 17 << 20, 1).status, Status::Fail);
        assert_eq!(usbfs_memory(Some(17), 17 << 20, 1).status, Status::Ok);
        assert_eq!(usbfs_memory(None, 1, 1).status, Status::Warn);
        let c = usbfs_memory(Some(16), (17 << 20) + 1, 1);
        assert!(c.fix.unwrap().starts_with("echo 18 |"));
    }

    #[test]
    fn link_speed_warns_above_the_fill_fraction_and_fails_above_the_link() {
        assert_eq!(gige_speed("eth1", Some(10_000), 9.0e9).status, Status::Warn);
        assert_eq!(
            gige_speed("eth1", Some(10_000), 11.0e9).status,
            Status::Fail
        );
        assert_eq!(gige_speed("eth1", Some(10_000), 7.0e9).status, Status::Ok);
        assert_eq!(gige_speed("eth1", Some(-1), 1.0).status, Status::Warn);
    }

    #[test]
    fn strict_reverse_path_filtering_on_either_knob_warns() {
        assert_eq!(rp_filter("eth1", Some(1), Some(0)).status, Status::Warn);
        assert_eq!(rp_filter("eth1", Some(0), Some(1)).status, Status::Warn);
        assert_eq!(rp_filter("eth1", Some(0), Some(2)).status, Status::Ok);
        assert_eq!(rp_filter("eth1", Some(2), Some(1)).status, Status::Ok);
    }

    #[test]
    fn mtu_and_rmem_max_compare_at_the_boundary() {
        assert_eq!(gige_mtu("eth1", Some(9000), 9000).status, Status::Ok);
        assert_eq!(gige_mtu("eth1", Some(8999), 9000).status, Status::Fail);
        assert_eq!(rmem_max(Some(8 << 20), 8 << 20).status, Status::Ok);
        assert_eq!(rmem_max(Some((8 << 20) - 1), 8 << 20).status, Status::Fail);
    }

    #[test]
    fn write_rate_and_cores_have_three_outcomes() {
        let probe = |r: f64| {
            Some(Ok(WriteProbe {
                bytes: 64 << 20,
                bytes_per_s: r,
                direct: true,
                note: String::new(),
            }))
        };
        assert_eq!(disk_write(probe(1e9), 5e8).status, Status::Ok);
        assert_eq!(disk_write(probe(1e9), 9e8).status, Status::Warn);
        assert_eq!(disk_write(probe(1e9), 1.1e9).status, Status::Fail);
        assert_eq!(
            cpu_cores(Some(4), 1.0, &CpuCost::default()).status,
            Status::Ok
        );
        assert_eq!(
            cpu_cores(Some(4), 3.5, &CpuCost::default()).status,
            Status::Warn
        );
        assert_eq!(
            cpu_cores(Some(4), 4.5, &CpuCost::default()).status,
            Status::Fail
        );
    }

    #[test]
    fn a_node_on_another_version_warns_and_a_silent_one_fails() {
        let ours = "lightstage 1.0.0";
        assert_eq!(
            node("a", "http://x", Ok(ours.into()), ours).status,
            Status::Ok
        );
        assert_eq!(
            node("a", "http://x", Ok("lightstage 0.9".into()), ours).status,
            Status::Warn
        );
        assert_eq!(
            node("a", "http://x", Err("refused".into()), ours).status,
            Status::Fail
        );
    }
}
