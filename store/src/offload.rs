//! Offload: finished takes (or a node's parts) pushed to object storage in
//! the background, one at a time, while the next take captures
//! (`--offload s3://BUCKET/PREFIX`, `docs/storage.md`).
//!
//! The capture threads never wait on it: a take's end only appends its id
//! to the queue. The upload itself is behind [`Uploader`] (the object-store
//! push with its bandwidth cap), so the queue, its bounds and its status are
//! tested without a bucket.

use std::collections::VecDeque;
use std::fmt;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::push::{PushOptions, PushProgress, push_take_to};
use crate::{Bucket, S3Url, StoreError};
use lightstage_schemas::nodes::OFFLOAD_HISTORY;
use lightstage_schemas::{OffloadOutcome, OffloadProgress, OffloadStatus};

/// The most takes waiting at once. A host that ends takes faster than it
/// can push them refuses more (and says so) rather than growing without
/// bound; the take itself is unaffected and can be pushed later.
pub const MAX_QUEUED: usize = 1024;

/// One take (or part) to push.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OffloadJob {
    pub take_id: String,
    /// The take's directory on this host.
    pub dir: PathBuf,
    /// A node's part name; `None` for a controller's or a plain take.
    pub part: Option<String>,
}

/// What one upload did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct UploadReport {
    pub bytes_sent: u64,
    pub objects: u64,
    pub finalized: bool,
}

/// `progress(sent, total)` in bytes, called as an upload goes.
pub type UploadProgress = Arc<dyn Fn(u64, u64) + Send + Sync>;

/// Pushes one take, reporting through `progress` as bytes go out.
pub trait Uploader: Send + Sync + fmt::Debug {
    /// `s3://BUCKET/PREFIX`.
    fn target(&self) -> String;
    /// Bytes per second, when capped.
    fn rate_limit_bytes_per_s(&self) -> Option<u64>;
    fn upload(&self, job: &OffloadJob, progress: UploadProgress) -> Result<UploadReport, String>;
}

#[derive(Debug, Default)]
struct Queue {
    waiting: VecDeque<OffloadJob>,
    active: Option<OffloadProgress>,
    finished: VecDeque<OffloadOutcome>,
    stopping: bool,
}

/// Called on the worker thread with each outcome, once it is recorded.
pub type OnFinished = Arc<dyn Fn(&OffloadOutcome) + Send + Sync>;

struct Shared {
    queue: Mutex<Queue>,
    /// Signalled when a job is queued, finishes, or the worker must stop.
    changed: Condvar,
    on_finished: Mutex<Option<OnFinished>>,
}

impl fmt::Debug for Shared {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Shared")
            .field("queue", &self.queue)
            .finish_non_exhaustive()
    }
}

fn lock(m: &Mutex<Queue>) -> MutexGuard<'_, Queue> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The queue and its one worker thread; dropping it lets the current
/// upload finish and stops the worker (what is still queued is reported
/// and left for a later push, which resumes).
#[derive(Debug)]
pub struct Offloader {
    shared: Arc<Shared>,
    uploader: Arc<dyn Uploader>,
    worker: Option<std::thread::JoinHandle<()>>,
}

/// Why a job was not queued.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EnqueueError {
    #[error(
        "offload: {MAX_QUEUED} takes are already waiting; take {0} is not queued (push it later with `lightstage take push`)"
    )]
    Full(String),
    #[error("offload: stopping; take {0} is not queued")]
    Stopping(String),
}

