//! The Slurm executor: the tasks as a job array, `sbatch --array=...%N`,
//! each running the job's task subcommand (`... --task $SLURM_ARRAY_TASK_ID`),
//! and the finish step as a job that depends on the array
//! (`--dependency=afterok:<array>`).
//!
//! It follows the array with `squeue` (is anything of it still queued or
//! running?) and with the done markers the tasks leave in the destination
//! (which tasks succeeded: `sacct` reports nothing without accounting
//! storage). Tasks without a marker once the array has left the queue are
//! submitted again, as a new array, up to `--max-attempts`; a finish job
//! waiting on an array with a failed task can never run, so it is
//! cancelled and submitted again behind the new array, or, once tasks are
//! given up on, without a dependency and with `--failed-tasks`. SIGINT or
//! SIGTERM cancels every job submitted (`scancel`).
//!
//! A task can also fail after it has left its marker (cancelled between
//! the marker and its exit): nothing is to be run again, yet the finish
//! job's `afterok` can never be satisfied. Slurm then says so, the finish
//! job pending with reason `DependencyNeverSatisfied`; the executor cancels
//! it and submits the finish step again without the dependency (or, were a
//! marker missing, runs the tasks without one first, as for any failure).
//!
//! Every wait has a bound that ends in a named error, never a hang: each
//! Slurm command [`ExecutorConfig::command_timeout`], a job pending for a
//! reason Slurm never resolves by itself [`ExecutorConfig::stuck_timeout`],
//! and nothing changing at all [`ExecutorConfig::stall_timeout`].

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::{
    Attempts, ExecutorConfig, FailedTask, JobError, JobProgress, JobReport, TaskWork, causes,
};

/// How often squeue and the markers are read.
const POLL: Duration = Duration::from_millis(200);

/// How often a running Slurm command is checked for its exit.
const CHILD_POLL: Duration = Duration::from_millis(5);

/// The squeue reason (`%r`) of a job whose dependency can never be satisfied.
const NEVER_SATISFIED: &str = "DependencyNeverSatisfied";

/// Pending reasons Slurm never resolves by itself: someone must act (squeue(1),
/// "JOB REASON CODES"). `DependencyNeverSatisfied` of the finish job is
/// recovered from; anywhere else it counts here too.
const STUCK_REASONS: &[&str] = &[
    NEVER_SATISFIED,
    "JobHeldUser",
    "JobHeldAdmin",
    "PartitionDown",
    "PartitionInactive",
    "PartitionTimeLimit",
    "InvalidAccount",
    "InvalidQOS",
    "BadConstraints",
];

/// The Slurm commands: on PATH, or in `LIGHTSTAGE_SLURM_BIN` (a directory).
#[derive(Debug, Clone)]
pub(crate) struct SlurmBins {
    dir: Option<PathBuf>,
    /// How long one command may take.
    timeout: Duration,
}

impl SlurmBins {
    pub(crate) fn from_env(timeout: Duration) -> Self {
        Self {
            dir: std::env::var_os("LIGHTSTAGE_SLURM_BIN").map(PathBuf::from),
            timeout,
        }
    }

    fn program(&self, name: &str) -> PathBuf {
        match &self.dir {
            Some(dir) => dir.join(name),
            None => PathBuf::from(name),
        }
    }

