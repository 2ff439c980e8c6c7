//! The local executor: the tasks on a bounded pool of threads in this
//! process, each retried in place up to `--max-attempts`, then the finish
//! step.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use super::{ExecutorConfig, FailedTask, JobError, JobProgress, JobReport, TaskWork, causes};

pub(crate) fn run(
    work: &dyn TaskWork,
    args: &ExecutorConfig,
    what: &str,
    cancel: &AtomicBool,
    progress: &mut dyn JobProgress,
) -> Result<JobReport, JobError> {
    let started = Instant::now();
    let tasks = work.tasks();
    let threads = args
        .max_parallel
        .map(|n| n as usize)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, tasks.max(1));
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let retried = AtomicUsize::new(0);
    let failed: Mutex<Vec<FailedTask>> = Mutex::new(Vec::new());
    let progress = Mutex::new(progress);
    let report = |running: usize| {
        if let Ok(mut p) = progress.lock() {
            let f = failed.lock().map_or(0, |f| f.len());
            p.update(
                done.load(Ordering::SeqCst),
                running,
                f + retried.load(Ordering::SeqCst),
            );
        }
    };
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                loop {
                    if cancel.load(Ordering::SeqCst) {
                        return;
                    }
                    let task = next.fetch_add(1, Ordering::SeqCst);
                    if task >= tasks {
                        return;
                    }
                    report(threads);
                    let mut attempt = 0;
                    loop {
                        attempt += 1;
                        match work.run(task) {
                            Ok(()) => {
                                done.fetch_add(1, Ordering::SeqCst);
                                break;
                            }
                            Err(e) if attempt < args.max_attempts => {
                                retried.fetch_add(1, Ordering::SeqCst);
                                if let Ok(mut p) = progress.lock() {
                                    p.note(&format!(
                                        "{} (task {task}) attempt {attempt} failed: {}; retrying",
                                        work.label(task),
                                        causes(&*e)
                                    ));
                                }
                            }
                            Err(e) => {
                                if let Ok(mut f) = failed.lock() {
                                    f.push(FailedTask {
                                        task,
                                        attempts: attempt,
                                        reason: causes(&*e),
                                    });
                                }
                                break;
                            }
                        }
                    }
                    report(threads);
                }
            });
        }
    });
    if let Ok(mut p) = progress.lock() {
        p.finish();
    }
    if cancel.load(Ordering::SeqCst) {
        return Err(JobError::Cancelled {
            what: what.to_owned(),
            done: done.load(Ordering::SeqCst),
            tasks,
        });
    }
    let mut failed = failed.into_inner().unwrap_or_default();
    failed.sort_by_key(|f| f.task);
    let failed_tasks: Vec<usize> = failed.iter().map(|f| f.task).collect();
    work.finish(&failed_tasks)?;
    Ok(JobReport {
        failed,
        retried: retried.into_inner(),
        wall: started.elapsed(),
    })
}
