//! `lightstage nodes plan` and `lightstage nodes table`: capture nodes on
//! paper. The model and the deal are `lightstage_doctor::nodes_plan`; this
//! module reads the flags, prints, and writes the calibration, the picture
//! and the docs' table.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use lightstage_doctor::nodes_plan::assign::{
    assign_cameras, azimuth_elevation_deg, contiguous_split, direction, worst_loss,
};
use lightstage_doctor::nodes_plan::capacity::{
    self, CapacityPlan, DEFAULT_CPU_S_PER_GB, DomeLoad, NodeShape, Resource,
};
use lightstage_plot::{PALETTE, Scatter, ScatterPanel, Series, sig3};
use lightstage_schemas::DomeCalibration;
use lightstage_schemas::nodes::NodeAssignment;
use serde_json::json;

use crate::commands::plan::load_dome;

/// The default node URL: `{n}` is the node's number.
pub(crate) const DEFAULT_URL_TEMPLATE: &str = "http://node-{n}.local:8470";
/// The docs' block `nodes table --docs` fills.
const TABLE_BLOCK: &str = "node-shapes";

#[derive(Debug, Subcommand)]
pub(crate) enum NodesCommand {
    /// How many cameras a capture node of one shape ingests, how many nodes
    /// the dome needs, the headroom left on each resource, and what binds
    /// first (model: docs/scale.md).
    Plan(NodesPlanArgs),
    /// The node-shape table of docs/scale.md: `nodes plan` for several
    /// shapes, as markdown.
    Table(NodesTableArgs),
}

/// The session's default rate (`SessionConfig`'s `fps`).
fn default_fps() -> f64 {
    use lightstage_schemas::{PatternKind, PatternSpec, SessionConfig, TakeLength};
    SessionConfig::new(
        PatternSpec::new(PatternKind::Olat, 1),
        TakeLength::Frames(1),
    )
    .fps
}

#[derive(Debug, Args)]
pub(crate) struct NodesPlanArgs {
    /// Calibration file, or `sim` for the default simulated dome.
    #[arg(long)]
    dome: String,
    /// A node's NIC line rate, gigabits per second (25 for 25 GbE).
    #[arg(long, allow_negative_numbers = true)]
    nic_gbps: f64,
    /// A node's sustained disk write, gigabits per second (a 3 GB/s NVMe
    /// drive is 24).
    #[arg(long, allow_negative_numbers = true)]
    disk_gbps: f64,
    /// A node's CPU cores for ingest.
    #[arg(long, allow_negative_numbers = true)]
    cores: f64,
    /// CPU seconds per GB received; the default is the measured GVSP
    /// receive cost (docs/protocols/gige.md, `gige_receive`).
    #[arg(long, default_value_t = DEFAULT_CPU_S_PER_GB, allow_negative_numbers = true)]
    cpu_s_per_gb: f64,
    /// Trigger rate, frames per second (default: the session's).
    #[arg(long, default_value_t = default_fps(), allow_negative_numbers = true)]
    fps: f64,
    /// Plan for this many nodes instead of the number needed (the headroom
    /// is then that of the largest of them; it may not fit).
    #[arg(long)]
    nodes: Option<usize>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Write the calibration with `devices.nodes` (schema version 2) for
    /// the plan's node count here. The calibration must have `devices`.
    #[arg(long, value_name = "OUT")]
    write_dome: Option<PathBuf>,
    /// Node URLs for `--write-dome`; `{n}` is the node's number (1..=N).
    #[arg(long, default_value = DEFAULT_URL_TEMPLATE, requires = "write_dome")]
    url_template: String,
    /// Draw the cameras coloured by node, split naively and interleaved,
    /// as a PNG (at most 6 nodes).
    #[arg(long, value_name = "OUT.png")]
    picture: Option<PathBuf>,
}

