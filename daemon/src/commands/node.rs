//! `lightstage node serve`: a capture node (`docs/protocols/node-api.md`).
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, Subcommand};
use lightstage_daemon::log;
use lightstage_daemon::node::server::{NodeState, router};
use lightstage_daemon::serve_cmd::stop_signal;
use lightstage_daemon::settings::Role;

#[derive(Debug, Subcommand)]
pub(crate) enum NodeCommand {
    /// Serve a capture node: arm its cameras for the controller's takes,
    /// ingest them into `<data>/takes/`, and serve the files.
    Serve(NodeServeArgs),
}

#[derive(Debug, Args)]
pub(crate) struct NodeServeArgs {
    #[command(flatten)]
    daemon: crate::commands::serve::DaemonArgs,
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
    let settings = crate::commands::serve::resolve(
        Role::Node,
        args.daemon.config.as_deref(),
        &args.daemon.flags(),
    )?;
    lightstage_daemon::log::set_format(settings.log_format.value);
    let listen = crate::commands::serve::listen(&settings)?;
    let data = settings.data.value.clone();
    std::fs::create_dir_all(&data).with_context(|| format!("--data {}", data.display()))?;
    let (token, source) = crate::commands::serve::token_choice(&settings)
        .load()
        .context("the node's token")?;
    log::info(SOURCE, source.describe());
    let (mut state, interrupted) = NodeState::open(&data, token).context("--data")?;
    // Checked against the bucket before the node listens: a wrong target
    // is refused now, not after the first part.
    let offload = crate::commands::offload::OffloadArgs {
        offload: settings.offload.as_ref().map(|o| o.value.clone()),
        offload_rate_mb_s: settings.offload_rate_mb_s.as_ref().map(|r| r.value),
    };
    if let Some(offload) = offload.start()? {
        log::info(
            SOURCE,
            format!("offloading finished parts to {}", offload.status().target),
        );
        state = state.with_offload(offload);
    }
    for id in interrupted {
        log::info(
            SOURCE,
            format!("marked part {id} interrupted (the node died while capturing it)"),
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("the tokio runtime")?;
    runtime.block_on(async {
        let listener = listen.bind(SOURCE).await?;
        let addr = axum::serve::Listener::local_addr(&listener)?;
        let scheme = if listener.is_tls() { "https" } else { "http" };
        // The unit's ExecReload sends SIGHUP; a node has nothing to reread.
        lightstage_daemon::serve_cmd::log_hangups(
            SOURCE,
            "nothing to reload on a capture node (its token is read at start)",
        )
        .context("the SIGHUP handler")?;
        log::info(
            SOURCE,
            format!("listening on {addr} ({scheme}://{addr}/api/v1/node)"),
        );
        let notifier = Arc::new(lightstage_daemon::notify::Notifier::from_env());
        notifier.ready(&format!("listening on {addr}"));
        supervise(&notifier, state.clone());
        lightstage_api::serve(listener, router(state), stop_signal())
            .await
            .context("the node's HTTP server")?;
        notifier.stopping();
        // What ingest cost this process, for the controller-and-node bench.
        let usage = nix::sys::resource::getrusage(nix::sys::resource::UsageWho::RUSAGE_SELF);
        match usage {
            Ok(u) => {
                let s = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
                log::info(
                    SOURCE,
                    format!(
                        "stopped; cpu_user_s {:.3} cpu_system_s {:.3}",
                        s(u.user_time()),
                        s(u.system_time())
                    ),
                );
            }
            Err(_) => log::info(SOURCE, "stopped"),
        }
        anyhow::Ok(())
    })
}

/// A node's name on its log lines.
const SOURCE: &str = "lightstage node";

/// Under systemd: `WATCHDOG=1` and `STATUS=` from a thread of the node's
/// own, each after taking the node's state lock (`NodeState::status_line`),
/// so a node whose state is wedged stops pinging and is restarted.
fn supervise(notifier: &Arc<lightstage_daemon::notify::Notifier>, state: NodeState) {
    if !notifier.enabled() {
        return;
    }
    let every = notifier
        .watchdog_interval()
        .unwrap_or(std::time::Duration::from_secs(10));
    let notifier = Arc::clone(notifier);
    let spawned = std::thread::Builder::new()
        .name("node-supervision".into())
        .spawn(move || {
            loop {
                let status = state.status_line();
                notifier.watchdog();
                notifier.status(&status);
                // Paces the pings; nothing waits on this.
                std::thread::sleep(every);
            }
        });
    if let Err(e) = spawned {
        log::warn(SOURCE, format!("the watchdog thread did not start: {e}"));
    }
}
