//! The writer threads: frames from the camera threads onto disk.
//!
//! A camera thread hands over the very buffer its driver assembled the
//! frame in; a writer makes one positioned write of it (pixels, then the
//! index record) and sends the buffer back to that camera's pool. No
//! user-space copy is made: [`WriteJob::frame`]'s buffer is the one `pwrite`
//! reads. The journal hears about a frame only after its write returned.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Sender, SyncSender};
use std::thread::JoinHandle;
use std::time::Duration;

use lightstage_drivers::camera::Frame;
use lightstage_drivers::thread::{SpawnError, spawn_with};
use lightstage_schemas::CameraFrameStatus;

use super::camera_loop::{CameraLoop, camera_loop};
use super::frames::{FrameReport, Runners, WriteJob, thread_cpu_ns};
use super::journal::{Journal, Settle};
use super::{Fault, Previews, RunOptions};
use lightstage_take::{CameraFile, FrameIndex, TakeError, TakeWriter};

/// Everything [`Writers::start`] needs.
#[derive(Debug)]
pub struct WriterSetup {
    /// One frame file per camera, in camera-index order.
    pub files: Vec<Arc<CameraFile>>,
    pub threads: usize,
    /// Jobs queued per writer before a camera thread blocks.
    pub queue_len: usize,
    pub reports: Sender<FrameReport>,
    /// Where each camera's buffers go back, in camera-index order.
    pub returns: Vec<Sender<Frame>>,
    /// The first write error of each writer (a full disk, a dead disk).
    pub disk_errors: Sender<String>,
    pub bytes_written: Arc<AtomicU64>,
    pub frames_ok: Arc<AtomicU64>,
    /// Each writer thread adds its CPU time when it ends.
    pub cpu_ns: Arc<AtomicU64>,
}

/// The running writer threads.
#[derive(Debug)]
pub struct Writers {
    senders: Vec<SyncSender<WriteJob>>,
    threads: Vec<JoinHandle<()>>,
}

impl Writers {
    /// Starts the writer threads; if one cannot start, those started are
    /// stopped and joined again and the reason comes back.
    pub fn start(setup: WriterSetup) -> Result<Self, String> {
        let returns = Arc::new(setup.returns);
        let mut senders = Vec::new();
        let mut threads = Vec::new();
        for w in 0..setup.threads.max(1) {
            let (tx, rx) = mpsc::sync_channel::<WriteJob>(setup.queue_len.max(1));
            senders.push(tx);
            let files = setup.files.clone();
            let returns = Arc::clone(&returns);
            let reports = setup.reports.clone();
            let disk_errors = setup.disk_errors.clone();
            let bytes_written = Arc::clone(&setup.bytes_written);
            let frames_ok = Arc::clone(&setup.frames_ok);
            let cpu_ns = Arc::clone(&setup.cpu_ns);
            let started = std::thread::Builder::new()
                .name(format!("writer-{w}"))
                .spawn(move || {
                    let mut w = WriterLoop {
                        files,
                        returns,
                        reports,
                        disk_errors,
                        bytes_written,
                        frames_ok,
                        failed: false,
                        pending: std::collections::BTreeMap::new(),
                    };
                    loop {
                        match rx.try_recv() {
                            Ok(job) => w.add(job),
                            Err(mpsc::TryRecvError::Empty) => {
                                // Caught up: nothing waits in a batch.
                                w.flush_all();
                                match rx.recv() {
                                    Ok(job) => w.add(job),
                                    Err(_) => break,
                                }
                            }
                            Err(mpsc::TryRecvError::Disconnected) => break,
                        }
                    }
                    w.flush_all();
                    cpu_ns.fetch_add(thread_cpu_ns(), Ordering::Relaxed);
                });
            match started {
                Ok(t) => threads.push(t),
                Err(e) => {
                    Self { senders, threads }.join();
                    return Err(format!("cannot start writer thread {w}: {e}"));
                }
            }
        }
        Ok(Self { senders, threads })
    }