/// One row of `nodes table`: `LABEL=NIC_GBPS,DISK_GBPS,CORES`.
#[derive(Debug, Clone)]
pub(crate) struct ShapeSpec {
    label: String,
    nic_gbps: f64,
    disk_gbps: f64,
    cores: f64,
}

fn parse_shape(text: &str) -> Result<ShapeSpec, String> {
    let usage = "LABEL=NIC_GBPS,DISK_GBPS,CORES, e.g. '25 GbE, 1 NVMe, 16 cores=25,24,16'";
    let (label, values) = text
        .rsplit_once('=')
        .ok_or_else(|| format!("`{text}` is not {usage}"))?;
    let v: Vec<f64> = values
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("`{values}` is not three numbers: {usage}"))?;
    let [nic_gbps, disk_gbps, cores] = v[..] else {
        return Err(format!("`{values}` is not three numbers: {usage}"));
    };
    if label.trim().is_empty() || label.contains('|') {
        return Err(format!("`{label}`: a label is non-empty and has no `|`"));
    }
    Ok(ShapeSpec {
        label: label.trim().to_string(),
        nic_gbps,
        disk_gbps,
        cores,
    })
}

#[derive(Debug, Args)]
pub(crate) struct NodesTableArgs {
    /// Calibration file, or `sim` for the default simulated dome.
    #[arg(long, default_value = "sim")]
    dome: String,
    /// Trigger rate, frames per second (default: the session's).
    #[arg(long, default_value_t = default_fps(), allow_negative_numbers = true)]
    fps: f64,
    /// CPU seconds per GB received (default: the measured GVSP cost).
    #[arg(long, default_value_t = DEFAULT_CPU_S_PER_GB, allow_negative_numbers = true)]
    cpu_s_per_gb: f64,
    /// A node shape, repeatable: `LABEL=NIC_GBPS,DISK_GBPS,CORES`.
    #[arg(long = "shape", required = true, value_parser = parse_shape)]
    shapes: Vec<ShapeSpec>,
    /// Also write the table into the `figures:node-shapes` blocks of the
    /// markdown under this directory (e.g. `docs`).
    #[arg(long)]
    docs: Option<PathBuf>,
}

pub(crate) fn run(command: &NodesCommand) -> anyhow::Result<()> {
    match command {
        NodesCommand::Plan(args) => plan(args),
        NodesCommand::Table(args) => table(args),
    }
}

/// GB/s to three significant figures, or one decimal from 100 up (the
/// dome's 137.7).
fn gb(bytes_per_s: f64) -> String {
    let v = bytes_per_s / 1e9;
    if v.abs() >= 100.0 {
        format!("{v:.1}")
    } else {
        sig3(v)
    }
}

fn percent(fraction: f64) -> String {
    format!("{} %", sig3(fraction * 100.0))
}

/// A value as the user gave it (`25`, `0.185`): the shortest form.
fn given(v: f64) -> String {
    format!("{v}")
}

fn plan(args: &NodesPlanArgs) -> anyhow::Result<()> {
    let dome = load_dome(&args.dome)?;
    let load = DomeLoad::new(&dome, args.fps)?;
    let shape = NodeShape {
        nic_gbps: args.nic_gbps,
        disk_gbps: args.disk_gbps,
        cores: args.cores,
        cpu_s_per_gb: args.cpu_s_per_gb,
    };
    let p = capacity::plan(&load, &shape, args.nodes)?;
    if p.cameras_per_node == 0 && args.nodes.is_none() {
        let r = binding_fit(&p);
        bail!(
            "a node of this shape cannot ingest one camera: its {} carries {} GB/s at {} fill, one camera streams {} GB/s",
            r.resource.name(),
            gb(r.capacity_bytes_per_s * p.fill_fraction),
            given(p.fill_fraction * 100.0) + " %",
            gb(load.camera_bytes_per_s)
        );
    }
    let ids: Vec<u32> = dome.cameras.iter().map(|c| c.id).collect();
    let assignment = assign_cameras(&dome, &ids, p.nodes)?;
    // The picture first: it refuses more nodes than it has colours, and
    // then no calibration should have been written.
    if let Some(out) = &args.picture {
        picture(&dome, &ids, &assignment, out)?;
    }
    let written = match &args.write_dome {
        Some(out) => Some(write_dome(&dome, &p, &assignment, &args.url_template, out)?),
        None => None,
    };
    if args.json {
        println!("{}", plan_json(&dome, &p, &assignment, written.as_deref()));
    } else {
        print!("{}", plan_text(&dome, &p, &assignment));
        if let Some(out) = &written {
            println!("wrote {}: {} nodes", out.display(), assignment.len());
        }
        if let Some(out) = &args.picture {
            println!("picture {}", out.display());
        }
    }
    Ok(())
}

