//! The writer threads: frames from the camera threads onto disk.
//!
//! A camera thread hands over the very buffer its driver assembled the
//! frame in; a writer makes one positioned write of it (pixels, then the
//! index record) and sends the buffer back to that camera's pool. No
//! user-space copy is made: [`WriteJob::frame`]'s buffer is the one `pwrite`
//! reads. The journal hears about a frame only after its write returned.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Sender, SyncSender};
use std::thread::JoinHandle;

use lightstage_drivers::camera::Frame;
use lightstage_schemas::CameraFrameStatus;

use crate::take::{CameraFile, FrameIndex};

/// What the journal hears about one camera's frame of one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameReport {
    pub camera: u32,
    pub frame: u64,
    pub status: CameraFrameStatus,
}

/// A frame on its way to a writer.
#[derive(Debug)]
pub struct WriteJob {
    /// Index of the camera in the take's camera list (and in `files`).
    pub camera_index: usize,
    pub camera: u32,
    /// What the journal hears once the frame is on disk.
    pub status: CameraFrameStatus,
    pub slot: u64,
    pub index: FrameIndex,
    pub frame: Frame,
}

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
