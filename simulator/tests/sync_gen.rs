//! The production sync driver against the simulated generator, through HID
//! reports byte for byte: commands, pulses, the clock model and each fault.

use std::sync::Arc;

use lightstage_drivers::sync::protocol::{
    AckCode, InputReport, OutputReport, REPORT_LEN, RunState, SyncConfig, error_flag, report_id,
};
use lightstage_drivers::sync::{
    DriverOptions, HidTransport, HostClock, ManualClock, MonotonicClock, SyncError, SyncGenerator,
};
use lightstage_simulator::sync_gen::{
    Pacing, SimSyncHandle, SimSyncOptions, SimSyncTransport, sim_sync_generator,
};
use lightstage_simulator::trigger::TriggerLine;

const PERIOD_NS: u32 = 11_111_111;
const LEAD_NS: u32 = 200_000;

fn config(pulse_count: u32) -> SyncConfig {
    SyncConfig {
        period_ns: PERIOD_NS,
        pulse_width_ns: 1_000_000,
        pulse_count,
        led_lead_ns: LEAD_NS,
    }
}

/// Short reply timeouts: only the fault tests ever wait them out.
fn driver_options() -> DriverOptions {
    DriverOptions {
        reply_timeout_ms: 20,
        ..DriverOptions::default()
    }
}

struct Rig {
    clock: Arc<ManualClock>,
    camera: Arc<TriggerLine>,
    led: Arc<TriggerLine>,
    device: SimSyncHandle,
    driver: SyncGenerator<SimSyncTransport>,
}

fn stepped_rig(drift_ppb: i64, offset_ns: i64) -> Rig {
    let clock = ManualClock::new(1_000_000_000);
    let camera = TriggerLine::new();
    let led = TriggerLine::new();
    let mut options = SimSyncOptions::new(Pacing::Stepped, clock.clone());
    options.drift_ppb = drift_ppb;
    options.offset_ns = offset_ns;
    options.led_line = Some(led.clone());
    let (device, transport) = sim_sync_generator(camera.clone(), options);
    let driver = SyncGenerator::new(transport, clock.clone(), driver_options());
    Rig {
        clock,
        camera,
        led,
        device,
        driver,
    }
}

#[test]
fn configure_start_count_and_stop_in_stepped_mode() {
    let mut rig = stepped_rig(0, 0);
    let cameras = rig.camera.subscribe();
    let leds = rig.led.subscribe();
    rig.driver.configure(config(0)).unwrap();
    assert_eq!(rig.driver.status().unwrap().state, RunState::Stopped);
    rig.driver.start().unwrap();
    let start_ns = rig.device.device_now_ns();
    assert_eq!(rig.device.step(10), 10);

    let triggers = rig.driver.drain_triggers().unwrap();
    assert_eq!(triggers.len(), 10);
    for (i, t) in triggers.iter().enumerate() {
        assert_eq!(t.index, i as u64);
        assert_eq!(
            t.device_time_ns,
            start_ns + i as u64 * u64::from(PERIOD_NS) + u64::from(LEAD_NS)
        );
    }
    let cam: Vec<_> = cameras.try_iter().collect();
    let led: Vec<_> = leds.try_iter().collect();
    assert_eq!(cam.len(), 10);
    assert_eq!(led.len(), 10);
    for (c, l) in cam.iter().zip(&led) {
        assert_eq!(c.index, l.index);
        assert_eq!(c.device_time_ns - l.device_time_ns, u64::from(LEAD_NS));
    }

    let status = rig.driver.status().unwrap();
    assert_eq!(status.state, RunState::Running);
    assert_eq!(status.pulse_counter, 10);
    assert_eq!(status.config, config(0));
    rig.driver.stop().unwrap();
    assert_eq!(rig.driver.status().unwrap().state, RunState::Stopped);
    assert_eq!(rig.device.step(1), 0, "a stopped generator fires nothing");

    let stats = rig.driver.stats();
    // configure, status, start, status, stop, status.
    assert_eq!(stats.reports_sent, 6);
    assert_eq!(stats.reports_received, 16);
    assert_eq!(stats.triggers_received, 10);
    assert_eq!((stats.trigger_gaps, stats.missed_pulses), (0, 0));
    assert_eq!((stats.timeouts, stats.retries), (0, 0));
}

