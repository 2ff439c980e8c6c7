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

pub(crate) mod local;
pub(crate) mod slurm;

use std::time::Duration;

use clap::{Args, ValueEnum};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ExecutorKind {
    /// A bounded thread pool in this process.
    Local,
    /// A Slurm job array (sbatch on PATH, or in LIGHTSTAGE_SLURM_BIN).
    Slurm,
}

/// The executor flags `export` and `olat --all-cameras` share.
#[derive(Debug, Clone, Args)]
pub(crate) struct ExecutorArgs {
    #[arg(long, value_enum, default_value_t = ExecutorKind::Local)]
    pub executor: ExecutorKind,
    /// Slurm partition (default: the cluster's default partition).
    #[arg(long)]
    pub partition: Option<String>,
    /// Tasks running at once: threads (local), the array's `%N` (slurm).
    /// Default: local, the CPUs here; slurm, no limit but the cluster's.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub max_parallel: Option<u32>,
    /// Slurm time limit per task, in sbatch's format (`10`, `1:00:00`).
    #[arg(long)]
    pub time_limit: Option<String>,
    /// Attempts per task before it is given up on and named.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub max_attempts: u32,
    /// Where Slurm writes the tasks' batch script and logs (default: a new
    /// directory under the system temp directory; on a real cluster, a
    /// directory every node sees).
    #[arg(long)]
    pub log_dir: Option<std::path::PathBuf>,
}

/// What a job's tasks do and how to tell which are done.
pub(crate) trait TaskWork: Sync {
    /// How many tasks.
    fn tasks(&self) -> usize;
    /// A task's name in messages (`camera 7`).
    fn label(&self, task: usize) -> String;
    /// Runs task `task` in this process (the local executor, `--task N`).
    fn run(&self, task: usize) -> anyhow::Result<()>;
    /// Which tasks have left their done marker, in task order.
    fn done(&self) -> anyhow::Result<Vec<bool>>;
    /// The finish step in this process, with the tasks given up on.
    fn finish(&self, failed: &[usize]) -> anyhow::Result<()>;
    /// The finish step has completed (the job's last file is there).
    fn finished(&self) -> anyhow::Result<bool>;
    /// The command line of a task without `--task`: the remote executor
    /// appends `--task N` or `--task finish [--failed-tasks LIST]`.
    fn command(&self) -> anyhow::Result<Vec<String>>;
}

/// A task given up on after its attempts, and why (its last error).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct FailedTask {
    pub task: usize,
    pub attempts: u32,
    pub reason: String,
}

/// How a job went: the tasks given up on (the finish step ran with them).
#[derive(Debug, Clone, Default)]
pub(crate) struct JobReport {
    pub failed: Vec<FailedTask>,
    /// Tasks run again after a failed attempt.
    pub retried: usize,
    pub wall: Duration,
}

/// Runs `work` through the executor `args` chooses.
pub(crate) fn run_job(
    work: &dyn TaskWork,
    args: &ExecutorArgs,
    what: &str,
) -> anyhow::Result<JobReport> {
    let report = match args.executor {
        ExecutorKind::Local => local::run(work, args, what),
        ExecutorKind::Slurm => slurm::run(work, args, what),
    }?;
    // One line a script (and the jobs bench) can read.
    eprintln!(
        "{what}: {} tasks on {:?} in {:.3} s, {} run again, {} given up",
        work.tasks(),
        args.executor,
        report.wall.as_secs_f64(),
        report.retried,
        report.failed.len()
    );
    Ok(report)
}

/// The error naming every task given up on, once the finish step has
/// recorded them; `Ok` when none was.
pub(crate) fn check_report(
    work: &dyn TaskWork,
    report: &JobReport,
    recorded: &str,
) -> anyhow::Result<()> {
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
    anyhow::bail!("{}; {recorded}", named.join("; "))
}

/// `--task N` or `--task finish`: what one invocation of the task
/// subcommand does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TaskArg {
    Index(usize),
    Finish,
}

pub(crate) fn parse_task(s: &str) -> Result<TaskArg, String> {
    if s == "finish" {
        return Ok(TaskArg::Finish);
    }
    s.parse::<usize>()
        .map(TaskArg::Index)
        .map_err(|_| format!("{s} is not a task index (0, 1, ...) or `finish`"))
}

/// Runs one `--task` invocation of `work`.
pub(crate) fn run_task_arg(
    work: &dyn TaskWork,
    task: TaskArg,
    failed: &[usize],
) -> anyhow::Result<()> {
    match task {
        TaskArg::Index(i) if i >= work.tasks() => {
            anyhow::bail!("--task {i}: the job has tasks 0..{}", work.tasks())
        }
        TaskArg::Index(i) => work.run(i),
        TaskArg::Finish => {
            if let Some(&t) = failed.iter().find(|&&t| t >= work.tasks()) {
                anyhow::bail!("--failed-tasks {t}: the job has tasks 0..{}", work.tasks());
            }
            work.finish(failed)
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

/// Progress on stderr as `capture` reports it: a bar on a terminal, else a
/// JSON line at most every second.
pub(crate) struct Progress {
    bar: indicatif::ProgressBar,
    interactive: bool,
    last_line: Option<std::time::Instant>,
    what: String,
}

impl Progress {
    pub(crate) fn new(tasks: usize, what: &str) -> Self {
        let interactive = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let bar = if interactive {
            indicatif::ProgressBar::with_draw_target(
                Some(tasks as u64),
                indicatif::ProgressDrawTarget::stderr(),
            )
        } else {
            indicatif::ProgressBar::hidden()
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} tasks {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_length(tasks as u64);
        Self {
            bar,
            interactive,
            last_line: None,
            what: what.to_owned(),
        }
    }

    pub(crate) fn update(&mut self, done: usize, running: usize, failed_attempts: usize) {
        self.bar.set_position(done as u64);
        self.bar.set_message(format!(
            "{running} running, {failed_attempts} failed attempts"
        ));
        if !self.interactive
            && self
                .last_line
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            self.last_line = Some(std::time::Instant::now());
            eprintln!(
                "progress {}",
                serde_json::json!({
                    "job": self.what,
                    "tasks_done": done,
                    "tasks": self.bar.length(),
                    "running": running,
                    "failed_attempts": failed_attempts,
                })
            );
        }
    }

    pub(crate) fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Set by SIGINT or SIGTERM: the executors stop and cancel what they
/// started.
pub(crate) fn cancel_flag() -> anyhow::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let set = std::sync::Arc::clone(&flag);
    crate::signals::on_stop_signal(move |_| set.store(true, std::sync::atomic::Ordering::SeqCst))?;
    Ok(flag)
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
