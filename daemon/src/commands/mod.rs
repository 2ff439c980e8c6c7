//! The commands: each module owns its clap arguments and its `run`;
//! [`args`] holds the argument groups and parsers several share.

use clap::Subcommand;

pub(crate) mod args;
pub(crate) mod assets;
pub(crate) mod camera;
pub(crate) mod capture;
pub(crate) mod certs;
pub(crate) mod config;
pub(crate) mod devices;
pub(crate) mod doctor;
pub(crate) mod dome;
pub(crate) mod envmap;
pub(crate) mod export;
pub(crate) mod leds;
pub(crate) mod node;
pub(crate) mod nodes;
pub(crate) mod offload;
pub(crate) mod plan;
pub(crate) mod progress;
pub(crate) mod relight;
pub(crate) mod render;
pub(crate) mod report;
pub(crate) mod serve;
pub(crate) mod sim;
pub(crate) mod take;
pub(crate) mod token;

#[derive(Debug, Subcommand)]
pub(crate) enum Command {
    /// The daemon: the HTTP API for session scripts over the dome.
    Serve(serve::ServeArgs),
    /// Run one take on the dome through the capture pipeline, without HTTP.
    Capture(capture::CaptureArgs),
    /// Dome calibrations.
    #[command(subcommand)]
    Dome(dome::DomeCommand),
    /// Plan a take: its steps, statistics and a preview.
    Plan(plan::PlanArgs),
    /// The dome's lights alone, without cameras (bring-up, tests).
    #[command(subcommand)]
    Leds(leds::LedsCommand),
    /// The daemons' configuration (docs/config.md).
    #[command(subcommand)]
    Config(config::ConfigCommand),
    /// Attached devices.
    #[command(subcommand)]
    Devices(devices::DevicesCommand),
    /// The simulated dome.
    #[command(subcommand)]
    Sim(sim::SimCommand),
    /// Cameras: grab frames.
    #[command(subcommand)]
    Camera(camera::CameraCommand),
    /// Export a take as a dataset (Goliath's layout).
    Export(export::ExportArgs),
    /// Takes on disk and in object storage: gather, push, pull, verify.
    #[command(subcommand)]
    Take(take::TakeCommand),
    /// API tokens: add (prints the secret once), list, revoke
    /// (docs/security.md).
    #[command(subcommand)]
    Token(token::TokenCommand),
    /// Environment maps: resample, rotate, normalize.
    #[command(subcommand)]
    Envmap(envmap::EnvmapCommand),
    /// Relight an OLAT directory under an environment map.
    Relight(relight::RelightArgs),
    /// Write a take's single-light frames of one camera as an OLAT directory.
    Olat(relight::TakeOlatArgs),
    /// Write a report of error against run time under docs/results.
    Report(report::ReportArgs),
    /// A capture node: owns some of a dome's cameras for a controller.
    #[command(subcommand)]
    Node(node::NodeCommand),
    /// TLS certificates for `serve` and `node serve` (docs/security.md).
    #[command(subcommand)]
    Certs(certs::CertsCommand),
    /// Capture nodes on paper: capacity, node count, camera assignment.
    #[command(subcommand)]
    Nodes(nodes::NodesCommand),
    /// Check this host against what the dome and a planned take need:
    /// devices, USB and network limits, disk, CPU, clock and nodes; each
    /// check prints ok, warn or fail with the command that fixes it.
    Doctor(doctor::DoctorArgs),
    /// Write the man pages and shell completions the package ships
    /// (packaging/build-deb.sh).
    #[command(hide = true)]
    GenerateAssets(assets::GenerateAssetsArgs),
}

impl Command {
    /// Runs the command; `cli` gives the whole command line's definition
    /// (for the generated man pages and completions).
    pub(crate) fn run(self, cli: fn() -> clap::Command) -> anyhow::Result<()> {
        match self {
            Command::Dome(command) => dome::run(&command),
            Command::Plan(args) => plan::plan(&args),
            Command::Leds(command) => leds::run(&command),
            Command::Config(command) => config::run(&command),
            Command::Capture(args) => capture::run(&args),
            Command::Serve(args) => serve::run(&args),
            Command::Devices(command) => devices::run(&command),
            Command::Sim(command) => sim::run(command),
            Command::Camera(command) => camera::run(&command),
            Command::Export(args) => export::export(&args),
            Command::Take(command) => take::run(&command),
            Command::Token(command) => token::run(&command),
            Command::Envmap(command) => envmap::run(&command),
            Command::Relight(args) => relight::relight(&args),
            Command::Olat(args) => relight::take_olat(&args),
            Command::Report(args) => report::report(&args),
            Command::Node(command) => node::run(&command),
            Command::Nodes(command) => nodes::run(&command),
            Command::Certs(command) => certs::run(&command),
            Command::Doctor(args) => doctor::run(&args),
            Command::GenerateAssets(args) => assets::run(&args, cli()),
        }
    }
}