    /// The queue camera `camera_index` feeds (cameras are spread evenly).
    pub fn sender(&self, camera_index: usize) -> SyncSender<WriteJob> {
        self.senders[camera_index % self.senders.len()].clone()
    }

    /// Closes the queues and waits for every queued frame to be written.
    pub fn join(self) {
        drop(self.senders);
        for t in self.threads {
            let _ = t.join();
        }
    }
}

/// Most frames of one camera written in one system call.
pub const MAX_BATCH_FRAMES: usize = 32;

struct WriterLoop {
    files: Vec<Arc<CameraFile>>,
    returns: Arc<Vec<Sender<Frame>>>,
    reports: Sender<FrameReport>,
    disk_errors: Sender<String>,
    bytes_written: Arc<AtomicU64>,
    frames_ok: Arc<AtomicU64>,
    failed: bool,
    /// Consecutive frames of a camera waiting for one vectored write; only
    /// while the queue is not empty (a writer that keeps up writes each
    /// frame as it comes).
    pending: std::collections::BTreeMap<usize, Vec<WriteJob>>,
}

impl WriterLoop {
    fn add(&mut self, job: WriteJob) {
        let k = job.camera_index;
        let contiguous = self
            .pending
            .get(&k)
            .and_then(|b| b.last())
            .is_none_or(|last| last.slot + 1 == job.slot);
        if !contiguous {
            self.flush(k);
        }
        let batch = self.pending.entry(k).or_default();
        batch.push(job);
        if batch.len() >= MAX_BATCH_FRAMES {
            self.flush(k);
        }
    }

    fn flush_all(&mut self) {
        let cameras: Vec<usize> = self.pending.keys().copied().collect();
        for k in cameras {
            self.flush(k);
        }
    }

    fn flush(&mut self, k: usize) {
        let Some(batch) = self.pending.remove(&k) else {
            return;
        };
        if batch.is_empty() {
            return;
        }
        // After a write error nothing more is written (the take is
        // ending); the buffers still go back.
        let written = !self.failed && {
            match write_batch(&self.files[k], &batch) {
                Ok(bytes) => {
                    self.bytes_written.fetch_add(bytes, Ordering::Relaxed);
                    true
                }
                Err(e) => {
                    self.failed = true;
                    let _ = self.disk_errors.send(e);
                    false
                }
            }
        };
        for job in batch {
            let status = if written {
                if job.status == CameraFrameStatus::Ok {
                    self.frames_ok.fetch_add(1, Ordering::Relaxed);
                }
                job.status
            } else {
                CameraFrameStatus::Missing
            };
            let _ = self.reports.send(FrameReport {
                camera: job.camera,
                frame: job.slot,
                status,
            });
            let _ = self.returns[job.camera_index].send(job.frame);
        }
    }
}

fn write_batch(file: &CameraFile, batch: &[WriteJob]) -> Result<u64, String> {
    let len = file.frame_bytes() as usize;
    let entries: Vec<FrameIndex> = batch
        .iter()
        .map(|j| FrameIndex {
            frame: j.slot,
            ..j.index
        })
        .collect();
    // A short frame is kept as far as it goes (its status says so); the
    // take pads it with zeros in the same write, so nothing is copied.
    let pixels: Vec<&[u8]> = batch
        .iter()
        .map(|j| {
            let image = j.frame.image();
            &image[..image.len().min(len)]
        })
        .collect();
    let written = if let ([entry], [pixels]) = (&entries[..], &pixels[..]) {
        // A writer that keeps up writes one whole frame at a time.
        file.write_frame(entry, pixels)
    } else {
        file.write_frames(&entries, &pixels)
    };
    written
        .map(|()| (len * batch.len()) as u64)
        .map_err(|e| e.to_string())
}

/// A part's cameras from stream to journal: one thread per camera, the
/// writer threads, and the step journal they report to. The single-host
/// capture and a capture node run the same ingest.
pub(crate) struct Ingest {
    threads: Vec<JoinHandle<()>>,
    writers: Option<Writers>,
    reports: mpsc::Receiver<FrameReport>,
    faults: mpsc::Receiver<Fault>,
    disk: mpsc::Receiver<String>,

