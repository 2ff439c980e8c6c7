//! The capture pipeline reaching the simulated cameras as GigE Vision
//! devices on loopback (127.0.1.N:3956), through the GigE driver: GVCP
//! control with heartbeat, GVSP streams, frames placed by block id and
//! checked against their timestamps.

use lightstage_capture::{RunControl, RunOptions, plan_take, rig::Rig, run_take};
use lightstage_patterns::Plan;
use lightstage_schemas::{CameraFrameStatus, DomeCalibration, PatternKind, SimDomeSpec, TakeState};
use lightstage_simulator::render::CI_SCALE;
use lightstage_simulator::u3v_camera::decode_test_image_index;
use lightstage_take::TakeReader;
use lightstage_tests::{expected_lit, session};

#[test]
fn a_take_over_gige_has_every_frame_where_its_step_says() {
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        cameras: 8,
        ..SimDomeSpec::default()
    });
    let mut rig = Rig::open_sim(&dome, CI_SCALE, 3_000_000).unwrap();
    rig.use_sim_gige(lightstage_simulator::gige_camera::GigeBase::DEFAULT)
        .expect("the cameras go on loopback");
    let data = tempfile::tempdir().unwrap();
    let config = session(PatternKind::Group, 5, 3.0, None);
    let planned = plan_take(&rig.calibration, config.clone(), data.path()).unwrap();
    let status = run_take(
        &mut rig,
        planned,
        &RunControl::default(),
        &RunOptions::default(),
        &|_| {},
    );
    assert_eq!(status.state, TakeState::Complete, "{:?}", status.reason);
    assert_eq!(status.frames_missing, 0);
    assert_eq!(status.frames_mismatched, 0);
    assert_eq!(status.frames_captured, 270 * 8);

    let plan = Plan::new(&rig.calibration, &config).unwrap();
    let sim = rig.sim().unwrap();
    let sim = sim.lock().unwrap();
    assert!(sim.devices().iter().any(|d| d.uri == "gige://127.0.1.8"));
    let take = TakeReader::open(std::path::Path::new(&status.take)).unwrap();
    let mut buf = vec![0u8; 42 * 64];
    for (step, record) in plan.steps().zip(take.steps().unwrap()) {
        assert_eq!(
            sim.leds.log.lit_at(step.frame),
            expected_lit(&step.lights, &step.levels)
        );
        assert!(record.cameras.values().all(|s| *s == CameraFrameStatus::Ok));
        for cam in &take.manifest.cameras {
            take.camera(*cam)
                .unwrap()
                .read_frame(step.frame, &mut buf)
                .unwrap();
            assert_eq!(
                decode_test_image_index(&buf),
                Some(step.frame),
                "camera {cam}"
            );
        }
    }
}
