//! `lightstage take`: whole takes on disk (`docs/take-format.md`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, Subcommand};
use lightstage_take::remote::HttpParts;
use lightstage_take::{MultiPartTake, PartSources};

#[derive(Debug, Subcommand)]
pub(crate) enum TakeCommand {
    /// Copy every part of a multi-part take into one ordinary local take,
    /// and print a JSON summary of each part.
    Gather(GatherArgs),
}

/// How a multi-part take's node parts are found: `--part NAME=DIR`
/// (repeatable) for a part on local disk, else the node's API.
#[derive(Debug, Args)]
pub(crate) struct PartArgs {
    /// A node's part on local disk: its take directory (the node's
    /// `<data>/takes/<take-id>`, mounted or copied). Repeatable. Parts not
    /// given are read over their node's API with the token in
    /// LIGHTSTAGE_TOKEN.
    #[arg(long = "part", value_name = "NAME=DIR", value_parser = lightstage_take::parts::parse_part_arg)]
    parts: Vec<(String, PathBuf)>,
}

impl PartArgs {
    /// The same flags again, directories made absolute: for a task run
    /// elsewhere (docs/jobs.md).
    pub(crate) fn to_args(&self) -> anyhow::Result<Vec<String>> {
        let mut out = Vec::new();
        for (name, dir) in &self.parts {
            let dir = std::path::absolute(dir)
                .with_context(|| format!("--part {name}={}", dir.display()))?;
            out.push(format!("--part={name}={}", dir.display()));
        }
        Ok(out)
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
            remote: Some(Arc::new(HttpParts::new(token))),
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
    }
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
