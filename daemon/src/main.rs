//! `lightstage`: the command-line tool over the lightstage libraries.
//!
//! Every failure ends in one line on stderr that names the argument or the
//! field and the allowed values, and a non-zero exit status.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, CommandFactory, Parser, Subcommand, ValueEnum};

mod address;
mod assets_cmd;
mod camera_cmd;
mod capture_cmd;
mod devices_cmd;
mod doctor_cmd;
mod envmap_cmd;
mod export_cmd;
mod leds_cmd;
mod node_cmd;
mod nodes_cmd;
mod offload_cmd;
mod plan_cmd;
mod relight_cmd;
mod render_cmd;
mod report_cmd;
mod serve_main;
mod signals;
mod sim_cmd;
mod sim_nodes;
mod take_cmd;

#[derive(Debug, Parser)]
#[command(
    name = "lightstage",
    version,
    about = "Capture control for light-stage domes"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The daemon: the HTTP API for session scripts over the dome.
    Serve(serve_main::ServeArgs),
    /// Run one take on the dome through the capture pipeline, without HTTP.
    Capture(capture_cmd::CaptureArgs),
    /// Dome calibrations.
    #[command(subcommand)]
    Dome(DomeCommand),
    /// Plan a take: its steps, statistics and a preview.
    Plan(PlanArgs),
    /// The dome's lights alone, without cameras (bring-up, tests).
    #[command(subcommand)]
    Leds(LedsCommand),
    /// The daemons' configuration (docs/config.md).
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Attached devices.
    #[command(subcommand)]
    Devices(DevicesCommand),
    /// The simulated dome.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Cameras: grab frames.
    #[command(subcommand)]
    Camera(camera_cmd::CameraCommand),
    /// Export a take as a dataset (Goliath's layout).
    Export(export_cmd::ExportArgs),
    /// Takes on disk and in object storage: gather, push, pull, verify.
    #[command(subcommand)]
    Take(take_cmd::TakeCommand),
    /// Environment maps: resample, rotate, normalize.
    #[command(subcommand)]
    Envmap(envmap_cmd::EnvmapCommand),
    /// Relight an OLAT directory under an environment map.
    Relight(relight_cmd::RelightArgs),
    /// Write a take's single-light frames of one camera as an OLAT directory.
    Olat(relight_cmd::TakeOlatArgs),
    /// Write a report of error against run time under docs/results.
    Report(report_cmd::ReportArgs),
    /// A capture node: owns some of a dome's cameras for a controller.
    #[command(subcommand)]
    Node(node_cmd::NodeCommand),
    /// Capture nodes on paper: capacity, node count, camera assignment.
    #[command(subcommand)]
    Nodes(nodes_cmd::NodesCommand),
    /// Check this host against what the dome and a planned take need:
    /// devices, USB and network limits, disk, CPU, clock and nodes; each
    /// check prints ok, warn or fail with the command that fixes it.
    Doctor(doctor_cmd::DoctorArgs),
    /// Write the man pages and shell completions the package ships
    /// (packaging/build-deb.sh).
    #[command(hide = true)]
    GenerateAssets(assets_cmd::GenerateAssetsArgs),
}

#[derive(Debug, Subcommand)]
enum SimCommand {
    /// One simulated GigE Vision camera on ADDRESS:3956, free-running,
    /// answering DISCOVERY and FORCEIP broadcasts (bring-up, and the
    /// discovery tests, which run it inside a network namespace). Prints
    /// `ready gige://ADDRESS MAC` and runs until killed.
    #[command(hide = true)]
    GigeCamera {
        #[arg(long)]
        address: std::net::Ipv4Addr,
        #[arg(long, default_value = "SIMGIGE900")]
        serial: String,
    },
    /// Run the emulated dome standalone: LED buses on ptys, the sync
    /// generator and the cameras. Prints `KIND ID URI REACH` per device, then
    /// `ready`, and runs until killed.
    Serve {
        /// Calibration file, or `sim` for the default simulated dome.
        #[arg(long, default_value = "sim")]
        dome: String,
        /// Baud rate the boards' wire-time model runs at.
        #[arg(long, default_value_t = 3_000_000, value_parser = parse_positive::<u32>)]
        baud: u32,
        /// Run the sync generator free at this rate, so that steps an
        /// external host uploads get latched.
        #[arg(long, value_parser = parse_trigger_fps)]
        trigger_fps: Option<f64>,
        /// Stop after this many seconds instead of running until killed.
        #[arg(long, value_parser = parse_seconds)]
        seconds: Option<f64>,
        /// Also expose every camera as a GigE Vision device on 127.0.1.N:3956
        /// and list its `gige://` URI.
        #[arg(long)]
        gige: bool,
        /// Cameras stream the rendered image of what the LEDs latched, at
        /// the CI scale (42x64), instead of test images.
        #[arg(long)]
        render: bool,
        /// A device fault, repeatable (grammar: docs/simulator.md).
        #[arg(long = "sim-fault", value_name = "SPEC", value_parser = parse_sim_fault)]
        sim_fault: Vec<lightstage_simulator::faults::SimFault>,
    },
    /// Render what a simulated camera sees under some lights.
    Render(render_cmd::RenderArgs),
    /// Write the simulator's ground-truth OLAT images of a camera as an
    /// OLAT directory (`olat.json` and one EXR per light).
    Olat(relight_cmd::SimOlatArgs),
}

