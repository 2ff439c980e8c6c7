//! The Slurm executor against a real cluster (tests/slurm/start-slurm.sh),
//! on a job of its own whose tasks are a shell script: `--task N` leaves
//! the marker `markers/N`, `--task finish` writes `finished` and removes
//! the markers, as an export's tasks do (docs/jobs.md).
//!
//! A task whose gate (`gate-N`, a fifo the test makes) is there writes its
//! marker, says so (`holding-N`: its array job and task id) and blocks
//! reading the gate: the test then acts on Slurm while the task is known to
//! be past its marker, and releases it by writing to the gate, or cancels
//! it. No test sleeps to wait for Slurm; they poll what they wait for,
//! each wait with a bound.
//!
//! Without a cluster these tests print why and pass; with `CI` set they fail.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use lightstage_jobs::{
    ExecutorConfig, ExecutorKind, JobError, JobProgress, JobReport, TaskWork, WorkError, run_job,
};

/// Whether Slurm answers; `false` (with a message) locally when it does
/// not, a panic when `CI` is set.
fn slurm_running() -> bool {
    let up = Command::new(slurm_bin("sinfo"))
        .args(["-h", "-o", "%T"])
        .output()
        .map(|o| o.status.success() && !o.stdout.is_empty())
        .unwrap_or(false);
    if !up {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set but Slurm is not running: start it with tests/slurm/start-slurm.sh"
        );
        eprintln!("skipped: Slurm is not running (tests/slurm/start-slurm.sh starts it)");
    }
    up
}

fn slurm_bin(name: &str) -> PathBuf {
    match std::env::var_os("LIGHTSTAGE_SLURM_BIN") {
        Some(dir) => PathBuf::from(dir).join(name),
        None => PathBuf::from(name),
    }
}

/// Runs a Slurm command, its stdout; a failure panics with its stderr.
fn slurm(name: &str, args: &[&str]) -> String {
    let out = Command::new(slurm_bin(name))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    assert!(
        out.status.success(),
        "{name} {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

const SCRIPT: &str = r#"#!/bin/sh
# The test job's task subcommand: DIR TASKS --task N|finish [--failed-tasks L]
dir=$1
tasks=$2
[ "$3" = --task ] || { echo "usage: DIR TASKS --task N|finish" >&2; exit 2; }
task=$4
if [ "$task" = finish ]; then
    failed=
    [ "$5" = --failed-tasks ] && failed=",$6,"
    i=0
    while [ "$i" -lt "$tasks" ]; do
        case "$failed" in
        *",$i,"*) ;;
        *) [ -e "$dir/markers/$i" ] || { echo "task $i has no marker" >&2; exit 1; } ;;
        esac
        i=$((i + 1))
    done
    echo "finish ran as job $SLURM_JOB_ID, failed [$6]" >"$dir/finished.tmp"
    mv "$dir/finished.tmp" "$dir/finished"
    rm -rf "$dir/markers"
    exit 0
fi
mkdir -p "$dir/markers"
: >"$dir/markers/$task"
echo "task $task: marker written"
gate="$dir/gate-$task"
if [ -p "$gate" ]; then
    # One time only: an attempt run again passes.
    mv "$gate" "$gate.used"
    echo "${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}" >"$dir/holding-$task.tmp"
    mv "$dir/holding-$task.tmp" "$dir/holding-$task"
    read _ <"$gate.used"
fi
"#;

/// The test job: `tasks` tasks whose state is files under `dir`.
struct ScriptWork {
    dir: PathBuf,
    tasks: usize,
}

impl ScriptWork {
    fn new(dir: &Path, tasks: usize) -> Self {
        std::fs::write(dir.join("task.sh"), SCRIPT).unwrap();
        Self {
            dir: dir.to_owned(),
            tasks,
        }
    }

    /// Makes task `task` block after its marker until released.
    fn gate(&self, task: usize) -> PathBuf {
        let gate = self.dir.join(format!("gate-{task}"));
        let made = Command::new("mkfifo").arg(&gate).status().unwrap();
        assert!(made.success(), "mkfifo {}", gate.display());
        gate
    }

