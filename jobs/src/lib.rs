//! Batch work split into tasks, one per camera, run by an executor: a
//! bounded thread pool here ([`local`]) or a Slurm job array ([`slurm`]).
//!
//! A job is `tasks` independent tasks and a finish step. Every task is
//! idempotent (it leaves a done marker in the destination and does nothing
//! when the marker is there), so an executor may run one again after any
//! failure; the finish step runs once every task is done or given up on,
//! and is told which were given up on. Both executors run the same task
//! and finish code, so the result is the same bytes whichever ran it
//! (docs/jobs.md).
//!
//! The executors know nothing of datasets: they see task indices, the
//! done markers through [`TaskWork::done`] and a command line. The caller
//! hands in the cancel signal (set by SIGINT or SIGTERM in the binary).

mod local;
mod slurm;

use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// Which executor runs a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExecutorKind {
    /// A bounded thread pool in this process.
    Local,
    /// A Slurm job array (sbatch on PATH, or in LIGHTSTAGE_SLURM_BIN).
    Slurm,
}

/// How a job is run: what the binary's executor flags say (`export` and
/// `olat --all-cameras` share them).
#[derive(Debug, Clone)]
pub struct ExecutorConfig {
    pub executor: ExecutorKind,
    /// Slurm partition (`None`: the cluster's default partition).
    pub partition: Option<String>,
    /// Tasks running at once: threads (local), the array's `%N` (slurm).
    /// `None`: local, the CPUs here; slurm, no limit but the cluster's.
    pub max_parallel: Option<u32>,
    /// Slurm time limit per task, in sbatch's format (`10`, `1:00:00`).
    pub time_limit: Option<String>,
    /// Attempts per task before it is given up on and named.
    pub max_attempts: u32,
    /// Where Slurm writes the tasks' batch script and logs (`None`: a new
    /// directory under the system temp directory).
    pub log_dir: Option<std::path::PathBuf>,
    /// Slurm: how long a job may stay pending for a reason Slurm never
    /// resolves by itself (held, a partition down, a dependency that can
    /// never be satisfied and could not be recovered from) before the job
    /// fails naming it and the reason ([`JobError::Stuck`]).
    pub stuck_timeout: Duration,
    /// Slurm: how long the executor waits while nothing it follows changes
    /// (no job changes state or reason, no done marker appears) before the
    /// job fails naming what it last saw ([`JobError::Stalled`]). Above the
    /// longest a task may run or wait for the cluster.
    pub stall_timeout: Duration,
    /// Slurm: how long one `sbatch`, `squeue` or `scancel` may take before
    /// it is killed ([`JobError::SlurmTimeout`]).
    pub command_timeout: Duration,
}

/// [`ExecutorConfig::stuck_timeout`] unless told otherwise: 5 minutes,
/// time for an operator's `scontrol hold` and `release`.
pub const DEFAULT_STUCK_TIMEOUT: Duration = Duration::from_secs(300);
/// [`ExecutorConfig::stall_timeout`] unless told otherwise: 6 hours.
pub const DEFAULT_STALL_TIMEOUT: Duration = Duration::from_secs(6 * 3600);
/// [`ExecutorConfig::command_timeout`] unless told otherwise: 60 s (Slurm's
/// own commands give up on an unanswering controller after about 10 s).
pub const DEFAULT_COMMAND_TIMEOUT: Duration = Duration::from_secs(60);

impl Default for ExecutorConfig {
    /// The local executor, three attempts per task, the default bounds.
    fn default() -> Self {
        Self {
            executor: ExecutorKind::Local,
            partition: None,
            max_parallel: None,
            time_limit: None,
            max_attempts: 3,
            log_dir: None,
            stuck_timeout: DEFAULT_STUCK_TIMEOUT,
            stall_timeout: DEFAULT_STALL_TIMEOUT,
            command_timeout: DEFAULT_COMMAND_TIMEOUT,
        }
    }
}

/// Where an executor says how far a job is: the binary draws a bar or
/// prints lines; the executors only count.
pub trait JobProgress: Send {
    fn update(&mut self, done: usize, running: usize, failed_attempts: usize);
    /// Something an operator should read: a retry and why, where the logs are.
    fn note(&mut self, line: &str);
    fn finish(&mut self);
}

/// Progress nobody watches.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProgress;

impl JobProgress for NoProgress {
    fn update(&mut self, _done: usize, _running: usize, _failed_attempts: usize) {}
    fn note(&mut self, _line: &str) {}
    fn finish(&mut self) {}
}

/// An error of a job's own code (a task, the finish step, the done
/// markers, the task command line), its causes in its `source` chain.
pub type WorkError = Box<dyn std::error::Error + Send + Sync>;