    /// Runs `name args`, its stdout on success; a missing binary or a
    /// refusal is an error naming the command and quoting its stderr.
    fn run(&self, name: &str, args: &[String]) -> Result<String, JobError> {
        let program = self.program(name);
        let spawn_error = |e: std::io::Error| JobError::SlurmSpawn {
            program: program.display().to_string(),
            error: e,
        };
        let child = Command::new(&program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| {
                if e.kind() == std::io::ErrorKind::NotFound {
                    JobError::SlurmNotFound {
                        program: program.display().to_string(),
                        why: match &self.dir {
                            Some(_) => "LIGHTSTAGE_SLURM_BIN",
                            None => "not on PATH",
                        },
                    }
                } else {
                    spawn_error(e)
                }
            })?;
        let command = || format!("{name} {}", args.join(" "));
        let out = output_within(child, self.timeout)
            .map_err(spawn_error)?
            .ok_or_else(|| JobError::SlurmTimeout {
                command: command(),
                bound_s: self.timeout.as_secs_f64(),
            })?;
        if !out.status.success() {
            return Err(JobError::SlurmRefused {
                command: command(),
                status: out.status,
                stderr: String::from_utf8_lossy(&out.stderr)
                    .trim()
                    .replace('\n', " "),
            });
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }
}

/// `child`'s output once it exits, or `None` once `bound` has passed (it
/// is then killed and reaped; its output is not waited for, in case
/// something it started still holds the pipes).
pub(crate) fn output_within(mut child: Child, bound: Duration) -> std::io::Result<Option<Output>> {
    fn drain(pipe: Option<impl Read + Send + 'static>) -> std::thread::JoinHandle<Vec<u8>> {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut bytes);
            }
            bytes
        })
    }
    let stdout = drain(child.stdout.take());
    let stderr = drain(child.stderr.take());
    let deadline = Instant::now() + bound;
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            return Ok(None);
        }
        std::thread::sleep(CHILD_POLL);
    };
    Ok(Some(Output {
        status,
        stdout: stdout.join().unwrap_or_default(),
        stderr: stderr.join().unwrap_or_default(),
    }))
}

/// `0-3,5,7-9%2`: the array indices as ranges, at most `max_parallel` at once.
pub(crate) fn array_spec(indices: &[usize], max_parallel: Option<u32>) -> String {
    let mut sorted = indices.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let mut parts = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let start = sorted[i];
        let mut end = start;
        while i + 1 < sorted.len() && sorted[i + 1] == end + 1 {
            i += 1;
            end = sorted[i];
        }
        parts.push(if end == start {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    let mut spec = parts.join(",");
    if let Some(n) = max_parallel {
        spec.push_str(&format!("%{n}"));
    }
    spec
}

/// The job id in `sbatch --parsable`'s output (`ID` or `ID;CLUSTER`).
pub(crate) fn parse_job_id(stdout: &str) -> Result<String, JobError> {
    let id = stdout.trim().split(';').next().unwrap_or("").trim();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(JobError::JobId(stdout.trim().to_owned()));
    }
    Ok(id.to_owned())
}

/// One line of `squeue -h --states=all -o '%i|%T|%r'`: a job, an array
/// task, or a pending array's range (`12_[3-5%2]`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct QueueLine {
    pub id: String,
    pub state: String,
    /// Why it is pending (`Dependency`, `JobHeldAdmin`, ...), `None` else.
    pub reason: String,
}

impl QueueLine {
    fn pending(&self) -> bool {
        matches!(
            self.state.as_str(),
            "PENDING"
                | "REQUEUED"
                | "REQUEUE_HOLD"
                | "REQUEUE_FED"
                | "RESV_DEL_HOLD"
                | "SUSPENDED"
                | "STOPPED"
        )
    }

    fn running(&self) -> bool {
        matches!(
            self.state.as_str(),
            "RUNNING" | "CONFIGURING" | "COMPLETING" | "RESIZING" | "SIGNALING" | "STAGE_OUT"
        )
    }

    /// Pending for a reason Slurm never resolves by itself.
    fn stuck(&self) -> bool {
        self.pending()
            && (matches!(self.state.as_str(), "REQUEUE_HOLD" | "RESV_DEL_HOLD")
                || STUCK_REASONS.contains(&self.reason.as_str()))
    }
}

impl std::fmt::Display for QueueLine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {} ({})", self.id, self.state, self.reason)
    }
}

/// What squeue says about a job: its lines, and how many are still queued
/// or running.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub(crate) struct QueueView {
    pub pending: usize,
    pub running: usize,
    pub lines: Vec<QueueLine>,
}

