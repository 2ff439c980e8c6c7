//! Progress on stderr, the same for every long command: a bar on a
//! terminal, else a `progress {json}` line at most every second (logs and
//! scripts read those).

use std::time::{Duration, Instant};

/// A bar of `len` `unit`s drawn on stderr, or a hidden one when `hidden`.
pub(crate) fn stderr_bar(len: u64, unit: &str, hidden: bool) -> indicatif::ProgressBar {
    let bar = if hidden {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::with_draw_target(Some(len), indicatif::ProgressDrawTarget::stderr())
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {unit} {{msg}}"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}

pub(crate) fn stderr_is_terminal() -> bool {
    std::io::IsTerminal::is_terminal(&std::io::stderr())
}

/// Lets a line through at most once a second.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct EverySecond(Option<Instant>);

impl EverySecond {
    pub(crate) fn due(&mut self) -> bool {
        let due = self.0.is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
        if due {
            self.0 = Some(Instant::now());
        }
        due
    }
}

/// A batch job's progress (`export`, `olat --all-cameras`).
pub(crate) struct JobBar {
    bar: indicatif::ProgressBar,
    interactive: bool,
    lines: EverySecond,
    what: String,
}

impl JobBar {
    pub(crate) fn new(tasks: usize, what: &str) -> Self {
        let interactive = stderr_is_terminal();
        Self {
            bar: stderr_bar(tasks as u64, "tasks", !interactive),
            interactive,
            lines: EverySecond::default(),
            what: what.to_owned(),
        }
    }
}

impl lightstage_jobs::JobProgress for JobBar {
    fn update(&mut self, done: usize, running: usize, failed_attempts: usize) {
        self.bar.set_position(done as u64);
        self.bar.set_message(format!(
            "{running} running, {failed_attempts} failed attempts"
        ));
        if !self.interactive && self.lines.due() {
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

    fn note(&mut self, line: &str) {
        // Above the bar on a terminal; a plain line in a log.
        self.bar.suspend(|| eprintln!("{line}"));
    }

    fn finish(&mut self) {
        self.bar.finish_and_clear();
    }
}

/// Runs a batch job with its progress on stderr.
pub(crate) fn run_job(
    work: &dyn lightstage_jobs::TaskWork,
    exec: &super::args::ExecutorArgs,
    what: &str,
    cancel: &std::sync::atomic::AtomicBool,
) -> Result<lightstage_jobs::JobReport, lightstage_jobs::JobError> {
    let mut bar = JobBar::new(work.tasks(), what);
    let config = exec.config();
    let report = lightstage_jobs::run_job(work, &config, what, cancel, &mut bar)?;
    // One line a script (and the jobs bench) can read.
    eprintln!(
        "{what}: {} tasks on {:?} in {:.3} s, {} run again, {} given up",
        work.tasks(),
        config.executor,
        report.wall.as_secs_f64(),
        report.retried,
        report.failed.len()
    );
    Ok(report)
}
