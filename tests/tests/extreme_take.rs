//! Extreme length: a planned 24-hour take at 1000 fps (86.4 M frames) runs
//! through the production capture pipeline on the simulated dome, paced by
//! a stepped sync generator (no real time), for a long stretch. It is then
//! stopped as an operator stops it, and its journal reads back step for
//! step: frame, exact integer time, pattern and lights, every camera's
//! status through the compact `steps.jsonl` of schema version 4.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lightstage_capture::{
    RunControl, RunOptions, TakeLayout, camera_frame_bytes, plan_take_as,
    rig::{MAX_CAMERA_BUFFERS, Rig},
    run_take,
};
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, LimitsChecked, PatternKind, SimDomeSpec, TakeState,
};
use lightstage_simulator::dome::SimDome;
use lightstage_simulator::render::CI_SCALE;
use lightstage_take::TakeReader;
use lightstage_tests::{expected_lit, session};

/// Frames stepped through the pipeline; `LIGHTSTAGE_EXTREME_FRAMES` sets
/// another stretch.
const STRETCH_FRAMES: u64 = 100_000;
/// Most pulses per step call: under the buffers a camera's stream holds
/// (2 cameras at the CI scale get the most), so a burst of triggers never runs its pool dry. The test also
/// never fires past the steps every controller's ring holds, and waits for
/// every frame fired to be written before the next burst.
const CHUNK: u64 = MAX_CAMERA_BUFFERS as u64 - 5;
const CAMERAS: u32 = 2;

