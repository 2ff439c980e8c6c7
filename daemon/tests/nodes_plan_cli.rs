//! `lightstage nodes plan` and `lightstage nodes table` as processes: the
//! capacity model's output, the calibration `--write-dome` writes, the
//! picture and the docs' table.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::{Command, Output};

use lightstage_schemas::DomeCalibration;
use serde_json::Value;

fn lightstage(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn ok_stdout(args: &[&str]) -> String {
    let out = lightstage(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn plan_json(args: &[&str]) -> Value {
    let mut all = vec!["nodes", "plan", "--json"];
    all.extend_from_slice(args);
    serde_json::from_str(&ok_stdout(&all)).expect("one JSON object")
}

/// Runs a command that must fail; returns its one-line message.
fn refused(args: &[&str]) -> String {
    let out = lightstage(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = String::from_utf8(out.stderr).unwrap();
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one line, got {err:?}");
    lines[0].to_owned()
}

/// The default simulated dome, written with `devices` as a real rig has
/// them, at schema version 1 (before `devices.nodes`).
fn rig_calibration(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("rig.json");
    ok_stdout(&["dome", "sim", "--out", path.to_str().unwrap()]);
    let mut dome: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    dome["schema_version"] = 1.into();
    dome["devices"] = serde_json::json!({
        "sync": "hid://16c0:05df",
        "led_buses": {"0": "serial:///dev/ttyUSB0?baud=3000000"}
    });
    std::fs::write(&path, serde_json::to_string_pretty(&dome).unwrap()).unwrap();
    path
}

fn node_cameras(assignment: &Value) -> Vec<Vec<u64>> {
    assignment
        .as_array()
        .unwrap()
        .iter()
        .map(|n| {
            n["cameras"]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_u64().unwrap())
                .collect()
        })
        .collect()
}

#[test]
fn plan_gives_cameras_per_node_nodes_needed_headroom_and_what_binds() {
    // 25 GbE, two NVMe drives (6 GB/s), 16 cores: the NIC binds at 2.
    let p = plan_json(&[
        "--dome",
        "sim",
        "--nic-gbps",
        "25",
        "--disk-gbps",
        "48",
        "--cores",
        "16",
    ]);
    assert_eq!(p["cameras"], 140);
    assert_eq!(p["fps"], 90.0);
    assert_eq!(p["frame_bytes"], 2668 * 4096);
    let dome = p["dome_bytes_per_s"].as_f64().unwrap();
    assert_eq!(format!("{:.1}", dome / 1e9), "137.7");
    assert_eq!(p["cpu_s_per_gb"], 0.185, "the measured GVSP cost");
    assert_eq!(p["fill_fraction"], 0.8);
    let maxes: Vec<u64> = p["resources"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["cameras_max"].as_u64().unwrap())
        .collect();
    assert_eq!(maxes, [2, 4, 70]);
    assert_eq!(p["cameras_per_node"], 2);
    assert_eq!(p["binding"], "nic");
    assert_eq!(p["nodes_needed"], 70);
    assert_eq!(p["nodes"], 70);
    assert_eq!(p["largest_node_cameras"], 2);
    assert_eq!(p["fits"], true);
    let camera = p["camera_bytes_per_s"].as_f64().unwrap();
    for r in p["resources"].as_array().unwrap() {
        let load = r["load_fraction"].as_f64().unwrap();
        let cap = r["capacity_bytes_per_s"].as_f64().unwrap();
        assert!((load - 2.0 * camera / cap).abs() < 1e-12, "{r}");
        assert!((r["headroom_fraction"].as_f64().unwrap() - (1.0 - load)).abs() < 1e-12);
    }
    // The assignment covers every camera once, in 70 nodes of 2.
    let nodes = node_cameras(&p["assignment"]);
    assert_eq!(nodes.len(), 70);
    assert!(nodes.iter().all(|n| n.len() == 2));
    let all: BTreeSet<u64> = nodes.iter().flatten().copied().collect();
    assert_eq!(all, (0..140).collect());
    assert_eq!(p["assignment"][0]["name"], "node-1");

    // --fps and --cpu-s-per-gb move the figures: at 30 fps a camera is a
    // third, and at 3 CPU s/GB on 4 cores the CPU binds
    // (1.07 GB/s at 80 %: three 0.328 GB/s cameras).
    let p = plan_json(&[
        "--dome",
        "sim",
        "--nic-gbps",
        "25",
        "--disk-gbps",
        "48",
        "--cores",
        "4",
        "--fps",
        "30",
        "--cpu-s-per-gb",
        "3",
    ]);
    assert!((p["camera_bytes_per_s"].as_f64().unwrap() - camera / 3.0).abs() < 1.0);
    assert_eq!(p["binding"], "cpu");
    assert_eq!(p["cameras_per_node"], 3);
}

#[test]
fn the_table_names_what_binds_first_and_the_headroom() {
    let text = ok_stdout(&[
        "nodes",
        "plan",
        "--dome",
        "sim",
        "--nic-gbps",
        "100",
        "--disk-gbps",
        "96",
        "--cores",
        "32",
    ]);
    assert!(text.contains("whole dome 137.7 GB/s"), "{text}");
    assert!(
        text.contains("cameras per node: 9 (the disk binds first)"),
        "{text}"
    );
    assert!(text.contains("nodes: 16 (needed: 16)"), "{text}");
    assert!(
        text.contains("the largest carries 9 cameras: fits"),
        "{text}"
    );
    // Nine cameras of 0.984 GB/s on a 12 GB/s disk: 73.8 % load.
    let disk = text.lines().find(|l| l.starts_with("disk")).unwrap();
    assert!(disk.contains("73.8 %") && disk.contains("26.2 %"), "{disk}");

    // Three nodes asked for: the plan says it does not fit, and by what.
    let text = ok_stdout(&[
        "nodes",
        "plan",
        "--dome",
        "sim",
        "--nic-gbps",
        "100",
        "--disk-gbps",
        "96",
        "--cores",
        "32",
        "--nodes",
        "3",
    ]);
    assert!(
        text.contains("nodes: 3 (asked for; needed: 16); the largest carries 47 cameras: does not fit (the disk at 385 %)"),
        "{text}"
    );
}

#[test]
fn bad_inputs_are_one_line_errors_naming_the_flag() {
    let base = [
        "nodes",
        "plan",
        "--dome",
        "sim",
        "--nic-gbps",
        "25",
        "--disk-gbps",
        "24",
        "--cores",
        "16",
    ];
    for (flag, value) in [
        ("--nic-gbps", "0"),
        ("--disk-gbps", "-3"),
        ("--cores", "NaN"),
        ("--cpu-s-per-gb", "inf"),
        ("--fps", "0"),
        ("--fps", "20000"),
    ] {
        let mut args: Vec<&str> = base.to_vec();
        if let Some(i) = args.iter().position(|a| *a == flag) {
            args[i + 1] = value;
        } else {
            args.extend([flag, value]);
        }
        let msg = refused(&args);
        assert!(msg.starts_with(&format!("error: {flag}: ")), "{msg}");
    }
    let mut args = base.to_vec();
    args.extend(["--nodes", "141"]);
    let msg = refused(&args);
    assert!(msg.contains("--nodes: 141 for 140 cameras"), "{msg}");
    // A SATA SSD (4 Gb/s) cannot keep up with one camera at 90 fps.
    let mut args = base.to_vec();
    args[7] = "4";
    let msg = refused(&args);
    assert!(
        msg.contains("cannot ingest one camera: its disk carries 0.400 GB/s"),
        "{msg}"
    );
    let msg = refused(&[
        "nodes",
        "plan",
        "--dome",
        "/nonexistent/dome.json",
        "--nic-gbps",
        "1",
        "--disk-gbps",
        "1",
        "--cores",
        "1",
    ]);
    assert!(msg.contains("--dome"), "{msg}");
}

#[test]
fn write_dome_writes_the_assignment_into_a_calibration_that_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let rig = rig_calibration(dir.path());
    let out = dir.path().join("with-nodes.json");
    let p = plan_json(&[
        "--dome",
        rig.to_str().unwrap(),
        "--nic-gbps",
        "100",
        "--disk-gbps",
        "96",
        "--cores",
        "32",
        "--write-dome",
        out.to_str().unwrap(),
        "--url-template",
        "http://10.0.0.{n}:8470",
    ]);
    assert_eq!(p["written"], out.to_str().unwrap());
    let written = DomeCalibration::read(&out).expect("reads back and validates");
    let before = DomeCalibration::read(&rig).unwrap();
    assert_eq!(written.schema_version, 2, "devices.nodes needs version 2");
    assert_eq!(written.cameras, before.cameras);
    assert_eq!(written.lights, before.lights);
    let devices = written.devices.unwrap();
    assert_eq!(devices.sync.as_deref(), Some("hid://16c0:05df"));
    assert_eq!(devices.led_buses, before.devices.unwrap().led_buses);
    assert_eq!(devices.nodes.len(), 16);
    let mut seen = BTreeSet::new();
    for (i, name) in (1..=16).map(|n| format!("node-{n}")).enumerate() {
        let node = &devices.nodes[&name];
        assert_eq!(node.url, format!("http://10.0.0.{}:8470", i + 1));
        assert!((8..=9).contains(&node.cameras.len()), "{name}");
        for c in &node.cameras {
            assert!(seen.insert(*c), "camera {c} twice");
        }
        // The same deal the plan printed.
        let printed: Vec<u32> = node_cameras(&p["assignment"])[i]
            .iter()
            .map(|c| *c as u32)
            .collect();
        assert_eq!(node.cameras, printed, "{name}");
    }
    assert_eq!(seen.len(), 140);

    // Again over the file it wrote: the nodes are replaced, not merged.
    let text = ok_stdout(&[
        "nodes",
        "plan",
        "--dome",
        out.to_str().unwrap(),
        "--nic-gbps",
        "100",
        "--disk-gbps",
        "96",
        "--cores",
        "32",
        "--nodes",
        "20",
        "--write-dome",
        out.to_str().unwrap(),
    ]);
    assert!(text.contains("nodes: 20 (asked for; needed: 16)"), "{text}");
    let again = DomeCalibration::read(&out).unwrap();
    let nodes = again.devices.unwrap().nodes;
    assert_eq!(nodes.len(), 20);
    assert_eq!(nodes["node-20"].url, "http://node-20.local:8470");
}

#[test]
fn write_dome_refuses_what_it_cannot_write_honestly() {
    let dir = tempfile::tempdir().unwrap();
    let rig = rig_calibration(dir.path());
    let out = dir.path().join("out.json");
    let args = |dome: &str, extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = [
            "nodes",
            "plan",
            "--dome",
            dome,
            "--nic-gbps",
            "100",
            "--disk-gbps",
            "96",
            "--cores",
            "32",
            "--write-dome",
            out.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };
    let run = |a: Vec<String>| refused(&a.iter().map(String::as_str).collect::<Vec<_>>());
    // The simulated dome has no devices to put nodes beside.
    let msg = run(args("sim", &[]));
    assert!(
        msg.contains("--write-dome: the calibration has no `devices`"),
        "{msg}"
    );
    // Three nodes cannot carry the dome at 90 fps.
    let msg = run(args(rig.to_str().unwrap(), &["--nodes", "3"]));
    assert!(
        msg.contains("--write-dome: 3 nodes of this shape cannot carry the dome")
            && msg.contains("--nodes 16"),
        "{msg}"
    );
    // A SATA SSD takes no camera at 90 fps, whatever the node count.
    let mut sata = args(rig.to_str().unwrap(), &["--nodes", "140"]);
    sata[7] = "4".into();
    let msg = run(sata);
    assert!(
        msg.contains("no node of this shape takes one camera at this rate"),
        "{msg}"
    );
    let msg = run(args(
        rig.to_str().unwrap(),
        &["--url-template", "http://node.local"],
    ));
    assert!(msg.contains("--url-template"), "{msg}");
    let msg = run(args(
        rig.to_str().unwrap(),
        &["--url-template", "ftp://n{n}"],
    ));
    assert!(msg.contains("devices.nodes.node-1.url"), "{msg}");
    assert!(!out.exists(), "nothing written");
    // --url-template without --write-dome is a usage error.
    let msg = refused(&[
        "nodes",
        "plan",
        "--dome",
        "sim",
        "--nic-gbps",
        "1",
        "--disk-gbps",
        "1",
        "--cores",
        "1",
        "--url-template",
        "http://x/{n}",
    ]);
    assert!(msg.contains("--write-dome"), "{msg}");
}

fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn the_picture_colours_the_cameras_by_node_both_ways() {
    let dir = tempfile::tempdir().unwrap();
    let png_path = dir.path().join("assignment.png");
    let base = [
        "nodes",
        "plan",
        "--dome",
        "sim",
        "--nic-gbps",
        "100",
        "--disk-gbps",
        "96",
        "--cores",
        "32",
    ];
    let mut args = base.to_vec();
    args.extend(["--nodes", "3", "--picture", png_path.to_str().unwrap()]);
    ok_stdout(&args);
    let (w, h, px) = decode_png(&png_path);
    assert_eq!((w, h), (1280, 420), "two panels");
    // tab10's first four colours: three nodes are drawn, a fourth is not,
    // in each half.
    let palette = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40]];
    for half in 0..2 {
        let count = |c: [u8; 3]| {
            px.chunks_exact(3)
                .enumerate()
                .filter(|(i, p)| ((*i as u32 % w) >= w / 2) == (half == 1) && **p == c)
                .count()
        };
        for c in &palette[..3] {
            // 46 or 47 dots of radius 6 and a legend dot.
            assert!(count(*c) > 46 * 80, "half {half}: {c:?} {}", count(*c));
        }
        assert_eq!(count(palette[3]), 0, "half {half}: no fourth node");
    }
    // Twenty nodes are more than the colours: refused, and the calibration
    // asked for beside it is not written.
    let rig = rig_calibration(dir.path());
    let out = dir.path().join("out.json");
    let mut args = base.to_vec();
    args[3] = rig.to_str().unwrap();
    args.extend([
        "--nodes",
        "20",
        "--picture",
        png_path.to_str().unwrap(),
        "--write-dome",
        out.to_str().unwrap(),
    ]);
    let msg = refused(&args);
    assert!(msg.contains("--picture: 20 nodes"), "{msg}");
    assert!(!out.exists());
}