    bytes_written: Arc<AtomicU64>,
    /// CPU time of the camera and writer threads, added as each ends.
    cpu_ns: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    /// Software-timed: each camera thread's trigger queue.
    ticks: Vec<Sender<u64>>,
    pub(crate) journal: Journal,
    reserve_released: bool,
    /// The journal takes no more (the disk and its reserve are full).
    dead: bool,
    /// Why a camera or its thread could not start: the take fails before
    /// the first trigger.
    pub(crate) start_fault: Option<Fault>,
}

/// What [`Ingest::start`] needs.
pub(crate) struct IngestSetup<'a> {
    pub(crate) runners: Runners,
    pub(crate) writer: &'a TakeWriter,
    pub(crate) buffers: usize,
    pub(crate) frames: u64,
    pub(crate) period_ns: u64,
    pub(crate) options: &'a RunOptions,
    pub(crate) previews: Arc<Previews>,
}

/// The cameras come back when the writers cannot start.
pub(crate) type StartFailure = (String, Runners);

impl Ingest {
    /// Starts the writers, then each camera's acquisition and thread.
    pub(crate) fn start(setup: IngestSetup<'_>) -> Result<Self, StartFailure> {
        let IngestSetup {
            runners,
            writer,
            buffers,
            frames,
            period_ns,
            options,
            previews,
        } = setup;
        let cameras: Vec<u32> = runners.iter().map(|(id, _)| *id).collect();
        let (report_tx, reports) = mpsc::channel::<FrameReport>();
        let (fault_tx, faults) = mpsc::channel::<Fault>();
        let (disk_tx, disk) = mpsc::channel::<String>();
        let frames_ok = Arc::new(AtomicU64::new(0));
        let bytes_written = Arc::new(AtomicU64::new(0));
        let cpu_ns = Arc::new(AtomicU64::new(0));
        let files: Vec<Arc<CameraFile>> = cameras
            .iter()
            .filter_map(|id| writer.camera_handle(*id).ok())
            .collect();
        let (return_txs, return_rxs): (Vec<_>, Vec<_>) =
            (0..cameras.len()).map(|_| mpsc::channel::<Frame>()).unzip();
        let writers = match Writers::start(WriterSetup {
            files,
            threads: options.writer_threads.max(1),
            queue_len: buffers * cameras.len(),
            reports: report_tx.clone(),
            returns: return_txs,
            disk_errors: disk_tx,
            bytes_written: Arc::clone(&bytes_written),
            frames_ok: Arc::clone(&frames_ok),
            cpu_ns: Arc::clone(&cpu_ns),
        }) {
            Ok(w) => w,
            Err(e) => return Err((e, runners)),
        };
        let mut ingest = Self {
            threads: Vec::new(),
            writers: Some(writers),
            reports,
            faults,
            disk,
            bytes_written,
            cpu_ns,
            stop: Arc::new(AtomicBool::new(false)),
            ticks: Vec::new(),
            journal: Journal::new(cameras),
            reserve_released: false,
            dead: false,
            start_fault: None,
        };
        let mut start_errors = Vec::new();
        let mut runners = runners.into_iter();
        for (k, ((id, mut runner), returns)) in runners.by_ref().zip(return_rxs).enumerate() {
            if let Err(e) = runner.start() {
                start_errors.push(format!("camera {id}: {e}"));
            }
            let ticks = options.software_trigger.then(|| {
                let (tx, rx) = mpsc::channel::<u64>();
                ingest.ticks.push(tx);
                rx
            });
            let job = CameraLoop {
                id,
                camera_index: k,
                runner,
                returns,
                write_tx: writers_ref(&ingest.writers).sender(k),
                report_tx: report_tx.clone(),
                fault_tx: fault_tx.clone(),
                stop: Arc::clone(&ingest.stop),
                cpu_ns: Arc::clone(&ingest.cpu_ns),
                frames,
                period_ns,
                preview: options.preview_interval,
                previews: Arc::clone(&previews),
                ticks,
            };
            match spawn_with(format!("camera-{id}"), job, camera_loop) {
                Ok(t) => ingest.threads.push(t),
                Err(SpawnError { mut value, error }) => {
                    // The take cannot record this camera: it fails before
                    // the first trigger, and no further camera is started.
                    let _ = value.runner.stop();
                    ingest.start_fault = Some(Fault::Host(format!(
                        "cannot start a thread for camera {id}: {error}"
                    )));
                    break;
                }
            }
        }
        // Cameras left unstarted by a failed thread stop streaming.
        for (_, mut runner) in runners {
            let _ = runner.stop();
        }
        if ingest.start_fault.is_none()
            && let Some(e) = start_errors.first()
        {
            ingest.start_fault = Some(Fault::Camera {
                camera: 0,
                message: e.clone(),
            });
        }
        Ok(ingest)
    }