impl QueueView {
    pub(crate) fn active(&self) -> bool {
        self.pending + self.running > 0
    }

    /// At most a few lines, for a message.
    fn summary(&self) -> String {
        const SHOWN: usize = 4;
        if self.lines.is_empty() {
            return "not in the queue".into();
        }
        let mut text: Vec<String> = self
            .lines
            .iter()
            .take(SHOWN)
            .map(|l| l.to_string())
            .collect();
        if self.lines.len() > SHOWN {
            text.push(format!("{} more", self.lines.len() - SHOWN));
        }
        text.join(", ")
    }
}

/// Parses `squeue -h --states=all -o '%i|%T|%r'`. Finished states
/// (COMPLETED, FAILED, CANCELLED, TIMEOUT, ...) count as nothing; a
/// pending array's one line (`12_[3-5%2]`) counts as one pending entry.
pub(crate) fn parse_squeue(text: &str) -> QueueView {
    let mut view = QueueView::default();
    for line in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
        let mut fields = line.splitn(3, '|');
        let line = QueueLine {
            id: fields.next().unwrap_or("").to_owned(),
            state: fields.next().unwrap_or("").to_owned(),
            reason: fields.next().unwrap_or("").to_owned(),
        };
        view.pending += usize::from(line.pending());
        view.running += usize::from(line.running());
        view.lines.push(line);
    }
    view
}

/// Bounds one wait on a job: how long nothing has changed, and how long
/// each of its lines has been stuck (pending for a reason Slurm never
/// resolves by itself).
struct Watch<'a> {
    job: String,
    role: &'a str,
    stuck_timeout: Duration,
    stall_timeout: Duration,
    seen: Option<(Vec<QueueLine>, usize)>,
    changed: Instant,
    stuck_since: BTreeMap<(String, String), Instant>,
}

impl<'a> Watch<'a> {
    fn new(job: &str, role: &'a str, args: &ExecutorConfig) -> Self {
        Self::new_at(job, role, args, Instant::now())
    }

    fn new_at(job: &str, role: &'a str, args: &ExecutorConfig, now: Instant) -> Self {
        Self {
            job: job.to_owned(),
            role,
            stuck_timeout: args.stuck_timeout,
            stall_timeout: args.stall_timeout,
            seen: None,
            changed: now,
            stuck_since: BTreeMap::new(),
        }
    }

    /// One more look at the job (`done`: how many markers there are): an
    /// error once a bound has passed.
    fn observe(&mut self, view: &QueueView, done: usize) -> Result<(), JobError> {
        self.observe_at(view, done, Instant::now())
    }

    fn observe_at(&mut self, view: &QueueView, done: usize, now: Instant) -> Result<(), JobError> {
        let seen = (view.lines.clone(), done);
        if self.seen.as_ref() != Some(&seen) {
            self.seen = Some(seen);
            self.changed = now;
        }
        let stuck: Vec<&QueueLine> = view.lines.iter().filter(|l| l.stuck()).collect();
        self.stuck_since
            .retain(|(id, reason), _| stuck.iter().any(|l| &l.id == id && &l.reason == reason));
        for line in stuck {
            let since = *self
                .stuck_since
                .entry((line.id.clone(), line.reason.clone()))
                .or_insert(now);
            if now - since > self.stuck_timeout {
                return Err(JobError::Stuck {
                    job: line.id.clone(),
                    role: self.role.to_owned(),
                    state: line.state.clone(),
                    reason: line.reason.clone(),
                    waited_s: (now - since).as_secs_f64(),
                    bound_s: self.stuck_timeout.as_secs_f64(),
                });
            }
        }
        if now - self.changed > self.stall_timeout {
            return Err(JobError::Stalled {
                job: self.job.clone(),
                role: self.role.to_owned(),
                seen: format!("{}; {done} task(s) with their done marker", view.summary()),
                waited_s: (now - self.changed).as_secs_f64(),
                bound_s: self.stall_timeout.as_secs_f64(),
            });
        }
        Ok(())
    }
}