fn binding_fit(p: &CapacityPlan) -> &capacity::ResourceFit {
    p.resources
        .iter()
        .find(|r| r.resource == p.binding)
        .unwrap_or(&p.resources[0])
}

fn plan_text(
    dome: &DomeCalibration,
    p: &CapacityPlan,
    assignment: &[(String, Vec<u32>)],
) -> String {
    let l = &p.load;
    let s = &p.shape;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "dome {}: {} cameras, the largest {} bytes a frame, at {} fps",
        dome.name,
        l.cameras,
        l.frame_bytes,
        given(l.fps)
    );
    let _ = writeln!(
        t,
        "  per camera {} GB/s, whole dome {} GB/s",
        gb(l.camera_bytes_per_s),
        gb(l.dome_bytes_per_s)
    );
    let _ = writeln!(
        t,
        "node: NIC {} Gb/s, disk {} Gb/s ({} GB/s), {} cores at {} CPU s/GB; each resource filled to at most {}",
        given(s.nic_gbps),
        given(s.disk_gbps),
        sig3(s.disk_gbps / 8.0),
        given(s.cores),
        given(s.cpu_s_per_gb),
        given(p.fill_fraction * 100.0) + " %"
    );
    let _ = writeln!(
        t,
        "{:<9}{:>15}{:>12}{:>22}{:>12}",
        "resource",
        "pixels GB/s",
        "cameras",
        format!("load of {} cameras", p.largest_node_cameras),
        "headroom"
    );
    for r in &p.resources {
        let _ = writeln!(
            t,
            "{:<9}{:>15}{:>12}{:>22}{:>12}",
            r.resource.name(),
            gb(r.capacity_bytes_per_s),
            r.cameras_max,
            percent(r.load_fraction),
            percent(r.headroom_fraction)
        );
    }
    let _ = writeln!(
        t,
        "cameras per node: {} (the {} binds first)",
        p.cameras_per_node,
        p.binding.name()
    );
    let needed = p
        .nodes_needed
        .map_or("none of this shape can take a camera".to_string(), |n| {
            n.to_string()
        });
    let _ = writeln!(
        t,
        "nodes: {} ({}needed: {needed}); the largest carries {} cameras: {}",
        p.nodes,
        if p.nodes_needed == Some(p.nodes) {
            ""
        } else {
            "asked for; "
        },
        p.largest_node_cameras,
        if p.fits {
            "fits".to_string()
        } else {
            format!(
                "does not fit (the {} at {})",
                p.binding.name(),
                percent(binding_fit(p).load_fraction)
            )
        }
    );
    let (largest, mean) = worst_loss(dome, assignment);
    let _ = writeln!(
        t,
        "assignment: interleaved over rows and azimuths; losing any one node leaves holes of at most {} degrees ({} mean) to the nearest camera left",
        sig3(largest),
        sig3(mean)
    );
    t
}

