//! `lightstage doctor` against fixture roots (`--root DIR` standing in
//! for /proc, /sys, /dev, /run and /etc) and on the simulated dome.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// A fixture root: a healthy host by default, which a test then breaks.
struct Fixture {
    dir: tempfile::TempDir,
    /// The group the fixture's device nodes belong to: one this process
    /// may give its files (root may give any).
    gid: u32,
}

impl Fixture {
    fn healthy() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let meta = std::fs::metadata(dir.path()).unwrap();
        let gid = if meta.uid() == 0 { 20 } else { meta.gid() };
        // The doctor's user is never the files' owner, so the group bits decide.
        let uid = meta.uid() + 1;
        let f = Self { dir, gid };
        f.write(
            "proc/self/status",
            &format!("Name:\tlightstage\nUid:\t{uid}\t{uid}\t{uid}\t{uid}\nGid:\t4000\t4000\t4000\t4000\nGroups:\t{gid} 4000\n"),
        );
        f.write(
            "etc/passwd",
            &format!("eng:x:{uid}:4000::/home/eng:/bin/sh\n"),
        );
        f.write("etc/group", &format!("dialout:x:{gid}:eng\neng:x:4000:\n"));
        f.device("dev/ttyUSB0", 0o660);
        f.device("dev/hidraw0", 0o660);
        f.write(
            "sys/class/hidraw/hidraw0/device/uevent",
            "DRIVER=hid-generic\nHID_ID=0003:000016C0:000005DF\nHID_NAME=sync\n",
        );
        f.write("sys/module/usbcore/parameters/usbfs_memory_mb", "0\n");
        for (attr, value) in [
            ("idVendor", "2676"),
            ("idProduct", "ba02"),
            ("serial", "CAM0"),
            ("busnum", "2"),
            ("devnum", "5"),
        ] {
            f.write(
                &format!("sys/bus/usb/devices/2-1/{attr}"),
                &format!("{value}\n"),
            );
        }
        f.device("dev/bus/usb/002/005", 0o660);
        f.write(
            "proc/net/route",
            "Iface\tDestination\tGateway\tFlags\tRefCnt\tUse\tMetric\tMask\tMTU\tWindow\tIRTT\n\
             eth1\t000AA8C0\t00000000\t0001\t0\t0\t0\t00FFFFFF\t0\t0\t0\n",
        );
        f.write("sys/class/net/eth1/mtu", "9000\n");
        f.write("sys/class/net/eth1/speed", "10000\n");
        f.write("proc/sys/net/core/rmem_max", "8388608\n");
        f.write("proc/sys/net/ipv4/conf/all/rp_filter", "0\n");
        f.write("proc/sys/net/ipv4/conf/eth1/rp_filter", "2\n");
        f.write("sys/devices/system/cpu/online", "0\n");
        f.write(
            "sys/devices/system/cpu/cpu0/cpufreq/scaling_governor",
            "performance\n",
        );
        f.write("run/systemd/timesync/synchronized", "");
        f
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    fn write(&self, rel: &str, text: &str) {
        let p = self.path().join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    }

    fn remove(&self, rel: &str) {
        std::fs::remove_file(self.path().join(rel)).unwrap();
    }

    /// A device node stand-in: a file of the fixture's group and `mode`.
    fn device(&self, rel: &str, mode: u32) {
        self.write(rel, "");
        let p = self.path().join(rel);
        std::os::unix::fs::chown(&p, None, Some(self.gid)).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
    }
}

