//! `lightstage serve`: the HTTP API over a capture service until Ctrl-C
//! or SIGTERM. The subcommand's flags and the pipeline are wired in
//! `main.rs`; this is the part that is the same for `--sim` and `--dome`.

use std::future::Future;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

use crate::api::token::TokenError;
use crate::api::{self, ApiConfig};
use crate::service::CaptureService;

pub use crate::api::DEFAULT_BIND;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("API token: {0}")]
    Token(#[from] TokenError),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot start the tokio runtime: {0}")]
    Runtime(#[source] std::io::Error),
    #[error("the HTTP server failed: {0}")]
    Serve(#[source] std::io::Error),
}

/// Loads the token, binds `bind`, logs where both are, and serves until
/// SIGINT or SIGTERM.
pub fn serve(
    service: Arc<dyn CaptureService>,
    bind: SocketAddr,
    data_dir: &Path,
) -> Result<(), ServeError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(ServeError::Runtime)?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(bind)
            .await
            .map_err(|source| ServeError::Bind { addr: bind, source })?;
        let env_token = std::env::var("LIGHTSTAGE_TOKEN").ok();
        run(
            service,
            listener,
            data_dir,
            env_token.as_deref(),
            stop_signal(),
        )
        .await
    })
}

/// Serves on an already bound `listener` until `shutdown`. `env_token` is
/// the value of `LIGHTSTAGE_TOKEN`, if set. Logs to stderr the token's
/// source (never the token) and a `listening on ADDR` line that scripts
/// and tests can wait for.
pub async fn run(
    service: Arc<dyn CaptureService>,
    listener: tokio::net::TcpListener,
    data_dir: &Path,
    env_token: Option<&str>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let (token, source) = api::token::load_or_create(data_dir, env_token)?;
    eprintln!("lightstage: {}", source.describe());
    let addr = listener.local_addr().map_err(ServeError::Serve)?;
    if !addr.ip().is_loopback() {
        eprintln!(
            "lightstage: warning: {addr} is reachable from other hosts; GET endpoints need no token"
        );
    }
    eprintln!(
        "lightstage: listening on {addr} (API at http://{addr}/api/v1, OpenAPI at /api/v1/openapi.json)"
    );
    let router = api::router(service, ApiConfig::new(token));
    api::serve(listener, router, shutdown)
        .await
        .map_err(ServeError::Serve)?;
    eprintln!("lightstage: API stopped");
    Ok(())
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM (systemd, docker stop).
pub async fn stop_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        }
        // Without a SIGTERM handler, Ctrl-C still stops it.
        Err(_) => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}