/// Quotes `s` for a POSIX shell.
fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// The batch script: argument 1 is `finish`, else the array index is the task.
fn batch_script(command: &[String]) -> String {
    let argv: Vec<String> = command.iter().map(|a| sh_quote(a)).collect();
    format!(
        "#!/bin/sh\n\
         # Written by lightstage's Slurm executor (docs/jobs.md): one task of\n\
         # the job per array index, or the finish step when given `finish`.\n\
         task=${{1:-$SLURM_ARRAY_TASK_ID}}\n\
         [ $# -gt 0 ] && shift\n\
         exec {} --task \"$task\" \"$@\"\n",
        argv.join(" ")
    )
}

struct Submitter<'a> {
    bins: SlurmBins,
    args: &'a ExecutorConfig,
    script: PathBuf,
    log_dir: PathBuf,
    what: String,
    /// Every job submitted, for scancel.
    jobs: Vec<String>,
}

impl Submitter<'_> {
    fn common(&self) -> Vec<String> {
        let mut a = vec![
            "--parsable".to_owned(),
            format!("--job-name=lightstage-{}", self.what),
        ];
        if let Some(p) = &self.args.partition {
            a.push(format!("--partition={p}"));
        }
        if let Some(t) = &self.args.time_limit {
            a.push(format!("--time={t}"));
        }
        a
    }

    fn submit_array(&mut self, tasks: &[usize]) -> Result<String, JobError> {
        let mut a = self.common();
        a.push(format!(
            "--array={}",
            array_spec(tasks, self.args.max_parallel)
        ));
        a.push(format!(
            "--output={}",
            self.log_dir.join("%A_%a.out").display()
        ));
        a.push(self.script.display().to_string());
        let id = parse_job_id(&self.bins.run("sbatch", &a)?)?;
        self.jobs.push(id.clone());
        Ok(id)
    }

    fn submit_finish(&mut self, after: Option<&str>, failed: &[usize]) -> Result<String, JobError> {
        let mut a = self.common();
        if let Some(array) = after {
            a.push(format!("--dependency=afterok:{array}"));
        }
        a.push(format!(
            "--output={}",
            self.log_dir.join("finish_%j.out").display()
        ));
        a.push(self.script.display().to_string());
        a.push("finish".into());
        if !failed.is_empty() {
            a.push("--failed-tasks".into());
            a.push(
                failed
                    .iter()
                    .map(usize::to_string)
                    .collect::<Vec<_>>()
                    .join(","),
            );
        }
        let id = parse_job_id(&self.bins.run("sbatch", &a)?)?;
        self.jobs.push(id.clone());
        Ok(id)
    }

    fn queue(&self, job: &str) -> Result<QueueView, JobError> {
        let a = vec![
            "-h".into(),
            "--states=all".into(),
            "-j".into(),
            job.into(),
            "-o".into(),
            "%i|%T|%r".into(),
        ];
        match self.bins.run("squeue", &a) {
            Ok(text) => Ok(parse_squeue(&text)),
            // Purged from the controller's memory: long finished.
            Err(e) if e.to_string().contains("Invalid job id") => Ok(QueueView::default()),
            Err(e) => Err(e),
        }
    }

    fn cancel(&self, jobs: &[String]) -> Result<(), JobError> {
        if jobs.is_empty() {
            return Ok(());
        }
        self.bins.run("scancel", jobs).map(drop)
    }
}

fn default_log_dir(what: &str) -> PathBuf {
    let ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis());
    std::env::temp_dir()
        .join("lightstage-jobs")
        .join(format!("{what}-{ms}-{}", std::process::id()))
}

/// The last non-empty line of a task's log, for the error naming it.
fn last_log_line(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    // Only the tail is kept: a log can be long.
    let line = text.lines().rev().find(|l| !l.trim().is_empty())?;
    Some(line.chars().take(300).collect())
}

