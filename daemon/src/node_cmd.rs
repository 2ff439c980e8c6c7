//! `lightstage node serve`: a capture node (`docs/protocols/node-api.md`).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use lightstage_daemon::api;
use lightstage_daemon::node::server::{NodeState, router};
use lightstage_daemon::serve_cmd::stop_signal;

/// Where a node listens unless told: loopback, port 8470.
pub(crate) const DEFAULT_NODE_BIND: &str = "127.0.0.1:8470";

#[derive(Debug, Subcommand)]
pub(crate) enum NodeCommand {
    /// Serve a capture node: arm its cameras for the controller's takes,
    /// ingest them into `<data>/takes/`, and serve the files.
    Serve(NodeServeArgs),
}

#[derive(Debug, Args)]
pub(crate) struct NodeServeArgs {
    /// Address to listen on; loopback by default. Every endpoint needs the
    /// token, reads included.
    #[arg(long, default_value = DEFAULT_NODE_BIND)]
    bind: SocketAddr,
    /// Where the node's parts (`<data>/takes/`) and its token live.
    #[arg(long)]
    data: PathBuf,
    #[command(flatten)]
    offload: crate::offload_cmd::OffloadArgs,
    /// Exit when process PID is no longer this node's parent: a node that
    /// `capture --nodes` or `serve --nodes` started dies with it, even
    /// when it is SIGKILLed.
    #[arg(long, hide = true, value_name = "PID")]
    parent_pid: Option<i32>,
}

/// How often a `--parent-pid` node checks its parent.
const PARENT_POLL: std::time::Duration = std::time::Duration::from_millis(250);

/// Ends the process once `parent` is gone (the node is re-parented).
fn exit_with_parent(parent: i32) -> anyhow::Result<()> {
    std::thread::Builder::new()
        .name("parent-watch".into())
        .spawn(move || {
            loop {
                if nix::unistd::getppid().as_raw() != parent {
                    // Not eprintln!: the parent held our stderr, and a
                    // write to its closed pipe would panic this thread.
                    use std::io::Write;
                    let _ = writeln!(
                        std::io::stderr(),
                        "lightstage node: parent {parent} is gone; exiting"
                    );
                    std::process::exit(1);
                }
                std::thread::sleep(PARENT_POLL);
            }
        })
        .context("the parent-watch thread")?;
    Ok(())
}

pub(crate) fn run(command: &NodeCommand) -> anyhow::Result<()> {
    match command {
        NodeCommand::Serve(args) => serve(args),
    }
}

fn serve(args: &NodeServeArgs) -> anyhow::Result<()> {
    if let Some(parent) = args.parent_pid {
        exit_with_parent(parent)?;
    }
    std::fs::create_dir_all(&args.data)
        .with_context(|| format!("--data {}", args.data.display()))?;
    let env_token = std::env::var("LIGHTSTAGE_TOKEN").ok();
    let (token, source) =
        api::token::load_or_create(&args.data, env_token.as_deref()).context("the node's token")?;
    eprintln!("lightstage node: {}", source.describe());
    let (mut state, interrupted) = NodeState::open(&args.data, token).context("--data")?;
    // Checked against the bucket before the node listens: a wrong target
    // is refused now, not after the first part.
    if let Some(offload) = args.offload.start()? {
        eprintln!(
            "lightstage node: offloading finished parts to {}",
            offload.status().target
        );
        state = state.with_offload(offload);
    }
    for id in interrupted {
        eprintln!(
            "lightstage node: marked part {id} interrupted (the node died while capturing it)"
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("the tokio runtime")?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.bind)
            .await
            .with_context(|| format!("--bind {}", args.bind))?;
        let addr = listener.local_addr()?;
        eprintln!("lightstage node: listening on {addr} (http://{addr}/api/v1/node)");
        api::serve(listener, router(state), stop_signal())
            .await
            .context("the node's HTTP server")?;
        // What ingest cost this process, for the controller-and-node bench.
        let usage = nix::sys::resource::getrusage(nix::sys::resource::UsageWho::RUSAGE_SELF);
        match usage {
            Ok(u) => {
                let s = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
                eprintln!(
                    "lightstage node: stopped; cpu_user_s {:.3} cpu_system_s {:.3}",
                    s(u.user_time()),
                    s(u.system_time())
                );
            }
            Err(_) => eprintln!("lightstage node: stopped"),
        }
        anyhow::Ok(())
    })
}
