//! The fault matrix: each fault injected at the device level leaves a
//! consistent take whose state and reason say what happened, and loses no
//! frame that was written.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use lightstage_capture::{plan_take, rig::Rig};
use lightstage_schemas::{
    CameraFrameStatus, DomeCalibration, EventKind, PatternKind, SimDomeSpec, TakeState, TakeStatus,
};
use lightstage_simulator::render::CI_SCALE;
use lightstage_simulator::u3v_camera::{U3vFaults, decode_test_image_index};
use lightstage_take::{FrameSlot, TakeReader};
use lightstage_tests::{run_with_fault, session};

const CAMERAS: u32 = 6;

fn rig() -> Rig {
    let dome = DomeCalibration::simulated(&SimDomeSpec {
        cameras: CAMERAS,
        ..SimDomeSpec::default()
    });
    Rig::open_sim(&dome, CI_SCALE, 3_000_000).expect("the simulated dome opens")
}

/// Every frame the index says was written reads back as the frame of its
/// trigger, and every ok step's frames are there.
fn check_frames_readable(status: &TakeStatus) -> TakeReader {
    let take = TakeReader::open(Path::new(&status.take)).unwrap();
    let steps = take.steps().unwrap();
    every_triggered_frame_is_counted(status, &take, steps.len() as u64);
    let mut buf = vec![0u8; 42 * 64];
    for cam in &take.manifest.cameras {
        let file = take.camera(*cam).unwrap();
        for r in &steps {
            let index = file.index(r.frame).unwrap();
            if r.cameras[cam] == CameraFrameStatus::Ok {
                assert_eq!(index.slot, FrameSlot::Ok, "camera {cam} frame {}", r.frame);
            }
            if index.slot == FrameSlot::Ok {
                file.read_frame(r.frame, &mut buf).unwrap();
                assert_eq!(decode_test_image_index(&buf), Some(r.frame));
            }
        }
    }
    take
}

/// However the take ended, each triggered camera-frame is captured,
/// missing or mismatched, in the status and in `take.json`; the journal
/// holds every triggered step unless the full disk stopped it.
fn every_triggered_frame_is_counted(status: &TakeStatus, take: &TakeReader, journaled: u64) {
    let cameras = take.manifest.cameras.len() as u64;
    let counted = status.frames_captured + status.frames_missing + status.frames_mismatched;
    assert_eq!(
        counted,
        status.frames_triggered * cameras,
        "{} triggered x {cameras} cameras: {} captured, {} missing, {} mismatched",
        status.frames_triggered,
        status.frames_captured,
        status.frames_missing,
        status.frames_mismatched
    );
    let outcome = take.manifest.outcome.as_ref().expect("the take's outcome");
    assert_eq!(outcome.frames_triggered, status.frames_triggered);
    assert_eq!(
        outcome.frames_captured + outcome.frames_missing + outcome.frames_mismatched,
        counted
    );
    let disk_full = status
        .reason
        .as_deref()
        .is_some_and(|r| r.starts_with("disk"));
    if !disk_full {
        assert_eq!(journaled, status.frames_triggered, "{:?}", status.reason);
    }
}

fn lights_are_off(rig: &Rig) {
    let sim = rig.sim().unwrap();
    let sim = sim.lock().unwrap();
    for board in &sim.leds.boards {
        assert_eq!(
            board.stats().lit_outputs,
            0,
            "bus {} is still lit",
            board.bus()
        );
    }
}

fn lights_off_event(take: &TakeReader) -> (u64, bool) {
    let event = take
        .events()
        .unwrap()
        .iter()
        .find_map(|e| match e.kind {
            EventKind::LightsOff {
                latency_us,
                confirmed,
            } => Some((latency_us, confirmed)),
            _ => None,
        })
        .expect("a lights-off event");
    // The figure the closing notes quote; timing is not asserted.
    eprintln!("lights off {} us after the decision", event.0);
    event
}

