//! The software-timed fallback: no sync generator; the host's frame clock
//! fires each frame, sets its LED levels (one broadcast per bus) and
//! software-triggers the cameras.

use lightstage_capture::{RunControl, RunOptions, plan_take, rig::Rig, run_take};
use lightstage_schemas::{CameraFrameStatus, DomeCalibration, PatternKind, SimDomeSpec, TakeState};
use lightstage_simulator::render::CI_SCALE;
use lightstage_simulator::u3v_camera::decode_test_image_index;
use lightstage_take::TakeReader;
use lightstage_tests::session;

#[test]
fn a_software_timed_take_sets_every_step_and_triggers_every_frame() {
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        cameras: 6,
        ..SimDomeSpec::default()
    });
    let mut rig = Rig::open_sim(&dome, CI_SCALE, 3_000_000).unwrap();
    let sim = rig.sim().unwrap();
    let received_before: Vec<u64> = sim
        .lock()
        .unwrap()
        .leds
        .boards
        .iter()
        .map(|b| b.stats().frames_received)
        .collect();
    let data = tempfile::tempdir().unwrap();
    let planned = plan_take(
        &rig.calibration,
        session(PatternKind::Group, 5, 2.0, None),
        data.path(),
    )
    .unwrap();
    let options = RunOptions {
        software_trigger: true,
        ..RunOptions::default()
    };
    let status = run_take(&mut rig, planned, &RunControl::default(), &options, &|_| {});
    assert_eq!(status.state, TakeState::Complete, "{:?}", status.reason);
    assert_eq!(status.frames_triggered, 180);
    assert_eq!(status.frames_missing, 0);
    assert_eq!(status.frames_mismatched, 0);
    assert!(status.late_frames <= 180);

    let sim = sim.lock().unwrap();
    // The sync generator never fired; every bus got a level frame per step.
    assert_eq!(sim.sync.pulse_counter(), 0);
    for (board, before) in sim.leds.boards.iter().zip(received_before) {
        let stats = board.stats();
        assert!(
            stats.frames_received - before >= 180,
            "bus {} got {} frames",
            board.bus(),
            stats.frames_received - before
        );
        assert_eq!(stats.lit_outputs, 0, "bus {} is still lit", board.bus());
    }
    let take = TakeReader::open(std::path::Path::new(&status.take)).unwrap();
    let steps = take.steps().unwrap();
    assert_eq!(steps.len(), 180);
    let mut buf = vec![0u8; 42 * 64];
    for cam in &take.manifest.cameras {
        let file = take.camera(*cam).unwrap();
        for r in &steps {
            assert_eq!(r.cameras[cam], CameraFrameStatus::Ok);
            file.read_frame(r.frame, &mut buf).unwrap();
            assert_eq!(decode_test_image_index(&buf), Some(r.frame));
        }
    }
}

/// A software-timed take that ends long before its plan does (an abort
/// here; a camera lost in the field ends it the same way): the plan walker,
/// ahead of the frame clock and blocked on a full bus channel, is released
/// when the lights go off, so the take ends instead of waiting for ever.
#[test]
fn a_software_timed_take_ended_early_returns_with_its_lights_off() {
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        cameras: 3,
        ..SimDomeSpec::default()
    });
    let mut rig = Rig::open_sim(&dome, CI_SCALE, 3_000_000).unwrap();
    let sim = rig.sim().unwrap();
    let data = tempfile::tempdir().unwrap();
    // 60 s at 90 fps: thousands of steps beyond the walker's window.
    let planned = plan_take(
        &rig.calibration,
        session(PatternKind::Group, 5, 60.0, None),
        data.path(),
    )
    .unwrap();
    let options = RunOptions {
        software_trigger: true,
        ..RunOptions::default()
    };
    let control = std::sync::Arc::new(RunControl::default());
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    let run_control = std::sync::Arc::clone(&control);
    let runner = std::thread::spawn(move || {
        let status = run_take(&mut rig, planned, &run_control, &options, &|_| {});
        let _ = done_tx.send(());
        status
    });
    let started = std::time::Instant::now();
    while control.status().is_none_or(|s| s.frames_triggered < 90) {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(30),
            "no frames"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    control.request_abort();
    let aborted = std::time::Instant::now();
    // The run's own bounds (late frames settle for 2 s) and a margin; a
    // walker still blocked never sends.
    done_rx
        .recv_timeout(std::time::Duration::from_secs(20))
        .expect("the take returned after its abort");
    let status = runner.join().unwrap();
    eprintln!("returned {:?} after the abort", aborted.elapsed());
    assert_eq!(status.state, TakeState::Aborted, "{:?}", status.reason);
    assert!(
        status.frames_triggered < 5_400,
        "{}",
        status.frames_triggered
    );
    let sim = sim.lock().unwrap();
    for board in &sim.leds.boards {
        assert_eq!(board.stats().lit_outputs, 0, "bus {} is lit", board.bus());
    }
}
