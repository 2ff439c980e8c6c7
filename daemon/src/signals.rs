//! SIGINT and SIGTERM for the long commands (`capture`, the executors):
//! a thread waits for the first and calls back with its name. The handlers
//! are in place before [`on_stop_signal`] returns, so a signal sent after
//! it is never missed.

use anyhow::Context;
use tokio::signal::unix::{SignalKind, signal};

/// Calls `then` with `"SIGINT"` or `"SIGTERM"` at the first of them.
pub(crate) fn on_stop_signal(
    then: impl FnOnce(&'static str) + Send + 'static,
) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the signal handler")?;
    let (mut term, mut int) = {
        let _guard = runtime.enter();
        (
            signal(SignalKind::terminate()).context("SIGTERM handler")?,
            signal(SignalKind::interrupt()).context("SIGINT handler")?,
        )
    };
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            let name = runtime.block_on(async {
                tokio::select! {
                    _ = term.recv() => "SIGTERM",
                    _ = int.recv() => "SIGINT",
                }
            });
            then(name);
        })
        .context("starting the signal thread")?;
    Ok(())
}

/// Set by SIGINT or SIGTERM: the executors stop and cancel what they
/// started (handed to `lightstage_jobs::run_job`).
pub(crate) fn cancel_flag() -> anyhow::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let set = std::sync::Arc::clone(&flag);
    on_stop_signal(move |_| set.store(true, std::sync::atomic::Ordering::SeqCst))?;
    Ok(flag)
}