#[test]
fn frames_a_camera_drops_or_spoils_are_missing_and_the_rest_are_ok() {
    let mut rig = rig();
    let faults = U3vFaults {
        drop_frames: BTreeSet::from([10, 11, 50]),
        ignore_triggers: BTreeSet::from([100]),
        trailer_status: BTreeMap::from([(120, 0xA100)]),
        short_payload: BTreeSet::from([130]),
        ..U3vFaults::default()
    };
    rig.set_sim_camera_faults(BTreeMap::from([(2, faults)]));
    let data = tempfile::tempdir().unwrap();
    let planned = plan_take(
        &rig.calibration,
        session(PatternKind::Group, 5, 2.0, None),
        data.path(),
    )
    .unwrap();
    let (_rig, status, _) = run_with_fault(rig, planned, None, |_| {});
    assert_eq!(status.state, TakeState::Complete, "{:?}", status.reason);
    assert_eq!(status.frames_missing, 6);
    assert_eq!(status.frames_mismatched, 0);
    let take = check_frames_readable(&status);
    let steps = take.steps().unwrap();
    assert_eq!(steps.len(), 180);
    for r in &steps {
        for (cam, s) in &r.cameras {
            let spoiled = *cam == 2 && [10, 11, 50, 100, 120, 130].contains(&r.frame);
            let want = if spoiled {
                CameraFrameStatus::Missing
            } else {
                CameraFrameStatus::Ok
            };
            assert_eq!(*s, want, "camera {cam} frame {}", r.frame);
        }
    }
    let file = take.camera(2).unwrap();
    assert_eq!(file.index(10).unwrap().slot, FrameSlot::NotWritten);
    assert_eq!(file.index(120).unwrap().slot, FrameSlot::Incomplete);
}

#[test]
fn trigger_pulses_that_never_fire_fail_the_take_and_keep_what_was_written() {
    let rig = rig();
    rig.sim()
        .unwrap()
        .lock()
        .unwrap()
        .sync
        .drop_pulses([90, 91]);
    let data = tempfile::tempdir().unwrap();
    let planned = plan_take(
        &rig.calibration,
        session(PatternKind::Group, 5, 3.0, None),
        data.path(),
    )
    .unwrap();
    let (rig, status, _) = run_with_fault(rig, planned, None, |_| {});
    assert_eq!(status.state, TakeState::Failed);
    let reason = status.reason.clone().unwrap();
    assert!(reason.contains("90..91 never fired"), "{reason}");
    let take = check_frames_readable(&status);
    assert_eq!(take.manifest.state, TakeState::Failed);
    let steps = take.steps().unwrap();
    assert!(steps.len() >= 90);
    assert!(
        steps[..90]
            .iter()
            .all(|r| r.cameras.values().all(|s| *s == CameraFrameStatus::Ok))
    );
    lights_are_off(&rig);
    assert!(lights_off_event(&take).1);
}

#[test]
fn a_stalled_sync_generator_fails_the_take_with_the_lights_off() {
    let rig = rig();
    let sync = rig.sim().unwrap().lock().unwrap().sync.clone();
    let data = tempfile::tempdir().unwrap();
    let planned = plan_take(
        &rig.calibration,
        session(PatternKind::Group, 5, 4.0, None),
        data.path(),
    )
    .unwrap();
    let (rig, status, _) = run_with_fault(rig, planned, Some(60), move |_| sync.set_stalled(true));
    assert_eq!(status.state, TakeState::Failed);
    assert!(
        status.reason.clone().unwrap().starts_with("sync"),
        "{:?}",
        status.reason
    );
    assert!(status.frames_triggered >= 60 && status.frames_triggered < 360);
    let take = check_frames_readable(&status);
    assert!(take.steps().unwrap().len() as u64 >= 60);
    lights_are_off(&rig);
    assert!(lights_off_event(&take).1);
}

#[test]
fn an_unplugged_led_bus_fails_the_take_and_every_other_bus_goes_dark() {
    let rig = rig();
    let sim = rig.sim().unwrap();
    let data = tempfile::tempdir().unwrap();
    let planned = plan_take(
        &rig.calibration,
        session(PatternKind::Group, 5, 4.0, None),
        data.path(),
    )
    .unwrap();
    let (rig, status, _) = run_with_fault(rig, planned, Some(60), move |_| {
        sim.lock().unwrap().leds.boards[3].unplug();
    });
    assert_eq!(status.state, TakeState::Failed);
    let reason = status.reason.clone().unwrap();
    assert!(
        reason.starts_with("led") && reason.contains("bus 3"),
        "{reason}"
    );
    let take = check_frames_readable(&status);
    let sim = rig.sim().unwrap();
    let sim = sim.lock().unwrap();
    for board in sim.leds.boards.iter().filter(|b| b.bus() != 3) {
        assert_eq!(board.stats().lit_outputs, 0, "bus {}", board.bus());
    }
    assert!(lights_off_event(&take).1);
}