    /// A camera or disk fault the threads reported, if any.
    pub(crate) fn fault(&self) -> Option<Fault> {
        if let Ok(f) = self.faults.try_recv() {
            return Some(f);
        }
        self.disk.try_recv().ok().map(Fault::Disk)
    }

    /// Software-timed: every camera thread triggers `frame`.
    pub(crate) fn expose(&self, frame: u64) {
        for t in &self.ticks {
            let _ = t.send(frame);
        }
    }

    /// No further software-timed frame fires.
    pub(crate) fn stop_exposing(&mut self) {
        self.ticks.clear();
    }

    /// Takes the frame reports in; `wait` blocks up to 5 ms for the first
    /// (once nothing else paces the loop, so a backlog costs no CPU).
    pub(crate) fn receive(&mut self, wait: bool) {
        if wait {
            match self.reports.recv_timeout(Duration::from_millis(5)) {
                Ok(r) => self.journal.report(r),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    std::thread::sleep(Duration::from_millis(5))
                }
            }
        }
        while let Ok(r) = self.reports.try_recv() {
            self.journal.report(r);
        }
    }

    /// The disk is full: the journal lines of the frames already written,
    /// and how the take ended, go into the space set aside.
    pub(crate) fn disk_full(&mut self, writer: &mut TakeWriter) {
        if !self.reserve_released {
            writer.release_journal_reserve();
            self.reserve_released = true;
        }
    }

    /// Journals the settled steps below `limit` (see [`Journal::flush`]).
    /// Once even the reserve is gone the journal takes no more: the take
    /// ends with what reached the disk rather than waiting.
    pub(crate) fn journal_steps(
        &mut self,
        writer: &mut TakeWriter,
        plan_t_ns: impl Fn(u64) -> u64,
        patterns: &mut std::collections::VecDeque<(u64, u32)>,
        trigger_t_ns: &std::collections::BTreeMap<u64, (u64, lightstage_schemas::TimeSource)>,
        settle: Settle,
        limit: u64,
    ) -> Result<(), TakeError> {
        if self.dead {
            return Ok(());
        }
        let flushed = self
            .journal
            .flush(writer, plan_t_ns, patterns, trigger_t_ns, settle, limit);
        if flushed.is_err() {
            self.dead = self.reserve_released;
        }
        flushed
    }

    pub(crate) fn is_dead(&self) -> bool {
        self.dead
    }

    /// CPU time of the camera and writer threads that have ended (all of
    /// them after [`Ingest::finish`]).
    pub(crate) fn cpu_ns(&self) -> u64 {
        self.cpu_ns.load(Ordering::Relaxed)
    }

    pub(crate) fn bytes_written(&self) -> u64 {
        self.bytes_written.load(Ordering::Relaxed)
    }

    /// Stops every camera and waits for the frames in flight to be
    /// written; the counters and the journal stay readable.
    pub(crate) fn finish(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.ticks.clear();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        if let Some(w) = self.writers.take() {
            w.join();
        }
    }
}

fn writers_ref(w: &Option<Writers>) -> &Writers {
    w.as_ref().expect("the writers run until finish")
}