fn plan_json(
    dome: &DomeCalibration,
    p: &CapacityPlan,
    assignment: &[(String, Vec<u32>)],
    written: Option<&Path>,
) -> serde_json::Value {
    let (largest, mean) = worst_loss(dome, assignment);
    json!({
        "dome": dome.name,
        "cameras": p.load.cameras,
        "fps": p.load.fps,
        "frame_bytes": p.load.frame_bytes,
        "camera_bytes_per_s": p.load.camera_bytes_per_s,
        "dome_bytes_per_s": p.load.dome_bytes_per_s,
        "nic_gbps": p.shape.nic_gbps,
        "disk_gbps": p.shape.disk_gbps,
        "cores": p.shape.cores,
        "cpu_s_per_gb": p.shape.cpu_s_per_gb,
        "fill_fraction": p.fill_fraction,
        "resources": p.resources.iter().map(|r| json!({
            "resource": r.resource.name(),
            "capacity_bytes_per_s": r.capacity_bytes_per_s,
            "cameras_max": r.cameras_max,
            "load_fraction": r.load_fraction,
            "headroom_fraction": r.headroom_fraction,
        })).collect::<Vec<_>>(),
        "cameras_per_node": p.cameras_per_node,
        "binding": p.binding.name(),
        "nodes_needed": p.nodes_needed,
        "nodes": p.nodes,
        "largest_node_cameras": p.largest_node_cameras,
        "fits": p.fits,
        "assignment": assignment.iter().map(|(name, cameras)| json!({
            "name": name,
            "cameras": cameras,
        })).collect::<Vec<_>>(),
        "loss_largest_hole_deg": largest,
        "loss_mean_hole_deg": mean,
        "written": written.map(|p| p.display().to_string()),
    })
}