#[test]
fn a_pulse_count_ends_the_run_by_itself() {
    let mut rig = stepped_rig(0, 0);
    rig.driver.configure(config(5)).unwrap();
    rig.driver.start().unwrap();
    assert_eq!(rig.device.step(8), 5);
    assert_eq!(rig.driver.drain_triggers().unwrap().len(), 5);
    let status = rig.driver.status().unwrap();
    assert_eq!(status.state, RunState::Finished);
    assert_eq!(status.pulse_counter, 5);
    // A finished run starts again from pulse 0.
    rig.driver.start().unwrap();
    assert_eq!(rig.device.step(1), 1);
    assert_eq!(rig.driver.drain_triggers().unwrap()[0].index, 0);
}

#[test]
fn the_real_time_generator_fires_on_its_period() {
    let clock = Arc::new(MonotonicClock::new());
    let camera = TriggerLine::new();
    let edges = camera.subscribe();
    let (device, transport) = sim_sync_generator(
        camera.clone(),
        SimSyncOptions::new(Pacing::RealTime, clock.clone()),
    );
    let mut driver = SyncGenerator::new(transport, clock, driver_options());
    let config = SyncConfig {
        period_ns: 1_000_000,
        pulse_width_ns: 100_000,
        pulse_count: 20,
        led_lead_ns: 50_000,
    };
    driver.configure(config).unwrap();
    driver.start().unwrap();
    let mut triggers = Vec::new();
    while triggers.len() < 20 {
        match driver.next_trigger(2_000).unwrap() {
            Some(t) => triggers.push(t),
            None => panic!("no trigger within 2 s after {} pulses", triggers.len()),
        }
    }
    device.join_generator();
    assert_eq!(device.state(), RunState::Finished);
    assert_eq!(
        triggers.iter().map(|t| t.index).collect::<Vec<_>>(),
        (0..20).collect::<Vec<_>>()
    );
    // Edge times come from the index, never accumulated: exact spacing.
    for pair in triggers.windows(2) {
        assert_eq!(pair[1].device_time_ns - pair[0].device_time_ns, 1_000_000);
    }
    assert_eq!(edges.try_iter().count(), 20);
    let status = driver.status().unwrap();
    assert_eq!(status.state, RunState::Finished);
    assert_eq!(status.pulse_counter, 20);
}

#[test]
fn the_clock_model_recovers_drift_and_offset_through_the_device() {
    // Device 50 ppm fast and 5 s ahead.
    let mut rig = stepped_rig(50_000, 5_000_000_000);
    for _ in 0..30 {
        rig.clock.advance_ns(1_000_000_000);
        let sample = rig.driver.sample_clock().unwrap();
        assert_eq!(sample.host_send_ns, sample.host_recv_ns);
    }
    let fit = *rig.driver.clock_model().fit().unwrap();
    assert!(
        (fit.skew_ppm() + 49.9975).abs() < 0.01,
        "{}",
        fit.skew_ppm()
    );

    rig.driver.configure(config(0)).unwrap();
    let host_at_start = rig.clock.now_ns();
    rig.driver.start().unwrap();
    rig.device.step(3);
    for t in rig.driver.drain_triggers().unwrap() {
        let host = rig.driver.device_to_host_ns(t.device_time_ns).unwrap();
        // The camera edge of pulse i is (i * period + lead) of device time
        // after the start, i.e. that much over 1 + 50 ppm of host time.
        let device_elapsed = t.index as f64 * f64::from(PERIOD_NS) + f64::from(LEAD_NS);
        let expected = host_at_start as f64 + device_elapsed / (1.0 + 50e-6);
        assert!(
            (host as f64 - expected).abs() <= 2.0,
            "pulse {}: {host} vs {expected}",
            t.index
        );
    }
    assert_eq!(rig.driver.stats().clock_samples, 30);
}

