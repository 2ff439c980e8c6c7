//! Takes on a dome whose lights are on a DMX output (sACN or Art-Net) with
//! the simulator rendering what its fixture latched: the rig is
//! software-timed (each frame sends its universes, then the sync packet,
//! then the camera triggers), and every frame on disk is, byte for byte,
//! the image of its step's lights at the wire's 16-bit levels. Two takes in
//! a row over sACN check that the fixture counts each take's edges anew.

use lightstage_capture::dmx::patch_default;
use lightstage_capture::{RunControl, RunOptions, plan_take, rig::Rig, run_take};
use lightstage_drivers::camera::PixelFormat as WireFormat;
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, SimDomeSpec, TakeState, TakeStatus, TriggerKind,
};
use lightstage_simulator::render::CI_SCALE;
use lightstage_simulator::render::service::{CameraFrame, RenderService};
use lightstage_take::TakeReader;
use lightstage_tests::session;

fn dmx_rig(url: &str) -> Rig {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        cameras: 12,
        ..SimDomeSpec::default()
    });
    patch_default(&mut dome, url).unwrap();
    Rig::open_sim_rendered(&dome, CI_SCALE, 3_000_000, true, 11).expect("the dome opens")
}

fn take(rig: &mut Rig, data: &std::path::Path, kind: PatternKind, k: u32) -> TakeStatus {
    let mut config = session(kind, k, 2.0, None);
    config.fps = 30.0;
    let planned = plan_take(&rig.calibration, config, data).unwrap();
    run_take(
        rig,
        planned,
        &RunControl::default(),
        &RunOptions::default(),
        &|_| {},
    )
}

/// The 16-bit code the default patch puts on the wire for `level`.
fn wire_code(level: f32) -> u16 {
    (f64::from(level) * 65535.0).round() as u16
}

/// Every frame of every camera of the take against the image of its
/// step's lights; returns the frames compared.
fn check_frames(rig: &Rig, service: &RenderService, status: &TakeStatus) -> u64 {
    let take = TakeReader::open(std::path::Path::new(&status.take)).unwrap();
    let config = take.manifest.config.clone();
    let plan = Plan::new(&rig.calibration, &config).unwrap();
    let mut compared = 0;
    for cam in take.manifest.cameras.iter().copied() {
        let file = take.camera(cam).unwrap();
        let c = rig.calibration.camera(cam).unwrap();
        let mut on_disk = vec![0u8; (c.width * c.height) as usize];
        for step in plan.steps() {
            let mut lit: Vec<(u32, u16)> = step
                .lights
                .iter()
                .zip(&step.levels)
                .map(|(l, v)| (*l, wire_code(*v)))
                .filter(|(_, code)| *code > 0)
                .collect();
            lit.sort_unstable();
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
            let expected = service.expose_lights(cam, &lit, &frame).unwrap();
            assert_eq!(on_disk, expected, "camera {cam} frame {}", step.frame);
            compared += 1;
        }
    }
    compared
}

fn assert_complete_software_take(status: &TakeStatus) {
    assert_eq!(status.state, TakeState::Complete, "{:?}", status.reason);
    assert_eq!(status.trigger, Some(TriggerKind::Software));
    assert_eq!(status.frames_triggered, 60);
    assert_eq!(status.frames_missing, 0);
    assert_eq!(status.frames_mismatched, 0);
}

#[test]
fn rendered_takes_over_sacn_are_the_images_of_their_steps_take_after_take() {
    let mut rig = dmx_rig("sacn://192.0.2.9");
    // The simulator's fixture is on loopback whatever the file says.
    let url = &rig.calibration.devices.as_ref().unwrap().led_outputs[0].url;
    assert!(url.starts_with("sacn://127.0.0.1:"), "{url}");
    assert_eq!(
        rig.software_timed_because(),
        Some("the calibration names no sync generator")
    );
    let sim = rig.sim().unwrap();
    let service = sim.lock().unwrap().render_service().cloned().unwrap();
    let data = tempfile::tempdir().unwrap();
    for (kind, k) in [(PatternKind::Group, 5), (PatternKind::Olat, 1)] {
        let status = take(&mut rig, data.path(), kind, k);
        assert_complete_software_take(&status);
        assert_eq!(check_frames(&rig, &service, &status), 12 * 60);
    }
    assert_eq!(service.stats().latch_timeouts, 0);
    let sim = sim.lock().unwrap();
    let stats = sim.dmx_fixture(0).unwrap().stats();
    // Each take: a sync per frame, then the dark frame's; each ended its
    // stream, so the second counted its edges from 0 again.
    assert_eq!(stats.sync_packets, 2 * 61, "{stats:?}");
    assert_eq!(stats.streams, 2, "{stats:?}");
    assert_eq!(stats.out_of_order + stats.rejected, 0, "{stats:?}");
}

#[test]
fn a_rendered_take_over_art_net_is_the_image_of_its_steps() {
    let mut rig = dmx_rig("artnet://192.0.2.9");
    let sim = rig.sim().unwrap();
    let service = sim.lock().unwrap().render_service().cloned().unwrap();
    let data = tempfile::tempdir().unwrap();
    let status = take(&mut rig, data.path(), PatternKind::Random, 5);
    assert_complete_software_take(&status);
    assert_eq!(check_frames(&rig, &service, &status), 12 * 60);
    assert_eq!(service.stats().latch_timeouts, 0);
    // The lights are dark after the take.
    let log = service.log();
    assert!(log.lit_at(60).is_empty());
}