#[derive(Debug, Subcommand)]
enum DevicesCommand {
    /// Enumerate serial ports, HID devices and USB3 Vision cameras.
    List {
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Also find GigE Vision cameras: a GVCP DISCOVERY broadcast on
        /// every IPv4 interface but loopback (or on --interface). Off by
        /// default: a plain listing never broadcasts.
        #[arg(long)]
        discover: bool,
        /// The one interface to broadcast on (e.g. eth1).
        #[arg(long, requires = "discover")]
        interface: Option<String>,
        /// How long to collect acknowledges.
        #[arg(long, default_value_t = 1000, requires = "discover", value_parser = clap::value_parser!(u64).range(1..=60_000))]
        discover_ms: u64,
    },
}

#[derive(Debug, Subcommand)]
enum DomeCommand {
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PatternArg {
    Olat,
    Random5,
    Group5,
    Group10,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum FormatArg {
    Jsonl,
    Summary,
}

#[derive(Debug, Subcommand)]
enum ConfigCommand {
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

#[derive(Debug, Subcommand)]
enum LedsCommand {
    /// Play a plan on the dome's DMX outputs in real time (software-timed),
    /// with no cameras: the same plan `lightstage plan` prints for the same
    /// arguments. Ends dark; SIGINT or SIGTERM ends it dark at once. Prints
    /// a JSON report (frames, late frames, each output's datagrams and bytes).
    Play(PlayArgs),
}

#[derive(Debug, Args)]
struct PlayArgs {
    #[command(flatten)]
    schedule: ScheduleArgs,
    /// Write one JSON line per DMX data packet sent, in the order sent:
    /// {"frame": F, "output": K, "universe": U, "sequence": S,
    /// "keep_alive": bool, "terminated": bool}. F is the plan's frame; the
    /// dark that ends the play is frame N, one past the last played frame
    /// (sACN's stream-terminated packets have "terminated": true). K is the
    /// index in the dome's devices.led_outputs. Sync packets are not listed.
    #[arg(long)]
    packet_log: Option<PathBuf>,
}

/// What makes a plan: the dome and the session's schedule. `plan` and
/// `leds play` share it, so the same arguments make the same plan.
#[derive(Debug, Args)]
struct ScheduleArgs {
    /// Calibration file, or `sim` for the default simulated dome.
    #[arg(long)]
    dome: String,
    #[arg(long, value_enum)]
    pattern: PatternArg,
    /// Lights per frame for random and group patterns (overrides the 5 or 10
    /// in the pattern's name).
    #[arg(long, value_parser = parse_positive::<u32>)]
    group_size: Option<u32>,
    /// Length of the take in frames.
    #[arg(long, conflicts_with = "seconds", value_parser = parse_positive::<u64>)]
    frames: Option<u64>,
    /// Length of the take in seconds (default 10).
    #[arg(long, value_parser = parse_seconds)]
    seconds: Option<f64>,
    /// Trigger rate in frames per second, in (0, 10000].
    #[arg(long, default_value_t = 90.0, value_parser = parse_fps, allow_negative_numbers = true)]
    fps: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A fully-lit frame every N frames; 0 for none (1 is refused).
    #[arg(long, default_value_t = 3)]
    fully_lit_every: u32,
    /// Spatial cells the lights are stratified into.
    #[arg(long, default_value_t = 8, value_parser = parse_positive::<u32>)]
    strata: u32,
    /// Comma-separated light ids to use (default: every light of the dome).
    #[arg(long, value_delimiter = ',')]
    lights: Option<Vec<u32>>,
    /// Camera exposure and LED on-time per frame, microseconds.
    #[arg(long)]
    exposure_us: Option<u32>,
    /// Refuse a plan whose fully-lit frames flash at 3-60 Hz instead of
    /// acknowledging it with a warning.
    #[arg(long)]
    no_flash_ack: bool,
}

#[derive(Debug, Args)]
struct PlanArgs {
    #[command(flatten)]
    schedule: ScheduleArgs,
    #[arg(long, value_enum, default_value_t = FormatArg::Summary)]
    format: FormatArg,
    /// Write a PNG preview of the strata, groups and first frames.
    #[arg(long)]
    preview: Option<PathBuf>,
}

fn parse_positive<T: std::str::FromStr + PartialOrd + From<u8>>(s: &str) -> Result<T, String> {
    match s.parse::<T>() {
        Ok(v) if v >= T::from(1) => Ok(v),
        _ => Err(format!("{s} is not an integer >= 1")),
    }
}

fn parse_fps(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= lightstage_schemas::session::MAX_FPS => Ok(v),
        _ => Err(format!("{s} is not in the range (0, 10000]")),
    }
}

fn parse_trigger_fps(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (1.0..=10_000.0).contains(&v) => Ok(v),
        _ => Err(format!("{s} is not in the range [1, 10000]")),
    }
}

/// `--sim-fault SPEC`: one fault of the simulated dome.
pub(crate) fn parse_sim_fault(
    text: &str,
) -> Result<lightstage_simulator::faults::SimFault, String> {
    text.parse()
        .map_err(|e: lightstage_simulator::faults::SimFaultError| e.message)
}

/// Longest `--seconds` any command parses: 1e10 s, whose nanoseconds
/// (1e19) still fit in a u64, so every conversion to nanoseconds, frame
/// counts and `Duration` is free of overflow. Policy is the plan's: a take
/// longer than its `max_take_ns` is refused there, naming that limit.
pub(crate) const MAX_SECONDS: f64 = 1e10;

fn parse_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= MAX_SECONDS => Ok(v),
        _ => Err(format!(
            "{s} is not a number of seconds in (0, 1e10] (nanoseconds must fit in 64 bits)"
        )),
    }
}