#[test]
fn missed_pulses_show_as_counted_gaps() {
    let mut rig = stepped_rig(0, 0);
    let cameras = rig.camera.subscribe();
    rig.device.drop_pulses([3, 4, 7]);
    rig.driver.configure(config(0)).unwrap();
    rig.driver.start().unwrap();
    assert_eq!(rig.device.step(10), 10);
    let seen: Vec<u64> = rig
        .driver
        .drain_triggers()
        .unwrap()
        .iter()
        .map(|t| t.index)
        .collect();
    assert_eq!(seen, vec![0, 1, 2, 5, 6, 8, 9]);
    assert_eq!(cameras.try_iter().count(), 7);
    let stats = rig.driver.stats();
    assert_eq!((stats.trigger_gaps, stats.missed_pulses), (2, 3));
    let status = rig.driver.status().unwrap();
    assert_eq!(status.pulse_counter, 10);
    assert_eq!(status.missed_pulses, 3);
    assert_ne!(status.error_flags & error_flag::MISSED_PULSE, 0);

    // A rate: every 4th pulse of a new run.
    rig.device.drop_one_in(Some(4));
    rig.driver.stop().unwrap();
    rig.driver.start().unwrap();
    rig.device.step(12);
    let seen = rig.driver.drain_triggers().unwrap();
    // Dropped: 3, 4, 7 (still listed) and 11 (the rate also hits 3 and 7).
    assert_eq!(seen.len(), 12 - 4);
    let stats = rig.driver.stats();
    // Gaps 3-4 and 7 are seen; 11 is the last pulse, so no later trigger
    // reveals it: the device counter does.
    assert_eq!((stats.trigger_gaps, stats.missed_pulses), (2 + 2, 3 + 3));
    let status = rig.driver.status().unwrap();
    assert_eq!(status.pulse_counter - seen.len() as u64, 4);
    assert_eq!(status.missed_pulses, 4);
}

