//! `lightstage token add|list|revoke`: the tokens file the daemon reads at
//! start and on SIGHUP (`docs/security.md`). Only the SHA-256 of a secret
//! is written; `add` prints the secret once. Every change is recorded in
//! `<data>/audit.jsonl`.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use lightstage_api::auth::{SINGLE_TOKEN_NAME, hex, sha256};
use lightstage_daemon::settings::{Flags, Role};
use lightstage_schemas::auth::{MAX_TOKENS, TOKEN_NAME_LIMIT, valid_token_name};
use lightstage_schemas::{AuditRecord, Scope, TokenEntry, TokensFile};

#[derive(Debug, Subcommand)]
pub(crate) enum TokenCommand {
    /// Make a named token: print its secret once (stdout) and write only its
    /// SHA-256 to the tokens file. A running daemon takes it on SIGHUP
    /// (`systemctl reload lightstage`).
    Add(AddArgs),
    /// The tokens' names, scopes and creation times (never a secret).
    List(FileArgs),
    /// Remove a token; it stops working, with its browser sessions, when
    /// the daemon is sent SIGHUP.
    Revoke(RevokeArgs),
}

/// Where the tokens file and the audit log are.
#[derive(Debug, Args)]
pub(crate) struct FileArgs {
    /// The tokens file (default: `serve`'s: `tokens_file` of the config
    /// file, LIGHTSTAGE_TOKENS_FILE, else `<data>/tokens.json`).
    #[arg(long, value_name = "FILE")]
    tokens_file: Option<PathBuf>,
    /// The config file `serve` reads, for its `tokens_file` and `data`.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The data directory, whose `audit.jsonl` records the change
    /// (default: `serve`'s).
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub(crate) struct AddArgs {
    /// Who or what holds it: 1 to 64 of [A-Za-z0-9._-], starting
    /// alphanumeric (the audit log names requests by it).
    name: String,
    /// What it may do: viewer (reads, previews, events), operator
    /// (sessions, start, stop, abort, marks) or admin (everything).
    #[arg(long, value_enum)]
    scope: ScopeArg,
    #[command(flatten)]
    file: FileArgs,
}

#[derive(Debug, Args)]
pub(crate) struct RevokeArgs {
    /// The token's name (`token list` shows them).
    name: String,
    #[command(flatten)]
    file: FileArgs,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum ScopeArg {
    Viewer,
    Operator,
    Admin,
}

impl From<ScopeArg> for Scope {
    fn from(s: ScopeArg) -> Self {
        match s {
            ScopeArg::Viewer => Scope::Viewer,
            ScopeArg::Operator => Scope::Operator,
            ScopeArg::Admin => Scope::Admin,
        }
    }
}

pub(crate) fn run(command: &TokenCommand) -> anyhow::Result<()> {
    match command {
        TokenCommand::Add(args) => add(args),
        TokenCommand::List(args) => list(args),
        TokenCommand::Revoke(args) => revoke(args),
    }
}

/// The tokens file and the data directory, as `serve` would resolve them.
fn paths(args: &FileArgs) -> anyhow::Result<(PathBuf, PathBuf)> {
    let flags = Flags {
        data: args.data.clone(),
        tokens_file: args.tokens_file.clone(),
        ..Flags::default()
    };
    let settings = crate::commands::serve::resolve(Role::Serve, args.config.as_deref(), &flags)?;
    Ok((settings.tokens_file.value, settings.data.value))
}

/// Holds an exclusive lock on the tokens file's directory, so that two
/// `token` commands never lose each other's change (the file itself is
/// replaced by a rename, so it cannot hold the lock).
fn lock_dir(path: &Path) -> anyhow::Result<nix::fcntl::Flock<File>> {
    let dir = parent(path);
    std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    let handle = File::open(dir).with_context(|| format!("{}", dir.display()))?;
    nix::fcntl::Flock::lock(handle, nix::fcntl::FlockArg::LockExclusive)
        .map_err(|(_, errno)| anyhow::anyhow!("locking {}: {errno}", dir.display()))
}

fn parent(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

fn read(path: &Path) -> anyhow::Result<TokensFile> {
    Ok(lightstage_api::tokens_file::load(path)?.unwrap_or_default())
}

/// Writes `file` to `path` so that a crash leaves the old file or the new
/// one: a temporary file (mode 600) in the same directory, fsynced,
/// renamed over it, then the directory fsynced.
fn write_atomic(path: &Path, file: &TokensFile) -> anyhow::Result<()> {
    let dir = parent(path);
    let name = path
        .file_name()
        .map_or("tokens.json".into(), |n| n.to_string_lossy().into_owned());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let mut text = serde_json::to_string_pretty(file).context("the tokens file")?;
    text.push('\n');
    let written = (|| -> std::io::Result<()> {
        let _ = std::fs::remove_file(&tmp);
        let mut out = OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&tmp)?;
        out.write_all(text.as_bytes())?;
        out.sync_all()?;
        std::fs::rename(&tmp, path)?;
        File::open(dir)?.sync_all()
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written.with_context(|| format!("writing {}", path.display()))
}

fn now_unix_ns() -> u64 {
    lightstage_api::audit::timestamp_ns()
}

/// Who ran the command, for the audit record.
fn user() -> String {
    let uid = nix::unistd::getuid();
    match nix::unistd::User::from_uid(uid) {
        Ok(Some(u)) => format!("uid {uid} ({})", u.name),
        _ => format!("uid {uid}"),
    }
}

fn record(data: &Path, command: &str, name: &str, scope: Scope) -> anyhow::Result<()> {
    let entry = AuditRecord {
        ts_unix_ns: now_unix_ns(),
        token: None,
        scope: None,
        method: "CLI".into(),
        route: command.into(),
        take_id: None,
        status: 200,
        peer: None,
        subject: Some(name.into()),
        subject_scope: Some(scope),
        user: Some(user()),
    };
    lightstage_api::audit::append_blocking(data, &entry)
        .context("the change is made, but recording it in the audit log failed")
}

fn add(args: &AddArgs) -> anyhow::Result<()> {
    let (path, data) = paths(&args.file)?;
    let name = &args.name;
    if !valid_token_name(name) {
        bail!("token name {name:?}: expected {TOKEN_NAME_LIMIT}");
    }
    if name == SINGLE_TOKEN_NAME {
        bail!(
            "token name {name:?} is the single token's (token_file, LIGHTSTAGE_TOKEN); choose another"
        );
    }
    let scope = Scope::from(args.scope);
    let _lock = lock_dir(&path)?;
    let mut file = read(&path)?;
    if file.tokens.iter().any(|t| &t.name == name) {
        bail!(
            "{}: there is a token {name} already; revoke it first (a new secret for a name is \
             revoke, then add)",
            path.display()
        );
    }
    if file.tokens.len() >= MAX_TOKENS {
        bail!(
            "{}: already {MAX_TOKENS} tokens, the most a tokens file holds",
            path.display()
        );
    }
    let secret = lightstage_api::token::generate().context("a new secret")?;
    file.version = lightstage_schemas::auth::TOKENS_FILE_VERSION;
    file.tokens.push(TokenEntry {
        name: name.clone(),
        scope,
        sha256: hex(&sha256(secret.expose().as_bytes())),
        created_unix_ns: now_unix_ns(),
    });
    write_atomic(&path, &file)?;
    record(&data, "token add", name, scope)?;
    println!("{}", secret.expose());
    eprintln!(
        "token {name} ({scope}) added to {}; its secret is printed above, this once only. A \
         running daemon takes it on SIGHUP: systemctl reload lightstage (or kill -HUP PID).",
        path.display()
    );
    Ok(())
}

fn list(args: &FileArgs) -> anyhow::Result<()> {
    let (path, _) = paths(args)?;
    let file = read(&path)?;
    println!("# {} ({} tokens)", path.display(), file.tokens.len());
    for t in &file.tokens {
        println!(
            "{}\t{}\tcreated_unix_ns {}",
            t.name, t.scope, t.created_unix_ns
        );
    }
    Ok(())
}

fn revoke(args: &RevokeArgs) -> anyhow::Result<()> {
    let (path, data) = paths(&args.file)?;
    let _lock = lock_dir(&path)?;
    let mut file = read(&path)?;
    let Some(at) = file.tokens.iter().position(|t| t.name == args.name) else {
        bail!(
            "{}: no token {:?}; `lightstage token list` shows the names",
            path.display(),
            args.name
        );
    };
    let gone = file.tokens.remove(at);
    write_atomic(&path, &file)?;
    record(&data, "token revoke", &gone.name, gone.scope)?;
    eprintln!(
        "token {} ({}) revoked in {}; a running daemon stops accepting it (and its browser \
         sessions) on SIGHUP: systemctl reload lightstage (or kill -HUP PID).",
        gone.name,
        gone.scope,
        path.display()
    );
    Ok(())
}