/// A rig: the default simulated dome's lights and four of its cameras,
/// with real device URIs. Camera 0 is USB3 Vision, cameras 1 and 2 are
/// GigE on 192.168.10.0/24, camera 3 is node `n1`'s (at `node_url`).
fn rig(dir: &Path, node_url: &str) -> PathBuf {
    let path = dir.join("rig.json");
    let out = lightstage(&[
        "dome",
        "sim",
        "--cameras",
        "4",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let mut dome: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    dome["schema_version"] = 2.into();
    dome["devices"] = serde_json::json!({
        "sync": "hid://16c0:05df",
        "led_buses": {"0": "serial:///dev/ttyUSB0?baud=3000000"},
        "nodes": {"n1": {"url": node_url, "cameras": [3]}}
    });
    let uris = [
        "u3v://2676:ba02/CAM0",
        "gige://192.168.10.5",
        "gige://192.168.10.6",
        "gige://10.0.0.9",
    ];
    for (cam, uri) in dome["cameras"].as_array_mut().unwrap().iter_mut().zip(uris) {
        cam["uri"] = uri.into();
    }
    std::fs::write(&path, serde_json::to_string_pretty(&dome).unwrap()).unwrap();
    path
}

fn lightstage(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .env_remove("LIGHTSTAGE_TOKEN")
        .output()
        .expect("the binary runs")
}

/// `doctor --json` on `fixture` with `dome` and `extra` (by default a
/// two-frame take at 0.1 fps, 3.3 MB/s, which any disk writes even while
/// the other tests write theirs): the report and whether it exited 0.
fn doctor(fixture: &Fixture, dome: &Path, extra: &[&str]) -> (Value, bool) {
    let data = fixture.path().join("data");
    let mut args = vec![
        "doctor",
        "--json",
        "--root",
        fixture.path().to_str().unwrap(),
        "--dome",
        dome.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
    ];
    for (flag, value) in [
        ("--seconds", "20"),
        ("--fps", "0.1"),
        ("--write-test-mib", "4"),
    ] {
        if !extra.contains(&flag) {
            args.extend([flag, value]);
        }
    }
    args.extend_from_slice(extra);
    let out = lightstage(&args);
    let text = String::from_utf8(out.stdout).unwrap();
    let report: Value = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{e}: {text:?} {}", String::from_utf8_lossy(&out.stderr)));
    let fails = report["summary"]["fail"].as_u64().unwrap();
    assert_eq!(
        out.status.success(),
        fails == 0,
        "exit status follows the fails"
    );
    if fails > 0 {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("checks failed"), "{err}");
    }
    (report, out.status.success())
}

fn check<'a>(report: &'a Value, name: &str) -> &'a Value {
    report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no check {name} in {report}"))
}

fn status(report: &Value, name: &str) -> String {
    check(report, name)["status"].as_str().unwrap().to_string()
}

fn fix(report: &Value, name: &str) -> String {
    check(report, name)["fix"]
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// A capture node's `GET /api/v1/node`, answering once with `version`.
fn fake_node(version: &str) -> (String, std::thread::JoinHandle<String>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let body = serde_json::json!({
        "software_version": version,
        "active_take": null,
        "takes": "/srv/takes",
        "node_unix_ns": 1
    })
    .to_string();
    let handle = std::thread::spawn(move || {
        let (stream, _) = listener.accept().unwrap();
        let mut reader = BufReader::new(stream.try_clone().unwrap());
        let mut request = String::new();
        loop {
            let mut line = String::new();
            reader.read_line(&mut line).unwrap();
            if line == "\r\n" || line.is_empty() {
                break;
            }
            request.push_str(&line);
        }
        let mut s = stream;
        write!(
            s,
            "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        )
        .unwrap();
        request
    });
    (url, handle)
}

/// A URL nothing listens at.
fn dead_url() -> String {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    format!("http://{}", l.local_addr().unwrap())
}

fn ours() -> String {
    format!("lightstage {}", env!("CARGO_PKG_VERSION"))
}

#[test]
fn a_healthy_host_passes_every_check_and_exits_zero() {
    let f = Fixture::healthy();
    let (url, node) = fake_node(&ours());
    let dome = rig(f.path(), &url);
    let (report, ok) = doctor(&f, &dome, &[]);
    assert!(ok, "{report}");
    for c in report["checks"].as_array().unwrap() {
        assert_eq!(c["status"], "ok", "{c}");
        assert!(c["fix"].is_null(), "{c}");
        for field in ["name", "measured", "needed", "detail"] {
            assert!(c[field].is_string(), "{field} of {c}");
        }
    }
    let n = report["checks"].as_array().unwrap().len() as u64;
    assert_eq!(report["summary"]["ok"], n);
    assert_eq!(report["summary"]["warn"], 0);
    // The node was asked with the API's path.
    assert!(node.join().unwrap().starts_with("GET /api/v1/node "));
    assert_eq!(check(&report, "node.n1")["measured"], ours());
    assert_eq!(check(&report, "serial.bus.0")["status"], "ok");
    assert_eq!(check(&report, "usb.camera.0")["status"], "ok");
    assert_eq!(check(&report, "hid.sync")["status"], "ok");
    assert_eq!(check(&report, "gige.eth1.mtu")["measured"], "9000 bytes");
    assert_eq!(
        check(&report, "usb.usbfs_memory_mb")["measured"],
        "0 (unlimited)"
    );
}

#[test]
fn serial_port_outside_the_users_groups_fails_with_usermod() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    // A session without the group, and /etc/group not listing the user.
    f.write("etc/group", &format!("dialout:x:{}:\neng:x:4000:\n", f.gid));
    f.write(
        "proc/self/status",
        &std::fs::read_to_string(f.path().join("proc/self/status"))
            .unwrap()
            .replace(&format!("Groups:\t{} 4000", f.gid), "Groups:\t4000"),
    );
    let (report, ok) = doctor(&f, &dome, &[]);
    assert!(!ok);
    assert_eq!(status(&report, "serial.bus.0"), "fail");
    assert_eq!(
        fix(&report, "serial.bus.0"),
        "sudo usermod -aG dialout eng && log in again"
    );
    assert_eq!(status(&report, "hid.sync"), "fail");
}

#[test]
fn serial_port_missing_or_held_open_fails() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    f.write("proc/4242/comm", "ModemManager\n");
    std::fs::create_dir_all(f.path().join("proc/4242/fd")).unwrap();
    std::os::unix::fs::symlink("/dev/ttyUSB0", f.path().join("proc/4242/fd/7")).unwrap();
    let (report, _) = doctor(&f, &dome, &[]);
    assert_eq!(status(&report, "serial.bus.0"), "fail");
    let c = check(&report, "serial.bus.0");
    assert!(c["measured"].as_str().unwrap().contains("pid 4242"), "{c}");
    assert_eq!(c["fix"], "sudo systemctl disable --now ModemManager");

    f.remove("dev/ttyUSB0");
    let (report, _) = doctor(&f, &dome, &[]);
    let c = check(&report, "serial.bus.0");
    assert_eq!(c["status"], "fail");
    assert_eq!(c["measured"], "/dev/ttyUSB0 absent");
}