#[test]
fn the_table_fills_its_docs_block_and_a_rerun_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let docs = dir.path().join("docs");
    std::fs::create_dir(&docs).unwrap();
    let page = docs.join("scale.md");
    std::fs::write(
        &page,
        "# Scale\n\n<!-- figures:node-shapes begin -->\nold\n<!-- figures:node-shapes end -->\ntail\n",
    )
    .unwrap();
    let args = [
        "nodes",
        "table",
        "--dome",
        "sim",
        "--shape",
        "2x10 GbE, 1 SATA SSD, 8 cores=20,4,8",
        "--shape",
        "100 GbE, 4 NVMe RAID 0, 32 cores=100,96,32",
        "--docs",
        docs.to_str().unwrap(),
    ];
    let out = ok_stdout(&args);
    assert!(out.contains("node-shapes -> "), "{out}");
    let text = std::fs::read_to_string(&page).unwrap();
    assert!(
        !text.contains("old") && text.ends_with("end -->\ntail\n"),
        "{text}"
    );
    assert!(
        text.contains("| 2x10 GbE, 1 SATA SSD, 8 cores | 20 | 4 (0.500) | 8 | 2 / 0 / 35 | disk | none: not one camera |"),
        "{text}"
    );
    assert!(
        text.contains(
            "| 100 GbE, 4 NVMe RAID 0, 32 cores | 100 | 96 (12.0) | 32 | 10 / 9 / 140 | disk | 16 |"
        ),
        "{text}"
    );
    assert!(
        text.contains("--shape '2x10 GbE, 1 SATA SSD, 8 cores=20,4,8'"),
        "the command is in the block: {text}"
    );
    assert!(text.contains("137.7 GB/s in all"), "{text}");
    assert!(
        text.contains("Binds first: the NIC in 0 of 2, the disk in 2 of 2, the CPU in 0 of 2. 1 of 2 cannot take one camera at this rate."),
        "{text}"
    );
    let out = ok_stdout(&args);
    assert!(
        out.contains("no `figures:node-shapes` block changed"),
        "{out}"
    );
    assert_eq!(std::fs::read_to_string(&page).unwrap(), text);

    let msg = refused(&["nodes", "table", "--shape", "no numbers"]);
    assert!(msg.contains("--shape"), "{msg}");
}
