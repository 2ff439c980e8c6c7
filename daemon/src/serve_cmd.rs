//! `lightstage serve`: the HTTP API over a capture service until Ctrl-C
//! or SIGTERM. The subcommand's flags and the pipeline are wired in
//! `main.rs`; this is the part that is the same for `--sim` and `--dome`.

use std::future::Future;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

use crate::log;
use lightstage_api::ApiConfig;
use lightstage_api::service::CaptureService;
use lightstage_api::token::{Token, TokenError, TokenSource};
use std::path::PathBuf;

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

/// Where the API token comes from.
#[derive(Debug, Clone)]
pub enum TokenChoice {
    /// A configured token file, which must exist.
    File(PathBuf),
    /// `LIGHTSTAGE_TOKEN`'s value.
    Env(String),
    /// `<data>/token`, generated on first start.
    DataDir(PathBuf),
}

impl TokenChoice {
    pub fn load(&self) -> Result<(Token, TokenSource), TokenError> {
        match self {
            Self::File(path) => lightstage_api::token::load_file(path),
            Self::Env(text) => lightstage_api::token::load_or_create(Path::new("."), Some(text)),
            Self::DataDir(dir) => lightstage_api::token::load_or_create(dir, None),
        }
    }
}

/// The API's limits (`[limits]` of the config file).
#[derive(Debug, Clone, Copy)]
pub struct ApiLimits {
    pub body_limit_bytes: usize,
    pub previews_per_s: u32,
    pub sse_keep_alive_ms: u64,
}

impl Default for ApiLimits {
    fn default() -> Self {
        Self {
            body_limit_bytes: lightstage_api::DEFAULT_BODY_LIMIT_BYTES,
            previews_per_s: lightstage_api::DEFAULT_PREVIEWS_PER_S,
            sse_keep_alive_ms: lightstage_api::DEFAULT_SSE_KEEP_ALIVE_MS,
        }
    }
}

/// Loads the token, binds `bind`, logs where both are, and serves until
/// SIGINT or SIGTERM.
pub fn serve(
    service: Arc<dyn CaptureService>,
    bind: SocketAddr,
    token: &TokenChoice,
    limits: ApiLimits,
) -> Result<(), ServeError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(ServeError::Runtime)?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(bind)
            .await
            .map_err(|source| ServeError::Bind { addr: bind, source })?;
        run_with(service, listener, token, limits, stop_signal()).await
    })
}

/// Serves on an already bound `listener` until `shutdown`. `env_token` is
/// the value of `LIGHTSTAGE_TOKEN`, if set (else the token is
/// `<data_dir>/token`).
pub async fn run(
    service: Arc<dyn CaptureService>,
    listener: tokio::net::TcpListener,
    data_dir: &Path,
    env_token: Option<&str>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let token = match env_token {
        Some(t) => TokenChoice::Env(t.to_owned()),
        None => TokenChoice::DataDir(data_dir.to_owned()),
    };
    run_with(service, listener, &token, ApiLimits::default(), shutdown).await
}

/// [`run`] with the token from `token` and the API's `limits`. Logs the
/// token's source (never the token) and a `listening on ADDR` line that
/// scripts and tests can wait for.
pub async fn run_with(
    service: Arc<dyn CaptureService>,
    listener: tokio::net::TcpListener,
    token: &TokenChoice,
    limits: ApiLimits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let (token, source) = token.load()?;
    log::info(SOURCE, source.describe());
    let addr = listener.local_addr().map_err(ServeError::Serve)?;
    if !addr.ip().is_loopback() {
        log::warn(
            SOURCE,
            format!("{addr} is reachable from other hosts; GET endpoints need no token"),
        );
    }
    log::info(
        SOURCE,
        format!(
            "listening on {addr} (API at http://{addr}/api/v1, OpenAPI at /api/v1/openapi.json)"
        ),
    );
    let mut config = ApiConfig::new(token);
    config.body_limit_bytes = limits.body_limit_bytes;
    config.previews_per_s = limits.previews_per_s;
    config.sse_keep_alive_ms = limits.sse_keep_alive_ms;
    let router = lightstage_api::router(service, config);
    // The listener is bound: connections queue until serve() takes them.
    let notifier = crate::notify::Notifier::from_env();
    notifier.ready(&format!("listening on {addr}"));
    lightstage_api::serve(listener, router, shutdown)
        .await
        .map_err(ServeError::Serve)?;
    notifier.stopping();
    log::info(SOURCE, "API stopped");
    Ok(())
}

/// The daemon's name on its log lines.
const SOURCE: &str = "lightstage";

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
