//! `lightstage take`: whole takes on disk (`docs/take-format.md`) and in
//! object storage (`docs/storage.md`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, Subcommand};
use lightstage_store::{PushOptions, PushProgress, S3Url};
use lightstage_take::remote::HttpParts;
use lightstage_take::{MultiPartTake, PartSources, TrustedNodes};

#[derive(Debug, Subcommand)]
pub(crate) enum TakeCommand {
    /// Copy every part of a multi-part take into one ordinary local take,
    /// and print a JSON summary of each part.
    Gather(GatherArgs),
    /// Upload a finished take (whole, or one node's part) to
    /// s3://BUCKET/PREFIX; it lands at s3://BUCKET/PREFIX/<take-id>.
    /// Resumable: run again, it sends only what is not complete. Client
    /// settings: AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION,
    /// AWS_ENDPOINT_URL, AWS_ALLOW_HTTP=true for plain http.
    Push(PushArgs),
    /// Download a complete take, s3://BUCKET/PREFIX/<take-id>, into DIR
    /// (resumable; every object checked against objects.json).
    Pull(PullArgs),
    /// Check every object of a take against its objects.json: in the
    /// bucket (s3://BUCKET/PREFIX/<take-id>) or in a pulled directory.
    /// Exits non-zero naming each object that does not match.
    Verify(VerifyArgs),
}

#[derive(Debug, Args)]
pub(crate) struct PushArgs {
    /// The take directory (`takes/<take-id>`, or a node's part of it).
    take: PathBuf,
    /// s3://BUCKET/PREFIX
    dest: String,
    /// The node part's name: its camera files go beside everyone's, its
    /// other files under parts/<NAME>/. Without it the directory is pushed
    /// as it is (the controller's, or a one-directory take).
    #[arg(long)]
    part: Option<String>,
    /// File bytes held in memory at once, at most.
    #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u64).range(5..=1 << 20))]
    max_memory_mib: u64,
    /// Requests in flight at most.
    #[arg(long, default_value_t = lightstage_store::push::DEFAULT_CONCURRENCY, value_parser = parse_concurrency)]
    concurrency: usize,
    /// Bandwidth cap in megabytes (10^6 bytes) per second.
    #[arg(long, value_parser = parse_rate_mb_s)]
    rate_limit_mb_s: Option<f64>,
}

#[derive(Debug, Args)]
pub(crate) struct PullArgs {
    /// s3://BUCKET/PREFIX/<take-id>
    url: String,
    /// The directory to fill (created if absent).
    dir: PathBuf,
}

#[derive(Debug, Args)]
pub(crate) struct VerifyArgs {
    /// s3://BUCKET/PREFIX/<take-id>, or a directory with objects.json.
    take: String,
}

fn parse_concurrency(text: &str) -> Result<usize, String> {
    let n: usize = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if (1..=lightstage_store::budget::MAX_CONCURRENCY).contains(&n) {
        Ok(n)
    } else {
        Err(format!(
            "{n}: 1 to {} requests",
            lightstage_store::budget::MAX_CONCURRENCY
        ))
    }
}

/// A bandwidth cap in MB/s (10^6 bytes a second), as `take push
/// --rate-limit-mb-s` and `--offload-rate-mb-s` take it.
pub(crate) fn parse_rate_mb_s(text: &str) -> Result<f64, String> {
    let x: f64 = text.parse().map_err(|e| format!("{text:?}: {e}"))?;
    if x.is_finite() && (1e-6..=1e6).contains(&x) {
        Ok(x)
    } else {
        Err(format!("{text}: 0.000001 to 1000000 MB/s"))
    }
}

/// A cap in MB/s as the push's bytes per second (at least 1).
pub(crate) fn bytes_per_s(mb_s: f64) -> u64 {
    (mb_s * 1e6).round().max(1.0) as u64
}