    /// Waits until task `task` holds at its gate: its array job and task
    /// id (`123_0`), for scancel.
    fn holding(&self, task: usize, bound: Duration) -> String {
        let path = self.dir.join(format!("holding-{task}"));
        let deadline = Instant::now() + bound;
        loop {
            if let Ok(id) = std::fs::read_to_string(&path) {
                assert!(
                    self.dir.join(format!("markers/{task}")).exists(),
                    "the marker comes first"
                );
                return id.trim().to_owned();
            }
            assert!(
                Instant::now() < deadline,
                "task {task} did not reach its gate within {bound:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Lets task `task` past its gate.
    fn release(&self, task: usize) {
        let gate = self.dir.join(format!("gate-{task}.used"));
        // Blocks until the task has the fifo open for reading: it is
        // holding, so it has or is about to.
        let mut f = std::fs::OpenOptions::new().write(true).open(&gate).unwrap();
        f.write_all(b"go\n").unwrap();
    }

    fn finished_text(&self) -> Option<String> {
        std::fs::read_to_string(self.dir.join("finished")).ok()
    }
}

impl TaskWork for ScriptWork {
    fn tasks(&self) -> usize {
        self.tasks
    }

    fn label(&self, task: usize) -> String {
        format!("script task {task}")
    }

    fn run(&self, task: usize) -> Result<(), WorkError> {
        std::fs::create_dir_all(self.dir.join("markers"))?;
        std::fs::write(self.dir.join(format!("markers/{task}")), b"")?;
        Ok(())
    }

    fn done(&self) -> Result<Vec<bool>, WorkError> {
        Ok((0..self.tasks)
            .map(|t| self.dir.join(format!("markers/{t}")).exists())
            .collect())
    }

    fn finish(&self, _failed: &[usize]) -> Result<(), WorkError> {
        std::fs::write(self.dir.join("finished"), b"finish ran here\n")?;
        Ok(())
    }

    fn finished(&self) -> Result<bool, WorkError> {
        Ok(self.dir.join("finished").exists())
    }

    fn command(&self) -> Result<Vec<String>, WorkError> {
        Ok(vec![
            "/bin/sh".into(),
            self.dir.join("task.sh").display().to_string(),
            self.dir.display().to_string(),
            self.tasks.to_string(),
        ])
    }
}

/// Progress that keeps the notes, and when each came, for the test to read.
#[derive(Clone, Default)]
struct Notes(Arc<Mutex<Vec<(Instant, String)>>>);

impl Notes {
    fn text(&self) -> String {
        let notes = self.0.lock().unwrap();
        let lines: Vec<&str> = notes.iter().map(|(_, l)| l.as_str()).collect();
        lines.join("\n")
    }

    /// When the first note containing `text` came.
    fn when(&self, text: &str) -> Option<Instant> {
        let notes = self.0.lock().unwrap();
        notes
            .iter()
            .find(|(_, l)| l.contains(text))
            .map(|(t, _)| *t)
    }
}

impl JobProgress for Notes {
    fn update(&mut self, _done: usize, _running: usize, _failed_attempts: usize) {}
    fn note(&mut self, line: &str) {
        self.0
            .lock()
            .unwrap()
            .push((Instant::now(), line.to_owned()));
    }
    fn finish(&mut self) {}
}

fn config(dir: &Path, max_parallel: Option<u32>) -> ExecutorConfig {
    ExecutorConfig {
        executor: ExecutorKind::Slurm,
        max_parallel,
        time_limit: Some("5".into()),
        max_attempts: 2,
        log_dir: Some(dir.join("logs")),
        ..ExecutorConfig::default()
    }
}

/// `e` and its causes on one line.
fn causes(e: &(dyn std::error::Error + 'static)) -> String {
    let mut text = e.to_string();
    let mut next = e.source();
    while let Some(cause) = next {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        next = cause.source();
    }
    text
}

/// The job ids of a job name: the array (`123`, from `123_4` or
/// `123_[5-9%1]`) and the finish job (`124`), in submission order.
fn jobs_named(name: &str) -> Vec<String> {
    let mut ids: Vec<String> = slurm("squeue", &["-h", "--states=all", "-n", name, "-o", "%i"])
        .lines()
        .map(|l| l.split('_').next().unwrap_or("").trim().to_owned())
        .filter(|l| !l.is_empty())
        .collect();
    ids.sort_by_key(|id| id.parse::<u64>().unwrap_or(0));
    ids.dedup();
    ids
}

/// Waits until nothing of `jobs` is pending or running.
fn wait_gone(jobs: &[String], bound: Duration) {
    let deadline = Instant::now() + bound;
    loop {
        let text = slurm("squeue", &["-h", "-j", &jobs.join(","), "-o", "%i|%T"]);
        if !text
            .lines()
            .any(|l| l.ends_with("|PENDING") || l.ends_with("|RUNNING"))
        {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "still queued after {bound:?}: {text}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A job run on its own thread, so a test can act on Slurm meanwhile and
/// bound how long it waits for the executor to return.
struct Running {
    result: mpsc::Receiver<Result<JobReport, JobError>>,
    cancel: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    name: String,
    started: Instant,
}

impl Running {
    fn start(work: ScriptWork, config: ExecutorConfig, what: &str, notes: &Notes) -> Self {
        let (tx, result) = mpsc::channel();
        let cancel = Arc::new(AtomicBool::new(false));
        let (flag, mut progress, what_owned) = (cancel.clone(), notes.clone(), what.to_owned());
        let thread = std::thread::spawn(move || {
            let r = run_job(&work, &config, &what_owned, &flag, &mut progress);
            let _ = tx.send(r);
        });
        Self {
            result,
            cancel,
            thread: Some(thread),
            name: format!("lightstage-{what}"),
            started: Instant::now(),
        }
    }

    /// The executor's result, or a panic when it has not returned within
    /// `bound` (it is then cancelled, and cancels what it submitted).
    fn result(&mut self, bound: Duration) -> Result<JobReport, JobError> {
        match self.result.recv_timeout(bound) {
            Ok(r) => r,
            Err(_) => panic!(
                "the executor had not returned {:.1} s after it started (bound {bound:?}): it hangs",
                self.started.elapsed().as_secs_f64()
            ),
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        // A failed test leaves nothing queued: the executor cancels what it
        // submitted, and anything else of this job's name goes too.
        self.cancel.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = Command::new(slurm_bin("scancel"))
            .args(["--name", &self.name])
            .status();
    }
}

/// The cluster has two CPUs and each test holds a task at its gate: one
/// test at a time, so that none waits for the others' (a job pending for
/// `Resources` longer than the stall test's 3 s bound would fail it).
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn what(test: &str) -> String {
    format!("test-{test}-{}", std::process::id())
}

#[test]
fn a_task_cancelled_after_its_marker_does_not_hang_the_job() {
    if !slurm_running() {
        return;
    }
    let _turn = one_at_a_time();
    let root = tempfile::tempdir().unwrap();
    // The field case: twelve tasks one at a time, and scancel of the first
    // once it has written its marker.
    let work = ScriptWork::new(root.path(), 12);
    work.gate(0);
    let dir = root.path().to_owned();
    let notes = Notes::default();
    let what = what("cancel-after-marker");
    let mut running = Running::start(work, config(&dir, Some(1)), &what, &notes);
    let probe = ScriptWork::new(&dir, 12);
    let task0 = probe.holding(0, Duration::from_secs(60));
    let cancelled_at = Instant::now();
    slurm("scancel", &[&task0]);
    let report = running
        .result(Duration::from_secs(120))
        .unwrap_or_else(|e| panic!("{e}\nnotes:\n{}", notes.text()));
    let recovered = notes
        .when("DependencyNeverSatisfied")
        .unwrap_or_else(|| panic!("the recovery is noted:\n{}", notes.text()));
    eprintln!(
        "scancel {task0}; the finish step submitted again {:.1} s later, the job done {:.1} s later; notes:\n{}",
        (recovered - cancelled_at).as_secs_f64(),
        cancelled_at.elapsed().as_secs_f64(),
        notes.text()
    );
    let finished = probe.finished_text().expect("the finish step ran");
    assert!(finished.contains("failed []"), "{finished}");
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    // Task 0's marker was there: nothing is run again.
    assert_eq!(report.retried, 0, "{}", notes.text());
    let text = notes.text();
    assert!(
        text.contains(&format!(
            "can never start (PENDING DependencyNeverSatisfied: {task0} ended CANCELLED), though every task has its done marker; the finish step is submitted again without the dependency"
        )),
        "{text}"
    );
}

#[test]
fn a_finish_job_held_past_the_stuck_bound_is_an_error_naming_it_and_its_reason() {
    if !slurm_running() {
        return;
    }
    let _turn = one_at_a_time();
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().to_owned();
    let work = ScriptWork::new(&dir, 2);
    work.gate(0);
    let notes = Notes::default();
    let what = what("held-finish");
    let config = ExecutorConfig {
        stuck_timeout: Duration::from_secs(3),
        ..config(&dir, Some(1))
    };
    let mut running = Running::start(work, config, &what, &notes);
    let probe = ScriptWork::new(&dir, 2);
    probe.holding(0, Duration::from_secs(60));
    // The array and its finish job are both submitted; the array cannot
    // end while task 0 holds, so the finish job is held before it can run.
    let ids = jobs_named(&format!("lightstage-{what}"));
    let [_array, finish] = &ids[..] else {
        panic!("expected an array and a finish job: {ids:?}");
    };
    slurm("scontrol", &["hold", finish]);
    probe.release(0);
    let released = Instant::now();
    let e = running
        .result(Duration::from_secs(60))
        .expect_err("a held finish job fails the job");
    let text = causes(&e);
    eprintln!(
        "failed {:.1} s after the release: {text}",
        released.elapsed().as_secs_f64()
    );
    assert!(
        text.contains(&format!(
            "slurm job {finish} (the finish step) has been PENDING (JobHeldAdmin) for"
        )) && text.contains("past the bound of 3 s (--stuck-timeout)"),
        "{text}"
    );
    // What was submitted is cancelled, and the error says so.
    let JobError::Scancelled {
        source,
        ids: cancelled,
        ..
    } = &e
    else {
        panic!("{e:?}");
    };
    assert!(matches!(**source, JobError::Stuck { .. }), "{source:?}");
    assert!(cancelled.contains(finish.as_str()), "{cancelled}");
    wait_gone(&ids, Duration::from_secs(30));
    assert!(probe.finished_text().is_none());
}

#[test]
fn a_task_that_never_ends_is_an_error_after_the_stall_bound() {
    if !slurm_running() {
        return;
    }
    let _turn = one_at_a_time();
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().to_owned();
    let work = ScriptWork::new(&dir, 1);
    // Never released: task 0 runs until it is cancelled.
    work.gate(0);
    let notes = Notes::default();
    let what = what("stalled-task");
    let config = ExecutorConfig {
        stall_timeout: Duration::from_secs(3),
        ..config(&dir, None)
    };
    let mut running = Running::start(work, config, &what, &notes);
    let probe = ScriptWork::new(&dir, 1);
    let task0 = probe.holding(0, Duration::from_secs(60));
    let ids = jobs_named(&format!("lightstage-{what}"));
    let e = running
        .result(Duration::from_secs(60))
        .expect_err("a task that never ends fails the job");
    let text = causes(&e);
    eprintln!("{text}");
    let array = task0.split('_').next().unwrap();
    assert!(
        text.contains(&format!(
            "slurm job {array} (the task array): nothing changed for"
        )) && text.contains("past the bound of 3 s (--stall-timeout)")
            && text.contains(&format!("{task0} RUNNING")),
        "{text}"
    );
    // The task holding at its gate is cancelled with the rest.
    wait_gone(&ids, Duration::from_secs(30));
}
