//! The settings of `lightstage serve` and `lightstage node serve`: every
//! value from a flag, else an environment variable, else the config file
//! (TOML; `--config F`, else [`DEFAULT_CONFIG_PATH`] if it exists), else
//! the built-in default. Pure: the caller hands in the flags, the
//! environment and the file's text, so tests need no process state.
//!
//! Each resolved value remembers where it came from, for
//! `lightstage config show` and for errors that name the file's line.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use lightstage_simulator::gige_camera::GigeBase;
use lightstage_store::retention::RetainPolicy;
use serde::Deserialize;
use toml::Spanned;

/// The config file read when `--config` is not given (if it exists).
pub const DEFAULT_CONFIG_PATH: &str = "/etc/lightstage/config.toml";
/// `lightstage node serve`'s default listen address.
pub const DEFAULT_NODE_BIND: SocketAddr = SocketAddr::V4(std::net::SocketAddrV4::new(
    std::net::Ipv4Addr::LOCALHOST,
    8470,
));
/// `lightstage serve`'s default data directory.
pub const DEFAULT_SERVE_DATA: &str = "lightstage-data";

/// Which command the settings are for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Serve,
    Node,
}

impl Role {
    fn command(self) -> &'static str {
        match self {
            Self::Serve => "lightstage serve",
            Self::Node => "lightstage node serve",
        }
    }
}

/// How the daemon writes its log lines to stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    /// `lightstage: message`, one line each.
    Text,
    /// One JSON object a line (`ts_unix_ns`, `level`, `source`,
    /// `message`), for journald or a log shipper.
    Json,
}

/// What a capture node's loss does to a take (`on_node_loss`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NodeLoss {
    Continue,
    Abort,
}

/// Where a value came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    Flag,
    Env(&'static str),
    File { path: PathBuf, line: usize },
    Default,
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Flag => f.write_str("flag"),
            Self::Env(name) => write!(f, "environment {name}"),
            Self::File { path, line } => write!(f, "{} line {line}", path.display()),
            Self::Default => f.write_str("default"),
        }
    }
}

/// A resolved value and its source.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting<T> {
    pub value: T,
    pub source: Source,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum SettingsError {
    #[error("{path}: {message}")]
    Read { path: String, message: String },
    #[error("{path} line {line}: {message}")]
    File {
        path: String,
        line: usize,
        message: String,
    },
    #[error("{name}={value:?}: {message}")]
    Env {
        name: &'static str,
        value: String,
        message: String,
    },
    #[error(
        "{flag}: sets up the simulator, so it needs --sim (or `sim = true` in the config file); a real rig would ignore it"
    )]
    NeedsSim { flag: &'static str },
    #[error("{command} needs {what}: {how}")]
    Missing {
        command: &'static str,
        what: &'static str,
        how: &'static str,
    },
    /// A certificate without its key, or a key without its certificate.
    #[error("{given} ({from}) needs {missing} too: TLS takes a certificate and its key")]
    TlsHalf {
        given: &'static str,
        from: Source,
        missing: &'static str,
    },
    /// Retention without an offload target to verify takes in.
    #[error(
        "retain ({from}) needs offload: a take's local copy is deleted only once it is verified in the offload target (--offload s3://BUCKET/PREFIX, LIGHTSTAGE_OFFLOAD or `offload` in the config file)"
    )]
    RetainNeedsOffload { from: Source },
    /// Plain HTTP on an address other hosts reach.
    #[error(
        "bind {addr} ({from}) is reachable from other hosts, and without TLS the token and the \
         previews would cross the network in clear: give --tls-cert and --tls-key (`lightstage \
         certs make` writes them), or --insecure-http (`insecure_http = true`) to serve plain \
         HTTP anyway"
    )]
    InsecureBind { addr: SocketAddr, from: Source },
}

/// The API limits of `[limits]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileLimits {
    body_limit_bytes: Option<Spanned<usize>>,
    previews_per_s: Option<Spanned<u32>>,
    sse_keep_alive_ms: Option<Spanned<u64>>,
    failed_logins_per_minute: Option<Spanned<u32>>,
}

/// The simulator's settings of `[sim]` (serve only).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileSim {
    render: Option<Spanned<bool>>,
    no_noise: Option<Spanned<bool>>,
    scale: Option<Spanned<f64>>,
    gige: Option<Spanned<bool>>,
    gige_base: Option<Spanned<String>>,
    nodes: Option<Spanned<u32>>,
    node_data: Option<Spanned<PathBuf>>,
    faults: Option<Spanned<Vec<String>>>,
}

/// The config file as written: every key optional, none unknown.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileConfig {
    bind: Option<Spanned<String>>,
    data: Option<Spanned<PathBuf>>,
    token_file: Option<Spanned<PathBuf>>,
    log_format: Option<Spanned<LogFormat>>,
    offload: Option<Spanned<String>>,
    offload_rate_mb_s: Option<Spanned<f64>>,
    // Serve only.
    retain: Option<Spanned<String>>,
    tokens_file: Option<Spanned<PathBuf>>,
    dome: Option<Spanned<String>>,
    sim: Option<Spanned<bool>>,
    software_trigger: Option<Spanned<bool>>,
    on_node_loss: Option<Spanned<NodeLoss>>,
    limits: Option<Spanned<FileLimits>>,
    simulator: Option<Spanned<FileSim>>,
    // The controller's take readers (and `config show`).
    nodes: Option<Spanned<BTreeMap<String, Spanned<FileNode>>>>,
    // TLS (docs/security.md); both commands.
    tls_cert: Option<Spanned<PathBuf>>,
    tls_key: Option<Spanned<PathBuf>>,
    insecure_http: Option<Spanned<bool>>,
}

/// A `[nodes]` entry: `name = "URL"`, or `name = { url = "https://...",
/// tls_sha256 = "..." }` for a node whose certificate is pinned.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum FileNode {
    Url(String),
    Pinned(FilePinnedNode),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct FilePinnedNode {
    url: String,
    tls_sha256: Option<String>,
}

impl FileNode {
    fn entry(&self) -> NodeEntry {
        match self {
            Self::Url(url) => NodeEntry {
                url: url.clone(),
                tls_sha256: None,
            },
            Self::Pinned(p) => NodeEntry {
                url: p.url.clone(),
                tls_sha256: p.tls_sha256.clone(),
            },
        }
    }
}

/// A trusted node of `[nodes]`: its URL and, for `https://`, the SHA-256
/// of its certificate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeEntry {
    pub url: String,
    pub tls_sha256: Option<String>,
}

/// TLS for the listener: a PEM certificate (chain) and its PEM key.
#[derive(Debug, Clone, PartialEq)]
pub struct TlsSettings {
    pub cert: Setting<PathBuf>,
    pub key: Setting<PathBuf>,
}

/// The keys `node serve` takes.
const NODE_KEYS: &str = "bind, data, token_file, log_format, offload, offload_rate_mb_s, tls_cert, tls_key, insecure_http";

/// The flags as given (each `None` or `false` when absent).
#[derive(Debug, Clone, Default)]
pub struct Flags {
    pub bind: Option<SocketAddr>,
    pub data: Option<PathBuf>,
    pub token_file: Option<PathBuf>,
    pub tokens_file: Option<PathBuf>,
    pub log_format: Option<LogFormat>,
    pub offload: Option<String>,
    pub offload_rate_mb_s: Option<f64>,
    pub retain: Option<RetainPolicy>,
    pub dome: Option<PathBuf>,
    pub sim: bool,
    pub software_trigger: bool,
    pub on_node_loss: Option<NodeLoss>,
    pub render: bool,
    pub no_noise: bool,
    pub scale: Option<f64>,
    pub gige: bool,
    pub gige_base: Option<GigeBase>,
    pub nodes: Option<u32>,
    pub node_data: Option<PathBuf>,
    pub sim_faults: Vec<String>,
    pub tls_cert: Option<PathBuf>,
    pub tls_key: Option<PathBuf>,
    pub insecure_http: bool,
}

