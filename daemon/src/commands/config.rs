//! `lightstage config show`.

use std::path::PathBuf;

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub(crate) enum ConfigCommand {
    /// The effective settings of `serve` (or `node serve` with --node):
    /// each value and where it came from (default, the config file's
    /// line, an environment variable), secrets redacted.
    Show {
        /// The config file (default: /etc/lightstage/config.toml if it exists).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// For `lightstage node serve`.
        #[arg(long)]
        node: bool,
        #[arg(long)]
        json: bool,
    },
}

pub(crate) fn run(command: &ConfigCommand) -> anyhow::Result<()> {
    match command {
        ConfigCommand::Show { config, node, json } => config_show(config.as_deref(), *node, *json),
    }
}

/// `lightstage config show`.
fn config_show(config: Option<&std::path::Path>, node: bool, json: bool) -> anyhow::Result<()> {
    use lightstage_daemon::settings::{Flags, Role};
    let role = if node { Role::Node } else { Role::Serve };
    let settings = super::serve::resolve(role, config, &Flags::default())?;
    let env = super::serve::environment();
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&settings.show_json(&env))?
        );
    } else {
        print!("{}", settings.show(&env));
    }
    Ok(())
}
