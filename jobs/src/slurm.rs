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

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::{
    Attempts, ExecutorConfig, FailedTask, JobError, JobProgress, JobReport, TaskWork, causes,
};

/// How often squeue and the markers are read.
const POLL: Duration = Duration::from_millis(200);

/// The Slurm commands: on PATH, or in `LIGHTSTAGE_SLURM_BIN` (a directory).
#[derive(Debug, Clone)]
pub(crate) struct SlurmBins {
    dir: Option<PathBuf>,
}

impl SlurmBins {
    pub(crate) fn from_env() -> Self {
        Self {
            dir: std::env::var_os("LIGHTSTAGE_SLURM_BIN").map(PathBuf::from),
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
        let out = Command::new(&program).args(args).output().map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                JobError::SlurmNotFound {
                    program: program.display().to_string(),
                    why: match &self.dir {
                        Some(_) => "LIGHTSTAGE_SLURM_BIN",
                        None => "not on PATH",
                    },
                }
            } else {
                JobError::SlurmSpawn {
                    program: program.display().to_string(),
                    error: e,
                }
            }
        })?;
        if !out.status.success() {
            return Err(JobError::SlurmRefused {
                command: format!("{name} {}", args.join(" ")),
                status: out.status,
                stderr: String::from_utf8_lossy(&out.stderr)
                    .trim()
                    .replace('\n', " "),
            });
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }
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

/// What `squeue -h -o %i|%T` says about a job: how many of its lines are
/// still queued or running.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct QueueView {
    pub pending: usize,
    pub running: usize,
}

impl QueueView {
    pub(crate) fn active(&self) -> bool {
        self.pending + self.running > 0
    }
}

/// Parses `squeue -h --states=all -o '%i|%T'`. Finished states
/// (COMPLETED, FAILED, CANCELLED, TIMEOUT, ...) count as nothing; a
/// pending array's one line (`12_[3-5%2]`) counts as one pending entry.
pub(crate) fn parse_squeue(text: &str) -> QueueView {
    let mut view = QueueView::default();
    for line in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
        let state = line.rsplit('|').next().unwrap_or("");
        match state {
            "PENDING" | "REQUEUED" | "REQUEUE_HOLD" | "REQUEUE_FED" | "RESV_DEL_HOLD"
            | "SUSPENDED" | "STOPPED" => view.pending += 1,
            "RUNNING" | "CONFIGURING" | "COMPLETING" | "RESIZING" | "SIGNALING" | "STAGE_OUT" => {
                view.running += 1
            }
            _ => {}
        }
    }
    view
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
            "%i|%T".into(),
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
        bins: SlurmBins::from_env(),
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
            finish_job = Some(sub.submit_finish(Some(&array), &[])?);
            // Two polls in a row must find nothing of the array queued or
            // running: a task given up on too early would run twice at once.
            let mut idle_polls = 0;
            loop {
                if cancel.load(Ordering::SeqCst) {
                    return Err(JobError::SlurmCancelled);
                }
                let view = sub.queue(&array)?;
                let done = done_now(work)?;
                progress.update(
                    done.iter().filter(|d| **d).count(),
                    view.running,
                    failed_attempts,
                );
                idle_polls = if view.active() { 0 } else { idle_polls + 1 };
                if idle_polls >= 2 || (done.iter().all(|d| *d) && !view.active()) {
                    break;
                }
                std::thread::sleep(POLL);
            }
            let done = done_now(work)?;
            (to_run, given_up) = attempts.next_round(&done);
            failed_attempts = (0..tasks)
                .map(|t| attempts.count(t) as usize - usize::from(done[t] && attempts.count(t) > 0))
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
            finish_job = Some(sub.submit_finish(None, &given_up)?);
        }
        let finish = finish_job.clone().unwrap_or_default();
        loop {
            if cancel.load(Ordering::SeqCst) {
                return Err(JobError::SlurmCancelled);
            }
            if !sub.queue(&finish)?.active() {
                break;
            }
            std::thread::sleep(POLL);
        }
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
        let text = "41_0|COMPLETED\n41_1|RUNNING\n41_[3-9%2]|PENDING\n41_2|FAILED\n42|PENDING\n";
        assert_eq!(
            parse_squeue(text),
            QueueView {
                pending: 2,
                running: 1
            }
        );
        let over = "41_0|COMPLETED\n41_1|FAILED\n41_2|CANCELLED\n41_3|TIMEOUT\n41_4|NODE_FAIL\n";
        assert!(!parse_squeue(over).active());
        assert!(!parse_squeue("").active());
        assert_eq!(parse_squeue("7_1|COMPLETING\n").running, 1);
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