#[test]
fn root_only_hidraw_node_fails_with_a_udev_rule_and_a_missing_one_fails() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    f.device("dev/hidraw0", 0o600);
    let (report, _) = doctor(&f, &dome, &[]);
    assert_eq!(status(&report, "hid.sync"), "fail");
    let fx = fix(&report, "hid.sync");
    assert!(
        fx.contains("ATTRS{idVendor}==\"16c0\", ATTRS{idProduct}==\"05df\""),
        "{fx}"
    );
    assert!(fx.contains("/etc/udev/rules.d/"), "{fx}");
    assert_eq!(
        status(&report, "serial.bus.0"),
        "ok",
        "the tty is still 0660"
    );

    f.write(
        "sys/class/hidraw/hidraw0/device/uevent",
        "HID_ID=0003:0000046D:0000C52B\n",
    );
    let (report, _) = doctor(&f, &dome, &[]);
    let c = check(&report, "hid.sync");
    assert_eq!(c["status"], "fail");
    assert_eq!(c["measured"], "no hidraw device 16c0:05df");
}

#[test]
fn usb3_vision_camera_node_unreadable_or_missing_fails() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    // udev's default for usbfs nodes: the group may only read.
    f.device("dev/bus/usb/002/005", 0o644);
    let (report, _) = doctor(&f, &dome, &[]);
    let c = check(&report, "usb.camera.0");
    assert_eq!(c["status"], "fail", "{c}");
    assert!(
        c["measured"]
            .as_str()
            .unwrap()
            .starts_with("/dev/bus/usb/002/005 mode 0644"),
        "{c}"
    );
    let fx = c["fix"].as_str().unwrap();
    assert!(
        fx.contains("SUBSYSTEM==\"usb\", ATTRS{idVendor}==\"2676\", ATTRS{idProduct}==\"ba02\", GROUP=\"lightstage\""),
        "{fx}"
    );

    f.device("dev/bus/usb/002/005", 0o660);
    f.write("sys/bus/usb/devices/2-1/serial", "OTHER\n");
    let (report, _) = doctor(&f, &dome, &[]);
    let c = check(&report, "usb.camera.0");
    assert_eq!(c["status"], "fail");
    assert_eq!(c["measured"], "no USB device 2676:ba02 serial CAM0");
}