#[test]
fn stop_and_abort_end_the_take_aborted_with_their_reason() {
    for (abort, reason) in [(false, "stopped on request"), (true, "aborted on request")] {
        let rig = rig();
        let data = tempfile::tempdir().unwrap();
        let planned = plan_take(
            &rig.calibration,
            session(PatternKind::Group, 5, 10.0, None),
            data.path(),
        )
        .unwrap();
        let (rig, status, _) = run_with_fault(rig, planned, Some(45), move |c| {
            if abort {
                c.request_abort();
            } else {
                c.request_stop();
            }
        });
        assert_eq!(status.state, TakeState::Aborted);
        assert_eq!(status.reason.as_deref(), Some(reason));
        assert!(status.frames_triggered < 900);
        let take = check_frames_readable(&status);
        assert_eq!(take.manifest.state, TakeState::Aborted);
        lights_are_off(&rig);
    }
}

#[test]
fn a_full_disk_fails_the_take_and_keeps_the_frames_written_before() {
    // A 96 MiB tmpfs: the take fits when planned, then a ballast file
    // leaves it almost no room while it runs.
    let mount = tempfile::tempdir().unwrap();
    let ok = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=96m", "tmpfs"])
        .arg(mount.path())
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "mounting a tmpfs needs root (CI runs as root)");
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = std::process::Command::new("umount").arg(self.0).status();
        }
    }
    let _unmount = Unmount(mount.path());
    let rig = rig();
    let planned = plan_take(
        &rig.calibration,
        session(PatternKind::Group, 5, 10.0, None),
        mount.path(),
    )
    .unwrap();
    let ballast = mount.path().join("ballast");
    let (rig, status, _) = run_with_fault(rig, planned, Some(90), move |_| {
        // Fill the disk to the last byte (the write itself ends in ENOSPC);
        // only the take's reserve is left to record how it ended.
        let free = lightstage_take::free_bytes(ballast.parent().unwrap()).unwrap();
        let _ = std::fs::write(&ballast, vec![0u8; free as usize + 4096]);
    });
    assert_eq!(status.state, TakeState::Failed, "{:?}", status.reason);
    let reason = status.reason.clone().unwrap();
    assert!(reason.starts_with("disk"), "{reason}");
    let take = check_frames_readable(&status);
    assert_eq!(take.manifest.state, TakeState::Failed);
    assert!(take.steps().unwrap().len() >= 90);
    lights_are_off(&rig);
}

#[test]
fn a_session_is_refused_while_a_device_is_gone_and_nothing_is_written() {
    use lightstage_api::service::{CaptureService, ServiceError};
    use lightstage_daemon::service::DomeService;
    let rig = rig();
    rig.sim().unwrap().lock().unwrap().leds.boards[5].unplug();
    let data = tempfile::tempdir().unwrap();
    let (service, _) = DomeService::new(rig, data.path()).unwrap();
    let err = service
        .create_session(session(PatternKind::Group, 5, 1.0, None))
        .unwrap_err();
    match err {
        ServiceError::Device { device, .. } => assert!(device.contains("led_bus 5"), "{device}"),
        other => panic!("{other:?}"),
    }
    assert!(service.takes().is_empty());
}

#[test]
fn frames_are_copied_for_previews_only_when_one_is_asked_for() {
    let rig = rig();
    let root = tempfile::tempdir().unwrap();
    let planned = plan_take(
        &rig.calibration,
        session(PatternKind::Group, 5, 2.0, None),
        root.path(),
    )
    .unwrap();
    let asked = std::sync::Mutex::new(None);
    let (_rig, status, _) = run_with_fault(rig, planned, Some(60), |control| {
        // 60 frames of six cameras went by, and not one was copied.
        let before = control.preview_copies();
        let preview = control.request_preview(3, std::time::Duration::from_secs(5));
        *asked.lock().unwrap() = Some((before, preview, control.preview_copies()));
    });
    assert_eq!(status.state, TakeState::Complete, "{:?}", status.reason);
    let (before, preview, after) = asked.into_inner().unwrap().unwrap();
    assert_eq!(before, 0);
    assert_eq!(after, 1, "one request, one copy");
    let preview = preview.expect("the camera's next frame");
    assert!(preview.frame >= 60, "frame {}", preview.frame);
    assert_eq!(
        decode_test_image_index(&preview.pixels),
        Some(preview.frame)
    );
}