/// A black level in DN, in the range a calibration allows.
fn parse_black_level(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (0.0..=65_535.0).contains(&v) => Ok(v),
        _ => Err(format!("{s} is not a number of DN in [0, 65535]")),
    }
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
    let result = match cli.command {
        Command::Dome(DomeCommand::Sim {
            lights,
            cameras,
            led_output,
            out,
        }) => plan_cmd::dome_sim(lights, cameras, led_output.as_deref(), &out),
        Command::Plan(args) => plan_cmd::plan(&args),
        Command::Leds(LedsCommand::Play(args)) => leds_cmd::play(&args),
        Command::Config(ConfigCommand::Show { config, node, json }) => {
            config_show(config.as_deref(), node, json)
        }
        Command::Capture(args) => capture_cmd::run(&args),
        Command::Serve(args) => serve_main::run(&args),
        Command::Devices(DevicesCommand::List {
            json,
            discover,
            interface,
            discover_ms,
        }) => devices_cmd::list(
            json,
            discover.then_some((interface.as_deref(), discover_ms)),
        ),
        Command::Sim(SimCommand::Serve {
            dome,
            baud,
            trigger_fps,
            seconds,
            gige,
            render,
            sim_fault,
        }) => sim_cmd::serve(&sim_cmd::ServeArgs {
            dome: &dome,
            baud,
            trigger_fps,
            seconds,
            gige,
            render,
            faults: lightstage_simulator::faults::SimFaults::new(sim_fault),
        }),
        Command::Sim(SimCommand::Render(args)) => render_cmd::render(&args),
        Command::Sim(SimCommand::GigeCamera { address, serial }) => {
            sim_cmd::gige_camera(address, serial)
        }
        Command::Camera(command) => camera_cmd::run(&command),
        Command::Export(args) => export_cmd::export(&args),
        Command::Take(command) => take_cmd::run(&command),
        Command::Envmap(command) => envmap_cmd::run(&command),
        Command::Sim(SimCommand::Olat(args)) => relight_cmd::sim_olat(&args),
        Command::Relight(args) => relight_cmd::relight(&args),
        Command::Olat(args) => relight_cmd::take_olat(&args),
        Command::Report(args) => report_cmd::report(&args),
        Command::Node(command) => node_cmd::run(&command),
        Command::Nodes(command) => nodes_cmd::run(&command),
        Command::Doctor(args) => doctor_cmd::run(&args),
        Command::GenerateAssets(args) => assets_cmd::run(&args, Cli::command()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            // `{:#}` joins the causes with ": " on one line.
            eprintln!("error: {}", format!("{err:#}").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}

/// `lightstage config show`.
fn config_show(config: Option<&std::path::Path>, node: bool, json: bool) -> anyhow::Result<()> {
    use lightstage_daemon::settings::{Flags, Role};
    let role = if node { Role::Node } else { Role::Serve };
    let settings = serve_main::resolve(role, config, &Flags::default())?;
    let env = serve_main::environment();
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