#[test]
fn usbfs_memory_below_the_pools_fails_and_an_absent_parameter_warns() {
    let f = Fixture::healthy();
    let (url, _node) = fake_node(&ours());
    let dome = rig(f.path(), &url);
    f.write("sys/module/usbcore/parameters/usbfs_memory_mb", "16\n");
    let (report, ok) = doctor(&f, &dome, &[]);
    assert!(!ok);
    let c = check(&report, "usb.usbfs_memory_mb");
    assert_eq!(c["status"], "fail");
    // One USB3 Vision camera of 2668x4096 8-bit, 32 buffers (1 GiB over
    // the 3 cameras this host ingests): 334 MiB.
    let frame = 2668u64 * 4096;
    let buffers = (1u64 << 30) / (3 * frame);
    let mb = (buffers * frame).div_ceil(1 << 20);
    assert!(
        c["needed"]
            .as_str()
            .unwrap()
            .starts_with(&format!("{mb} MB")),
        "{c}"
    );
    assert!(
        c["fix"]
            .as_str()
            .unwrap()
            .starts_with(&format!("echo {mb} | sudo tee"))
    );

    f.write(
        "sys/module/usbcore/parameters/usbfs_memory_mb",
        &format!("{mb}\n"),
    );
    let (url, _node) = fake_node(&ours());
    let dome = rig(f.path(), &url);
    let (report, _) = doctor(&f, &dome, &[]);
    assert_eq!(status(&report, "usb.usbfs_memory_mb"), "ok");

    f.remove("sys/module/usbcore/parameters/usbfs_memory_mb");
    let (report, _) = doctor(&f, &dome, &[]);
    assert_eq!(status(&report, "usb.usbfs_memory_mb"), "warn");
}

#[test]
fn gige_small_mtu_small_rmem_max_and_strict_rp_filter() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    f.write("sys/class/net/eth1/mtu", "1500\n");
    f.write("proc/sys/net/core/rmem_max", "212992\n");
    // The kernel takes the larger of all and eth1: 1, strict.
    f.write("proc/sys/net/ipv4/conf/all/rp_filter", "1\n");
    f.write("proc/sys/net/ipv4/conf/eth1/rp_filter", "0\n");
    let (report, ok) = doctor(&f, &dome, &[]);
    assert!(!ok);
    assert_eq!(status(&report, "gige.eth1.mtu"), "fail");
    assert_eq!(
        fix(&report, "gige.eth1.mtu"),
        "sudo ip link set dev eth1 mtu 9000"
    );
    assert_eq!(status(&report, "gige.rmem_max"), "fail");
    assert!(fix(&report, "gige.rmem_max").starts_with("sudo sysctl -w net.core.rmem_max=8388608"));
    assert_eq!(status(&report, "gige.eth1.rp_filter"), "warn");
    assert_eq!(
        fix(&report, "gige.eth1.rp_filter"),
        "sudo sysctl -w net.ipv4.conf.all.rp_filter=2 net.ipv4.conf.eth1.rp_filter=2"
    );
}

#[test]
fn gige_link_speed_against_the_cameras_share() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    // Two 2668x4096 8-bit cameras on eth1: 30 fps is 5.3 Gb/s on the
    // wire, 50 fps 8.8 (above 80 % of 10 GbE), and 1 GbE is too slow.
    let speed = |fps: &str| {
        let (report, _) = doctor(&f, &dome, &["--fps", fps]);
        status(&report, "gige.eth1.speed")
    };
    assert_eq!(speed("30"), "ok");
    assert_eq!(speed("50"), "warn");
    f.write("sys/class/net/eth1/speed", "1000\n");
    assert_eq!(speed("30"), "fail");
    f.write("sys/class/net/eth1/speed", "-1\n");
    assert_eq!(speed("30"), "warn");
}

