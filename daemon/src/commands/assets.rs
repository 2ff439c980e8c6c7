//! `lightstage generate-assets --out DIR` (hidden): the man pages and shell
//! completions the Debian package ships, generated from the clap
//! definitions so that they can never drift from the binary
//! (`packaging/build-deb.sh` runs it before `cargo deb`; docs/packaging.md).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use clap_complete::Shell;

#[derive(Debug, Args)]
pub(crate) struct GenerateAssetsArgs {
    /// Directory to write `man/*.1` and `completions/` into (created).
    #[arg(long)]
    out: PathBuf,
}

/// The shells whose completions the package installs, each at its own
/// standard path (packaging/build-deb.sh, daemon/Cargo.toml).
const SHELLS: [Shell; 3] = [Shell::Bash, Shell::Zsh, Shell::Fish];

pub(crate) fn run(args: &GenerateAssetsArgs, cli: clap::Command) -> anyhow::Result<()> {
    let man_dir = make_dir(&args.out.join("man"))?;
    // One page per visible command, `lightstage-node-serve.1` and so on;
    // hidden commands (this one included) get none.
    clap_mangen::generate_to(cli.clone(), &man_dir)
        .with_context(|| format!("writing man pages into {}", man_dir.display()))?;
    let completions_dir = make_dir(&args.out.join("completions"))?;
    let mut cli = cli;
    for shell in SHELLS {
        clap_complete::generate_to(shell, &mut cli, "lightstage", &completions_dir).with_context(
            || {
                format!(
                    "writing {shell} completions into {}",
                    completions_dir.display()
                )
            },
        )?;
    }
    Ok(())
}

fn make_dir(dir: &Path) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir.to_path_buf())
}
