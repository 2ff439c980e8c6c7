//! Hardware-in-the-loop tests of the daemon against the simulated dome:
//! the capture pipeline drives the simulator through the production
//! drivers (LED buses over ptys, the sync generator and the USB3 Vision
//! cameras through their transports), and the tests compare what ended up
//! on disk with what the simulated controllers latched and the cameras
//! saw. The tests are in `tests/tests/`; this library holds their helpers.

use std::collections::BTreeMap;

use lightstage_schemas::{PatternKind, PatternSpec, SessionConfig, TakeLength};

/// A session config as `lightstage capture` builds it.
pub fn session(
    kind: PatternKind,
    k: u32,
    seconds: f64,
    cameras: Option<Vec<u32>>,
) -> SessionConfig {
    let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Seconds(seconds));
    cfg.cameras = cameras;
    cfg.exposure_us = cfg.exposure_us.min(8_000);
    cfg.photosensitivity_acknowledged = true;
    cfg
}

/// Level codes of a plan step's lit lights, as a controller latches them.
pub fn expected_lit(lights: &[u32], levels: &[f32]) -> BTreeMap<u32, u16> {
    lights
        .iter()
        .zip(levels)
        .map(|(l, v)| (*l, lightstage_drivers::led::protocol::level_code(*v)))
        .filter(|(_, code)| *code != 0)
        .collect()
}

/// Runs a take on `rig` on its own thread and calls `inject` once the take
/// has triggered at least `after_frames` frames (never, when `None`).
/// Returns the rig, the final status and every event.
pub fn run_with_fault(
    mut rig: lightstage_capture::rig::Rig,
    planned: lightstage_capture::PlannedTake,
    after_frames: Option<u64>,
    inject: impl FnOnce(&std::sync::Arc<lightstage_capture::RunControl>),
) -> (
    lightstage_capture::rig::Rig,
    lightstage_schemas::TakeStatus,
    Vec<lightstage_schemas::ProgressEvent>,
) {
    use lightstage_capture::{RunControl, RunOptions, run_take};
    use lightstage_schemas::ProgressEvent;
    let control = std::sync::Arc::new(RunControl::default());
    let (tx, rx) = std::sync::mpsc::channel::<ProgressEvent>();
    let thread_control = std::sync::Arc::clone(&control);
    let options = RunOptions {
        progress_interval: std::time::Duration::from_millis(20),
        ..RunOptions::default()
    };
    let run = std::thread::spawn(move || {
        let status = run_take(&mut rig, planned, &thread_control, &options, &|e| {
            let _ = tx.send(e);
        });
        (rig, status)
    });
    let mut events = Vec::new();
    let mut inject = Some(inject);
    for e in &rx {
        let reached = matches!(&e, ProgressEvent::Progress(s)
            if after_frames.is_some_and(|n| s.frames_triggered >= n));
        events.push(e);
        if reached && let Some(f) = inject.take() {
            f(&control);
        }
    }
    let (rig, status) = run.join().expect("the take thread does not panic");
    (rig, status, events)
}