/// The simulator's settings, when the dome is simulated.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSettings {
    /// Where `sim` was switched on.
    pub source: Source,
    pub render: Setting<bool>,
    pub no_noise: Setting<bool>,
    pub scale: Option<Setting<f64>>,
    pub gige: Setting<bool>,
    /// Where the GigE cameras' loopback addresses start.
    pub gige_base: Option<Setting<GigeBase>>,
    pub nodes: Option<Setting<u32>>,
    pub node_data: Option<Setting<PathBuf>>,
    pub faults: Setting<Vec<String>>,
}

/// The API's limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    pub body_limit_bytes: Setting<usize>,
    pub previews_per_s: Setting<u32>,
    pub sse_keep_alive_ms: Setting<u64>,
    pub failed_logins_per_minute: Setting<u32>,
}

/// Every resolved setting of one command.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub role: Role,
    /// The config file read, if any.
    pub config_file: Option<PathBuf>,
    pub bind: Setting<SocketAddr>,
    pub data: Setting<PathBuf>,
    pub token_file: Option<Setting<PathBuf>>,
    /// Whether `LIGHTSTAGE_TOKEN` holds the token (its value is never kept).
    pub token_from_env: bool,
    /// Serve: the named tokens (names, scopes, hashes), read if it exists;
    /// default `<data>/tokens.json`.
    pub tokens_file: Setting<PathBuf>,
    pub log_format: Setting<LogFormat>,
    pub offload: Option<Setting<String>>,
    pub offload_rate_mb_s: Option<Setting<f64>>,
    /// Serve: disk retention, which needs `offload` (docs/storage.md).
    pub retain: Option<Setting<RetainPolicy>>,
    /// Serve: the calibration file, or none for the built-in simulated dome.
    pub dome: Option<Setting<PathBuf>>,
    pub sim: Option<SimSettings>,
    pub software_trigger: Setting<bool>,
    pub on_node_loss: Setting<NodeLoss>,
    pub limits: Limits,
    /// `[nodes]`: the capture nodes the take readers send the token to
    /// (name, URL and pin), besides `--node` and a `--dome` file's.
    pub nodes: Vec<(String, Setting<NodeEntry>)>,
    /// The listener's certificate and key; `None`: plain HTTP.
    pub tls: Option<TlsSettings>,
    /// Plain HTTP on a non-loopback address, allowed (and warned about).
    pub insecure_http: Setting<bool>,
}

/// The config file to read: `--config F` (which must exist), else the
/// default path if it exists, else none.
pub fn config_path(flag: Option<&Path>) -> Option<PathBuf> {
    match flag {
        Some(p) => Some(p.to_owned()),
        None => Some(PathBuf::from(DEFAULT_CONFIG_PATH)).filter(|p| p.exists()),
    }
}

/// Reads the config file `path` (a missing `--config` file is an error).
pub fn read_config(path: &Path) -> Result<String, SettingsError> {
    std::fs::read_to_string(path).map_err(|e| SettingsError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// 1-based line of byte offset `at` in `text`.
fn line_of(text: &str, at: usize) -> usize {
    text.as_bytes()[..at.min(text.len())]
        .iter()
        .filter(|b| **b == b'\n')
        .count()
        + 1
}

/// One layer's lookup: the file's value with its line.
struct FileLayer<'a> {
    path: &'a Path,
    text: &'a str,
}

impl FileLayer<'_> {
    fn source<T>(&self, v: &Spanned<T>) -> Source {
        Source::File {
            path: self.path.to_owned(),
            line: line_of(self.text, v.span().start),
        }
    }

    fn error<T>(&self, v: &Spanned<T>, message: impl Into<String>) -> SettingsError {
        SettingsError::File {
            path: self.path.display().to_string(),
            line: line_of(self.text, v.span().start),
            message: message.into(),
        }
    }
}

fn parse_file(path: &Path, text: &str) -> Result<FileConfig, SettingsError> {
    toml::from_str(text).map_err(|e: toml::de::Error| SettingsError::File {
        path: path.display().to_string(),
        line: e.span().map_or(1, |s| line_of(text, s.start)),
        message: e.message().trim().replace("field", "key"),
    })
}