/// How a multi-part take's node parts are found: `--part NAME=DIR`
/// (repeatable) for a part on local disk, else the node's API, but only
/// on a node the operator gave (`--node`, `--dome`, the config file's
/// `[nodes]`): a URL only the take names gets nothing, the token least of
/// all (docs/take-format.md, "Which nodes get the token").
#[derive(Debug, Args)]
pub(crate) struct PartArgs {
    /// A node's part on local disk: its take directory (the node's
    /// `<data>/takes/<take-id>`, mounted or copied). Repeatable. Parts not
    /// given are read over their node's API with the token in
    /// LIGHTSTAGE_TOKEN, when the node is a trusted one (--node).
    #[arg(long = "part", value_name = "NAME=DIR", value_parser = lightstage_take::parts::parse_part_arg)]
    parts: Vec<(String, PathBuf)>,
    /// A capture node the token may go to: a part that parts.json puts at
    /// this name and URL (same scheme, host and port) is read over its API
    /// (from this URL). Repeatable; with the config file's [nodes] table
    /// and the --dome file's nodes, the only nodes that get the token.
    /// An `https://` node also gives its certificate's SHA-256:
    /// `NAME=https://HOST:PORT,tls_sha256=FINGERPRINT` (docs/security.md).
    #[arg(long = "node", value_name = "NAME=URL", value_parser = lightstage_take::trust::parse_node_arg)]
    nodes: Vec<lightstage_take::trust::NodeArg>,
    /// A dome calibration file whose devices.nodes are trusted nodes (the
    /// dome file the take was captured with; the take's own snapshot is
    /// never trusted).
    #[arg(long, value_name = "F")]
    dome: Option<PathBuf>,
    /// The config file whose [nodes] table lists trusted nodes (default:
    /// /etc/lightstage/config.toml if it exists).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

impl PartArgs {
    /// Whether any `--part` was given.
    pub(crate) fn given(&self) -> bool {
        !self.parts.is_empty()
    }

    /// The same flags again, directories made absolute and the trusted
    /// nodes as `--node` flags: for a task run elsewhere (docs/jobs.md),
    /// which need not see this host's config or dome file.
    pub(crate) fn to_args(&self) -> anyhow::Result<Vec<String>> {
        let mut out = Vec::new();
        for (name, dir) in &self.parts {
            let dir = std::path::absolute(dir)
                .with_context(|| format!("--part {name}={}", dir.display()))?;
            out.push(format!("--part={name}={}", dir.display()));
        }
        for (name, node) in self.trusted()?.iter() {
            let arg = lightstage_take::trust::NodeArg {
                name: name.to_owned(),
                url: node.url.clone(),
                tls_sha256: node
                    .tls_sha256
                    .map(|p| lightstage_schemas::nodes::format_tls_sha256(&p)),
            };
            out.push(format!("--node={arg}"));
        }
        Ok(out)
    }

    /// The nodes the token may go to: the config file's `[nodes]`, then
    /// the `--dome` file's `devices.nodes`, then `--node` (a later one
    /// replaces an earlier one of the same name).
    pub(crate) fn trusted(&self) -> anyhow::Result<TrustedNodes> {
        use lightstage_daemon::settings;
        let mut nodes = TrustedNodes::new();
        if let Some(path) = settings::config_path(self.config.as_deref()) {
            let text = settings::read_config(&path)?;
            nodes = settings::trusted_nodes(&path, &text)?;
        }
        if let Some(path) = &self.dome {
            let dome = lightstage_schemas::DomeCalibration::read(path)
                .with_context(|| format!("--dome {}", path.display()))?;
            let source = format!("--dome {}", path.display());
            for (name, node) in dome.devices.iter().flat_map(|d| &d.nodes) {
                nodes.insert_pinned(name, &node.url, node.tls_sha256.as_deref(), &source)?;
            }
        }
        for arg in &self.nodes {
            nodes.insert_pinned(&arg.name, &arg.url, arg.tls_sha256.as_deref(), "--node")?;
        }
        Ok(nodes)
    }

