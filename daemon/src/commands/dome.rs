//! `lightstage dome sim`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Subcommand;
use lightstage_schemas::{DomeCalibration, SimDomeSpec};

#[derive(Debug, Subcommand)]
pub(crate) enum DomeCommand {
    /// Write the default simulated dome's calibration.
    Sim {
        /// Number of lights.
        #[arg(long, default_value_t = 460, value_parser = clap::value_parser!(u32).range(1..=100_000))]
        lights: u32,
        /// Number of cameras.
        #[arg(long, default_value_t = 140, value_parser = clap::value_parser!(u32).range(0..=10_000))]
        cameras: u32,
        /// Patch every light onto this DMX output, `sacn://HOST[:PORT]` or
        /// `artnet://HOST[:PORT]`: in id order, 16 bits (two slots, coarse
        /// then fine), 256 lights per universe from universe 1, slot 1. The
        /// dome then has no LED buses and no sync generator.
        #[arg(long, value_name = "URL")]
        led_output: Option<String>,
        #[arg(long)]
        out: PathBuf,
    },
}

pub(crate) fn run(command: &DomeCommand) -> anyhow::Result<()> {
    match command {
        DomeCommand::Sim {
            lights,
            cameras,
            led_output,
            out,
        } => dome_sim(*lights, *cameras, led_output.as_deref(), out),
    }
}

fn dome_sim(lights: u32, cameras: u32, led_output: Option<&str>, out: &Path) -> anyhow::Result<()> {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights,
        cameras,
        ..SimDomeSpec::default()
    });
    if let Some(url) = led_output {
        lightstage_capture::dmx::patch_default(&mut dome, url).context("--led-output")?;
    }
    let text = serde_json::to_string_pretty(&dome)?;
    std::fs::write(out, text + "\n").with_context(|| format!("--out {}", out.display()))?;
    Ok(())
}