#[test]
fn a_camera_with_no_route_fails() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    f.write(
        "proc/net/route",
        "Iface\tDestination\tGateway\tFlags\tRefCnt\tUse\tMetric\tMask\tMTU\tWindow\tIRTT\n",
    );
    let (report, _) = doctor(&f, &dome, &[]);
    assert_eq!(status(&report, "gige.camera.1"), "fail");
    assert_eq!(status(&report, "gige.camera.2"), "fail");
    // The node's camera is the node's to receive.
    let names: Vec<&str> = report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert!(!names.contains(&"gige.camera.3"), "{names:?}");
}

#[test]
fn cpu_cores_against_the_receive_cost_and_the_governor() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    // Three local cameras of 10.9 MB at 0.185 CPU s/GB: 0.18 cores at 30
    // fps, 0.91 at 150 (above 80 % of one core), 1.21 at 200.
    let cores = |fps: &str| {
        let (report, _) = doctor(&f, &dome, &["--fps", fps, "--cameras", "0,1,2,3"]);
        status(&report, "cpu.cores")
    };
    assert_eq!(cores("30"), "ok");
    assert_eq!(cores("150"), "warn");
    assert_eq!(cores("200"), "fail");
    f.write(
        "sys/devices/system/cpu/cpu0/cpufreq/scaling_governor",
        "powersave\n",
    );
    let (report, _) = doctor(&f, &dome, &[]);
    assert_eq!(status(&report, "cpu.governor"), "warn");
    assert!(fix(&report, "cpu.governor").contains("scaling_governor"));
}

/// `N cores (...)` of a cpu.cores check's needed figure.
fn needed_cores(report: &Value) -> f64 {
    let needed = check(report, "cpu.cores")["needed"].as_str().unwrap();
    needed.split(' ').next().unwrap().parse().unwrap()
}

#[test]
fn cpu_cost_is_quoted_with_its_bench_and_date_unless_measure_times_this_host() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    // Cameras 1 and 2 are GigE here: 2 x 10.9 MB at 90 fps received.
    let args = ["--cameras", "0,1,2", "--fps", "90", "--seconds", "1"];
    let (quoted, _) = doctor(&f, &dome, &args);
    let cost = &quoted["cpu_cost"];
    assert_eq!(cost["source"], "quoted", "{cost}");
    assert_eq!(cost["cpu_s_per_gb"], 0.185, "{cost}");
    assert_eq!(
        cost["bench"], "cargo bench -p lightstage-drivers --bench gige_receive",
        "{cost}"
    );
    assert_eq!(cost["row"], "GVSP CPU time per GB", "{cost}");
    assert_eq!(cost["measured_at"], "2026-12-17 04:58 UTC", "{cost}");
    let cores = check(&quoted, "cpu.cores");
    assert!(
        cores["needed"]
            .as_str()
            .unwrap()
            .ends_with("(receive at 0.185 CPU s/GB, quoted)"),
        "{cores}"
    );
    let detail = cores["detail"].as_str().unwrap();
    for part in ["quoted", "gige_receive", "2026-12-17", "--measure"] {
        assert!(detail.contains(part), "{part} not in {detail}");
    }

    let mut with_measure = args.to_vec();
    with_measure.push("--measure");
    let (measured, _) = doctor(&f, &dome, &with_measure);
    let cost = &measured["cpu_cost"];
    assert_eq!(cost["source"], "measured", "{cost}");
    let median = cost["cpu_s_per_gb"].as_f64().unwrap();
    let (min, max) = (cost["min"].as_f64().unwrap(), cost["max"].as_f64().unwrap());
    assert!(median.is_finite() && median > 0.0, "{cost}");
    assert!(min <= median && median <= max, "{cost}");
    let runs = cost["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 5, "{cost}");
    for run in runs {
        assert!(run["bytes"].as_u64().unwrap() > 0, "{run}");
        assert!(run["cpu_ns"].as_u64().unwrap() > 0, "{run}");
    }
    assert!(
        cost["method"].as_str().unwrap().contains("127.0.0.1"),
        "{cost}"
    );
    eprintln!(
        "measured {median:.3} CPU s/GB (range {min:.3}-{max:.3}) over {} runs",
        runs.len()
    );
    let cores = check(&measured, "cpu.cores");
    assert!(
        cores["needed"]
            .as_str()
            .unwrap()
            .ends_with(&format!("(receive at {median:.3} CPU s/GB, measured)")),
        "{cores}"
    );
    assert!(
        cores["detail"]
            .as_str()
            .unwrap()
            .contains("measured on this host"),
        "{cores}"
    );
    // The check uses the measured figure: the cores scale with it.
    let expected = needed_cores(&quoted) * median / 0.185;
    assert!(
        (needed_cores(&measured) - expected).abs() <= 0.02 + 0.01 * expected,
        "{} cores needed at {median} CPU s/GB, {expected:.2} expected",
        needed_cores(&measured)
    );

    // The text report says it too, on a line of its own before the counts.
    let out = lightstage(&[
        "doctor",
        "--root",
        f.path().to_str().unwrap(),
        "--dome",
        dome.to_str().unwrap(),
        "--data",
        f.path().join("data").to_str().unwrap(),
        "--write-test-mib",
        "0",
    ]);
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let cost_line = lines[lines.len() - 2];
    assert!(
        cost_line.starts_with("cpu cost  0.185 CPU s/GB, quoted: ")
            && cost_line.contains("gige_receive")
            && cost_line.contains("2026-12-17 04:58 UTC"),
        "{text}"
    );
}