fn stretch() -> u64 {
    std::env::var("LIGHTSTAGE_EXTREME_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(STRETCH_FRAMES)
}

/// Waits (polling the published status, up to `timeout`) until `done`.
fn wait_status(
    control: &RunControl,
    timeout: Duration,
    what: &str,
    done: impl Fn(&lightstage_schemas::TakeStatus) -> bool,
) {
    let deadline = Instant::now() + timeout;
    loop {
        if control.status().is_some_and(|s| done(&s)) {
            return;
        }
        assert!(Instant::now() < deadline, "{what}: {:?}", control.status());
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Waits (polling the boards, up to `timeout`) until every controller
/// holds steps past `frame`; returns how many steps all of them hold.
fn wait_loaded(sim: &Mutex<SimDome>, control: &RunControl, frame: u64, timeout: Duration) -> u64 {
    let deadline = Instant::now() + timeout;
    loop {
        let loaded = {
            let sim = sim.lock().unwrap();
            sim.leds
                .boards
                .iter()
                .map(|b| b.stats().loaded_until)
                .min()
                .unwrap_or(0)
        };
        if loaded > frame {
            return loaded;
        }
        assert!(
            Instant::now() < deadline,
            "the rings hold {loaded} steps, waiting for frame {frame}: {:?} {:?}",
            control.status(),
            sim.lock()
                .unwrap()
                .leds
                .boards
                .iter()
                .map(|b| b.stats())
                .collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_micros(200));
    }
}

#[test]
fn a_day_at_1000_fps_steps_through_the_pipeline_and_its_journal_round_trips() {
    let stretch = stretch();
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        cameras: CAMERAS,
        ..SimDomeSpec::default()
    });
    let mut rig = Rig::open_sim_stepped(&dome, CI_SCALE, 3_000_000).expect("the dome opens");
    let data = tempfile::tempdir().unwrap();
    let mut config = session(PatternKind::Group, 5, 86_400.0, None);
    config.fps = 1000.0;
    config.exposure_us = 500;
    // The pixels of 86.4 M frames do not fit this disk: they are dropped
    // once written (the journal and index are kept), and the disk check is
    // for the journals only.
    let layout = TakeLayout {
        soak_discard_frames: true,
        ..TakeLayout::default()
    };
    let planned = plan_take_as(&rig.calibration, config.clone(), data.path(), &layout)
        .expect("a day at 1000 fps plans");
    let plan = planned.plan.clone();
    assert_eq!(plan.frame_count(), 86_400_000);
    assert_eq!(planned.summary.limits_checked, LimitsChecked::Bound);
    // The disk the take would need, in closed form.
    let per_frame: u64 = rig
        .calibration
        .cameras
        .iter()
        .map(|c| camera_frame_bytes(c) + lightstage_take::INDEX_RECORD_BYTES)
        .sum();
    assert_eq!(planned.bytes_planned, per_frame * 86_400_000);

    let pixels_per_frame: u64 = rig.calibration.cameras.iter().map(camera_frame_bytes).sum();
    let sync = rig.sim().unwrap().lock().unwrap().sync.clone();
    let control = Arc::new(RunControl::default());
    let options = RunOptions {
        progress_interval: Duration::from_millis(1),
        preview_interval: None,
        ..RunOptions::default()
    };
    let sim = rig.sim().unwrap();
    let mut expected = plan.steps();
    let status = std::thread::scope(|s| {
        let run = s.spawn(|| run_take(&mut rig, planned, &control, &options, &|_| {}));
        // The first pulse fires once the take is armed and started.
        wait_status(&control, Duration::from_secs(60), "capturing", |st| {
            st.state == TakeState::Capturing
        });
        let started = Instant::now();
        let mut fired = 0;
        while fired == 0 {
            fired = sync.step(1);
            assert!(
                started.elapsed() < Duration::from_secs(30),
                "no pulse fires"
            );
            std::thread::yield_now();
        }
        // Frames whose latched levels are checked.
        let mut checked = 0;
        while fired < stretch {
            // Never past what the LED upload has put in every ring: the
            // bus's pace, not the wall clock's.
            if let Some(st) = control.status() {
                assert_eq!(
                    st.state,
                    TakeState::Capturing,
                    "at {fired}: {:?}",
                    st.reason
                );
            }
            let loaded = wait_loaded(&sim, &control, fired, Duration::from_secs(30));
            let n = sync.step((loaded - fired).min(CHUNK).min(stretch - fired));
            assert!(n > 0, "the generator stopped at {fired}");
            fired += n;
            wait_status(&control, Duration::from_secs(30), "frames written", |st| {
                st.frames_triggered >= fired && st.bytes_written >= fired * pixels_per_frame
            });
            // What the controllers latched is the plan's step: the last of
            // each call, and no ring ran dry at any of them.
            let sim = sim.lock().unwrap();
            let log = &sim.leds.log;
            // Boards latch in edge order: the chunk's last edge latched by
            // every bus means all of it is.
            assert!(
                log.wait_for(fired - 1, log.expected_buses(), Duration::from_secs(10)),
                "frame {} not latched",
                fired - 1
            );
            for frame in checked..fired {
                let step = expected.next().unwrap();
                assert_eq!(step.frame, frame);
                assert!(log.underruns_at(frame).is_empty(), "frame {frame}");
                if frame + 1 == fired {
                    assert_eq!(
                        log.lit_at(frame),
                        expected_lit(&step.lights, &step.levels),
                        "frame {frame}"
                    );
                }
            }
            checked = fired;
        }
        // The operator stops the take.
        control.request_stop();
        run.join().unwrap()
    });
    assert_eq!(status.state, TakeState::Aborted, "{:?}", status.reason);
    assert_eq!(status.frames_planned, 86_400_000);
    assert_eq!(status.frames_triggered, stretch);
    assert_eq!(status.frames_missing, 0, "{status:?}");
    assert_eq!(status.frames_mismatched, 0);
    assert_eq!(status.frames_captured, stretch * u64::from(CAMERAS));

    // The take reads back: one compact record per triggered step.
    let take = TakeReader::open(std::path::Path::new(&status.take)).unwrap();
    assert_eq!(
        take.manifest.schema_version,
        lightstage_schemas::SCHEMA_VERSION
    );
    assert_eq!(take.manifest.frames_planned, 86_400_000);
    assert_eq!(take.manifest.frames_journaled, stretch);
    assert_eq!(take.manifest.state, TakeState::Aborted);
    assert_eq!(take.manifest.plan.frames, 86_400_000);
    let first_line = std::fs::read_to_string(take.dir.join("steps.jsonl"))
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .to_owned();
    assert!(
        first_line.contains(&format!("\"ok\":{CAMERAS}")) && !first_line.contains("\"cameras\""),
        "compact: {first_line}"
    );
    let table = take.pattern_table().unwrap();
    let records = take.steps().unwrap();
    assert_eq!(records.len() as u64, stretch);
    let all_ok: std::collections::BTreeMap<u32, CameraFrameStatus> = take
        .manifest
        .cameras
        .iter()
        .map(|&c| (c, CameraFrameStatus::Ok))
        .collect();
    for (r, step) in records.iter().zip(plan.steps()) {
        assert_eq!(r.frame, step.frame);
        // 1000 fps: exactly one millisecond a frame, in integers.
        assert_eq!(r.t_ns, step.frame * 1_000_000, "frame {}", r.frame);
        assert_eq!(r.t_ns, step.t_ns);
        assert_eq!(r.pattern, step.pattern, "frame {}", r.frame);
        let entry = &table[r.pattern as usize];
        assert_eq!(entry.kind, step.kind);
        assert_eq!(entry.lights, step.lights, "frame {}", r.frame);
        assert_eq!(r.cameras, all_ok, "frame {}", r.frame);
    }
    let last = records.last().unwrap();
    assert_eq!(last.frame, stretch - 1);
}
