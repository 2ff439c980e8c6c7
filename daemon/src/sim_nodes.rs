//! `capture --sim --gige --nodes N`: N real `lightstage node serve`
//! processes on loopback ports, each owning a spatially interleaved share
//! of the simulated GigE cameras. Being processes, a SIGKILL of one is a
//! real node loss.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Context, bail};
use lightstage_capture::rig::Rig;
use lightstage_schemas::NodeAssignment;

/// How long a node process may take to listen.
const START_TIMEOUT: Duration = Duration::from_secs(30);
/// How long a node may take to stop after SIGTERM before it is killed.
const STOP_TIMEOUT: Duration = Duration::from_secs(10);

/// The node processes; dropping this stops them.
pub(crate) struct SimNodes {
    children: Vec<(String, Child)>,
}

impl SimNodes {
    /// Starts one node process per entry of `assignment` (name, cameras),
    /// each with its data under `data_root/<name>`, and returns the
    /// `devices.nodes` map that reaches them.
    pub(crate) fn spawn(
        assignment: &[(String, Vec<u32>)],
        data_root: &Path,
        token: &str,
        node_args: &[OsString],
    ) -> anyhow::Result<(Self, BTreeMap<String, NodeAssignment>)> {
        let exe = std::env::current_exe().context("the lightstage binary")?;
        let mut nodes = Self {
            children: Vec::new(),
        };
        let mut map = BTreeMap::new();
        for (name, cameras) in assignment {
            let data = data_root.join(name);
            let mut child = Command::new(&exe)
                .args(["node", "serve", "--bind", "127.0.0.1:0", "--data"])
                .arg(&data)
                .arg(format!("--parent-pid={}", std::process::id()))
                .args(node_args)
                .env("LIGHTSTAGE_TOKEN", token)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .with_context(|| format!("starting node {name}"))?;
            let pid = child.id();
            let stderr = child.stderr.take().context("the node's stderr")?;
            nodes.children.push((name.clone(), child));
            let addr = wait_listening(name, stderr)?;
            let url = format!("http://{addr}");
            eprintln!("node {name} pid {pid} url {url} cameras {}", cameras.len());
            map.insert(
                name.clone(),
                NodeAssignment {
                    url,
                    cameras: cameras.clone(),
                    tls_sha256: None,
                },
            );
        }
        Ok((nodes, map))
    }
}

/// Reads the node's stderr until it says where it listens; then keeps
/// forwarding it, each line prefixed with the node's name.
fn wait_listening(name: &str, stderr: std::process::ChildStderr) -> anyhow::Result<String> {
    let (tx, rx) = mpsc::channel::<String>();
    let prefix = name.to_string();
    std::thread::Builder::new()
        .name(format!("{name}-log"))
        .spawn(move || {
            let mut told = false;
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if !told && let Some(rest) = line.split("listening on ").nth(1) {
                    let addr = rest
                        .split_whitespace()
                        .next()
                        .unwrap_or_default()
                        .to_string();
                    told = tx.send(addr).is_ok();
                }
                eprintln!("[{prefix}] {line}");
            }
        })
        .context("the node's log thread")?;
    match rx.recv_timeout(START_TIMEOUT) {
        Ok(addr) if !addr.is_empty() => Ok(addr),
        _ => bail!(
            "node {name} did not listen within {} s",
            START_TIMEOUT.as_secs()
        ),
    }
}

impl Drop for SimNodes {
    fn drop(&mut self) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        for (_, child) in &self.children {
            let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM);
        }
        let deadline = std::time::Instant::now() + STOP_TIMEOUT;
        for (name, child) in &mut self.children {
            loop {
                match child.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if std::time::Instant::now() >= deadline => {
                        eprintln!("node {name} did not stop; killing it");
                        let _ = child.kill();
                        let _ = child.wait();
                        break;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        }
    }
}

/// `--nodes N` on the simulated dome: N node processes (each given
/// `node_args`), `cameras` (default: all) dealt to them interleaved over
/// the dome, and `rig` their controller. They share `token` (default:
/// `LIGHTSTAGE_TOKEN`, else a new one).
pub(crate) fn start_for_rig(
    rig: &mut Rig,
    n: u32,
    cameras: Option<Vec<u32>>,
    data_root: &Path,
    token: Option<&str>,
    on_loss: lightstage_capture::remote::NodeLossPolicy,
    node_args: &[OsString],
) -> anyhow::Result<SimNodes> {
    let ids: Vec<u32> = match cameras {
        Some(ids) => ids,
        None => rig.calibration.cameras.iter().map(|c| c.id).collect(),
    };
    let assignment =
        lightstage_doctor::nodes_plan::assign::assign_cameras(&rig.calibration, &ids, n as usize)
            .context("--nodes")?;
    let token = match token
        .map(str::to_owned)
        .or_else(|| std::env::var("LIGHTSTAGE_TOKEN").ok())
    {
        Some(t) => t,
        None => lightstage_api::token::generate()
            .context("a token for the nodes")?
            .expose()
            .to_string(),
    };
    let (nodes, map) = SimNodes::spawn(&assignment, data_root, &token, node_args)?;
    let link = lightstage_capture::remote::NodeLink { token, on_loss };
    rig.set_nodes(map, link).context("--nodes")?;
    Ok(nodes)
}