/// Writes `dome` with `devices.nodes` set to `assignment` (replacing any
/// nodes it had) at `out`, atomically, and reads it back.
fn write_dome(
    dome: &DomeCalibration,
    p: &CapacityPlan,
    assignment: &[(String, Vec<u32>)],
    url_template: &str,
    out: &Path,
) -> anyhow::Result<PathBuf> {
    let Some(devices) = &dome.devices else {
        bail!(
            "--write-dome: the calibration has no `devices` (sync generator and LED bus ports) to add nodes to; \
             the simulated dome wires its own devices and `capture --sim --nodes N` assigns its cameras itself, \
             so pass --dome with the calibration of a real rig"
        );
    };
    if !p.fits {
        let remedy = match p.nodes_needed {
            Some(n) => format!("pass --nodes {n} or more, or a lower --fps"),
            None => {
                "no node of this shape takes one camera at this rate: pass a lower --fps".into()
            }
        };
        bail!(
            "--write-dome: {} nodes of this shape cannot carry the dome ({} cameras on the largest, the {} allows {}); {remedy}",
            p.nodes,
            p.largest_node_cameras,
            p.binding.name(),
            p.cameras_per_node,
        );
    }
    if !url_template.contains("{n}") {
        bail!(
            "--url-template: `{url_template}` has no `{{n}}`, so every node would get the same URL"
        );
    }
    let nodes: BTreeMap<String, NodeAssignment> = assignment
        .iter()
        .enumerate()
        .map(|(i, (name, cameras))| {
            let url = url_template.replace("{n}", &(i + 1).to_string());
            (
                name.clone(),
                NodeAssignment {
                    url,
                    cameras: cameras.clone(),
                    tls_sha256: None,
                },
            )
        })
        .collect();
    let mut written = dome.clone();
    written.schema_version = written.schema_version.max(2);
    let mut d = devices.clone();
    d.nodes = nodes;
    written.devices = Some(d);
    written
        .validate()
        .with_context(|| format!("--write-dome {}", out.display()))?;
    let text = serde_json::to_string_pretty(&written)? + "\n";
    let tmp = out.with_extension("json.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("--write-dome {}", tmp.display()))?;
    std::fs::rename(&tmp, out).with_context(|| format!("--write-dome {}", out.display()))?;
    let back = DomeCalibration::read(out).context("--write-dome: reading it back")?;
    if back != written {
        bail!("--write-dome {}: reads back different", out.display());
    }
    Ok(out.to_path_buf())
}

/// The cameras on the azimuth-elevation plane, coloured by node: the ids
/// split in order beside [`assign_cameras`]'s deal.
fn picture(
    dome: &DomeCalibration,
    ids: &[u32],
    dealt: &[(String, Vec<u32>)],
    out: &Path,
) -> anyhow::Result<()> {
    let nodes = dealt.len();
    if nodes > PALETTE.len() {
        bail!(
            "--picture: {nodes} nodes, but the picture tells at most {} apart by colour; pass --nodes N",
            PALETTE.len()
        );
    }
    let ae = |id: &u32| {
        dome.camera(*id)
            .map(|c| azimuth_elevation_deg(direction(c)))
            .unwrap_or((f64::NAN, f64::NAN))
    };
    let panel = |title: String, split: &[(String, Vec<u32>)]| ScatterPanel {
        title,
        series: split
            .iter()
            .map(|(name, cams)| Series {
                name: format!("{name} ({})", cams.len()),
                points: cams.iter().map(ae).collect(),
            })
            .collect(),
    };
    let naive = contiguous_split(ids, nodes)?;
    let hole = |split: &[(String, Vec<u32>)]| sig3(worst_loss(dome, split).0);
    let points: Vec<(f64, f64)> = ids.iter().map(ae).collect();
    let (x0, x1) = points
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (y0, y1) = points
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    // Room above the cameras for the legend.
    let legend = (y1 - y0).max(10.0) * (0.12 * nodes as f64 + 0.1);
    let scatter = Scatter {
        x_label: "azimuth, degrees (0 the face, + the subject's left)".into(),
        y_label: "elevation, degrees".into(),
        x_range: (x0 - 10.0, x1 + 10.0),
        y_range: (y0 - 8.0, y1 + 8.0 + legend),
        panels: vec![
            panel(
                format!(
                    "ids in order: losing a node leaves holes up to {} deg",
                    hole(&naive)
                ),
                &naive,
            ),
            panel(
                format!(
                    "interleaved (assign_cameras): holes up to {} deg",
                    hole(dealt)
                ),
                dealt,
            ),
        ],
    };
    scatter
        .write_png(out)
        .with_context(|| format!("--picture {}", out.display()))
}

/// The command line as typed, for the table's provenance line.
fn command_line() -> String {
    let quote = |a: String| {
        if a.chars()
            .any(|c| c.is_whitespace() || c == ',' || c == '\'')
        {
            format!("'{}'", a.replace('\'', r"'\''"))
        } else {
            a
        }
    };
    std::iter::once("lightstage".to_string())
        .chain(std::env::args().skip(1).map(quote))
        .collect::<Vec<_>>()
        .join(" ")
}

fn table(args: &NodesTableArgs) -> anyhow::Result<()> {
    let dome = load_dome(&args.dome)?;
    let load = DomeLoad::new(&dome, args.fps)?;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Written by `{}` (in `docs/regen-figures.sh`): dome `{}`, {} cameras, the largest {} bytes a frame, \
         at {} fps: {} GB/s a camera, {} GB/s in all. Each resource is filled to at most {}; \
         the CPU cost is {} CPU s/GB. Cameras per node is the least of the three resources; \
         the load is that of the largest node when the dome is dealt over the nodes needed.\n",
        command_line(),
        dome.name,
        load.cameras,
        load.frame_bytes,
        given(load.fps),
        gb(load.camera_bytes_per_s),
        gb(load.dome_bytes_per_s),
        given(capacity::FILL_FRACTION * 100.0) + " %",
        given(args.cpu_s_per_gb)
    );
    md.push_str(
        "| node shape | NIC Gb/s | disk Gb/s (GB/s) | cores | cameras per node: NIC / disk / CPU | binds first | nodes needed | largest node's load: NIC / disk / CPU |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    let mut binds: Vec<(Resource, bool)> = Vec::new();
    for s in &args.shapes {
        let shape = NodeShape {
            nic_gbps: s.nic_gbps,
            disk_gbps: s.disk_gbps,
            cores: s.cores,
            cpu_s_per_gb: args.cpu_s_per_gb,
        };
        let p =
            capacity::plan(&load, &shape, None).with_context(|| format!("--shape {}", s.label))?;
        binds.push((p.binding, p.nodes_needed.is_some()));
        let per: Vec<String> = p
            .resources
            .iter()
            .map(|r| r.cameras_max.to_string())
            .collect();
        let loads: Vec<String> = p
            .resources
            .iter()
            .map(|r| percent(r.load_fraction))
            .collect();
        let (needed, loads) = match p.nodes_needed {
            Some(n) => (n.to_string(), loads.join(" / ")),
            None => (
                "none: not one camera".to_string(),
                format!("{} (one camera)", loads.join(" / ")),
            ),
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} ({}) | {} | {} | {} | {needed} | {loads} |",
            s.label,
            given(s.nic_gbps),
            given(s.disk_gbps),
            sig3(s.disk_gbps / 8.0),
            given(s.cores),
            per.join(" / "),
            resource_label(p.binding),
        );
    }
    md.push('\n');
    md.push_str(&binding_findings(&binds));
    md.push('\n');
    print!("{md}");
    if let Some(docs) = &args.docs {
        let changed = lightstage_studies::figures::splice_docs(docs, TABLE_BLOCK, &md)?;
        if changed.is_empty() {
            println!(
                "{TABLE_BLOCK}: no `figures:{TABLE_BLOCK}` block changed under {}",
                docs.display()
            );
        }
        for path in changed {
            println!("{TABLE_BLOCK} -> {}", path.display());
        }
    }
    Ok(())
}

