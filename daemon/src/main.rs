//! `lightstage`: the command-line tool over the lightstage libraries.
//!
//! Every failure ends in one line on stderr that names the argument or the
//! field and the allowed values, and a non-zero exit status.

use std::process::ExitCode;

use clap::{CommandFactory, Parser};

mod address;
mod commands;
mod signals;
mod sim_nodes;

#[derive(Debug, Parser)]
#[command(
    name = "lightstage",
    version,
    about = "Capture control for light-stage domes"
)]
struct Cli {
    #[command(subcommand)]
    command: commands::Command,
}

/// Clap's errors span several lines; scripts want one.
fn one_line(err: &clap::Error) -> String {
    let text = err.render().to_string();
    let parts: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| {
            !l.is_empty() && !l.starts_with("For more information") && !l.starts_with("Usage:")
        })
        .collect();
    parts.join(" ")
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) if !err.use_stderr() => {
            // --help and --version
            print!("{err}");
            return ExitCode::SUCCESS;
        }
        Err(err) => {
            eprintln!("{}", one_line(&err));
            return ExitCode::from(2);
        }
    };
    let result = cli.command.run(Cli::command);
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            // `{:#}` joins the causes with ": " on one line.
            eprintln!("error: {}", format!("{err:#}").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
