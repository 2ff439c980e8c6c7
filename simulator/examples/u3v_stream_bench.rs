//! Stream assembly throughput of the U3V driver on full-size dome frames
//! (2668 x 4096 BayerRG8), against a plain copy of the same bytes measured in
//! the same run. Control goes to the simulated camera; the stream pipe
//! replays prebuilt transfers, so what is timed is the driver's assembly
//! (classification, copies into pool buffers, trailer checks, counters).
//!
//! A third measurement runs the same assembly while another thread writes
//! and reads back Gain through the control handle once per delivered frame
//! (a change per frame is the most a capture plan asks): the handles share
//! no lock, so only CPU contention may slow the stream.
//!
//! `cargo run --release -p lightstage-simulator --example u3v_stream_bench`
//! (`-- --quick`: 10 frames x 1 run, a check of `docs/regen-figures.sh`).
//! The last line, `BENCH_JSON {...}` (bench `u3v_stream`), carries the
//! figures for that script.

use std::sync::mpsc::{self, Sender};
use std::thread;
use std::time::Instant;

use lightstage_drivers::camera::{CameraControl, CameraStream, Feature, FeatureValue};
use lightstage_drivers::u3v::stream::{self, Leader, PayloadStatus, Trailer};
use lightstage_drivers::u3v::{
    Channel, TransportError, U3vCamera, U3vConfig, U3vStream, UsbStreamPipe, UsbTransport,
};
use lightstage_simulator::u3v_camera::{SimU3vCamera, SimU3vConfig};

const WIDTH: u32 = 2668;
const HEIGHT: u32 = 4096;
const FRAMES: u64 = 60;
const RUNS: usize = 5;

/// The machine-readable summary line `docs/regen-figures.sh` collects.
fn summary_line(setup: &str, figures: &[(&str, f64, &str)]) -> String {
    lightstage_plot::bench::summary_line("u3v_stream", setup, figures)
}

struct Replay {
    payload: Vec<u8>,
    transfer_size: usize,
    block_id: u64,
    /// 0 = leader, 1..=k = payload transfers, k+1 = trailer.
    step: usize,
    frames_left: u64,
}

impl Replay {
    fn transfers(&self) -> usize {
        self.payload.len().div_ceil(self.transfer_size)
    }
}

