//! One thread per camera: next frame, check its trigger counter against
//! its timestamp, hand it to a writer (or a preview, when one is asked for).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::time::{Duration, Instant};

use lightstage_drivers::camera::Frame;
use lightstage_schemas::CameraFrameStatus;

use super::cameras::{CameraRunner, Geometry};
use super::frames::{FrameReport, WriteJob};
use super::{Fault, LatestFrame, Previews};
use lightstage_take::{FrameIndex, FrameSlot};

pub(crate) struct CameraLoop {
    pub(crate) id: u32,
    pub(crate) camera_index: usize,
    pub(crate) runner: Box<dyn CameraRunner>,
    pub(crate) returns: Receiver<Frame>,
    pub(crate) write_tx: SyncSender<WriteJob>,
    pub(crate) report_tx: mpsc::Sender<FrameReport>,
    pub(crate) fault_tx: mpsc::Sender<Fault>,
    pub(crate) stop: Arc<AtomicBool>,
    pub(crate) cpu_ns: Arc<std::sync::atomic::AtomicU64>,
    pub(crate) frames: u64,
    pub(crate) period_ns: u64,
    pub(crate) preview: Option<Duration>,
    pub(crate) previews: Arc<Previews>,
    /// Software-timed: the frames to trigger, in order.
    pub(crate) ticks: Option<Receiver<u64>>,
}

pub(crate) fn camera_loop(mut c: CameraLoop) {
    let mut last_counter: Option<u64> = None;
    // Device time of trigger 0 on this camera's clock, from its first frame.
    let mut epoch: Option<(u64, u64)> = None;
    let mut last_preview: Option<Instant> = None;
    let mut in_flight = 0usize;
    loop {
        while let Ok(f) = c.returns.try_recv() {
            c.runner.requeue(f);
            in_flight -= 1;
        }
        if c.stop.load(Ordering::SeqCst) {
            break;
        }
        let mut wait_ms = 50;
        if let Some(ticks) = &c.ticks {
            match ticks.recv_timeout(Duration::from_millis(50)) {
                Ok(_) => {
                    if let Err(e) = c.runner.trigger_software() {
                        let _ = c.fault_tx.send(Fault::Camera {
                            camera: c.id,
                            message: format!("software trigger: {e}"),
                        });
                        break;
                    }
                    // The frame of this trigger, or it is missing.
                    wait_ms = ((c.period_ns * 20) / 1_000_000).clamp(100, 2_000) as u32;
                }
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        let frame = match c.runner.next_frame(wait_ms) {
            Ok(Some(f)) => f,
            Ok(None) => continue,
            Err(e) => {
                let _ = c.fault_tx.send(Fault::Camera {
                    camera: c.id,
                    message: e,
                });
                break;
            }
        };
        let Some(counter) = frame.trigger_counter else {
            // No counter (its chunk was lost): place it by its timestamp. A
            // spoiled frame is a missing one; a whole frame that cannot say
            // which trigger it answers is a mismatch.
            let by_time = epoch.map(|(c0, t0): (u64, u64)| {
                let dt = frame.device_timestamp as i128 - t0 as i128;
                let steps = (dt + (c.period_ns / 2) as i128).div_euclid(c.period_ns as i128);
                (c0 as i128 + steps).max(0) as u64
            });
            let expected = by_time.unwrap_or_else(|| last_counter.map_or(0, |l| l + 1));
            let status = if frame.status.is_complete() {
                CameraFrameStatus::Mismatch
            } else {
                CameraFrameStatus::Missing
            };
            if expected < c.frames && last_counter.is_none_or(|l| expected > l) {
                last_counter = Some(expected);
                let _ = c.report_tx.send(FrameReport {
                    camera: c.id,
                    frame: expected,
                    status,
                });
            }
            c.runner.requeue(frame);
            continue;
        };
        if counter >= c.frames || last_counter.is_some_and(|l| counter <= l) {
            // Beyond the plan or going backwards: not a step of this take.
            c.runner.requeue(frame);
            continue;
        }
        last_counter = Some(counter);
        // The timestamp must agree with the counter: a camera that missed an
        // edge without counting it would otherwise shift every frame after.
        let (c0, t0) = *epoch.get_or_insert((counter, frame.device_timestamp));
        let expected_ns = t0 as i128 + (counter as i128 - c0 as i128) * c.period_ns as i128;
        let off = (frame.device_timestamp as i128 - expected_ns).abs();
        // Software-timed frames carry no hardware time base to check.
        let status = if c.ticks.is_none() && off > (c.period_ns / 2) as i128 {
            CameraFrameStatus::Mismatch
        } else if frame.status.is_complete() {
            CameraFrameStatus::Ok
        } else {
            CameraFrameStatus::Missing
        };
        let slot = match status {
            CameraFrameStatus::Ok => FrameSlot::Ok,
            CameraFrameStatus::Mismatch => FrameSlot::Mismatch,
            CameraFrameStatus::Missing => FrameSlot::Incomplete,
        };
        // A preview copy only when one was asked for, at most once per
        // interval: the only copy of frame bytes a take makes.
        if let (Some(every), true) = (c.preview, status == CameraFrameStatus::Ok)
            && last_preview.is_none_or(|t| t.elapsed() >= every)
            && c.previews.take_request(c.id)
        {
            last_preview = Some(Instant::now());
            let latest = LatestFrame {
                frame: counter,
                geometry: Geometry {
                    width: frame.width,
                    height: frame.height,
                    pixel_format: frame.pixel_format,
                },
                pixels: frame.image().to_vec(),
            };
            c.previews.leave(c.id, latest);
        }
        let index = FrameIndex {
            frame: counter,
            block_id: frame.block_id,
            device_timestamp_ns: frame.device_timestamp,
            trigger_counter: u32::try_from(counter).ok(),
            slot,
        };
        in_flight += 1;
        if c.write_tx
            .send(WriteJob {
                camera_index: c.camera_index,
                camera: c.id,
                status,
                slot: counter,
                index,
                frame,
            })
            .is_err()
        {
            break;
        }
    }
    let _ = c.runner.stop();
    c.cpu_ns
        .fetch_add(super::frames::thread_cpu_ns(), Ordering::Relaxed);
    let st = c.runner.stats();
    if std::env::var_os("LIGHTSTAGE_DEBUG").is_some() {
        eprintln!("camera {}: {st:?}", c.id);
    }
    // Frames still with the writers come back before the runner goes.
    while in_flight > 0 {
        match c.returns.recv_timeout(Duration::from_secs(5)) {
            Ok(f) => {
                c.runner.requeue(f);
                in_flight -= 1;
            }
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
        }
    }
}