/// Flag, else environment, else file, else default; `None` when none has it.
fn pick<T: Clone>(
    flag: Option<T>,
    env: Option<(&'static str, T)>,
    file: Option<(T, Source)>,
) -> Option<Setting<T>> {
    if let Some(value) = flag {
        return Some(Setting {
            value,
            source: Source::Flag,
        });
    }
    if let Some((name, value)) = env {
        return Some(Setting {
            value,
            source: Source::Env(name),
        });
    }
    file.map(|(value, source)| Setting { value, source })
}

fn or_default<T>(s: Option<Setting<T>>, value: T) -> Setting<T> {
    s.unwrap_or(Setting {
        value,
        source: Source::Default,
    })
}

/// `name` from `env`, parsed.
fn env_value<T>(
    env: &BTreeMap<String, String>,
    name: &'static str,
    parse: impl Fn(&str) -> Result<T, String>,
) -> Result<Option<(&'static str, T)>, SettingsError> {
    let Some(text) = env.get(name) else {
        return Ok(None);
    };
    parse(text)
        .map(|v| Some((name, v)))
        .map_err(|message| SettingsError::Env {
            name,
            value: text.clone(),
            message,
        })
}

fn parse_bool(text: &str) -> Result<bool, String> {
    match text {
        "1" | "true" | "yes" => Ok(true),
        "0" | "false" | "no" => Ok(false),
        _ => Err("expected true or false (1/0, yes/no)".into()),
    }
}

fn parse_bind(text: &str) -> Result<SocketAddr, String> {
    text.parse()
        .map_err(|_| "expected IP:PORT, e.g. 127.0.0.1:8460".to_string())
}

fn parse_log_format(text: &str) -> Result<LogFormat, String> {
    match text {
        "text" => Ok(LogFormat::Text),
        "json" => Ok(LogFormat::Json),
        _ => Err("expected text or json".into()),
    }
}

fn parse_rate(text: &str) -> Result<f64, String> {
    text.parse::<f64>()
        .ok()
        .filter(|r| r.is_finite() && *r > 0.0)
        .ok_or_else(|| "expected a rate in MB/s above 0".into())
}

fn parse_retain(text: &str) -> Result<RetainPolicy, String> {
    text.parse::<RetainPolicy>().map_err(|e| e.to_string())
}

fn parse_node_loss(text: &str) -> Result<NodeLoss, String> {
    match text {
        "continue" => Ok(NodeLoss::Continue),
        "abort" => Ok(NodeLoss::Abort),
        _ => Err("expected continue or abort".into()),
    }
}

/// A node serve config naming a serve-only key is refused at that key.
fn refuse_serve_keys(file: &FileConfig, layer: &FileLayer<'_>) -> Result<(), SettingsError> {
    let spans = [
        ("retain", file.retain.as_ref().map(|s| s.span())),
        ("tokens_file", file.tokens_file.as_ref().map(|s| s.span())),
        ("dome", file.dome.as_ref().map(|s| s.span())),
        ("sim", file.sim.as_ref().map(|s| s.span())),
        (
            "software_trigger",
            file.software_trigger.as_ref().map(|s| s.span()),
        ),
        ("on_node_loss", file.on_node_loss.as_ref().map(|s| s.span())),
        ("limits", file.limits.as_ref().map(|s| s.span())),
        ("simulator", file.simulator.as_ref().map(|s| s.span())),
    ];
    match spans.iter().find_map(|(k, s)| s.clone().map(|s| (*k, s))) {
        Some((key, span)) => Err(SettingsError::File {
            path: layer.path.display().to_string(),
            line: line_of(layer.text, span.start),
            message: format!("`{key}` is for `lightstage serve`; `node serve` takes {NODE_KEYS}"),
        }),
        None => match &file.nodes {
            Some(n) => Err(layer.error(
                n,
                format!(
                    "`nodes` is for the controller's take readers (take gather, export, take olat); `node serve` takes {NODE_KEYS}"
                ),
            )),
            None => Ok(()),
        },
    }
}

/// `[nodes]` checked: each a node name and a node URL, with its source.
fn file_nodes(
    file: &FileConfig,
    layer: &FileLayer<'_>,
) -> Result<Vec<(String, Setting<NodeEntry>)>, SettingsError> {
    let Some(table) = &file.nodes else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for (name, node) in table.get_ref() {
        let entry = node.get_ref().entry();
        let url = node;
        if !lightstage_schemas::nodes::valid_node_name(name) {
            return Err(layer.error(
                url,
                format!(
                    "nodes.{name}: not a node name (1 to 64 of [A-Za-z0-9_-], starting alphanumeric)"
                ),
            ));
        }
        // The same checks as the take readers' list makes.
        lightstage_take::TrustedNodes::new()
            .insert_pinned(name, &entry.url, entry.tls_sha256.as_deref(), "")
            .map_err(|e| layer.error(url, format!("nodes.{name}: {}", e.message)))?;
        out.push((
            name.clone(),
            Setting {
                value: entry,
                source: layer.source(url),
            },
        ));
    }
    Ok(out)
}

/// The trusted nodes of the config file `path` (its `[nodes]` table), for
/// the take readers. The whole file is checked as `serve` checks it, so a
/// misspelt key is refused here too.
pub fn trusted_nodes(
    path: &Path,
    text: &str,
) -> Result<lightstage_take::TrustedNodes, SettingsError> {
    let parsed = parse_file(path, text)?;
    let layer = FileLayer { path, text };
    let mut nodes = lightstage_take::TrustedNodes::new();
    for (name, node) in file_nodes(&parsed, &layer)? {
        let entry = &node.value;
        nodes
            .insert_pinned(
                &name,
                &entry.url,
                entry.tls_sha256.as_deref(),
                &node.source.to_string(),
            )
            .map_err(|e| SettingsError::Read {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
    }
    Ok(nodes)
}

impl Settings {
    /// `serve`'s dome: a calibration file or the simulator (or both: the
    /// simulator emulating that calibration); an error when it has neither.
    pub fn require_dome(&self) -> Result<(), SettingsError> {
        if self.dome.is_none() && self.sim.is_none() {
            return Err(SettingsError::Missing {
                command: self.role.command(),
                what: "a dome",
                how: "--dome F or --sim (or LIGHTSTAGE_DOME, LIGHTSTAGE_SIM, or `dome`/`sim` in the config file)",
            });
        }
        Ok(())
    }

    /// Resolves every setting of `role` from `flags`, `env` (the process
    /// environment's `LIGHTSTAGE_*` variables) and the config file
    /// (`(path, text)`).
    pub fn resolve(
        role: Role,
        flags: &Flags,
        env: &BTreeMap<String, String>,
        file: Option<(&Path, &str)>,
    ) -> Result<Self, SettingsError> {
        let parsed = match file {
            Some((path, text)) => parse_file(path, text)?,
            None => FileConfig::default(),
        };
        let empty = FileLayer {
            path: Path::new(""),
            text: "",
        };
        let layer = file.map_or(empty, |(path, text)| FileLayer { path, text });
        if role == Role::Node {
            refuse_serve_keys(&parsed, &layer)?;
        }
        let common = Common::resolve(role, flags, env, &parsed, &layer)?;
        let serve = ServePart::resolve(flags, env, &parsed, &layer)?;
        if let Some(r) = &serve.retain
            && common.offload.is_none()
        {
            return Err(SettingsError::RetainNeedsOffload {
                from: r.source.clone(),
            });
        }
        let (tls, insecure_http) = resolve_tls(flags, env, &parsed, &layer)?;
        let nodes = file_nodes(&parsed, &layer)?;
        let tokens_file = or_default(
            pick(
                flags.tokens_file.clone(),
                env_value(env, "LIGHTSTAGE_TOKENS_FILE", |t| Ok(PathBuf::from(t)))?,
                spanned(&parsed.tokens_file, &layer),
            ),
            common
                .data
                .value
                .join(lightstage_api::tokens_file::DEFAULT_TOKENS_FILE),
        );
        Ok(Self {
            role,
            config_file: file.map(|(p, _)| p.to_owned()),
            bind: common.bind,
            data: common.data,
            token_file: common.token_file,
            token_from_env: env.contains_key("LIGHTSTAGE_TOKEN"),
            tokens_file,
            log_format: common.log_format,
            offload: common.offload,
            offload_rate_mb_s: common.offload_rate_mb_s,
            retain: serve.retain,
            dome: serve.dome,
            sim: serve.sim,
            software_trigger: serve.software_trigger,
            on_node_loss: serve.on_node_loss,
            limits: serve.limits,
            nodes,
            tls,
            insecure_http,
        })
    }

    /// Whether the listener may start as configured: plain HTTP only on a
    /// loopback address unless `insecure_http` allows it. `Ok(true)` when
    /// it serves plain HTTP to other hosts, which the caller warns about
    /// at every start.
    pub fn check_listen(&self) -> Result<bool, SettingsError> {
        let exposed = !self.bind.value.ip().is_loopback();
        if !exposed || self.tls.is_some() {
            return Ok(false);
        }
        if self.insecure_http.value {
            return Ok(true);
        }
        Err(SettingsError::InsecureBind {
            addr: self.bind.value,
            from: self.bind.source.clone(),
        })
    }
}

/// `tls_cert`, `tls_key` (both or neither) and `insecure_http`.
fn resolve_tls(
    flags: &Flags,
    env: &BTreeMap<String, String>,
    file: &FileConfig,
    layer: &FileLayer<'_>,
) -> Result<(Option<TlsSettings>, Setting<bool>), SettingsError> {
    let path = |t: &str| Ok(PathBuf::from(t));
    let cert = pick(
        flags.tls_cert.clone(),
        env_value(env, "LIGHTSTAGE_TLS_CERT", path)?,
        spanned(&file.tls_cert, layer),
    );
    let key = pick(
        flags.tls_key.clone(),
        env_value(env, "LIGHTSTAGE_TLS_KEY", path)?,
        spanned(&file.tls_key, layer),
    );
    let tls = match (cert, key) {
        (Some(cert), Some(key)) => Some(TlsSettings { cert, key }),
        (None, None) => None,
        (Some(cert), None) => {
            return Err(SettingsError::TlsHalf {
                given: "tls_cert",
                from: cert.source,
                missing: "tls_key (--tls-key, LIGHTSTAGE_TLS_KEY)",
            });
        }
        (None, Some(key)) => {
            return Err(SettingsError::TlsHalf {
                given: "tls_key",
                from: key.source,
                missing: "tls_cert (--tls-cert, LIGHTSTAGE_TLS_CERT)",
            });
        }
    };
    let insecure = switch(
        flags.insecure_http,
        env_value(env, "LIGHTSTAGE_INSECURE_HTTP", parse_bool)?,
        spanned(&file.insecure_http, layer),
    );
    Ok((tls, insecure))
}

/// The settings both commands take.
struct Common {
    bind: Setting<SocketAddr>,
    data: Setting<PathBuf>,
    token_file: Option<Setting<PathBuf>>,
    log_format: Setting<LogFormat>,
    offload: Option<Setting<String>>,
    offload_rate_mb_s: Option<Setting<f64>>,
}

impl Common {
    fn resolve(
        role: Role,
        flags: &Flags,
        env: &BTreeMap<String, String>,
        file: &FileConfig,
        layer: &FileLayer<'_>,
    ) -> Result<Self, SettingsError> {
        let file_bind = match &file.bind {
            Some(b) => Some((
                parse_bind(b.get_ref()).map_err(|m| layer.error(b, format!("bind: {m}")))?,
                layer.source(b),
            )),
            None => None,
        };
        let bind = pick(
            flags.bind,
            env_value(env, "LIGHTSTAGE_BIND", parse_bind)?,
            file_bind,
        );
        let default_bind = match role {
            Role::Serve => lightstage_api::DEFAULT_BIND,
            Role::Node => DEFAULT_NODE_BIND,
        };
        let bind = or_default(bind, default_bind);
        let data = pick(
            flags.data.clone(),
            env_value(env, "LIGHTSTAGE_DATA", |t| Ok(PathBuf::from(t)))?,
            spanned(&file.data, layer),
        );
        let data = match (data, role) {
            (Some(d), _) => d,
            (None, Role::Serve) => or_default(None, PathBuf::from(DEFAULT_SERVE_DATA)),
            (None, Role::Node) => {
                return Err(SettingsError::Missing {
                    command: role.command(),
                    what: "a data directory",
                    how: "--data DIR, LIGHTSTAGE_DATA or `data` in the config file",
                });
            }
        };
        let rate = match &file.offload_rate_mb_s {
            Some(r) if !(r.get_ref().is_finite() && *r.get_ref() > 0.0) => {
                return Err(layer.error(r, "offload_rate_mb_s: expected a rate in MB/s above 0"));
            }
            other => other.as_ref().map(|r| (*r.get_ref(), layer.source(r))),
        };
        Ok(Self {
            bind,
            data,
            token_file: pick(
                flags.token_file.clone(),
                env_value(env, "LIGHTSTAGE_TOKEN_FILE", |t| Ok(PathBuf::from(t)))?,
                spanned(&file.token_file, layer),
            ),
            log_format: or_default(
                pick(
                    flags.log_format,
                    env_value(env, "LIGHTSTAGE_LOG_FORMAT", parse_log_format)?,
                    spanned(&file.log_format, layer),
                ),
                LogFormat::Text,
            ),
            offload: pick(
                flags.offload.clone(),
                env_value(env, "LIGHTSTAGE_OFFLOAD", |t| Ok(t.to_owned()))?,
                spanned(&file.offload, layer),
            ),
            offload_rate_mb_s: pick(
                flags.offload_rate_mb_s,
                env_value(env, "LIGHTSTAGE_OFFLOAD_RATE_MB_S", parse_rate)?,
                rate,
            ),
        })
    }
}

/// A file value with its source.
fn spanned<T: Clone>(v: &Option<Spanned<T>>, layer: &FileLayer<'_>) -> Option<(T, Source)> {
    v.as_ref().map(|v| (v.get_ref().clone(), layer.source(v)))
}

/// A boolean flag (present: true) over the environment over the file.
fn switch(
    flag: bool,
    env: Option<(&'static str, bool)>,
    file: Option<(bool, Source)>,
) -> Setting<bool> {
    or_default(pick(flag.then_some(true), env, file), false)
}

/// The settings only `serve` takes.
struct ServePart {
    retain: Option<Setting<RetainPolicy>>,
    dome: Option<Setting<PathBuf>>,
    sim: Option<SimSettings>,
    software_trigger: Setting<bool>,
    on_node_loss: Setting<NodeLoss>,
    limits: Limits,
}

impl ServePart {
    fn resolve(
        flags: &Flags,
        env: &BTreeMap<String, String>,
        file: &FileConfig,
        layer: &FileLayer<'_>,
    ) -> Result<Self, SettingsError> {
        let dome = pick(
            flags.dome.clone(),
            env_value(env, "LIGHTSTAGE_DOME", |t| Ok(PathBuf::from(t)))?,
            file.dome
                .as_ref()
                .map(|d| (PathBuf::from(d.get_ref()), layer.source(d))),
        );
        let sim = switch(
            flags.sim,
            env_value(env, "LIGHTSTAGE_SIM", parse_bool)?,
            spanned(&file.sim, layer),
        );
        let sim_file = file.simulator.as_ref().map(|s| s.get_ref());
        let sim_settings = sim
            .value
            .then(|| SimSettings::resolve(flags, sim_file, layer, sim.source.clone()));
        let sim_settings = sim_settings.transpose()?;
        if !sim.value {
            if let Some(s) = file.simulator.as_ref() {
                return Err(layer.error(
                    s,
                    "[simulator] needs `sim = true` (or --sim): a real rig would ignore it",
                ));
            }
            for (set, flag) in [
                (flags.render, "--render"),
                (flags.gige, "--gige"),
                (flags.gige_base.is_some(), "--gige-base"),
                (flags.scale.is_some(), "--scale"),
                (!flags.sim_faults.is_empty(), "--sim-fault"),
                (flags.nodes.is_some(), "--nodes"),
            ] {
                if set {
                    return Err(SettingsError::NeedsSim { flag });
                }
            }
        }
        let file_retain = match &file.retain {
            Some(r) => Some((
                parse_retain(r.get_ref()).map_err(|m| layer.error(r, m))?,
                layer.source(r),
            )),
            None => None,
        };
        Ok(Self {
            retain: pick(
                flags.retain,
                env_value(env, "LIGHTSTAGE_RETAIN", parse_retain)?,
                file_retain,
            ),
            dome,
            sim: sim_settings,
            software_trigger: switch(
                flags.software_trigger,
                env_value(env, "LIGHTSTAGE_SOFTWARE_TRIGGER", parse_bool)?,
                spanned(&file.software_trigger, layer),
            ),
            on_node_loss: or_default(
                pick(
                    flags.on_node_loss,
                    env_value(env, "LIGHTSTAGE_ON_NODE_LOSS", parse_node_loss)?,
                    spanned(&file.on_node_loss, layer),
                ),
                NodeLoss::Continue,
            ),
            limits: Limits::resolve(file.limits.as_ref().map(|l| l.get_ref()), layer)?,
        })
    }
}

impl SimSettings {
    fn resolve(
        flags: &Flags,
        file: Option<&FileSim>,
        layer: &FileLayer<'_>,
        source: Source,
    ) -> Result<Self, SettingsError> {
        let empty = FileSim::default();
        let file = file.unwrap_or(&empty);
        if let Some(s) = &file.scale {
            let v = *s.get_ref();
            if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                return Err(layer.error(s, format!("simulator.scale: {v} is outside (0, 1]")));
            }
        }
        if let Some(n) = &file.nodes
            && !(1..=64).contains(n.get_ref())
        {
            return Err(layer.error(n, "simulator.nodes: expected 1 to 64"));
        }
        let file_base = match &file.gige_base {
            Some(b) => Some(Spanned::new(
                b.span(),
                b.get_ref()
                    .parse::<GigeBase>()
                    .map_err(|e| layer.error(b, format!("simulator.{e}")))?,
            )),
            None => None,
        };
        let faults = if flags.sim_faults.is_empty() {
            or_default(pick(None, None, spanned(&file.faults, layer)), Vec::new())
        } else {
            Setting {
                value: flags.sim_faults.clone(),
                source: Source::Flag,
            }
        };
        Ok(Self {
            source,
            render: switch(flags.render, None, spanned(&file.render, layer)),
            no_noise: switch(flags.no_noise, None, spanned(&file.no_noise, layer)),
            scale: pick(flags.scale, None, spanned(&file.scale, layer)),
            gige: switch(flags.gige, None, spanned(&file.gige, layer)),
            gige_base: pick(flags.gige_base, None, spanned(&file_base, layer)),
            nodes: pick(flags.nodes, None, spanned(&file.nodes, layer)),
            node_data: pick(
                flags.node_data.clone(),
                None,
                spanned(&file.node_data, layer),
            ),
            faults,
        })
    }
}

impl Limits {
    fn resolve(file: Option<&FileLimits>, layer: &FileLayer<'_>) -> Result<Self, SettingsError> {
        let empty = FileLimits::default();
        let file = file.unwrap_or(&empty);
        in_range(
            layer,
            &file.body_limit_bytes,
            "body_limit_bytes",
            1024,
            1 << 30,
        )?;
        in_range(layer, &file.previews_per_s, "previews_per_s", 1, 1000)?;
        in_range(
            layer,
            &file.sse_keep_alive_ms,
            "sse_keep_alive_ms",
            100,
            600_000,
        )?;
        in_range(
            layer,
            &file.failed_logins_per_minute,
            "failed_logins_per_minute",
            1,
            1_000_000,
        )?;
        Ok(Self {
            body_limit_bytes: or_default(
                pick(None, None, spanned(&file.body_limit_bytes, layer)),
                lightstage_api::DEFAULT_BODY_LIMIT_BYTES,
            ),
            previews_per_s: or_default(
                pick(None, None, spanned(&file.previews_per_s, layer)),
                lightstage_api::DEFAULT_PREVIEWS_PER_S,
            ),
            sse_keep_alive_ms: or_default(
                pick(None, None, spanned(&file.sse_keep_alive_ms, layer)),
                lightstage_api::DEFAULT_SSE_KEEP_ALIVE_MS,
            ),
            failed_logins_per_minute: or_default(
                pick(None, None, spanned(&file.failed_logins_per_minute, layer)),
                lightstage_api::auth::DEFAULT_FAILED_LOGINS_PER_MIN,
            ),
        })
    }
}

/// A `[limits]` value inside `lo..=hi`, or an error at its line.
fn in_range<T: Copy + PartialOrd + std::fmt::Display>(
    layer: &FileLayer<'_>,
    v: &Option<Spanned<T>>,
    key: &str,
    lo: T,
    hi: T,
) -> Result<(), SettingsError> {
    match v {
        Some(s) if !(lo..=hi).contains(s.get_ref()) => Err(layer.error(
            s,
            format!("limits.{key}: {} is outside {lo}..={hi}", s.get_ref()),
        )),
        _ => Ok(()),
    }
}

/// Environment variables `config show` reports, and whether each is a
/// secret (shown as set or not, never its value).
const REPORTED_ENV: [(&str, bool); 5] = [
    ("LIGHTSTAGE_TOKEN", true),
    ("AWS_ACCESS_KEY_ID", true),
    ("AWS_SECRET_ACCESS_KEY", true),
    ("AWS_REGION", false),
    ("AWS_ENDPOINT_URL", false),
];

impl Settings {
    /// Every setting as `(key, value, source)`, values in TOML syntax.
    pub fn entries(&self) -> Vec<(String, String, String)> {
        let mut out = Vec::new();
        let mut add = |key: &str, value: String, source: &Source| {
            out.push((key.to_owned(), value, source.to_string()));
        };
        let quote = |p: &Path| format!("{:?}", p.display().to_string());
        add(
            "bind",
            format!("\"{}\"", self.bind.value),
            &self.bind.source,
        );
        add("data", quote(&self.data.value), &self.data.source);
        match &self.token_file {
            Some(t) => add("token_file", quote(&t.value), &t.source),
            None if self.token_from_env => {}
            None => add(
                "token_file",
                quote(&self.data.value.join(lightstage_api::token::TOKEN_FILE)),
                &Source::Default,
            ),
        }
        let format = match self.log_format.value {
            LogFormat::Text => "\"text\"",
            LogFormat::Json => "\"json\"",
        };
        add("log_format", format.into(), &self.log_format.source);
        if let Some(o) = &self.offload {
            add("offload", format!("{:?}", o.value), &o.source);
        }
        if let Some(r) = &self.offload_rate_mb_s {
            add("offload_rate_mb_s", r.value.to_string(), &r.source);
        }
        if let Some(t) = &self.tls {
            add("tls_cert", quote(&t.cert.value), &t.cert.source);
            add("tls_key", quote(&t.key.value), &t.key.source);
        }
        let i = &self.insecure_http;
        add("insecure_http", i.value.to_string(), &i.source);
        if self.role == Role::Serve {
            self.serve_entries(&mut add);
        }
        out
    }

    fn serve_entries(&self, add: &mut impl FnMut(&str, String, &Source)) {
        if let Some(r) = &self.retain {
            add("retain", format!("{:?}", r.value.to_string()), &r.source);
        }
        let t = &self.tokens_file;
        add(
            "tokens_file",
            format!("{:?}", t.value.display().to_string()),
            &t.source,
        );
        if let Some(d) = &self.dome {
            add(
                "dome",
                format!("{:?}", d.value.display().to_string()),
                &d.source,
            );
        }
        match &self.sim {
            Some(s) => add("sim", "true".into(), &s.source),
            None => add("sim", "false".into(), &Source::Default),
        }
        let st = &self.software_trigger;
        add("software_trigger", st.value.to_string(), &st.source);
        let loss = match self.on_node_loss.value {
            NodeLoss::Continue => "\"continue\"",
            NodeLoss::Abort => "\"abort\"",
        };
        add("on_node_loss", loss.into(), &self.on_node_loss.source);
        let l = &self.limits;
        let b = &l.body_limit_bytes;
        add("limits.body_limit_bytes", b.value.to_string(), &b.source);
        let p = &l.previews_per_s;
        add("limits.previews_per_s", p.value.to_string(), &p.source);
        let k = &l.sse_keep_alive_ms;
        add("limits.sse_keep_alive_ms", k.value.to_string(), &k.source);
        let f = &l.failed_logins_per_minute;
        add(
            "limits.failed_logins_per_minute",
            f.value.to_string(),
            &f.source,
        );
        if let Some(s) = &self.sim {
            add(
                "simulator.render",
                s.render.value.to_string(),
                &s.render.source,
            );
            add(
                "simulator.no_noise",
                s.no_noise.value.to_string(),
                &s.no_noise.source,
            );
            add("simulator.gige", s.gige.value.to_string(), &s.gige.source);
            if let Some(v) = &s.gige_base {
                let text = format!("{:?}", v.value.base().to_string());
                add("simulator.gige_base", text, &v.source);
            }
            if let Some(v) = &s.scale {
                add("simulator.scale", v.value.to_string(), &v.source);
            }
            if let Some(v) = &s.nodes {
                add("simulator.nodes", v.value.to_string(), &v.source);
            }
            if let Some(v) = &s.node_data {
                let text = format!("{:?}", v.value.display().to_string());
                add("simulator.node_data", text, &v.source);
            }
            let faults = format!("{:?}", s.faults.value);
            add("simulator.faults", faults, &s.faults.source);
        }
        for (name, node) in &self.nodes {
            let value = match &node.value.tls_sha256 {
                None => format!("{:?}", node.value.url),
                Some(pin) => format!("{{ url = {:?}, tls_sha256 = {:?} }}", node.value.url, pin),
            };
            add(&format!("nodes.{name}"), value, &node.source);
        }
    }

    /// The effective configuration for `lightstage config show`: one
    /// `key = value  # source` line each, then the secrets the process
    /// would use, redacted (whether each is set, never its value).
    pub fn show(&self, env: &BTreeMap<String, String>) -> String {
        let mut text = format!(
            "# {} (config file: {})\n",
            self.role.command(),
            self.config_file
                .as_ref()
                .map_or("none".into(), |p| p.display().to_string())
        );
        for (key, value, source) in self.entries() {
            text.push_str(&format!("{key} = {value}  # {source}\n"));
        }
        for (name, value) in redacted_env(env) {
            text.push_str(&format!("# environment {name} = {value}\n"));
        }
        text
    }

    /// [`Self::show`] as JSON: `{"command", "config_file", "settings":
    /// [{"key", "value", "source"}], "environment": {NAME: value}}`.
    pub fn show_json(&self, env: &BTreeMap<String, String>) -> serde_json::Value {
        let settings: Vec<serde_json::Value> = self
            .entries()
            .into_iter()
            .map(|(key, value, source)| {
                let value: serde_json::Value = toml_value_to_json(&value);
                serde_json::json!({ "key": key, "value": value, "source": source })
            })
            .collect();
        serde_json::json!({
            "command": self.role.command(),
            "config_file": self.config_file.as_ref().map(|p| p.display().to_string()),
            "settings": settings,
            "environment": redacted_env(env).into_iter().collect::<BTreeMap<_, _>>(),
        })
    }
}

/// The reported environment: secrets as `<redacted>`, others as they are.
fn redacted_env(env: &BTreeMap<String, String>) -> Vec<(String, String)> {
    REPORTED_ENV
        .iter()
        .filter_map(|(name, secret)| {
            let value = env.get(*name)?;
            let shown = if *secret {
                "<redacted>".to_string()
            } else {
                value.clone()
            };
            Some(((*name).to_string(), shown))
        })
        .collect()
}

/// A TOML scalar or array as written by [`Settings::entries`], as JSON.
fn toml_value_to_json(text: &str) -> serde_json::Value {
    toml::from_str::<BTreeMap<String, toml::Value>>(&format!("v = {text}"))
        .ok()
        .and_then(|mut m| m.remove("v"))
        .and_then(|v| serde_json::to_value(v).ok())
        .unwrap_or_else(|| serde_json::Value::String(text.to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "\
# the rig's daemon
bind = \"127.0.0.1:9000\"
data = \"/var/lib/lightstage\"
log_format = \"json\"
sim = true

[limits]
previews_per_s = 5

[simulator]
render = true
faults = [\"camera-drop=3:0.1\"]
";

    fn resolve(
        role: Role,
        flags: &Flags,
        env: &[(&str, &str)],
        text: &str,
    ) -> Result<Settings, SettingsError> {
        let env: BTreeMap<String, String> = env
            .iter()
            .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
            .collect();
        Settings::resolve(role, flags, &env, Some((Path::new("c.toml"), text)))
    }

    fn at(line: usize) -> Source {
        Source::File {
            path: "c.toml".into(),
            line,
        }
    }

    #[test]
    fn flags_beat_the_environment_which_beats_the_file_which_beats_the_default() {
        let s = resolve(Role::Serve, &Flags::default(), &[], FILE).unwrap();
        assert_eq!(s.bind.value.port(), 9000);
        assert_eq!(s.bind.source, at(2));
        assert_eq!(s.data.source, at(3));
        assert_eq!(s.log_format.value, LogFormat::Json);
        assert_eq!(s.limits.previews_per_s.value, 5);
        assert_eq!(s.limits.previews_per_s.source, at(8));
        assert_eq!(s.limits.body_limit_bytes.source, Source::Default);
        let sim = s.sim.as_ref().unwrap();
        assert_eq!(sim.source, at(5));
        assert!(sim.render.value);
        assert_eq!(sim.faults.value, ["camera-drop=3:0.1"]);
        assert_eq!(s.software_trigger.source, Source::Default);

        let env = [("LIGHTSTAGE_BIND", "127.0.0.1:9001")];
        let s = resolve(Role::Serve, &Flags::default(), &env, FILE).unwrap();
        assert_eq!(s.bind.value.port(), 9001);
        assert_eq!(s.bind.source, Source::Env("LIGHTSTAGE_BIND"));

        let flags = Flags {
            bind: Some("127.0.0.1:9002".parse().unwrap()),
            ..Flags::default()
        };
        let s = resolve(Role::Serve, &flags, &env, FILE).unwrap();
        assert_eq!((s.bind.value.port(), s.bind.source), (9002, Source::Flag));

        let s = resolve(Role::Serve, &Flags::default(), &[], "").unwrap();
        assert_eq!(s.bind.value, lightstage_api::DEFAULT_BIND);
        assert_eq!(s.data.value, Path::new(DEFAULT_SERVE_DATA));
        assert!(s.sim.is_none());
        assert!(
            s.require_dome().is_err(),
            "neither a dome nor the simulator"
        );
    }

    #[test]
    fn an_unknown_key_is_an_error_naming_the_key_and_its_line() {
        let err = resolve(
            Role::Serve,
            &Flags::default(),
            &[],
            "bind = \"127.0.0.1:1\"\nbnd = 3\n",
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(text.starts_with("c.toml line 2:"), "{text}");
        assert!(text.contains("unknown key `bnd`"), "{text}");
        let err = resolve(
            Role::Serve,
            &Flags::default(),
            &[],
            "[limits]\n\npreviews = 1\n",
        )
        .unwrap_err();
        assert!(
            err.to_string().starts_with("c.toml line 3:") && err.to_string().contains("previews"),
            "{err}"
        );
    }

    #[test]
    fn bad_values_name_the_key_the_line_and_the_limit() {
        let cases = [
            (
                "\n\nbind = \"localhost\"\n",
                "c.toml line 3: bind: expected IP:PORT",
            ),
            (
                "[limits]\npreviews_per_s = 0\n",
                "c.toml line 2: limits.previews_per_s: 0 is outside 1..=1000",
            ),
            (
                "offload_rate_mb_s = -1\n",
                "c.toml line 1: offload_rate_mb_s",
            ),
            (
                "sim = true\n[simulator]\nscale = 2.0\n",
                "c.toml line 3: simulator.scale",
            ),
            (
                "[simulator]\nrender = true\n",
                "c.toml line 1: [simulator] needs `sim = true`",
            ),
            (
                "sim = true\n[simulator]\ngige = true\ngige_base = \"192.0.2.0\"\n",
                "c.toml line 4: simulator.gige_base 192.0.2.0: the simulated cameras bind loopback only",
            ),
        ];
        for (text, want) in cases {
            let err = resolve(Role::Serve, &Flags::default(), &[], text).unwrap_err();
            let got = err.to_string();
            assert!(
                got.starts_with(want.split(": ").next().unwrap()),
                "{text:?}: {got}"
            );
            assert!(
                got.contains(want.rsplit(": ").next().unwrap()),
                "{text:?}: {got}"
            );
        }
        let env = [("LIGHTSTAGE_LOG_FORMAT", "xml")];
        let err = resolve(Role::Serve, &Flags::default(), &env, "").unwrap_err();
        assert!(
            err.to_string().starts_with("LIGHTSTAGE_LOG_FORMAT=\"xml\""),
            "{err}"
        );
    }

    #[test]
    fn node_serve_refuses_a_serve_key_at_its_line_and_needs_a_data_directory() {
        let err = resolve(
            Role::Node,
            &Flags::default(),
            &[],
            "data = \"/d\"\n\ndome = \"x.json\"\n",
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(
            text.starts_with("c.toml line 3:") && text.contains("`dome` is for `lightstage serve`"),
            "{text}"
        );
        let err = resolve(Role::Node, &Flags::default(), &[], "").unwrap_err();
        assert!(err.to_string().contains("--data DIR"), "{err}");
        let s = resolve(Role::Node, &Flags::default(), &[], "data = \"/d\"\n").unwrap();
        assert_eq!(s.bind.value, DEFAULT_NODE_BIND);
    }

    #[test]
    fn show_redacts_secrets_and_names_each_source() {
        let env: BTreeMap<String, String> = [
            ("LIGHTSTAGE_TOKEN", "s3cr3t-token-value-123"),
            ("AWS_SECRET_ACCESS_KEY", "aws-secret-456"),
            ("AWS_REGION", "garage"),
        ]
        .iter()
        .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
        .collect();
        let s = Settings::resolve(
            Role::Serve,
            &Flags::default(),
            &env,
            Some((Path::new("c.toml"), FILE)),
        )
        .unwrap();
        let text = s.show(&env);
        assert!(
            !text.contains("s3cr3t") && !text.contains("aws-secret"),
            "{text}"
        );
        assert!(text.contains("LIGHTSTAGE_TOKEN = <redacted>"), "{text}");
        assert!(text.contains("AWS_REGION = garage"), "{text}");
        assert!(
            text.contains("bind = \"127.0.0.1:9000\"  # c.toml line 2"),
            "{text}"
        );
        let json = s.show_json(&env);
        let bind = json["settings"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["key"] == "bind")
            .unwrap();
        assert_eq!(bind["value"], "127.0.0.1:9000");
        assert_eq!(json["settings"][0]["source"], "c.toml line 2");
        assert!(!json.to_string().contains("s3cr3t"));
    }

    #[test]
    fn a_pinned_node_of_the_nodes_table_is_trusted_with_its_pin() {
        let pin = "ab".repeat(32);
        let text = format!(
            "sim = true\n[nodes]\nnode-a = {{ url = \"https://10.0.0.2:8470\", tls_sha256 = \"{pin}\" }}\n"
        );
        let s = resolve(Role::Serve, &Flags::default(), &[], &text).unwrap();
        assert_eq!(s.nodes[0].1.value.tls_sha256.as_deref(), Some(pin.as_str()));
        let shown = s.show(&BTreeMap::new());
        assert!(
            shown.contains(&format!(
                "nodes.node-a = {{ url = \"https://10.0.0.2:8470\", tls_sha256 = \"{pin}\" }}  # c.toml line 3"
            )),
            "{shown}"
        );
        let trusted = trusted_nodes(Path::new("c.toml"), &text).unwrap();
        let a = trusted.check("node-a", "https://10.0.0.2:8470").unwrap();
        assert_eq!(a.tls_sha256, Some([0xab; 32]));
        for (text, want) in [
            (
                "[nodes]\nnode-a = \"https://10.0.0.2:8470\"\n".to_owned(),
                "c.toml line 2: nodes.node-a: https://10.0.0.2:8470: an https:// node needs",
            ),
            (
                format!(
                    "[nodes]\nnode-a = {{ url = \"http://10.0.0.2\", tls_sha256 = \"{pin}\" }}\n"
                ),
                "only for an https:// node",
            ),
            (
                "[nodes]\nnode-a = { url = \"https://10.0.0.2\", tls_sha256 = \"ab\" }\n"
                    .to_owned(),
                "tls_sha256",
            ),
        ] {
            let err = trusted_nodes(Path::new("c.toml"), &text).unwrap_err();
            assert!(err.to_string().contains(want), "{text:?}: {err}");
        }
    }

    #[test]
    fn tls_needs_both_files_and_plain_http_stays_on_loopback_unless_allowed() {
        let flags = Flags {
            tls_cert: Some("c.pem".into()),
            ..Flags::default()
        };
        let err = resolve(Role::Serve, &flags, &[], "sim = true\n").unwrap_err();
        assert!(
            err.to_string().contains("tls_cert (flag) needs tls_key"),
            "{err}"
        );
        let err = resolve(
            Role::Node,
            &Flags::default(),
            &[],
            "data = \"/d\"\ntls_key = \"k.pem\"\n",
        )
        .unwrap_err();
        assert!(
            err.to_string()
                .contains("tls_key (c.toml line 2) needs tls_cert"),
            "{err}"
        );
        // Loopback: plain HTTP, no warning.
        let s = resolve(Role::Serve, &Flags::default(), &[], "sim = true\n").unwrap();
        assert_eq!(s.check_listen(), Ok(false));
        // Another host's reach without TLS: refused, naming the bind's source.
        let exposed = "sim = true\nbind = \"0.0.0.0:8460\"\n";
        let s = resolve(Role::Serve, &Flags::default(), &[], exposed).unwrap();
        let err = s.check_listen().unwrap_err();
        let text = err.to_string();
        assert!(text.contains("bind 0.0.0.0:8460 (c.toml line 2)"), "{text}");
        assert!(text.contains("--insecure-http"), "{text}");
        // Allowed by the file, the environment or the flag: starts, warned.
        for (flags, env, file) in [
            (Flags::default(), vec![], "insecure_http = true\n"),
            (
                Flags::default(),
                vec![("LIGHTSTAGE_INSECURE_HTTP", "1")],
                "",
            ),
            (
                Flags {
                    insecure_http: true,
                    ..Flags::default()
                },
                vec![],
                "",
            ),
        ] {
            let s = resolve(Role::Serve, &flags, &env, &format!("{exposed}{file}")).unwrap();
            assert_eq!(s.check_listen(), Ok(true));
        }
        // With TLS: allowed, no warning.
        let tls = format!("{exposed}tls_cert = \"c.pem\"\ntls_key = \"k.pem\"\n");
        let s = resolve(Role::Serve, &Flags::default(), &[], &tls).unwrap();
        assert_eq!(s.check_listen(), Ok(false));
        let shown = s.show(&BTreeMap::new());
        assert!(
            shown.contains("tls_cert = \"c.pem\"  # c.toml line 3"),
            "{shown}"
        );
        assert!(
            shown.contains("insecure_http = false  # default"),
            "{shown}"
        );
    }

    #[test]
    fn the_nodes_table_lists_trusted_nodes_each_at_its_line() {
        let text = "sim = true\n\n[nodes]\nnode-a = \"http://10.0.0.2:8081\"\nnode-b = \"http://10.0.0.3:8081/\"\n";
        let s = resolve(Role::Serve, &Flags::default(), &[], text).unwrap();
        let names: Vec<&str> = s.nodes.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["node-a", "node-b"]);
        assert_eq!(s.nodes[0].1.source, at(4));
        let shown = s.show(&BTreeMap::new());
        assert!(
            shown.contains("nodes.node-a = \"http://10.0.0.2:8081\"  # c.toml line 4"),
            "{shown}"
        );
        let trusted = trusted_nodes(Path::new("c.toml"), text).unwrap();
        let a = trusted.check("node-a", "http://10.0.0.2:8081/").unwrap();
        assert_eq!(a.source, "c.toml line 4");
        assert!(trusted.check("node-b", "http://10.0.0.2:8081").is_none());
        for (text, want) in [
            (
                "[nodes]\nnode-a = \"10.0.0.2:8081\"\n",
                "c.toml line 2: nodes.node-a",
            ),
            (
                "\n[nodes]\ncontroller = \"http://x\"\n",
                "c.toml line 3: nodes.controller",
            ),
            ("[nodes]\nnode-a = 3\n", "c.toml line 2"),
            ("[node]\nnode-a = \"http://x\"\n", "unknown key `node`"),
        ] {
            let err = trusted_nodes(Path::new("c.toml"), text).unwrap_err();
            assert!(err.to_string().contains(want), "{text:?}: {err}");
        }
        let err = resolve(
            Role::Node,
            &Flags::default(),
            &[],
            "data = \"/d\"\n[nodes]\nn = \"http://x\"\n",
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("`nodes` is for the controller"),
            "{err}"
        );
    }

    #[test]
    fn the_tokens_file_defaults_into_the_data_directory_and_is_for_serve_only() {
        let s = resolve(Role::Serve, &Flags::default(), &[], "data = \"/d\"\n").unwrap();
        assert_eq!(s.tokens_file.value, Path::new("/d/tokens.json"));
        assert_eq!(s.tokens_file.source, Source::Default);
        let file = "data = \"/d\"\ntokens_file = \"/f.json\"\n";
        let s = resolve(Role::Serve, &Flags::default(), &[], file).unwrap();
        assert_eq!(
            (s.tokens_file.value.as_path(), &s.tokens_file.source),
            (Path::new("/f.json"), &at(2))
        );
        let shown = s.show(&BTreeMap::new());
        assert!(
            shown.contains("tokens_file = \"/f.json\"  # c.toml line 2"),
            "{shown}"
        );
        let env = [("LIGHTSTAGE_TOKENS_FILE", "/e.json")];
        let s = resolve(Role::Serve, &Flags::default(), &env, file).unwrap();
        assert_eq!(s.tokens_file.value, Path::new("/e.json"));
        let flags = Flags {
            tokens_file: Some("/flag.json".into()),
            ..Flags::default()
        };
        let s = resolve(Role::Serve, &flags, &env, file).unwrap();
        assert_eq!(
            (s.tokens_file.value.as_path(), &s.tokens_file.source),
            (Path::new("/flag.json"), &Source::Flag)
        );
        let err = resolve(Role::Node, &Flags::default(), &[], file).unwrap_err();
        assert!(
            err.to_string()
                .contains("line 2: `tokens_file` is for `lightstage serve`"),
            "{err}"
        );
    }

    #[test]
    fn retain_layers_like_the_rest_needs_offload_and_is_for_serve_only() {
        let file = "offload = \"s3://b/p\"\nretain = \"floor=200G,age=7d\"\n";
        let s = resolve(Role::Serve, &Flags::default(), &[], file).unwrap();
        let r = s.retain.as_ref().unwrap();
        assert_eq!(r.value.floor_bytes, Some(200 << 30));
        assert_eq!(r.source, at(2));
        let shown = s.show(&BTreeMap::new());
        assert!(
            shown.contains("retain = \"age=1w,floor=200G\"  # c.toml line 2"),
            "{shown}"
        );
        let json = s.show_json(&BTreeMap::new());
        let entry = json["settings"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["key"] == "retain")
            .unwrap()
            .clone();
        assert_eq!(entry["value"], "age=1w,floor=200G");
        let env = [("LIGHTSTAGE_RETAIN", "age=2d")];
        let s = resolve(Role::Serve, &Flags::default(), &env, file).unwrap();
        let r = s.retain.unwrap();
        assert_eq!(
            (r.value.floor_bytes, r.source),
            (None, Source::Env("LIGHTSTAGE_RETAIN"))
        );
        let flags = Flags {
            retain: Some("floor=1T".parse().unwrap()),
            ..Flags::default()
        };
        let s = resolve(Role::Serve, &flags, &env, file).unwrap();
        assert_eq!(s.retain.unwrap().source, Source::Flag);
        // Without it, nothing is deleted, and nothing is listed.
        let s = resolve(
            Role::Serve,
            &Flags::default(),
            &[],
            "offload = \"s3://b/p\"\n",
        )
        .unwrap();
        assert!(s.retain.is_none());
        assert!(!s.show(&BTreeMap::new()).contains("retain"));

        let err =
            resolve(Role::Serve, &Flags::default(), &[], "retain = \"age=7d\"\n").unwrap_err();
        assert!(
            err.to_string()
                .starts_with("retain (c.toml line 1) needs offload"),
            "{err}"
        );
        let err = resolve(Role::Serve, &flags, &[], "").unwrap_err();
        assert!(
            err.to_string().starts_with("retain (flag) needs offload"),
            "{err}"
        );
        let err = resolve(
            Role::Serve,
            &Flags::default(),
            &[],
            "offload = \"s3://b/p\"\n\nretain = \"age=7y\"\n",
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(
            text.starts_with("c.toml line 3: retain: age \"7y\": expected"),
            "{text}"
        );
        assert!(text.contains("36500d"), "{text}");
        let err = resolve(
            Role::Serve,
            &Flags::default(),
            &[("LIGHTSTAGE_RETAIN", "floor=0")],
            "offload = \"s3://b/p\"\n",
        )
        .unwrap_err();
        assert!(
            err.to_string()
                .starts_with("LIGHTSTAGE_RETAIN=\"floor=0\": retain: floor"),
            "{err}"
        );
        let err = resolve(
            Role::Node,
            &Flags::default(),
            &[],
            "data = \"/d\"\noffload = \"s3://b/p\"\nretain = \"age=7d\"\n",
        )
        .unwrap_err();
        assert!(
            err.to_string()
                .contains("line 3: `retain` is for `lightstage serve`"),
            "{err}"
        );
    }

    #[test]
    fn the_failed_login_limit_is_a_limit_with_a_range() {
        let s = resolve(Role::Serve, &Flags::default(), &[], "").unwrap();
        assert_eq!(s.limits.failed_logins_per_minute.value, 20);
        let s = resolve(
            Role::Serve,
            &Flags::default(),
            &[],
            "[limits]\nfailed_logins_per_minute = 500\n",
        )
        .unwrap();
        assert_eq!(s.limits.failed_logins_per_minute.value, 500);
        let err = resolve(
            Role::Serve,
            &Flags::default(),
            &[],
            "[limits]\nfailed_logins_per_minute = 0\n",
        )
        .unwrap_err();
        assert!(
            err.to_string().contains(
                "c.toml line 2: limits.failed_logins_per_minute: 0 is outside 1..=1000000"
            ),
            "{err}"
        );
    }
}