pub(crate) fn run(
    work: &dyn TaskWork,
    args: &ExecutorConfig,
    what: &str,
    cancel: &AtomicBool,
    progress: &mut dyn JobProgress,
) -> Result<JobReport, JobError> {
    let started = Instant::now();
    let log_dir = args
        .log_dir
        .clone()
        .unwrap_or_else(|| default_log_dir(what));
    std::fs::create_dir_all(&log_dir).map_err(|source| JobError::LogDir {
        path: log_dir.display().to_string(),
        source,
    })?;
    let script = log_dir.join(format!("{what}.sbatch"));
    std::fs::write(&script, batch_script(&work.command()?)).map_err(|source| JobError::LogDir {
        path: script.display().to_string(),
        source,
    })?;
    progress.note(&format!(
        "slurm: batch script and logs in {}",
        log_dir.display()
    ));
    let mut sub = Submitter {
        bins: SlurmBins::from_env(args.command_timeout),
        args,
        script,
        log_dir: log_dir.clone(),
        what: what.to_owned(),
        jobs: Vec::new(),
    };
    let tasks = work.tasks();
    let mut attempts = Attempts::new(tasks, args.max_attempts);
    let (mut to_run, mut given_up) = attempts.next_round(&done_now(work)?);
    let mut finish_job: Option<String> = None;
    let mut last_array: BTreeMap<usize, String> = BTreeMap::new();
    let mut retried = 0;
    let mut failed_attempts = 0;
    let outcome = (|| -> Result<(), JobError> {
        // Why the finish step is submitted again, once its job could never start.
        let mut recovering: Option<String> = None;
        let mut last_view = QueueView::default();
        let finish = loop {
            while !to_run.is_empty() {
                attempts.started(&to_run);
                let array = sub.submit_array(&to_run)?;
                for &t in &to_run {
                    last_array.insert(t, array.clone());
                }
                // The previous finish job waits on an array that failed: it can never run.
                if let Some(old) = finish_job.take() {
                    sub.cancel(&[old])?;
                }
                let finish = sub.submit_finish(Some(&array), &[])?;
                progress.note(&format!(
                    "slurm: array {array} runs tasks {}; finish job {finish} after it (afterok)",
                    array_spec(&to_run, args.max_parallel)
                ));
                finish_job = Some(finish);
                last_view = wait_array(&sub, &array, work, cancel, progress, failed_attempts)?;
                let done = done_now(work)?;
                (to_run, given_up) = attempts.next_round(&done);
                failed_attempts = (0..tasks)
                    .map(|t| {
                        attempts.count(t) as usize - usize::from(done[t] && attempts.count(t) > 0)
                    })
                    .sum();
                retried += to_run.len();
                for &t in &to_run {
                    progress.note(&format!(
                        "slurm: {} (task {t}) attempt {} left no done marker ({}); resubmitting",
                        work.label(t),
                        attempts.count(t),
                        reason_of(&log_dir, &last_array, t)
                    ));
                }
            }
            if !given_up.is_empty() || finish_job.is_none() {
                if let Some(old) = finish_job.take() {
                    sub.cancel(&[old])?;
                }
                let finish = sub.submit_finish(None, &given_up)?;
                if let Some(why) = recovering.take() {
                    progress.note(&format!(
                        "slurm: {why}; the finish step is submitted again without the dependency, as job {finish}"
                    ));
                }
                finish_job = Some(finish);
            }
            let finish = finish_job.clone().unwrap_or_default();
            let Some(never) = wait_finish(&sub, &finish, args, cancel)? else {
                break finish;
            };
            // A task failed after it left its marker (cancelled on its way
            // out): its array did not succeed, so the finish job's
            // `afterok` never will. Every marker there: the finish step
            // without the dependency; else the tasks without one first.
            sub.cancel(std::slice::from_ref(&finish))?;
            finish_job = None;
            let failed_in_array: Vec<String> = last_view
                .lines
                .iter()
                .filter(|l| l.state != "COMPLETED")
                .map(|l| format!("{} ended {}", l.id, l.state))
                .collect();
            let done = done_now(work)?;
            (to_run, given_up) = attempts.next_round(&done);
            retried += to_run.len();
            let why = format!(
                "finish job {finish} can never start ({} {}: {})",
                never.state,
                never.reason,
                if failed_in_array.is_empty() {
                    "a task of its array did not succeed".to_owned()
                } else {
                    failed_in_array.join(", ")
                }
            );
            if to_run.is_empty() && given_up.is_empty() {
                recovering = Some(format!("{why}, though every task has its done marker"));
            } else {
                progress.note(&format!("slurm: {why}; cancelled"));
                for &t in &to_run {
                    progress.note(&format!(
                        "slurm: {} (task {t}) has no done marker after attempt {}; resubmitting",
                        work.label(t),
                        attempts.count(t),
                    ));
                }
            }
        };
        if !work.finished()? {
            let log = log_dir.join(format!("finish_{finish}.out"));
            return Err(JobError::FinishMissing {
                job: finish,
                what: what.to_owned(),
                line: last_log_line(&log).unwrap_or_else(|| "no output".into()),
                log: log.display().to_string(),
            });
        }
        Ok(())
    })();
    progress.finish();
    if let Err(e) = outcome {
        // Nothing submitted is left behind, whatever stopped us.
        let cancelled = sub.cancel(&sub.jobs.clone());
        let ids = sub.jobs.join(" ");
        return Err(match cancelled {
            Ok(()) if ids.is_empty() => e,
            Ok(()) => JobError::Scancelled {
                what: what.to_owned(),
                ids,
                source: Box::new(e),
            },
            Err(c) => JobError::ScancelFailed {
                what: what.to_owned(),
                ids,
                cancel: causes(&c),
                source: Box::new(e),
            },
        });
    }
    let failed = given_up
        .iter()
        .map(|&t| FailedTask {
            task: t,
            attempts: attempts.count(t),
            reason: reason_of(&log_dir, &last_array, t),
        })
        .collect();
    Ok(JobReport {
        failed,
        retried,
        wall: started.elapsed(),
    })
}