/// What the table's rows say binds first: how many shapes each resource
/// limits, and how many take no camera at all.
fn binding_findings(rows: &[(Resource, bool)]) -> String {
    let count = |r: Resource| rows.iter().filter(|(b, _)| *b == r).count();
    let parts: Vec<String> = [Resource::Nic, Resource::Disk, Resource::Cpu]
        .into_iter()
        .map(|r| {
            format!(
                "the {} in {} of {}",
                resource_label(r),
                count(r),
                rows.len()
            )
        })
        .collect();
    let none = rows.iter().filter(|(_, fits)| !fits).count();
    let mut t = format!("Binds first: {}.", parts.join(", "));
    if none > 0 {
        let _ = write!(
            t,
            " {none} of {} cannot take one camera at this rate.",
            rows.len()
        );
    }
    t
}

fn resource_label(r: Resource) -> &'static str {
    match r {
        Resource::Nic => "NIC",
        Resource::Disk => "disk",
        Resource::Cpu => "CPU",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_findings_count_the_rows() {
        let rows = [
            (Resource::Disk, false),
            (Resource::Disk, true),
            (Resource::Nic, true),
        ];
        assert_eq!(
            binding_findings(&rows),
            "Binds first: the NIC in 1 of 3, the disk in 2 of 3, the CPU in 0 of 3. \
             1 of 3 cannot take one camera at this rate."
        );
        assert_eq!(
            binding_findings(&rows[2..]),
            "Binds first: the NIC in 1 of 1, the disk in 0 of 1, the CPU in 0 of 1."
        );
    }

    #[test]
    fn a_shape_is_a_label_and_three_numbers() {
        let s = parse_shape("25 GbE, 1 NVMe, 16 cores=25,24,16").unwrap();
        assert_eq!(s.label, "25 GbE, 1 NVMe, 16 cores");
        assert_eq!((s.nic_gbps, s.disk_gbps, s.cores), (25.0, 24.0, 16.0));
        for bad in [
            "no numbers",
            "x=1,2",
            "x=1,2,3,4",
            "x=a,b,c",
            "=1,2,3",
            "a|b=1,2,3",
        ] {
            assert!(parse_shape(bad).is_err(), "{bad}");
        }
    }
}
