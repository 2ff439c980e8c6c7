//! `lightstage serve`: the HTTP API over a capture service until Ctrl-C
//! or SIGTERM. The subcommand's flags and the pipeline are wired in
//! `main.rs`; this is the part that is the same for `--sim` and `--dome`:
//! the tokens (the single token and the tokens file, reread on SIGHUP),
//! the audit log, and the listener.

use std::future::Future;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

use crate::log;
use lightstage_api::ApiConfig;
use lightstage_api::audit::{AuditError, AuditLog};
use lightstage_api::auth::{Auth, AuthLimits, TokenSet};
use lightstage_api::service::CaptureService;
use lightstage_api::token::{Token, TokenError, TokenSource};
use lightstage_api::tokens_file::TokensFileError;
use lightstage_schemas::Scope;
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("API token: {0}")]
    Token(#[from] TokenError),
    #[error("tokens file {0}")]
    Tokens(#[from] TokensFileError),
    #[error("audit log: {0}")]
    Audit(#[from] AuditError),
    #[error("cannot handle SIGHUP: {0}")]
    Signal(#[source] std::io::Error),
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
    pub failed_logins_per_min: u32,
}

impl Default for ApiLimits {
    fn default() -> Self {
        Self {
            body_limit_bytes: lightstage_api::DEFAULT_BODY_LIMIT_BYTES,
            previews_per_s: lightstage_api::DEFAULT_PREVIEWS_PER_S,
            sse_keep_alive_ms: lightstage_api::DEFAULT_SSE_KEEP_ALIVE_MS,
            failed_logins_per_min: lightstage_api::auth::DEFAULT_FAILED_LOGINS_PER_MIN,
        }
    }
}

/// The named tokens and the audit log (the single token is a
/// [`TokenChoice`]).
#[derive(Debug, Clone, Default)]
pub struct ServeAuth {
    /// Read if it exists, at start and on every SIGHUP.
    pub tokens_file: Option<PathBuf>,
    /// Where `audit.jsonl` is written (`<data>`); none writes no log.
    pub audit_dir: Option<PathBuf>,
    /// The listener speaks TLS: the session cookie is `Secure`.
    pub secure_cookies: bool,
}

/// Every token `serve` accepts: the single one (admin) and the tokens
/// file's, with a line saying where they came from (no secret in it).
pub fn load_tokens(
    token: &TokenChoice,
    tokens_file: Option<&Path>,
) -> Result<(TokenSet, String), ServeError> {
    let (single, source) = token.load()?;
    let (file, named) = match tokens_file {
        Some(path) => match lightstage_api::tokens_file::load(path)? {
            Some(file) => {
                let counts: Vec<String> = Scope::ALL
                    .iter()
                    .map(|s| {
                        let n = file.tokens.iter().filter(|t| t.scope == *s).count();
                        format!("{n} {s}")
                    })
                    .collect();
                let line = format!(
                    "{} named in {} ({})",
                    file.tokens.len(),
                    path.display(),
                    counts.join(", ")
                );
                (file, line)
            }
            None => (
                lightstage_schemas::TokensFile::new(),
                format!(
                    "no tokens file at {} (`lightstage token add` makes it)",
                    path.display()
                ),
            ),
        },
        None => (
            lightstage_schemas::TokensFile::new(),
            "no tokens file".into(),
        ),
    };
    let set = TokenSet::new(Some(&single), &file);
    Ok((
        set,
        format!("{} (the single token: admin); {named}", source.describe()),
    ))
}

/// Rereads the tokens on every SIGHUP; a file that does not load keeps the
/// tokens in use. The handler is in place when this returns, so a SIGHUP
/// never kills the daemon once it has said it listens.
fn reload_on_hangup(
    auth: Arc<Auth>,
    token: TokenChoice,
    tokens_file: Option<PathBuf>,
) -> Result<tokio::task::JoinHandle<()>, ServeError> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut hangup = signal(SignalKind::hangup()).map_err(ServeError::Signal)?;
    Ok(tokio::spawn(async move {
        while hangup.recv().await.is_some() {
            let (token, file) = (token.clone(), tokens_file.clone());
            let loaded =
                tokio::task::spawn_blocking(move || load_tokens(&token, file.as_deref())).await;
            match loaded {
                Ok(Ok((set, line))) => {
                    let ended = auth.replace_tokens(set);
                    log::info(
                        SOURCE,
                        format!(
                            "SIGHUP: reloaded the tokens: {line}; ended {ended} sessions of \
                             tokens revoked or changed"
                        ),
                    );
                }
                Ok(Err(e)) => log::warn(SOURCE, format!("SIGHUP: kept the tokens in use: {e}")),
                Err(e) => log::warn(SOURCE, format!("SIGHUP: kept the tokens in use: {e}")),
            }
        }
    }))
}

/// For a daemon with nothing to reload (a capture node): SIGHUP, which
/// systemd's `reload` sends, is logged instead of ending the process.
pub fn log_hangups(source: &'static str, message: &'static str) -> std::io::Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut hangup = signal(SignalKind::hangup())?;
    tokio::spawn(async move {
        while hangup.recv().await.is_some() {
            log::info(source, format!("SIGHUP: {message}"));
        }
    });
    Ok(())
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
    auth: &ServeAuth,
) -> Result<(), ServeError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(ServeError::Runtime)?;
    runtime.block_on(async {
        let listener = listen.bind(SOURCE).await?;
        run_with(service, listener, token, limits, auth, stop_signal()).await
    })
}

