//! The argument groups and value parsers several commands share.

use clap::{Args, ValueEnum};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum PatternArg {
    Olat,
    Random5,
    Group5,
    Group10,
}

/// What makes a plan: the dome and the session's schedule. `plan` and
/// `leds play` share it, so the same arguments make the same plan.
#[derive(Debug, Args)]
pub(crate) struct ScheduleArgs {
    /// Calibration file, or `sim` for the default simulated dome.
    #[arg(long)]
    pub(crate) dome: String,
    #[arg(long, value_enum)]
    pub(crate) pattern: PatternArg,
    /// Lights per frame for random and group patterns (overrides the 5 or 10
    /// in the pattern's name).
    #[arg(long, value_parser = parse_positive::<u32>)]
    pub(crate) group_size: Option<u32>,
    /// Length of the take in frames.
    #[arg(long, conflicts_with = "seconds", value_parser = parse_positive::<u64>)]
    pub(crate) frames: Option<u64>,
    /// Length of the take in seconds (default 10).
    #[arg(long, value_parser = parse_seconds)]
    pub(crate) seconds: Option<f64>,
    /// Trigger rate in frames per second, in (0, 10000].
    #[arg(long, default_value_t = 90.0, value_parser = parse_fps, allow_negative_numbers = true)]
    pub(crate) fps: f64,
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// A fully-lit frame every N frames; 0 for none (1 is refused).
    #[arg(long, default_value_t = 3)]
    pub(crate) fully_lit_every: u32,
    /// Spatial cells the lights are stratified into.
    #[arg(long, default_value_t = 8, value_parser = parse_positive::<u32>)]
    pub(crate) strata: u32,
    /// Comma-separated light ids to use (default: every light of the dome).
    #[arg(long, value_delimiter = ',')]
    pub(crate) lights: Option<Vec<u32>>,
    /// Camera exposure and LED on-time per frame, microseconds.
    #[arg(long)]
    pub(crate) exposure_us: Option<u32>,
    /// Refuse a plan whose fully-lit frames flash at 3-60 Hz instead of
    /// acknowledging it with a warning.
    #[arg(long)]
    pub(crate) no_flash_ack: bool,
}

pub(crate) fn parse_positive<T: std::str::FromStr + PartialOrd + From<u8>>(
    s: &str,
) -> Result<T, String> {
    match s.parse::<T>() {
        Ok(v) if v >= T::from(1) => Ok(v),
        _ => Err(format!("{s} is not an integer >= 1")),
    }
}

pub(crate) fn parse_fps(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= lightstage_schemas::session::MAX_FPS => Ok(v),
        _ => Err(format!("{s} is not in the range (0, 10000]")),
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

pub(crate) fn parse_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= MAX_SECONDS => Ok(v),
        _ => Err(format!(
            "{s} is not a number of seconds in (0, 1e10] (nanoseconds must fit in 64 bits)"
        )),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ExecutorArg {
    /// A bounded thread pool in this process.
    Local,
    /// A Slurm job array (sbatch on PATH, or in LIGHTSTAGE_SLURM_BIN).
    Slurm,
}

/// The executor flags `export` and `olat --all-cameras` share.
#[derive(Debug, Clone, Args)]
pub(crate) struct ExecutorArgs {
    #[arg(long, value_enum, default_value_t = ExecutorArg::Local)]
    pub(crate) executor: ExecutorArg,
    /// Slurm partition (default: the cluster's default partition).
    #[arg(long)]
    pub(crate) partition: Option<String>,
    /// Tasks running at once: threads (local), the array's `%N` (slurm).
    /// Default: local, the CPUs here; slurm, no limit but the cluster's.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub(crate) max_parallel: Option<u32>,
    /// Slurm time limit per task, in sbatch's format (`10`, `1:00:00`).
    #[arg(long)]
    pub(crate) time_limit: Option<String>,
    /// Attempts per task before it is given up on and named.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub(crate) max_attempts: u32,
    /// Where Slurm writes the tasks' batch script and logs (default: a new
    /// directory under the system temp directory; on a real cluster, a
    /// directory every node sees).
    #[arg(long)]
    pub(crate) log_dir: Option<std::path::PathBuf>,
    /// Slurm: seconds a job may stay pending for a reason Slurm never
    /// resolves by itself (held, partition down, a dependency that can never
    /// be satisfied and was not recovered from) before the command fails
    /// naming it.
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds,
          default_value_t = lightstage_jobs::DEFAULT_STUCK_TIMEOUT.as_secs_f64())]
    pub(crate) stuck_timeout: f64,
    /// Slurm: seconds the executor waits while nothing changes (no job
    /// changes state, no task finishes) before the command fails naming
    /// what it last saw. Give more than the longest a task runs or waits.
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds,
          default_value_t = lightstage_jobs::DEFAULT_STALL_TIMEOUT.as_secs_f64())]
    pub(crate) stall_timeout: f64,
}

impl ExecutorArgs {
    pub(crate) fn config(&self) -> lightstage_jobs::ExecutorConfig {
        lightstage_jobs::ExecutorConfig {
            executor: match self.executor {
                ExecutorArg::Local => lightstage_jobs::ExecutorKind::Local,
                ExecutorArg::Slurm => lightstage_jobs::ExecutorKind::Slurm,
            },
            partition: self.partition.clone(),
            max_parallel: self.max_parallel,
            time_limit: self.time_limit.clone(),
            max_attempts: self.max_attempts,
            log_dir: self.log_dir.clone(),
            stuck_timeout: std::time::Duration::from_secs_f64(self.stuck_timeout),
            stall_timeout: std::time::Duration::from_secs_f64(self.stall_timeout),
            ..lightstage_jobs::ExecutorConfig::default()
        }
    }
}
