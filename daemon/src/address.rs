//! Where a take or an output is: a local path, or `s3://BUCKET/PREFIX` in
//! object storage (`docs/storage.md`). Readers (`export`, `olat`) and
//! writers (`export --out`, `olat --out`) take either.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use lightstage_dataset::dest::{ExportDest, LocalDest};
use lightstage_store::S3Url;
use lightstage_store::dest::S3Dest;
use lightstage_take::MultiPartTake;

use crate::commands::take::PartArgs;

/// A take's or an output's address as given on the command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Address {
    Local(PathBuf),
    S3(S3Url),
}

impl Address {
    pub(crate) fn parse(text: &str) -> anyhow::Result<Self> {
        if text.starts_with("s3://") {
            Ok(Self::S3(S3Url::parse(text)?))
        } else {
            Ok(Self::Local(PathBuf::from(text)))
        }
    }

    /// The same address for another process (a Slurm task): local paths
    /// made absolute.
    pub(crate) fn absolute(&self) -> anyhow::Result<String> {
        match self {
            Self::Local(p) => Ok(std::path::absolute(p)
                .with_context(|| p.display().to_string())?
                .display()
                .to_string()),
            Self::S3(url) => Ok(url.to_string()),
        }
    }

    pub(crate) fn local(&self) -> Option<&Path> {
        match self {
            Self::Local(p) => Some(p),
            Self::S3(_) => None,
        }
    }
}

impl std::fmt::Display for Address {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Local(p) => write!(f, "{}", p.display()),
            Self::S3(url) => write!(f, "{url}"),
        }
    }
}

/// Opens the take at `address`: a directory (a multi-part take's parts
/// found through `parts`), or a take in a bucket (its parts under the same
/// prefix; refused without its `objects.json`).
pub(crate) fn open_take(address: &Address, parts: &PartArgs) -> anyhow::Result<MultiPartTake> {
    match address {
        Address::Local(dir) => MultiPartTake::open(dir, &parts.sources()?)
            .with_context(|| format!("take {}", dir.display())),
        Address::S3(url) => {
            if parts.given() {
                anyhow::bail!(
                    "--part: a take in object storage holds its parts under its own prefix"
                );
            }
            lightstage_store::open_take(&url.to_string()).with_context(|| format!("take {url}"))
        }
    }
}

/// An export's destination at `address`, checked to be usable.
pub(crate) fn export_dest(address: &Address) -> anyhow::Result<Arc<dyn ExportDest>> {
    match address {
        Address::Local(dir) => Ok(Arc::new(LocalDest::new(dir))),
        Address::S3(url) => Ok(Arc::new(
            S3Dest::connect(url).with_context(|| format!("--out {url}"))?,
        )),
    }
}
