//! The acceptance take: Group-5, 10 s at 90 fps, all 140 cameras at the CI
//! scale, in real time through the production drivers. Every frame on disk
//! must be the one its step says, by the latched log and by the pixels.

use lightstage_capture::{RunControl, RunOptions, plan_take, rig::Rig, run_take};
use lightstage_patterns::Plan;
use lightstage_schemas::{CameraFrameStatus, DomeCalibration, PatternKind, SimDomeSpec, TakeState};
use lightstage_simulator::render::CI_SCALE;
use lightstage_simulator::u3v_camera::decode_test_image_index;
use lightstage_take::{FrameSlot, TakeReader};
use lightstage_tests::{expected_lit, session};

#[test]
fn a_group5_take_from_140_cameras_has_every_frame_where_its_step_says() {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut rig = Rig::open_sim(&dome, CI_SCALE, 3_000_000).expect("the simulated dome opens");
    let data = tempfile::tempdir().unwrap();
    let config = session(PatternKind::Group, 5, 10.0, None);
    let planned = plan_take(&rig.calibration, config.clone(), data.path()).expect("plans");
    assert_eq!(planned.plan.frame_count(), 900);
    let status = run_take(
        &mut rig,
        planned,
        &RunControl::default(),
        &RunOptions::default(),
        &|_| {},
    );
    assert_eq!(status.state, TakeState::Complete, "{:?}", status.reason);
    assert_eq!(status.cameras.len(), 140);
    assert_eq!(status.frames_triggered, 900);
    assert_eq!(status.frames_missing, 0);
    assert_eq!(status.frames_mismatched, 0);
    assert_eq!(status.frames_captured, 900 * 140);

    // What the controllers latched at each trigger is the plan's step.
    let plan = Plan::new(&rig.calibration, &config).unwrap();
    let sim = rig.sim().unwrap();
    let sim = sim.lock().unwrap();
    let steps: Vec<_> = plan.steps().collect();
    for step in &steps {
        assert_eq!(
            sim.leds.log.lit_at(step.frame),
            expected_lit(&step.lights, &step.levels),
            "frame {}",
            step.frame
        );
        assert!(
            sim.leds.log.underruns_at(step.frame).is_empty(),
            "frame {}",
            step.frame
        );
    }

    // The journal has one record per step, with the plan's pattern, all ok.
    let take = TakeReader::open(std::path::Path::new(&status.take)).unwrap();
    assert_eq!(take.manifest.state, TakeState::Complete);
    let records = take.steps().unwrap();
    assert_eq!(records.len(), 900);
    for (r, step) in records.iter().zip(&steps) {
        assert_eq!(r.frame, step.frame);
        assert_eq!(r.pattern, step.pattern);
        assert_eq!(r.cameras.len(), 140);
        assert!(
            r.cameras.values().all(|s| *s == CameraFrameStatus::Ok),
            "{r:?}"
        );
    }

    // Every camera's frame f was exposed at trigger f (the test image
    // carries its trigger index) and its index record says so.
    let mut frame = vec![0u8; (42 * 64) as usize];
    for cam in &take.manifest.cameras {
        let file = take.camera(*cam).unwrap();
        assert_eq!(file.frame_bytes(), 42 * 64);
        for f in 0..900u64 {
            file.read_frame(f, &mut frame).unwrap();
            assert_eq!(
                decode_test_image_index(&frame),
                Some(f),
                "camera {cam} frame {f}"
            );
            let index = file.index(f).unwrap();
            assert_eq!(index.slot, FrameSlot::Ok);
            assert_eq!(index.trigger_counter, Some(f as u32));
        }
    }
    // Under 2 GB on disk.
    assert!(status.bytes_written < 2_000_000_000);
}