impl UsbStreamPipe for Replay {
    fn read_transfer(&mut self, buf: &mut [u8], t: u32) -> Result<usize, TransportError> {
        if self.frames_left == 0 {
            return Err(TransportError::Timeout {
                channel: Channel::Stream,
                timeout_ms: t,
            });
        }
        let k = self.transfers();
        let n = if self.step == 0 {
            let l = Leader {
                size: 52,
                block_id: self.block_id,
                payload_type: stream::PAYLOAD_TYPE_IMAGE,
                timestamp: self.block_id,
                pixel_format: 0x0108_0009,
                width: WIDTH,
                height: HEIGHT,
                x_offset: 0,
                y_offset: 0,
                x_padding: 0,
            };
            buf[..52].copy_from_slice(&stream::encode_leader(&l));
            52
        } else if self.step <= k {
            let at = (self.step - 1) * self.transfer_size;
            let end = (at + self.transfer_size).min(self.payload.len());
            buf[..end - at].copy_from_slice(&self.payload[at..end]);
            end - at
        } else {
            let mut t = Vec::with_capacity(32);
            stream::encode_trailer(
                &Trailer {
                    size: 32,
                    block_id: self.block_id,
                    status: PayloadStatus::SUCCESS,
                    valid_payload_size: self.payload.len() as u64,
                    size_y: Some(HEIGHT),
                    chunk_layout_id: None,
                },
                &mut t,
            );
            buf[..32].copy_from_slice(&t);
            32
        };
        self.step += 1;
        if self.step > k + 1 {
            self.step = 0;
            self.block_id += 1;
            self.frames_left -= 1;
        }
        Ok(n)
    }
    fn clear_halt(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Pulls `frames` frames, telling `per_frame` after each; returns frames
/// per second.
fn assemble(cam: &mut U3vStream<Replay>, frames: u64, per_frame: Option<&Sender<()>>) -> f64 {
    cam.pipe_mut().frames_left = frames;
    let t0 = Instant::now();
    for _ in 0..frames {
        let f = cam.next_frame(10_000).expect("frame");
        assert!(f.status.is_complete(), "{:?}", f.status);
        cam.requeue(f);
        if let Some(tx) = per_frame {
            tx.send(()).expect("control thread");
        }
    }
    frames as f64 / t0.elapsed().as_secs_f64()
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (frames, runs) = if quick { (10, 1) } else { (FRAMES, RUNS) };
    let sim = SimU3vConfig {
        width: WIDTH,
        height: HEIGHT,
        ..SimU3vConfig::default()
    };
    let (control, _) = SimU3vCamera::new(sim, None).into_pipes();
    let replay = Replay {
        payload: (0..(WIDTH * HEIGHT) as usize).map(|i| i as u8).collect(),
        transfer_size: 0,
        block_id: 1,
        step: 0,
        frames_left: 0,
    };
    let (mut ctl, mut cam) =
        U3vCamera::open((control, replay), U3vConfig::default()).expect("bootstrap");
    ctl.set_feature(
        Feature::TriggerMode,
        FeatureValue::Enumeration("Off".into()),
    )
    .expect("trigger mode");
    cam.start(&mut ctl).expect("start");
    let si = ctl.sirm().expect("sirm");
    let transfer_size = si.payload_transfer_size as usize;
    cam.pipe_mut().transfer_size = transfer_size;
    let frame_bytes = (WIDTH * HEIGHT) as f64;

    let mut driver_fps = Vec::new();
    let mut copy_fps = Vec::new();
    let mut shared_fps = Vec::new();
    let mut gain_writes = 0u64;
    let mut sink = vec![0u8; (WIDTH * HEIGHT) as usize];
    for _ in 0..runs {
        driver_fps.push(assemble(&mut cam, frames, None));

        // The same with Gain written and read back on another thread.
        let (tx, rx) = mpsc::channel::<()>();
        let writer = thread::spawn(move || {
            let mut writes = 0u64;
            for () in rx {
                let gain = FeatureValue::Float((writes % 25) as f64);
                ctl.set_feature(Feature::Gain, gain.clone()).expect("gain");
                assert_eq!(ctl.feature(Feature::Gain).expect("gain"), gain);
                writes += 1;
            }
            (ctl, writes)
        });
        shared_fps.push(assemble(&mut cam, frames, Some(&tx)));
        drop(tx);
        let (back, writes) = writer.join().expect("control thread");
        ctl = back;
        gain_writes += writes;

        // Baseline: one copy of the same bytes, transfer by transfer, into a
        // frame-sized buffer: what the replayed pipe costs with no driver.
        let payload = cam.pipe_mut().payload.clone();
        let t0 = Instant::now();
        for _ in 0..frames {
            for (i, chunk) in payload.chunks(transfer_size).enumerate() {
                let at = i * transfer_size;
                sink[at..at + chunk.len()].copy_from_slice(chunk);
            }
            std::hint::black_box(&sink);
        }
        copy_fps.push(frames as f64 / t0.elapsed().as_secs_f64());
    }
    let d = median(driver_fps);
    let c = median(copy_fps);
    let sh = median(shared_fps);
    println!(
        "frame {WIDTH}x{HEIGHT} BayerRG8 ({:.1} MB), transfers of {transfer_size} B, {frames} frames x {runs} runs",
        frame_bytes / 1e6
    );
    println!(
        "driver assembly: median {d:.0} frames/s ({:.2} GB/s)",
        d * frame_bytes / 1e9
    );
    println!(
        "copy baseline:   median {c:.0} frames/s ({:.2} GB/s)",
        c * frame_bytes / 1e9
    );
    println!("ratio driver/copy: {:.2}", d / c);
    println!(
        "driver assembly with a Gain write+read-back per frame on another thread: median {sh:.0} frames/s, ratio to alone {:.2} ({gain_writes} writes, all read back equal)",
        sh / d
    );
    println!(
        "dome need per camera: 90 frames/s ({:.2} GB/s)",
        90.0 * frame_bytes / 1e9
    );
    let s = cam.stats();
    println!(
        "stats: completed {} failed {} underruns {}",
        s.completed, s.failed, s.underruns
    );
    let gb = |fps: f64| fps * frame_bytes / 1e9;
    println!(
        "{}",
        summary_line(
            &format!(
                "{WIDTH}x{HEIGHT} BayerRG8 frames ({:.1} MB), transfers of {transfer_size} B, \
                 replayed on the stream pipe; medians of {runs} runs of {frames} frames; \
                 {gain_writes} Gain writes, all read back equal; host-side assembly only, not USB",
                frame_bytes / 1e6
            ),
            &[
                ("driver assembly", d, "frames/s"),
                ("driver assembly, bytes", gb(d), "GB/s"),
                ("plain copy of the same bytes", c, "frames/s"),
                ("plain copy, bytes", gb(c), "GB/s"),
                ("ratio driver / copy", d / c, "x"),
                (
                    "driver assembly with a Gain write + read-back per frame on another thread",
                    sh,
                    "frames/s"
                ),
                ("ratio with Gain thread / alone", sh / d, "x"),
                ("frames failed", s.failed as f64, "frames"),
            ]
        )
    );
}
