//! `lightstage leds play`: a plan on the dome's DMX outputs in real time,
//! with no cameras. Stages: plan (limits checked before anything is sent),
//! open the outputs, play on the software frame clock, go dark, report.
//! `--packet-log` lists every data packet as it is sent.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Args, Subcommand};
use lightstage_capture::dmx::DmxOutputs;
use lightstage_capture::frame_clock::{FrameClock, FrameClockConfig, MonotonicTime, Tick};
use lightstage_patterns::Plan;
use serde_json::json;

use super::args::ScheduleArgs;

#[derive(Debug, Subcommand)]
pub(crate) enum LedsCommand {
    /// Play a plan on the dome's DMX outputs in real time (software-timed),
    /// with no cameras: the same plan `lightstage plan` prints for the same
    /// arguments. Ends dark; SIGINT or SIGTERM ends it dark at once. Prints
    /// a JSON report (frames, late frames, each output's datagrams and bytes).
    Play(PlayArgs),
}

#[derive(Debug, Args)]
pub(crate) struct PlayArgs {
    #[command(flatten)]
    pub(crate) schedule: ScheduleArgs,
    /// Write one JSON line per DMX data packet sent, in the order sent:
    /// {"frame": F, "output": K, "universe": U, "sequence": S,
    /// "keep_alive": bool, "terminated": bool}. F is the plan's frame; the
    /// dark that ends the play is frame N, one past the last played frame
    /// (sACN's stream-terminated packets have "terminated": true). K is the
    /// index in the dome's devices.led_outputs. Sync packets are not listed.
    #[arg(long)]
    pub(crate) packet_log: Option<PathBuf>,
}

pub(crate) fn run(command: &LedsCommand) -> anyhow::Result<()> {
    match command {
        LedsCommand::Play(args) => play(args),
    }
}

/// Ticks the frame clock may run ahead of the sender.
const TICK_QUEUE: usize = 4;
/// How often a wait for the next tick checks for a stop signal.
const STOP_POLL: Duration = Duration::from_millis(100);

fn play(args: &PlayArgs) -> anyhow::Result<()> {
    let (dome, plan, _) = crate::commands::plan::checked_plan(&args.schedule)?;
    // Before any datagram: a log that cannot be written sends nothing.
    let mut log = args
        .packet_log
        .as_deref()
        .map(PacketLog::create)
        .transpose()?;
    let mut outputs = DmxOutputs::open(&dome, plan.light_ids()).map_err(anyhow::Error::new)?;
    let stop = Arc::new(AtomicBool::new(false));
    let stopped_by = Arc::new(std::sync::Mutex::new(None));
    {
        let (stop, stopped_by) = (Arc::clone(&stop), Arc::clone(&stopped_by));
        crate::signals::on_stop_signal(move |name| {
            *stopped_by.lock().unwrap_or_else(|p| p.into_inner()) = Some(name);
            stop.store(true, Ordering::SeqCst);
        })?;
    }
    let started = Instant::now();
    let played = play_steps(&plan, &mut outputs, log.as_mut(), &stop);
    // Dark whatever happened, before any error is reported.
    let dark = outputs.dark();
    let (frames, late) = played?;
    if let Some(mut log) = log {
        // What the dark sent, even if it failed part-way.
        log.frame(frames, &outputs)?;
        log.finish()?;
    }
    dark.map_err(anyhow::Error::new)?;
    let seconds = started.elapsed().as_secs_f64();
    let stopped_by = *stopped_by.lock().unwrap_or_else(|p| p.into_inner());
    report(&plan, &outputs, frames, late, seconds, stopped_by)
}

/// Sends each step at its tick; (frames played, late frames).
fn play_steps(
    plan: &Plan,
    outputs: &mut DmxOutputs,
    mut log: Option<&mut PacketLog>,
    stop: &AtomicBool,
) -> anyhow::Result<(u64, u64)> {
    let fps_mhz = plan.config().fps_millihertz();
    let clock = FrameClock::start(
        MonotonicTime::new(),
        plan.frame_count(),
        move |f| lightstage_patterns::t_ns(f, fps_mhz),
        0,
        FrameClockConfig::default(),
        TICK_QUEUE,
    )
    .map_err(|e| anyhow::anyhow!("host: {e}"))?;
    let mut frames = 0;
    for step in plan.steps() {
        let Some(tick) = next_tick(&clock, stop) else {
            break;
        };
        debug_assert_eq!(tick.frame, step.frame);
        outputs
            .show(&step, tick.deadline_ns)
            .map_err(anyhow::Error::new)
            .with_context(|| format!("frame {}", step.frame))?;
        if let Some(log) = log.as_deref_mut() {
            log.frame(step.frame, outputs)?;
        }
        frames += 1;
    }
    Ok((frames, clock.counts().1))
}

/// `--packet-log FILE`: one JSON line per data packet, written as each
/// frame is sent (memory stays one buffer, however long the play).
struct PacketLog {
    path: PathBuf,
    out: BufWriter<File>,
}

impl PacketLog {
    fn create(path: &Path) -> anyhow::Result<Self> {
        let file =
            File::create(path).with_context(|| format!("--packet-log {}", path.display()))?;
        Ok(Self {
            path: path.to_owned(),
            out: BufWriter::new(file),
        })
    }

    /// The data packets every output sent for `frame`.
    fn frame(&mut self, frame: u64, outputs: &DmxOutputs) -> anyhow::Result<()> {
        for (output, packets) in outputs.last_frame() {
            for p in packets {
                let line = json!({
                    "frame": frame,
                    "output": output,
                    "universe": p.universe,
                    "sequence": p.sequence,
                    "keep_alive": p.keep_alive,
                    "terminated": p.terminated,
                });
                writeln!(self.out, "{line}")
                    .with_context(|| format!("--packet-log {}", self.path.display()))?;
            }
        }
        Ok(())
    }

    fn finish(mut self) -> anyhow::Result<()> {
        self.out
            .flush()
            .with_context(|| format!("--packet-log {}", self.path.display()))
    }
}

fn next_tick(clock: &FrameClock, stop: &AtomicBool) -> Option<Tick> {
    loop {
        if stop.load(Ordering::SeqCst) {
            return None;
        }
        match clock.ticks().recv_timeout(STOP_POLL) {
            Ok(t) => return Some(t),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return None,
        }
    }
}

fn report(
    plan: &Plan,
    outputs: &DmxOutputs,
    frames: u64,
    late: u64,
    seconds: f64,
    stopped_by: Option<&str>,
) -> anyhow::Result<()> {
    let per_output: Vec<_> = outputs
        .stats()
        .into_iter()
        .map(|(url, s)| {
            json!({
                "url": url,
                "data_packets": s.data_packets,
                "keep_alive_packets": s.keep_alive_packets,
                "sync_packets": s.sync_packets,
                "bytes": s.bytes,
                "bytes_per_frame": s.bytes as f64 / frames.max(1) as f64,
            })
        })
        .collect();
    let summary = json!({
        "frames_planned": plan.frame_count(),
        "frames_played": frames,
        "late_frames": late,
        "seconds": seconds,
        "fps_achieved": if seconds > 0.0 { frames as f64 / seconds } else { 0.0 },
        "stopped_by": stopped_by,
        "outputs": per_output,
    });
    println!("{summary}");
    Ok(())
}