/// Why a job, or one invocation of its task subcommand, failed.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The job's own code failed.
    #[error(transparent)]
    Work(#[from] WorkError),
    /// The local executor was cancelled before the finish step.
    #[error("{what}: cancelled by a signal; {done} of {tasks} tasks done, the finish step not run")]
    Cancelled {
        what: String,
        done: usize,
        tasks: usize,
    },
    /// The Slurm executor was cancelled.
    #[error("cancelled by a signal")]
    SlurmCancelled,
    /// A Slurm command is not installed.
    #[error(
        "--executor slurm: `{program}` not found ({why}); install Slurm's client commands or set LIGHTSTAGE_SLURM_BIN to their directory"
    )]
    SlurmNotFound { program: String, why: &'static str },
    /// A Slurm command could not be started.
    #[error("{program}: {error}")]
    SlurmSpawn {
        program: String,
        error: std::io::Error,
    },
    /// A Slurm command exited with an error.
    #[error("{command} refused ({status}): {stderr}")]
    SlurmRefused {
        command: String,
        status: std::process::ExitStatus,
        stderr: String,
    },
    /// A Slurm command did not return within its bound and was killed.
    #[error("{command}: no answer within {bound_s} s (its bound); killed")]
    SlurmTimeout { command: String, bound_s: f64 },
    /// A job stayed pending, past the bound, for a reason Slurm never
    /// resolves by itself (`JobHeldAdmin`, `PartitionDown`, ...).
    #[error(
        "slurm job {job} ({role}) has been {state} ({reason}) for {waited_s:.1} s, past the bound of {bound_s} s (--stuck-timeout): Slurm does not start it by itself"
    )]
    Stuck {
        job: String,
        role: String,
        state: String,
        reason: String,
        waited_s: f64,
        bound_s: f64,
    },
    /// Nothing the executor follows changed within the bound.
    #[error(
        "slurm job {job} ({role}): nothing changed for {waited_s:.1} s, past the bound of {bound_s} s (--stall-timeout); last seen: {seen}"
    )]
    Stalled {
        job: String,
        role: String,
        seen: String,
        waited_s: f64,
        bound_s: f64,
    },
    /// sbatch printed no job id.
    #[error("sbatch --parsable printed {0:?}, expected a job id")]
    JobId(String),
    /// The batch script or the log directory could not be written.
    #[error("--log-dir {path}")]
    LogDir {
        path: String,
        source: std::io::Error,
    },
    /// The Slurm finish job ended without the job's last file.
    #[error("the finish step (job {job}) did not finish the {what}: {line} (log {log})")]
    FinishMissing {
        job: String,
        what: String,
        line: String,
        log: String,
    },
    /// The jobs submitted were cancelled after `source`.
    #[error("{what}: scancel {ids}")]
    Scancelled {
        what: String,
        ids: String,
        source: Box<JobError>,
    },
    /// After `source`, the jobs submitted could not be cancelled either.
    #[error("{what}: scancel {ids} failed too: {cancel}")]
    ScancelFailed {
        what: String,
        ids: String,
        cancel: String,
        source: Box<JobError>,
    },
    /// Tasks were given up on (the finish step has recorded them).
    #[error("{named}; {recorded}")]
    GivenUp { named: String, recorded: String },
    /// `--task N` beyond the job's tasks.
    #[error("--task {task}: the job has tasks 0..{tasks}")]
    NoSuchTask { task: usize, tasks: usize },
    /// `--failed-tasks` naming a task beyond the job's tasks.
    #[error("--failed-tasks {task}: the job has tasks 0..{tasks}")]
    NoSuchFailedTask { task: usize, tasks: usize },
}

/// `e` and its causes joined with ": ", on one line as `{:#}` of an
/// `anyhow::Error` prints them.
pub(crate) fn causes(e: &(dyn std::error::Error + 'static)) -> String {
    let mut text = e.to_string();
    let mut next = e.source();
    while let Some(cause) = next {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        next = cause.source();
    }
    text
}

/// What a job's tasks do and how to tell which are done.
pub trait TaskWork: Sync {
    /// How many tasks.
    fn tasks(&self) -> usize;
    /// A task's name in messages (`camera 7`).
    fn label(&self, task: usize) -> String;
    /// Runs task `task` in this process (the local executor, `--task N`).
    fn run(&self, task: usize) -> Result<(), WorkError>;
    /// Which tasks have left their done marker, in task order.
    fn done(&self) -> Result<Vec<bool>, WorkError>;
    /// The finish step in this process, with the tasks given up on.
    fn finish(&self, failed: &[usize]) -> Result<(), WorkError>;
    /// The finish step has completed (the job's last file is there).
    fn finished(&self) -> Result<bool, WorkError>;
    /// The command line of a task without `--task`: the remote executor
    /// appends `--task N` or `--task finish [--failed-tasks LIST]`.
    fn command(&self) -> Result<Vec<String>, WorkError>;
}

/// A task given up on after its attempts, and why (its last error).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FailedTask {
    pub task: usize,
    pub attempts: u32,
    pub reason: String,
}