#[test]
fn disk_free_and_write_rate_against_the_take() {
    let f = Fixture::healthy();
    let (url, _node) = fake_node(&ours());
    let dome = rig(f.path(), &url);
    let (report, _) = doctor(&f, &dome, &["--cameras", "0"]);
    assert_eq!(status(&report, "disk.free"), "ok");
    let rate = check(&report, "disk.write_rate");
    assert_eq!(rate["status"], "ok", "{rate}");
    assert!(rate["detail"].as_str().unwrap().contains("4 MiB"), "{rate}");
    // The probe's file is gone.
    let left: Vec<_> = std::fs::read_dir(f.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .contains("lightstage-doctor")
        })
        .collect();
    assert!(left.is_empty(), "{left:?}");

    // 3 cameras x 10.9 MB x 10000 fps: no disk writes 328 GB/s.
    let (report, ok) = doctor(&f, &dome, &["--fps", "10000"]);
    assert!(!ok);
    assert_eq!(status(&report, "disk.write_rate"), "fail");
    let (report, _) = doctor(&f, &dome, &["--write-test-mib", "0"]);
    assert_eq!(status(&report, "disk.write_rate"), "warn");
}

#[test]
fn disk_free_fails_for_a_take_larger_than_the_disk() {
    let f = Fixture::healthy();
    let dir = f.path().to_path_buf();
    let dome = rig(&dir, &dead_url());
    let mut big: Value = serde_json::from_str(&std::fs::read_to_string(&dome).unwrap()).unwrap();
    for cam in big["cameras"].as_array_mut().unwrap() {
        cam["width"] = 16384.into();
        cam["height"] = 16384.into();
        cam["pixel_format"] = "RGB8".into();
    }
    std::fs::write(&dome, big.to_string()).unwrap();
    // 3 local cameras x 805 MB x 900 frames: 2.2 TB.
    let (report, ok) = doctor(
        &f,
        &dome,
        &["--seconds", "10", "--fps", "90", "--write-test-mib", "0"],
    );
    assert!(!ok);
    let c = check(&report, "disk.free");
    assert_eq!(c["status"], "fail", "{c}");
    assert!(c["needed"].as_str().unwrap().starts_with("2174."), "{c}");
}

#[test]
fn a_day_at_1000_fps_reports_its_disk_needs_in_closed_form() {
    let f = Fixture::healthy();
    let (report, ok) = doctor(
        &f,
        Path::new("sim"),
        &[
            "--seconds",
            "86400",
            "--fps",
            "1000",
            "--pattern",
            "group5",
            "--write-test-mib",
            "0",
        ],
    );
    assert!(!ok, "no disk here holds a day of 140 cameras");
    // Every camera's frame (at the scale `serve --sim` writes) and index
    // record, 86.4 M times, and the margin.
    let dome = lightstage_schemas::DomeCalibration::simulated(&Default::default());
    let per_frame: u64 = dome
        .cameras
        .iter()
        .map(|c| lightstage_capture::rig::scaled_camera(c, lightstage_simulator::render::CI_SCALE))
        .map(|c| {
            u64::from(c.width) * u64::from(c.height) * c.pixel_format.bytes_per_pixel() as u64
                + lightstage_take::INDEX_RECORD_BYTES
        })
        .sum();
    let needed = per_frame * 86_400_000 + lightstage_capture::DISK_MARGIN_BYTES;
    let c = check(&report, "disk.free");
    assert_eq!(c["status"], "fail", "{c}");
    assert!(
        c["needed"]
            .as_str()
            .unwrap()
            .starts_with(&format!("{:.2} GB", needed as f64 / 1e9)),
        "{c} vs {needed}"
    );
}