impl Offloader {
    pub fn start(uploader: Arc<dyn Uploader>) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            queue: Mutex::new(Queue::default()),
            changed: Condvar::new(),
            on_finished: Mutex::new(None),
        });
        let worker = {
            let shared = Arc::clone(&shared);
            let uploader = Arc::clone(&uploader);
            std::thread::Builder::new()
                .name("offload".into())
                .spawn(move || work(shared, uploader.as_ref()))?
        };
        Ok(Self {
            shared,
            uploader,
            worker: Some(worker),
        })
    }

    /// Calls `hook` after every upload from now on, with its outcome (e.g.
    /// to run disk retention once a take is in the bucket). It runs on the
    /// worker thread, so the next upload waits for it: keep it short.
    pub fn set_on_finished(&self, hook: OnFinished) {
        *self
            .shared
            .on_finished
            .lock()
            .unwrap_or_else(|p| p.into_inner()) = Some(hook);
    }

    /// Queues `job` behind the others; never blocks on an upload.
    pub fn enqueue(&self, job: OffloadJob) -> Result<(), EnqueueError> {
        let mut q = lock(&self.shared.queue);
        if q.stopping {
            return Err(EnqueueError::Stopping(job.take_id));
        }
        if q.waiting.len() >= MAX_QUEUED {
            return Err(EnqueueError::Full(job.take_id));
        }
        q.waiting.push_back(job);
        self.shared.changed.notify_all();
        Ok(())
    }

    pub fn status(&self) -> OffloadStatus {
        let q = lock(&self.shared.queue);
        OffloadStatus {
            target: self.uploader.target(),
            rate_limit_bytes_per_s: self.uploader.rate_limit_bytes_per_s(),
            queued: q.waiting.iter().map(|j| j.take_id.clone()).collect(),
            active: q.active.clone(),
            finished: q.finished.iter().cloned().collect(),
        }
    }

    /// Waits until `take_id` has finished uploading (its latest outcome)
    /// or `timeout` passes (`None`).
    pub fn wait_for(&self, take_id: &str, timeout: Duration) -> Option<OffloadOutcome> {
        let deadline = Instant::now() + timeout;
        let mut q = lock(&self.shared.queue);
        loop {
            let pending = q.waiting.iter().any(|j| j.take_id == take_id)
                || q.active.as_ref().is_some_and(|a| a.take_id == take_id);
            if !pending && let Some(o) = q.finished.iter().rev().find(|o| o.take_id == take_id) {
                return Some(o.clone());
            }
            let now = Instant::now();
            if now >= deadline || (!pending && q.stopping) {
                return None;
            }
            q = self
                .shared
                .changed
                .wait_timeout(q, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }
}

impl Drop for Offloader {
    fn drop(&mut self) {
        let left = {
            let mut q = lock(&self.shared.queue);
            q.stopping = true;
            self.shared.changed.notify_all();
            q.waiting.len()
        };
        if left > 0 {
            eprintln!(
                "offload: stopping with {left} take(s) not pushed; `lightstage take push` resumes them"
            );
        }
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// The worker: the oldest job, uploaded, recorded; until told to stop.
fn work(shared: Arc<Shared>, uploader: &dyn Uploader) {
    loop {
        let job = {
            let mut q = lock(&shared.queue);
            loop {
                if q.stopping {
                    return;
                }
                if let Some(job) = q.waiting.pop_front() {
                    q.active = Some(OffloadProgress {
                        take_id: job.take_id.clone(),
                        bytes_sent: 0,
                        bytes_total: 0,
                    });
                    shared.changed.notify_all();
                    break job;
                }
                q = shared.changed.wait(q).unwrap_or_else(|p| p.into_inner());
            }
        };
        let started = Instant::now();
        let to_status = Arc::clone(&shared);
        let progress: UploadProgress = Arc::new(move |sent, total| {
            if let Some(a) = lock(&to_status.queue).active.as_mut() {
                a.bytes_sent = sent;
                a.bytes_total = total;
            }
        });
        let result = uploader.upload(&job, Arc::clone(&progress));
        let outcome = outcome_of(&job, result, started.elapsed());
        match &outcome.error {
            None => eprintln!(
                "offload: take {} pushed to {} ({} objects, {} bytes sent{})",
                job.take_id,
                uploader.target(),
                outcome.objects,
                outcome.bytes_sent,
                if outcome.finalized {
                    ", objects.json written"
                } else {
                    ""
                }
            ),
            Some(e) => eprintln!("offload: take {} failed: {e}", job.take_id),
        }
        {
            let mut q = lock(&shared.queue);
            q.active = None;
            if q.finished.len() >= OFFLOAD_HISTORY {
                q.finished.pop_front();
            }
            q.finished.push_back(outcome.clone());
            shared.changed.notify_all();
        }
        let hook = shared
            .on_finished
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone();
        if let Some(hook) = hook {
            hook(&outcome);
        }
    }
}

fn outcome_of(
    job: &OffloadJob,
    result: Result<UploadReport, String>,
    elapsed: Duration,
) -> OffloadOutcome {
    let duration_ns = u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX);
    match result {
        Ok(r) => OffloadOutcome {
            take_id: job.take_id.clone(),
            ok: true,
            bytes_sent: r.bytes_sent,
            objects: r.objects,
            duration_ns,
            error: None,
            finalized: r.finalized,
        },
        Err(e) => OffloadOutcome {
            take_id: job.take_id.clone(),
            ok: false,
            bytes_sent: 0,
            objects: 0,
            duration_ns,
            error: Some(e),
            finalized: false,
        },
    }
}

/// The object-store push ([`crate::push`]) as an [`Uploader`]:
/// one bucket client for every take, the bandwidth cap on every push.
#[derive(Debug)]
pub struct S3Uploader {
    target: S3Url,
    bucket: Bucket,
    rate_limit_bytes_per_s: Option<u64>,
}

impl S3Uploader {
    /// Parses `target` (`s3://BUCKET/PREFIX`), builds the client from the
    /// environment and checks the bucket answers with these credentials
    /// (before any take depends on it).
    pub fn connect(target: &str, rate_limit_bytes_per_s: Option<u64>) -> Result<Self, StoreError> {
        let target = S3Url::parse(target)?;
        let bucket = Bucket::from_env(&target.bucket)?;
        bucket.preflight(&target.prefix)?;
        Ok(Self {
            target,
            bucket,
            rate_limit_bytes_per_s,
        })
    }
}

impl Uploader for S3Uploader {
    fn target(&self) -> String {
        self.target.to_string()
    }

    fn rate_limit_bytes_per_s(&self) -> Option<u64> {
        self.rate_limit_bytes_per_s
    }

    fn upload(&self, job: &OffloadJob, progress: UploadProgress) -> Result<UploadReport, String> {
        let report = Arc::clone(&progress);
        let opts = PushOptions {
            part: job.part.clone(),
            rate_limit_bytes_per_s: self.rate_limit_bytes_per_s,
            progress: Some(Arc::new(move |p: &PushProgress| {
                report(p.bytes_sent + p.bytes_verified, p.bytes_total);
            })),
            ..PushOptions::default()
        };
        let summary =
            push_take_to(&self.bucket, &job.dir, &self.target, &opts).map_err(|e| e.to_string())?;
        progress(summary.bytes_total, summary.bytes_total);
        Ok(UploadReport {
            bytes_sent: summary.bytes_sent,
            objects: summary.objects,
            finalized: summary.finalized,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;

    /// An uploader that waits for the test's word per job, so the queue's
    /// states are observed, not raced.
    #[derive(Debug)]
    struct Gate {
        go: Mutex<mpsc::Receiver<Result<UploadReport, String>>>,
    }

    impl Uploader for Gate {
        fn target(&self) -> String {
            "s3://b/p".into()
        }
        fn rate_limit_bytes_per_s(&self) -> Option<u64> {
            Some(1000)
        }
        fn upload(
            &self,
            _job: &OffloadJob,
            progress: UploadProgress,
        ) -> Result<UploadReport, String> {
            progress(5, 10);
            self.go.lock().unwrap().recv().unwrap()
        }
    }

    fn job(id: &str) -> OffloadJob {
        OffloadJob {
            take_id: id.into(),
            dir: PathBuf::from("/nowhere").join(id),
            part: Some("node-1".into()),
        }
    }

    #[test]
    fn jobs_run_in_order_one_at_a_time_and_their_outcomes_are_kept() {
        let (tx, rx) = mpsc::channel();
        let off = Offloader::start(Arc::new(Gate { go: Mutex::new(rx) })).unwrap();
        off.enqueue(job("a")).unwrap();
        off.enqueue(job("b")).unwrap();
        // `a` is taken first; `b` waits behind it.
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let s = off.status();
            if s.active.as_ref().is_some_and(|a| a.bytes_sent == 5) {
                assert_eq!(s.active.as_ref().unwrap().take_id, "a");
                assert_eq!(s.queued, vec!["b".to_string()]);
                break;
            }
            assert!(Instant::now() < deadline, "{s:?}");
            std::thread::yield_now();
        }
        tx.send(Ok(UploadReport {
            bytes_sent: 10,
            objects: 3,
            finalized: true,
        }))
        .unwrap();
        let a = off.wait_for("a", Duration::from_secs(10)).unwrap();
        assert!(a.ok && a.finalized && a.objects == 3, "{a:?}");
        tx.send(Err("bucket gone".into())).unwrap();
        let b = off.wait_for("b", Duration::from_secs(10)).unwrap();
        assert!(!b.ok);
        assert_eq!(b.error.as_deref(), Some("bucket gone"));
        let s = off.status();
        assert_eq!(s.target, "s3://b/p");
        assert_eq!(s.rate_limit_bytes_per_s, Some(1000));
        assert!(s.queued.is_empty() && s.active.is_none());
        assert_eq!(
            s.finished
                .iter()
                .map(|o| o.take_id.as_str())
                .collect::<Vec<_>>(),
            ["a", "b"]
        );
        // Unknown takes are not waited for forever.
        assert!(off.wait_for("zzz", Duration::from_millis(1)).is_none());
    }

    #[test]
    fn each_outcome_reaches_the_hook_once_it_is_recorded() {
        let (tx, rx) = mpsc::channel();
        let off = Arc::new(Offloader::start(Arc::new(Gate { go: Mutex::new(rx) })).unwrap());
        let (heard_tx, heard) = mpsc::channel();
        let heard_tx = Mutex::new(heard_tx);
        let weak = Arc::downgrade(&off);
        off.set_on_finished(Arc::new(move |o: &OffloadOutcome| {
            // Recorded before the hook hears it: status already has it.
            let recorded = weak
                .upgrade()
                .is_some_and(|off| off.status().finished.iter().any(|f| f == o));
            heard_tx
                .lock()
                .unwrap()
                .send((o.take_id.clone(), o.ok, recorded))
                .unwrap();
        }));
        off.enqueue(job("a")).unwrap();
        tx.send(Ok(UploadReport::default())).unwrap();
        assert_eq!(
            heard.recv_timeout(Duration::from_secs(10)).unwrap(),
            ("a".to_string(), true, true)
        );
        off.enqueue(job("b")).unwrap();
        tx.send(Err("gone".into())).unwrap();
        assert_eq!(
            heard.recv_timeout(Duration::from_secs(10)).unwrap(),
            ("b".to_string(), false, true)
        );
    }

    #[test]
    fn the_queue_and_the_history_are_bounded() {
        let (tx, rx) = mpsc::channel();
        let off = Offloader::start(Arc::new(Gate { go: Mutex::new(rx) })).unwrap();
        // One job is taken by the worker (or not yet); fill the rest.
        let mut queued = 0;
        let mut refused = None;
        for i in 0..MAX_QUEUED + 2 {
            match off.enqueue(job(&format!("t{i}"))) {
                Ok(()) => queued += 1,
                Err(e) => {
                    refused = Some(e);
                    break;
                }
            }
        }
        let refused = refused.expect("the queue refused a job past its bound");
        assert!(matches!(refused, EnqueueError::Full(_)), "{refused}");
        assert!(refused.to_string().contains("lightstage take push"));
        assert!((MAX_QUEUED..=MAX_QUEUED + 1).contains(&queued));
        for _ in 0..queued {
            tx.send(Ok(UploadReport::default())).unwrap();
        }
        let last = format!("t{}", queued - 1);
        assert!(off.wait_for(&last, Duration::from_secs(30)).is_some());
        assert_eq!(off.status().finished.len(), OFFLOAD_HISTORY);
    }
}
