//! A Group-5 take from all 140 cameras with the simulator rendering what
//! the LED controllers latched: every frame on disk is, byte for byte, the
//! image of its step's lights (sensor noise included, seeded per camera and
//! trigger), and the image of the wrong step's lights differs measurably.

use lightstage_capture::{RunControl, RunOptions, plan_take, rig::Rig, run_take};
use lightstage_drivers::camera::PixelFormat as WireFormat;
use lightstage_drivers::led::protocol::level_code;
use lightstage_patterns::Plan;
use lightstage_schemas::{DomeCalibration, PatternKind, SimDomeSpec, StepKind, TakeState};
use lightstage_simulator::render::CI_SCALE;
use lightstage_simulator::render::service::CameraFrame;
use lightstage_take::TakeReader;
use lightstage_tests::session;

#[test]
fn every_rendered_frame_is_the_image_of_its_steps_lights() {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut rig =
        Rig::open_sim_rendered(&dome, CI_SCALE, 3_000_000, true, 7).expect("the dome opens");
    let data = tempfile::tempdir().unwrap();
    let config = session(PatternKind::Group, 5, 10.0, None);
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

    let plan = Plan::new(&rig.calibration, &config).unwrap();
    let steps: Vec<_> = plan.steps().collect();
    let sim = rig.sim().unwrap();
    let service = sim.lock().unwrap().render_service().cloned().unwrap();
    assert_eq!(service.stats().latch_timeouts, 0);
    let take = TakeReader::open(std::path::Path::new(&status.take)).unwrap();
    let lit = |k: usize| -> Vec<(u32, u16)> {
        let mut v: Vec<(u32, u16)> = steps[k]
            .lights
            .iter()
            .zip(&steps[k].levels)
            .map(|(l, v)| (*l, level_code(*v)))
            .filter(|(_, c)| *c > 0)
            .collect();
        v.sort_unstable();
        v
    };
    let mut on_disk = vec![0u8; 42 * 64];
    let mut differing = 0u64;
    let mut compared = 0u64;
    // Every 7th camera: 20 cameras x 900 frames re-rendered.
    for cam in take.manifest.cameras.iter().copied().step_by(7) {
        let file = take.camera(cam).unwrap();
        let c = rig.calibration.camera(cam).unwrap();
        for (k, step) in steps.iter().enumerate() {
            file.read_frame(step.frame, &mut on_disk).unwrap();
            let frame = CameraFrame {
                trigger: step.frame,
                device_time_ns: 0,
                width: c.width,
                height: c.height,
                pixel_format: WireFormat(c.pixel_format.pfnc_code()),
                exposure_us: f64::from(config.exposure_us),
                gain_db: f64::from(config.gain_db),
            };
            let expected = service.expose_lights(cam, &lit(k), &frame).unwrap();
            assert_eq!(on_disk, expected, "camera {cam} frame {}", step.frame);
            // The next pattern frame's lights, at this trigger's noise.
            if step.kind == StepKind::Pattern && k + 1 < steps.len() {
                let wrong = if steps[k + 1].kind == StepKind::Pattern {
                    k + 1
                } else {
                    k + 2
                };
                if wrong < steps.len() {
                    let other = service.expose_lights(cam, &lit(wrong), &frame).unwrap();
                    let diff: u64 = other
                        .iter()
                        .zip(&on_disk)
                        .map(|(a, b)| u64::from(a.abs_diff(*b)))
                        .sum();
                    compared += 1;
                    if diff > 0 {
                        differing += 1;
                    }
                }
            }
        }
    }
    // The image of the next group's lights differs from the frame on disk
    // (same noise, other lights) unless the camera sees neither group.
    eprintln!("wrong-pattern renders differing: {differing} of {compared}");
    assert!(
        differing * 100 >= compared * 99,
        "{differing} of {compared}"
    );
}