#[test]
fn clock_unsynchronized_warns_and_exits_zero() {
    let f = Fixture::healthy();
    let (url, _node) = fake_node(&ours());
    let dome = rig(f.path(), &url);
    f.remove("run/systemd/timesync/synchronized");
    let (report, ok) = doctor(&f, &dome, &[]);
    assert_eq!(status(&report, "clock.sync"), "warn");
    assert!(fix(&report, "clock.sync").contains("timedatectl set-ntp true"));
    assert_eq!(report["summary"]["fail"], 0, "{report}");
    assert!(ok, "a warn alone exits 0");
}

#[test]
fn nodes_on_another_version_warn_and_silent_ones_fail() {
    let f = Fixture::healthy();
    let (url, _node) = fake_node("lightstage 0.0.1-old");
    let dome = rig(f.path(), &url);
    let (report, _) = doctor(&f, &dome, &[]);
    let c = check(&report, "node.n1");
    assert_eq!(c["status"], "warn");
    assert_eq!(c["measured"], "lightstage 0.0.1-old");

    let dome = rig(f.path(), &dead_url());
    let (report, ok) = doctor(&f, &dome, &[]);
    assert!(!ok);
    let c = check(&report, "node.n1");
    assert_eq!(c["status"], "fail");
    assert!(
        c["detail"].as_str().unwrap().contains("not reachable"),
        "{c}"
    );
}

#[test]
fn simulated_dome_passes_every_device_check_on_a_broken_host() {
    let f = Fixture::healthy();
    // Everything a real rig would fail on.
    f.device("dev/hidraw0", 0o600);
    f.device("dev/ttyUSB0", 0o600);
    f.write("sys/module/usbcore/parameters/usbfs_memory_mb", "16\n");
    f.write("sys/class/net/eth1/mtu", "1500\n");
    f.write("proc/sys/net/core/rmem_max", "212992\n");
    f.write(
        "sys/devices/system/cpu/cpu0/cpufreq/scaling_governor",
        "powersave\n",
    );
    let (report, ok) = doctor(&f, Path::new("sim"), &[]);
    for name in [
        "serial",
        "hid.sync",
        "usb.usbfs_memory_mb",
        "gige",
        "cpu.cores",
    ] {
        let c = check(&report, name);
        assert_eq!(c["status"], "ok", "{c}");
        assert_eq!(c["measured"], "simulated", "{c}");
    }
    for name in ["nodes", "clock.sync", "disk.free", "disk.write_rate"] {
        assert_eq!(status(&report, name), "ok", "{name}: {report}");
    }
    // The governor is the host's, simulated dome or not.
    assert_eq!(status(&report, "cpu.governor"), "warn");
    assert!(ok);
}

#[test]
fn text_output_is_one_line_per_check_with_the_fix() {
    let f = Fixture::healthy();
    let dome = rig(f.path(), &dead_url());
    f.write("sys/class/net/eth1/mtu", "1500\n");
    let out = lightstage(&[
        "doctor",
        "--root",
        f.path().to_str().unwrap(),
        "--dome",
        dome.to_str().unwrap(),
        "--data",
        f.path().join("data").to_str().unwrap(),
        "--seconds",
        "1",
        "--fps",
        "30",
        "--write-test-mib",
        "0",
    ]);
    assert!(!out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let mtu: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("gige.eth1.mtu"))
        .collect();
    assert_eq!(
        mtu,
        [
            "fail  gige.eth1.mtu  measured 1500 bytes  needs 9000 bytes (GVSP packet size)  fix: sudo ip link set dev eth1 mtu 9000  (every switch on the path needs jumbo frames too)"
        ]
    );
    let last = text.lines().last().unwrap();
    assert!(last.ends_with(" fail"), "{last}");
    assert!(
        text.lines().filter(|l| l.starts_with("ok  ")).count() > 5,
        "{text}"
    );
}