/// How a job went: the tasks given up on (the finish step ran with them).
#[derive(Debug, Clone, Default)]
pub struct JobReport {
    pub failed: Vec<FailedTask>,
    /// Tasks run again after a failed attempt.
    pub retried: usize,
    pub wall: Duration,
}

/// Runs `work` through the executor `config` chooses, until done or until
/// `cancel` is set (the executors then stop and cancel what they started),
/// telling `progress` how far it is.
pub fn run_job(
    work: &dyn TaskWork,
    config: &ExecutorConfig,
    what: &str,
    cancel: &AtomicBool,
    progress: &mut dyn JobProgress,
) -> Result<JobReport, JobError> {
    match config.executor {
        ExecutorKind::Local => local::run(work, config, what, cancel, progress),
        ExecutorKind::Slurm => slurm::run(work, config, what, cancel, progress),
    }
}

/// The error naming every task given up on, once the finish step has
/// recorded them; `Ok` when none was.
pub fn check_report(
    work: &dyn TaskWork,
    report: &JobReport,
    recorded: &str,
) -> Result<(), JobError> {
    if report.failed.is_empty() {
        return Ok(());
    }
    let named: Vec<String> = report
        .failed
        .iter()
        .map(|f| {
            format!(
                "{} (task {}) failed {} attempts: {}",
                work.label(f.task),
                f.task,
                f.attempts,
                f.reason
            )
        })
        .collect();
    Err(JobError::GivenUp {
        named: named.join("; "),
        recorded: recorded.to_owned(),
    })
}

/// `--task N` or `--task finish`: what one invocation of the task
/// subcommand does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskArg {
    Index(usize),
    Finish,
}

pub fn parse_task(s: &str) -> Result<TaskArg, String> {
    if s == "finish" {
        return Ok(TaskArg::Finish);
    }
    s.parse::<usize>()
        .map(TaskArg::Index)
        .map_err(|_| format!("{s} is not a task index (0, 1, ...) or `finish`"))
}

/// Runs one `--task` invocation of `work`.
pub fn run_task_arg(work: &dyn TaskWork, task: TaskArg, failed: &[usize]) -> Result<(), JobError> {
    match task {
        TaskArg::Index(i) if i >= work.tasks() => Err(JobError::NoSuchTask {
            task: i,
            tasks: work.tasks(),
        }),
        TaskArg::Index(i) => Ok(work.run(i)?),
        TaskArg::Finish => {
            if let Some(&t) = failed.iter().find(|&&t| t >= work.tasks()) {
                return Err(JobError::NoSuchFailedTask {
                    task: t,
                    tasks: work.tasks(),
                });
            }
            Ok(work.finish(failed)?)
        }
    }
}

/// Retry bookkeeping: attempts per task, and which to run next.
#[derive(Debug, Clone)]
pub(crate) struct Attempts {
    counts: Vec<u32>,
    max: u32,
}

impl Attempts {
    pub(crate) fn new(tasks: usize, max: u32) -> Self {
        Self {
            counts: vec![0; tasks],
            max,
        }
    }

    /// Marks `tasks` as attempted once more.
    pub(crate) fn started(&mut self, tasks: &[usize]) {
        for &t in tasks {
            self.counts[t] += 1;
        }
    }

    pub(crate) fn count(&self, task: usize) -> u32 {
        self.counts[task]
    }

    /// From which tasks are done: those to run (again), and those that
    /// used up their attempts.
    pub(crate) fn next_round(&self, done: &[bool]) -> (Vec<usize>, Vec<usize>) {
        let open = (0..self.counts.len()).filter(|&t| !done[t]);
        open.partition(|&t| self.counts[t] < self.max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_is_retried_until_its_attempts_are_used_up() {
        let mut a = Attempts::new(3, 2);
        a.started(&[0, 1, 2]);
        // Task 1 done; 0 and 2 run again.
        assert_eq!(a.next_round(&[false, true, false]), (vec![0, 2], vec![]));
        a.started(&[0, 2]);
        assert_eq!(a.count(2), 2);
        // Task 0 made it the second time; 2 is given up on.
        assert_eq!(a.next_round(&[true, true, false]), (vec![], vec![2]));
    }

    #[test]
    fn task_arguments_parse() {
        assert_eq!(parse_task("7"), Ok(TaskArg::Index(7)));
        assert_eq!(parse_task("finish"), Ok(TaskArg::Finish));
        assert!(parse_task("-1").is_err());
        assert!(parse_task("last").is_err());
    }
}
