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
}

pub(crate) fn run(command: &NodeCommand) -> anyhow::Result<()> {
    match command {
        NodeCommand::Serve(args) => serve(args),
    }
}

fn serve(args: &NodeServeArgs) -> anyhow::Result<()> {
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
