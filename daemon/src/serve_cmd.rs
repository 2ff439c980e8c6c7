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

/// Where and how a daemon listens (`bind`, `tls_cert`/`tls_key`,
/// `insecure_http`), checked by the caller before anything starts.
#[derive(Debug, Clone)]
pub struct Listen {
    pub bind: SocketAddr,
    /// `None`: plain HTTP.
    pub tls: Option<lightstage_api::tls::ServerTls>,
    /// Plain HTTP on an address other hosts reach, which `insecure_http`
    /// allowed: warned about at every start.
    pub insecure: bool,
}

impl Listen {
    /// Binds, and with TLS starts the handshake task (inside a runtime).
    /// Logs the certificate's fingerprint, or the insecure-HTTP warning.
    pub async fn bind(&self, source: &str) -> Result<lightstage_api::tls::ApiListener, ServeError> {
        let listener = tokio::net::TcpListener::bind(self.bind)
            .await
            .map_err(|e| ServeError::Bind {
                addr: self.bind,
                source: e,
            })?;
        match &self.tls {
            Some(tls) => {
                log::info(
                    source,
                    format!(
                        "TLS certificate sha256 {}",
                        lightstage_schemas::nodes::format_tls_sha256(
                            &lightstage_take::tls::cert_sha256(&tls.leaf_der)
                        )
                    ),
                );
                Ok(lightstage_api::tls::ApiListener::tls(listener, tls))
            }
            None => {
                if self.insecure {
                    log::warn(
                        source,
                        format!(
                            "serving plain HTTP on {} to other hosts (insecure_http): the token, \
                             the previews and the takes cross the network in clear; give \
                             --tls-cert and --tls-key",
                            self.bind
                        ),
                    );
                }
                Ok(listener.into())
            }
        }
    }
}

/// Loads the token, binds as `listen` says, logs where both are, and
/// serves until SIGINT or SIGTERM.
pub fn serve(
    service: Arc<dyn CaptureService>,
    listen: Listen,
    token: &TokenChoice,
    limits: ApiLimits,
) -> Result<(), ServeError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(ServeError::Runtime)?;
    runtime.block_on(async {
        let listener = listen.bind(SOURCE).await?;
        run_with(service, listener, token, limits, stop_signal()).await
    })
}

/// Serves on an already bound `listener` until `shutdown`. `env_token` is
/// the value of `LIGHTSTAGE_TOKEN`, if set (else the token is
/// `<data_dir>/token`).
pub async fn run(
    service: Arc<dyn CaptureService>,
    listener: impl Into<lightstage_api::tls::ApiListener>,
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
    listener: impl Into<lightstage_api::tls::ApiListener>,
    token: &TokenChoice,
    limits: ApiLimits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let listener: lightstage_api::tls::ApiListener = listener.into();
    let (token, source) = token.load()?;
    log::info(SOURCE, source.describe());
    let addr = axum::serve::Listener::local_addr(&listener).map_err(ServeError::Serve)?;
    let scheme = if listener.is_tls() { "https" } else { "http" };
    if !addr.ip().is_loopback() {
        log::warn(
            SOURCE,
            format!("{addr} is reachable from other hosts; GET endpoints need no token"),
        );
    }
    log::info(
        SOURCE,
        format!(
            "listening on {addr} (API at {scheme}://{addr}/api/v1, OpenAPI at /api/v1/openapi.json)"
        ),
    );
    let mut config = ApiConfig::new(token);
    config.body_limit_bytes = limits.body_limit_bytes;
    config.previews_per_s = limits.previews_per_s;
    config.sse_keep_alive_ms = limits.sse_keep_alive_ms;
    let router = lightstage_api::router(service, config);
    lightstage_api::serve(listener, router, shutdown)
        .await
        .map_err(ServeError::Serve)?;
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