#[test]
fn a_stalled_generator_is_caught_by_the_watchdog() {
    let mut rig = stepped_rig(0, 0);
    let period = u64::from(PERIOD_NS);
    rig.driver.configure(config(0)).unwrap();
    rig.driver.start().unwrap();
    rig.driver.watchdog().unwrap();
    for _ in 0..3 {
        rig.device.step(5);
        rig.clock.advance_ns(5 * period);
        rig.driver.watchdog().unwrap();
    }
    assert_eq!(rig.driver.drain_triggers().unwrap().len(), 15);
    rig.device.set_stalled(true);
    assert_eq!(rig.device.step(5), 0);
    rig.clock.advance_ns(3 * period);
    // Three silent periods are under the threshold of four.
    assert_eq!(rig.driver.watchdog().unwrap().state, RunState::Running);
    rig.clock.advance_ns(2 * period);
    let err = rig.driver.watchdog().unwrap_err();
    assert!(
        matches!(
            err,
            SyncError::Stalled {
                pulse_counter: 15,
                periods: 5,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("stalled"), "{err}");
    assert_eq!(rig.driver.stats().stalls_detected, 1);
    // The device still claims to be running: only the watchdog knows.
    assert_eq!(rig.device.state(), RunState::Running);
    assert!(rig.driver.drain_triggers().unwrap().is_empty());
}

#[test]
fn a_device_that_does_not_reply_times_out_with_a_typed_error() {
    let mut rig = stepped_rig(0, 0);
    rig.device.set_unresponsive(true);
    let err = rig.driver.configure(config(0)).unwrap_err();
    assert_eq!(
        err,
        SyncError::Timeout {
            request: "configure",
            attempts: 3,
            timeout_ms: 20
        }
    );
    assert!(
        err.to_string().contains("did not answer configure"),
        "{err}"
    );
    assert!(matches!(
        rig.driver.sample_clock(),
        Err(SyncError::Timeout {
            request: "time query",
            ..
        })
    ));
    let stats = rig.driver.stats();
    assert_eq!(stats.reports_sent, 6);
    assert_eq!(stats.timeouts, 6);
    assert_eq!(stats.retries, 4);
    assert_eq!(rig.device.state(), RunState::Unconfigured);
    // It recovers when the device does.
    rig.device.set_unresponsive(false);
    rig.driver.configure(config(0)).unwrap();
}

#[test]
fn a_lost_ack_is_retried_and_the_device_acts_once() {
    let mut rig = stepped_rig(0, 0);
    rig.driver.configure(config(0)).unwrap();
    rig.device.lose_replies(1);
    // Had the retry started the generator a second time, the device would
    // answer AlreadyRunning and this would fail.
    rig.driver.start().unwrap();
    let stats = rig.driver.stats();
    assert_eq!((stats.timeouts, stats.retries), (1, 1));
    assert_eq!(rig.device.state(), RunState::Running);
    // A genuinely new start is refused.
    let err = rig.driver.start().unwrap_err();
    assert_eq!(
        err,
        SyncError::Rejected {
            request: "start",
            code: AckCode::AlreadyRunning,
            field: None
        }
    );
}

#[test]
fn commands_out_of_order_are_rejected_by_the_device() {
    let mut rig = stepped_rig(0, 0);
    assert!(matches!(
        rig.driver.start(),
        Err(SyncError::Rejected {
            code: AckCode::NotConfigured,
            ..
        })
    ));
    rig.driver.configure(config(0)).unwrap();
    rig.driver.start().unwrap();
    let err = rig.driver.configure(config(0)).unwrap_err();
    assert!(
        matches!(
            err,
            SyncError::Rejected {
                code: AckCode::Busy,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn out_of_range_configs_are_refused_before_and_at_the_device() {
    let mut rig = stepped_rig(0, 0);
    for (bad, field) in [
        (
            SyncConfig {
                period_ns: 50_000,
                ..config(0)
            },
            "period_ns",
        ),
        (
            SyncConfig {
                pulse_width_ns: PERIOD_NS,
                ..config(0)
            },
            "pulse_width_ns",
        ),
        (
            SyncConfig {
                led_lead_ns: PERIOD_NS - 1_000_000,
                ..config(0)
            },
            "led_lead_ns",
        ),
    ] {
        let err = rig.driver.configure(bad).unwrap_err();
        assert!(matches!(err, SyncError::Config(_)), "{err}");
        assert!(err.to_string().contains(field), "{err}");
    }
    assert_eq!(
        rig.driver.stats().reports_sent,
        0,
        "nothing bad reached the device"
    );

    // The firmware checks too: bypass the driver with raw reports.
    let (_device, mut raw) = sim_sync_generator(
        TriggerLine::new(),
        SimSyncOptions::new(Pacing::Stepped, ManualClock::new(0)),
    );
    let bad = OutputReport::Configure {
        seq: 9,
        config: SyncConfig {
            pulse_width_ns: PERIOD_NS,
            ..config(0)
        },
    };
    raw.write_report(&bad.encode()).unwrap();
    assert_eq!(
        read(&mut raw),
        InputReport::Ack {
            seq: 9,
            command: report_id::CONFIGURE,
            code: AckCode::InvalidConfig,
            detail: 2
        }
    );
    let mut unknown = [0u8; REPORT_LEN];
    unknown[..3].copy_from_slice(&[0x7F, 0x05, 0x00]);
    raw.write_report(&unknown).unwrap();
    assert_eq!(
        read(&mut raw),
        InputReport::Ack {
            seq: 5,
            command: 0x7F,
            code: AckCode::UnknownReport,
            detail: 0
        }
    );
}

#[test]
fn garbage_and_stale_reports_are_counted_and_skipped() {
    let mut rig = stepped_rig(0, 0);
    rig.device.inject_input([0xEE; REPORT_LEN]);
    // A time reply nobody asked for.
    rig.device.inject_input(
        InputReport::TimeReply {
            seq: 999,
            device_time_ns: 1,
        }
        .encode(),
    );
    rig.driver.configure(config(0)).unwrap();
    let stats = rig.driver.stats();
    assert_eq!(stats.decode_errors, 1);
    assert_eq!(stats.stale_replies, 1);
    assert_eq!(stats.reports_received, 3);
}

#[test]
fn a_restart_the_host_did_not_ask_for_is_resynchronised() {
    let mut rig = stepped_rig(0, 0);
    rig.driver.configure(config(0)).unwrap();
    rig.driver.start().unwrap();
    rig.device.step(5);
    // As if the generator had been reset and restarted by someone else.
    for index in [0, 1] {
        rig.device.inject_input(
            InputReport::Trigger {
                index,
                device_time_ns: 0,
            }
            .encode(),
        );
    }
    let seen: Vec<u64> = rig
        .driver
        .drain_triggers()
        .unwrap()
        .iter()
        .map(|t| t.index)
        .collect();
    assert_eq!(seen, vec![0, 1, 2, 3, 4, 0, 1]);
    let stats = rig.driver.stats();
    assert_eq!(stats.trigger_index_resets, 1);
    assert_eq!((stats.trigger_gaps, stats.missed_pulses), (0, 0));
}

#[test]
fn a_device_clock_reset_restarts_the_clock_model() {
    let mut rig = stepped_rig(0, 1_000_000_000_000);
    for _ in 0..5 {
        rig.clock.advance_ns(1_000_000_000);
        rig.driver.sample_clock().unwrap();
    }
    assert_eq!(rig.driver.clock_model().fit().unwrap().samples_used, 5);
    // A reset device: a fresh generator whose clock starts near zero.
    let (device, transport) = sim_sync_generator(
        TriggerLine::new(),
        SimSyncOptions::new(Pacing::Stepped, rig.clock.clone()),
    );
    drop(device);
    *rig.driver.transport_mut() = transport;
    rig.driver.sample_clock().unwrap();
    assert_eq!(rig.driver.stats().clock_resets, 1);
    let fit = rig.driver.clock_model().fit().unwrap();
    assert_eq!(fit.samples_used, 1);
    let now = rig.clock.now_ns();
    assert_eq!(rig.driver.device_to_host_ns(now).unwrap(), now as i64);
}

fn read(transport: &mut SimSyncTransport) -> InputReport {
    let mut buf = [0u8; REPORT_LEN];
    let n = transport
        .read_report(&mut buf, 1_000)
        .unwrap()
        .expect("a reply");
    InputReport::decode(&buf[..n]).unwrap()
}

/// `sync-unplug@start+T` and `sync-replug@start+T`: the production driver
/// sees the cable go (every call `Disconnected`, nothing fires), the dome
/// refuses to open it while it is out, and after the replug a new handle
/// finds the device powered on and unconfigured, and it runs again.
#[test]
fn the_generator_unplugs_and_replugs_at_its_times_from_the_dome_start() {
    use lightstage_drivers::uri::DeviceUri;
    use lightstage_schemas::{DomeCalibration, SimDomeSpec};
    use lightstage_simulator::dome::{SYNC_URI, SimDome, SimDomeError};
    use lightstage_simulator::faults::SimFaults;
    use std::time::{Duration, Instant};

    let dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 16,
        cameras: 1,
        ..SimDomeSpec::default()
    });
    let faults = SimFaults::new(vec![
        "sync-unplug@start+0.3".parse().unwrap(),
        "sync-replug@start+1.2".parse().unwrap(),
    ]);
    let mut sim = SimDome::start_with_faults(&dome, 3_000_000, &faults).unwrap();
    let uri: DeviceUri = SYNC_URI.parse().unwrap();
    let clock: Arc<dyn HostClock> = Arc::new(MonotonicClock::new());
    let mut driver = SyncGenerator::new(
        sim.open_sync(&uri).unwrap(),
        clock.clone(),
        driver_options(),
    );
    driver.configure(config(0)).unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    // No trigger ever fired: the times count from the dome's start.
    let err = loop {
        match driver.status() {
            Ok(_) => assert!(Instant::now() < deadline, "never unplugged"),
            Err(e) => break e,
        }
    };
    assert!(matches!(err, SyncError::Transport(_)), "{err}");
    assert!(err.to_string().contains("disconnected"), "{err}");
    while !sim.sync.is_plugged() {
        assert!(
            matches!(sim.open_sync(&uri), Err(SimDomeError::Unplugged { .. })),
            "opened while unplugged"
        );
        assert!(Instant::now() < deadline, "never replugged");
        std::thread::yield_now();
    }
    // The old handle is dead for good; a new one reaches the device.
    assert!(driver.status().is_err(), "the old handle still works");
    let mut driver = SyncGenerator::new(sim.open_sync(&uri).unwrap(), clock, driver_options());
    assert_eq!(driver.status().unwrap().state, RunState::Unconfigured);
    driver.configure(config(3)).unwrap();
    driver.start().unwrap();
    assert!(matches!(
        sim.open_sync(&uri),
        Err(SimDomeError::Taken { .. })
    ));
}