/// Follows an array until nothing of it is queued or running, or every
/// task has its marker and it has left the queue: its last view.
fn wait_array(
    sub: &Submitter<'_>,
    array: &str,
    work: &dyn TaskWork,
    cancel: &AtomicBool,
    progress: &mut dyn JobProgress,
    failed_attempts: usize,
) -> Result<QueueView, JobError> {
    let mut watch = Watch::new(array, "the task array", sub.args);
    // Two polls in a row must find nothing of the array queued or
    // running: a task given up on too early would run twice at once.
    let mut idle_polls = 0;
    loop {
        if cancel.load(Ordering::SeqCst) {
            return Err(JobError::SlurmCancelled);
        }
        let view = sub.queue(array)?;
        let done = done_now(work)?;
        let done_count = done.iter().filter(|d| **d).count();
        progress.update(done_count, view.running, failed_attempts);
        idle_polls = if view.active() { 0 } else { idle_polls + 1 };
        if idle_polls >= 2 || (done_count == done.len() && !view.active()) {
            return Ok(view);
        }
        watch.observe(&view, done_count)?;
        std::thread::sleep(POLL);
    }
}

/// Follows the finish job until it has left the queue (`None`), or until
/// Slurm says its dependency can never be satisfied: that line.
fn wait_finish(
    sub: &Submitter<'_>,
    finish: &str,
    args: &ExecutorConfig,
    cancel: &AtomicBool,
) -> Result<Option<QueueLine>, JobError> {
    let mut watch = Watch::new(finish, "the finish step", args);
    loop {
        if cancel.load(Ordering::SeqCst) {
            return Err(JobError::SlurmCancelled);
        }
        let view = sub.queue(finish)?;
        // Pending for ever, or cancelled by Slurm itself where the cluster
        // sets `kill_invalid_depend`.
        if let Some(line) = view.lines.iter().find(|l| l.reason == NEVER_SATISFIED)
            && (line.pending() || !view.active())
        {
            return Ok(Some(line.clone()));
        }
        if !view.active() {
            return Ok(None);
        }
        watch.observe(&view, 0)?;
        std::thread::sleep(POLL);
    }
}