    pub(crate) fn sources(&self) -> anyhow::Result<PartSources> {
        let mut local = BTreeMap::new();
        for (name, dir) in &self.parts {
            if local.insert(name.clone(), dir.clone()).is_some() {
                anyhow::bail!("--part {name}=...: the part is given twice");
            }
        }
        let token = std::env::var("LIGHTSTAGE_TOKEN").ok();
        Ok(PartSources {
            local,
            remote: Some(Arc::new(HttpParts::new(token, self.trusted()?))),
        })
    }
}

#[derive(Debug, Args)]
pub(crate) struct GatherArgs {
    /// The controller's take directory, `takes/<take-id>`.
    take: PathBuf,
    /// A new or empty directory: the gathered take's directory.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    parts: PartArgs,
}

pub(crate) fn run(command: &TakeCommand) -> anyhow::Result<()> {
    match command {
        TakeCommand::Gather(args) => gather(args),
        TakeCommand::Push(args) => push(args),
        TakeCommand::Pull(args) => pull(args),
        TakeCommand::Verify(args) => verify(args),
    }
}

/// Progress as a JSON line on stderr at most twice a second, and at each
/// object done (scripts and tests wait for these; no terminal bar).
fn progress_printer() -> lightstage_store::push::ProgressFn {
    let last = std::sync::Mutex::new((None::<std::time::Instant>, 0u64));
    Arc::new(move |p: &PushProgress| {
        let mut last = last.lock().unwrap_or_else(|e| e.into_inner());
        let due = last.0.is_none_or(|t| t.elapsed().as_millis() >= 500);
        if due || p.objects_done != last.1 {
            *last = (Some(std::time::Instant::now()), p.objects_done);
            if let Ok(line) = serde_json::to_string(p) {
                eprintln!("progress {line}");
            }
        }
    })
}

fn push(args: &PushArgs) -> anyhow::Result<()> {
    let dest = S3Url::parse(&args.dest)?;
    let opts = PushOptions {
        part: args.part.clone(),
        max_memory_bytes: args.max_memory_mib << 20,
        concurrency: args.concurrency,
        rate_limit_bytes_per_s: args.rate_limit_mb_s.map(bytes_per_s),
        progress: Some(progress_printer()),
    };
    let summary = lightstage_store::push_take(&args.take, &dest, &opts)
        .with_context(|| format!("push {} to {dest}", args.take.display()))?;
    if !summary.finalized {
        eprintln!(
            "pushed; the take completes in the bucket once these parts are pushed too: {}",
            summary.waiting_for.join(", ")
        );
    }
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

fn pull(args: &PullArgs) -> anyhow::Result<()> {
    let url = S3Url::parse(&args.url)?;
    let summary = lightstage_store::pull::pull_take(&url, &args.dir)
        .with_context(|| format!("pull {url} into {}", args.dir.display()))?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

fn verify(args: &VerifyArgs) -> anyhow::Result<()> {
    let summary = if args.take.starts_with("s3://") {
        let url = S3Url::parse(&args.take)?;
        lightstage_store::verify::verify_url(&url)
    } else {
        lightstage_store::verify::verify_dir(std::path::Path::new(&args.take))
    }
    .with_context(|| format!("verify {}", args.take))?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    if !summary.ok() {
        let names: Vec<String> = summary
            .bad
            .iter()
            .map(|b| format!("{}: {}", b.key, b.problem))
            .collect();
        anyhow::bail!(
            "{}: {} of {} objects do not match objects.json: {}",
            summary.take,
            summary.bad.len(),
            summary.objects,
            names.join("; ")
        );
    }
    Ok(())
}

fn gather(args: &GatherArgs) -> anyhow::Result<()> {
    let sources = args.parts.sources()?;
    let take = MultiPartTake::open(&args.take, &sources)
        .with_context(|| format!("take {}", args.take.display()))?;
    let summary = lightstage_take::gather::gather(&take, &args.out)
        .with_context(|| format!("gather {} into {}", args.take.display(), args.out.display()))?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}
