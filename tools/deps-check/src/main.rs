//! `deps-check [--rules FILE] [--metadata FILE]`: checks the workspace's
//! dependency rules (default `.ci/layering.toml`) against `cargo metadata`
//! (run here unless a saved output is given) and exits 1 naming every
//! forbidden edge.

use std::process::{Command, ExitCode};

use lightstage_deps_check::{Graph, Rules, check};

fn main() -> ExitCode {
    match run() {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(message) => {
            eprintln!("deps-check: {message}");
            ExitCode::from(2)
        }
    }
}

fn run() -> Result<bool, String> {
    let mut rules_path = String::from(".ci/layering.toml");
    let mut metadata_path = None;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{arg} needs a value"));
        match arg.as_str() {
            "--rules" => rules_path = value()?,
            "--metadata" => metadata_path = Some(value()?),
            _ => {
                return Err(format!(
                    "unknown argument {arg}; usage: deps-check [--rules FILE] [--metadata FILE]"
                ));
            }
        }
    }
    let rules_text =
        std::fs::read_to_string(&rules_path).map_err(|e| format!("{rules_path}: {e}"))?;
    let rules = Rules::parse(&rules_text).map_err(|e| format!("{rules_path}: {e}"))?;
    let metadata = match metadata_path {
        Some(path) => std::fs::read_to_string(&path).map_err(|e| format!("{path}: {e}"))?,
        None => cargo_metadata()?,
    };
    let graph = Graph::from_metadata(&metadata).map_err(|e| e.to_string())?;
    let violations = check(&graph, &rules);
    for violation in &violations {
        eprintln!("deps-check: {violation}");
    }
    if violations.is_empty() {
        println!(
            "deps-check: {} crates follow {rules_path}",
            rules.crates.len()
        );
    }
    Ok(violations.is_empty())
}

fn cargo_metadata() -> Result<String, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--locked"])
        .output()
        .map_err(|e| format!("cannot run cargo metadata: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "cargo metadata failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    String::from_utf8(out.stdout).map_err(|e| format!("cargo metadata printed no UTF-8: {e}"))
}