/// Which tasks are done. The finish job starts as soon as the array has
/// succeeded and removes the markers once it has written the job's last
/// file, so the markers are read first and the finish step's file second:
/// either the markers were still there, or that file is.
fn done_now(work: &dyn TaskWork) -> Result<Vec<bool>, JobError> {
    let done = work.done()?;
    if work.finished()? {
        return Ok(vec![true; work.tasks()]);
    }
    Ok(done)
}

fn reason_of(log_dir: &Path, last_array: &BTreeMap<usize, String>, task: usize) -> String {
    let Some(array) = last_array.get(&task) else {
        return "never submitted".into();
    };
    let log = log_dir.join(format!("{array}_{task}.out"));
    match last_log_line(&log) {
        Some(line) => format!("{line} (log {})", log.display()),
        None => format!("no output (log {})", log.display()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_specs_are_ranges_with_the_parallel_limit() {
        assert_eq!(array_spec(&[0, 1, 2, 3], Some(2)), "0-3%2");
        assert_eq!(array_spec(&[5, 0, 1, 7, 8, 9, 3], None), "0-1,3,5,7-9");
        assert_eq!(array_spec(&[4], Some(1)), "4%1");
        assert_eq!(array_spec(&[2, 2, 1], None), "1-2");
    }

    #[test]
    fn squeue_lines_count_only_queued_and_running_entries() {
        let text = "41_0|COMPLETED|None\n41_1|RUNNING|None\n41_[3-9%2]|PENDING|JobArrayTaskLimit\n41_2|FAILED|NonZeroExitCode\n42|PENDING|Dependency\n";
        let view = parse_squeue(text);
        assert_eq!((view.pending, view.running), (2, 1));
        assert_eq!(
            view.lines[2],
            QueueLine {
                id: "41_[3-9%2]".into(),
                state: "PENDING".into(),
                reason: "JobArrayTaskLimit".into()
            }
        );
        let over = "41_0|COMPLETED|None\n41_1|FAILED|None\n41_2|CANCELLED|None\n41_3|TIMEOUT|None\n41_4|NODE_FAIL|None\n";
        assert!(!parse_squeue(over).active());
        assert!(!parse_squeue("").active());
        assert_eq!(parse_squeue("7_1|COMPLETING|None\n").running, 1);
        // A reason with spaces stays whole.
        let held = parse_squeue("9|REQUEUE_HOLD|launch failed requeued held\n");
        assert_eq!(held.lines[0].reason, "launch failed requeued held");
        assert!(held.lines[0].stuck());
    }

    #[test]
    fn only_reasons_slurm_never_resolves_by_itself_are_stuck() {
        let stuck = |state: &str, reason: &str| {
            parse_squeue(&format!("5|{state}|{reason}\n")).lines[0].stuck()
        };
        assert!(stuck("PENDING", "DependencyNeverSatisfied"));
        assert!(stuck("PENDING", "JobHeldAdmin"));
        assert!(stuck("PENDING", "JobHeldUser"));
        assert!(stuck("PENDING", "PartitionDown"));
        // The cluster gets to these by itself.
        assert!(!stuck("PENDING", "Dependency"));
        assert!(!stuck("PENDING", "Resources"));
        assert!(!stuck("PENDING", "Priority"));
        assert!(!stuck("PENDING", "JobArrayTaskLimit"));
        // Not pending: nothing to be stuck in.
        assert!(!stuck("CANCELLED", "DependencyNeverSatisfied"));
    }

    fn bounds(stuck_s: u64, stall_s: u64) -> ExecutorConfig {
        ExecutorConfig {
            stuck_timeout: Duration::from_secs(stuck_s),
            stall_timeout: Duration::from_secs(stall_s),
            ..ExecutorConfig::default()
        }
    }

    #[test]
    fn a_job_held_past_the_stuck_bound_is_named_with_its_reason() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        let mut w = Watch::new_at("77", "the finish step", &bounds(60, 3600), t0);
        let held = parse_squeue("77|PENDING|JobHeldAdmin\n");
        w.observe_at(&held, 0, t0).unwrap();
        w.observe_at(&held, 0, t0 + s(60)).unwrap();
        let e = w.observe_at(&held, 0, t0 + s(61)).unwrap_err();
        assert!(matches!(e, JobError::Stuck { .. }), "{e:?}");
        let text = e.to_string();
        assert!(
            text.contains("slurm job 77 (the finish step) has been PENDING (JobHeldAdmin) for 61.0 s, past the bound of 60 s"),
            "{text}"
        );
    }

    #[test]
    fn the_stuck_clock_restarts_when_the_reason_goes_away() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        let mut w = Watch::new_at("77", "the finish step", &bounds(60, 3600), t0);
        let held = parse_squeue("77|PENDING|JobHeldUser\n");
        let queued = parse_squeue("77|PENDING|Priority\n");
        w.observe_at(&held, 0, t0).unwrap();
        w.observe_at(&queued, 0, t0 + s(50)).unwrap();
        w.observe_at(&held, 0, t0 + s(70)).unwrap();
        w.observe_at(&held, 0, t0 + s(130)).unwrap();
        assert!(w.observe_at(&held, 0, t0 + s(131)).is_err());
    }

    #[test]
    fn nothing_changing_past_the_stall_bound_is_an_error_and_a_marker_is_a_change() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        let mut w = Watch::new_at("41", "the task array", &bounds(60, 600), t0);
        let running = parse_squeue("41_0|RUNNING|None\n41_[1-3%1]|PENDING|JobArrayTaskLimit\n");
        w.observe_at(&running, 0, t0).unwrap();
        // A marker appeared: the clock starts again.
        w.observe_at(&running, 1, t0 + s(500)).unwrap();
        w.observe_at(&running, 1, t0 + s(1100)).unwrap();
        let e = w.observe_at(&running, 1, t0 + s(1101)).unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, JobError::Stalled { .. }), "{e:?}");
        assert!(
            text.contains("slurm job 41 (the task array): nothing changed for 601.0 s, past the bound of 600 s")
                && text.contains("41_0 RUNNING (None), 41_[1-3%1] PENDING (JobArrayTaskLimit); 1 task(s)"),
            "{text}"
        );
    }

    #[test]
    fn a_command_past_its_bound_is_killed() {
        let child = Command::new("sleep")
            .arg("30")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let started = Instant::now();
        assert!(
            output_within(child, Duration::from_millis(100))
                .unwrap()
                .is_none()
        );
        assert!(started.elapsed() < Duration::from_secs(10));
        let child = Command::new("echo")
            .arg("1234")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let out = output_within(child, Duration::from_secs(30))
            .unwrap()
            .unwrap();
        assert!(out.status.success());
        assert_eq!(out.stdout, b"1234\n");
    }

    #[test]
    fn sbatch_job_ids_parse_with_or_without_a_cluster() {
        assert_eq!(parse_job_id("1234\n").unwrap(), "1234");
        assert_eq!(parse_job_id("1234;dome\n").unwrap(), "1234");
        assert!(parse_job_id("Submitted batch job 12").is_err());
        assert!(parse_job_id("").is_err());
    }

    #[test]
    fn the_batch_script_quotes_every_argument() {
        let s = batch_script(&["/bin/light stage".into(), "it's".into()]);
        assert!(
            s.contains("exec '/bin/light stage' 'it'\\''s' --task \"$task\" \"$@\""),
            "{s}"
        );
    }
}