/// Serves on an already bound `listener` until `shutdown`. `env_token` is
/// the value of `LIGHTSTAGE_TOKEN`, if set (else the token is
/// `<data_dir>/token`); the tokens file is `<data_dir>/tokens.json` and
/// the audit log `<data_dir>/audit.jsonl`.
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
    let auth = ServeAuth {
        tokens_file: Some(data_dir.join(lightstage_api::tokens_file::DEFAULT_TOKENS_FILE)),
        audit_dir: Some(data_dir.to_owned()),
        secure_cookies: false,
    };
    run_with(
        service,
        listener,
        &token,
        ApiLimits::default(),
        &auth,
        shutdown,
    )
    .await
}

/// [`run`] with the single token from `token`, the API's `limits` and
/// `auth`'s tokens file and audit log. Logs where the tokens come from
/// (never a secret) and a `listening on ADDR` line that scripts and tests
/// can wait for.
pub async fn run_with(
    service: Arc<dyn CaptureService>,
    listener: impl Into<lightstage_api::tls::ApiListener>,
    token: &TokenChoice,
    limits: ApiLimits,
    auth: &ServeAuth,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let (tokens, line) = load_tokens(token, auth.tokens_file.as_deref())?;
    log::info(SOURCE, format!("API tokens: {line}"));
    let auth_state = Arc::new(Auth::new(
        tokens,
        AuthLimits {
            failed_logins_per_min: limits.failed_logins_per_min,
            ..AuthLimits::default()
        },
    ));
    let audit = match &auth.audit_dir {
        Some(dir) => {
            let log = AuditLog::open(
                dir,
                lightstage_api::audit::ROTATE_BYTES,
                lightstage_api::audit::KEEP_ROTATED,
                Arc::new(|message| log::warn(SOURCE, message)),
            )?;
            log::info(
                SOURCE,
                format!(
                    "audit log {}",
                    dir.join(lightstage_api::audit::AUDIT_FILE).display()
                ),
            );
            Some(log)
        }
        None => None,
    };
    let reload = reload_on_hangup(
        Arc::clone(&auth_state),
        token.clone(),
        auth.tokens_file.clone(),
    )?;
    let listener: lightstage_api::tls::ApiListener = listener.into();
    let addr = axum::serve::Listener::local_addr(&listener).map_err(ServeError::Serve)?;
    let scheme = if listener.is_tls() { "https" } else { "http" };
    if !addr.ip().is_loopback() {
        log::warn(SOURCE, format!("{addr} is reachable from other hosts"));
    }
    log::info(
        SOURCE,
        format!(
            "listening on {addr} (API at {scheme}://{addr}/api/v1, OpenAPI at /api/v1/openapi.json)"
        ),
    );
    let mut config = ApiConfig::with_auth(auth_state);
    config.body_limit_bytes = limits.body_limit_bytes;
    config.previews_per_s = limits.previews_per_s;
    config.sse_keep_alive_ms = limits.sse_keep_alive_ms;
    config.secure_cookies = auth.secure_cookies;
    config.audit = audit;
    let router = lightstage_api::router(service, config);
    // The listener is bound: connections queue until serve() takes them.
    let notifier = crate::notify::Notifier::from_env();
    notifier.ready(&format!("listening on {addr}"));
    let served = lightstage_api::serve(listener, router, shutdown).await;
    reload.abort();
    notifier.stopping();
    served.map_err(ServeError::Serve)?;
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
