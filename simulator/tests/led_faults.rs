//! Each injected LED-bus fault gives a typed error or a recovered run, and
//! is counted in the driver's statistics.

mod led_support;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use lightstage_drivers::led::protocol::{self, BROADCAST, Entry, NackCode, StepLevels, flags};
use lightstage_drivers::led::serial::{SerialOpenError, SerialTransport};
use lightstage_drivers::led::transport::TransportError;
use lightstage_drivers::led::{BusConfig, LedError, plan_buses};
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, PlanStep, SessionConfig, SimDomeSpec, TakeLength,
};
use lightstage_simulator::latched::LatchedLog;
use lightstage_simulator::led_board::{
    BoardConfig, ControllerFaults, ControllerSpec, LedBoard, SimLedDome,
};
use lightstage_simulator::trigger::{TriggerEdge, TriggerLine};

const BAUD: u32 = 3_000_000;

fn controllers(n: u8) -> Vec<ControllerSpec> {
    (1..=n)
        .map(|address| ControllerSpec {
            address,
            channels: vec![(0, Some(u32::from(address)))],
        })
        .collect()
}

fn board(config: BoardConfig, line: &TriggerLine) -> (LedBoard, Arc<LatchedLog>) {
    let log = LatchedLog::new();
    let b = LedBoard::spawn(
        0,
        controllers(8),
        config,
        line.subscribe(),
        Arc::clone(&log),
    )
    .expect("pty");
    (b, log)
}

fn with_fault(address: u8, faults: ControllerFaults) -> BoardConfig {
    BoardConfig {
        faults: BTreeMap::from([(address, faults)]),
        ..BoardConfig::default()
    }
}

#[test]
fn a_silent_controller_is_a_timeout_after_every_retry() {
    let line = TriggerLine::new();
    let silent = ControllerFaults {
        silent: true,
        ..ControllerFaults::default()
    };
    let (b, _) = board(with_fault(5, silent), &line);
    let mut bus = led_support::open(&b, BAUD);
    let err = bus.identify(5).unwrap_err();
    assert!(
        matches!(
            err,
            LedError::Timeout {
                address: 5,
                attempts: 4,
                command: protocol::cmd::IDENTIFY,
                ..
            }
        ),
        "{err}"
    );
    let s = bus.stats();
    assert_eq!((s.timeouts, s.retries), (4, 3));
    // Discovery finds the other seven.
    let found = bus.discover(1..=8).unwrap();
    assert_eq!(
        found.iter().map(|(a, _)| *a).collect::<Vec<_>>(),
        [1, 2, 3, 4, 6, 7, 8]
    );
    assert_eq!(b.stats().replies_withheld, 8);
}

#[test]
fn a_late_reply_is_retried_and_the_stale_copy_discarded() {
    let line = TriggerLine::new();
    let late = ControllerFaults {
        reply_delay_ms: 30,
        ..ControllerFaults::default()
    };
    let (b, _) = board(with_fault(5, late), &line);
    let mut bus = led_support::open(&b, BAUD);
    bus.set_config(BusConfig {
        reply_timeout_ms: 20,
        retries: 3,
    });
    let t = bus
        .status(5)
        .expect("the late reply to the same request counts");
    assert_eq!(t.ring_capacity, 256);
    assert!(
        bus.stats().timeouts >= 1 && bus.stats().retries >= 1,
        "{:?}",
        bus.stats()
    );
    // The retry's own reply turns up later and must not be taken for
    // another request's.
    let deadline = Instant::now() + Duration::from_secs(5);
    while bus.stats().stale_replies == 0 && Instant::now() < deadline {
        let id = bus.identify(6).expect("controller 6 is healthy");
        assert_eq!(id.ring_capacity, 256);
    }
    assert!(bus.stats().stale_replies >= 1, "{:?}", bus.stats());
    assert_eq!(b.stats().replies_delayed, bus.stats().retries + 1);
}

#[test]
fn corrupt_crcs_are_counted_and_recovered() {
    let line = TriggerLine::new();
    let corrupt = ControllerFaults {
        corrupt_crc_rate: 0.2,
        ..ControllerFaults::default()
    };
    let (b, _) = board(with_fault(3, corrupt), &line);
    let mut bus = led_support::open(&b, BAUD);
    bus.set_config(BusConfig {
        reply_timeout_ms: 200,
        retries: 6,
    });
    for _ in 0..100 {
        bus.status(3).expect("retries recover a corrupt reply");
    }
    let s = bus.stats();
    assert!(s.crc_errors > 5, "{s:?}");
    assert_eq!(s.crc_errors, b.stats().replies_corrupted);
    assert_eq!(s.retries, s.crc_errors);
}

#[test]
fn always_corrupt_replies_are_a_crc_error() {
    let line = TriggerLine::new();
    let corrupt = ControllerFaults {
        corrupt_crc_rate: 1.0,
        ..ControllerFaults::default()
    };
    let (b, _) = board(with_fault(3, corrupt), &line);
    let mut bus = led_support::open(&b, BAUD);
    bus.set_config(BusConfig {
        reply_timeout_ms: 200,
        retries: 2,
    });
    let err = bus.status(3).unwrap_err();
    assert!(
        matches!(
            err,
            LedError::Crc {
                address: 3,
                attempts: 3,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(bus.stats().crc_errors, 3);
}

#[test]
fn garbage_on_the_bus_is_skipped_and_counted() {
    let line = TriggerLine::new();
    let config = BoardConfig {
        garbage_rate: 0.5,
        seed: 7,
        ..BoardConfig::default()
    };
    let (b, _) = board(config, &line);
    let mut bus = led_support::open(&b, BAUD);
    bus.set_config(BusConfig {
        reply_timeout_ms: 200,
        retries: 3,
    });
    for i in 0..100u8 {
        let id = bus.identify(1 + i % 8).expect("garbage is skipped");
        assert_eq!(id.channels, 1);
    }
    let s = bus.stats();
    assert!(b.stats().garbage_bytes > 20, "{:?}", b.stats());
    assert_eq!(s.garbage_bytes, b.stats().garbage_bytes);
    assert_eq!(
        s.retries, 0,
        "garbage before a frame must not cost the frame"
    );
}

#[test]
fn unplugging_the_bus_is_a_disconnected_error() {
    let line = TriggerLine::new();
    let (mut b, _) = board(BoardConfig::default(), &line);
    let mut bus = led_support::open(&b, BAUD);
    bus.identify(1).expect("plugged in");
    b.unplug();
    let err = bus.identify(1).unwrap_err();
    assert!(
        matches!(
            err,
            LedError::Transport {
                source: TransportError::Disconnected(_),
                ..
            }
        ),
        "{err}"
    );
}

/// On two cores with 140 camera threads reading the latched log, one of
/// them is often preempted while it holds the log's lock. The controllers
/// latched into the log from their bus loop, so they waited for that
/// thread and missed their 250 ms replies (issue 27: `capture --sim
/// --render --scale 1/16` failed with "controller 40 did not answer 0x05"
/// while every board thread sat in the lock). They must latch and answer
/// as hardware does; the log catches up once the lock is free.
#[test]
fn controllers_latch_and_answer_while_the_log_is_held() {
    let line = TriggerLine::new();
    let (b, log) = board(BoardConfig::default(), &line);
    let mut bus = led_support::open(&b, BAUD);
    // The simulated dome's budget, and no retry to hide a late reply.
    bus.set_config(BusConfig {
        reply_timeout_ms: 250,
        retries: 0,
    });
    bus.arm().unwrap();
    let lit = StepLevels::Sparse(vec![Entry {
        address: 3,
        channel: 0,
        level: 2000,
    }]);
    bus.load(0, &[lit.clone(), lit.clone(), lit]).unwrap();
    assert_eq!(bus.status(1).unwrap().loaded_until, 3);

    let hold = Duration::from_secs(3);
    let released = std::sync::atomic::AtomicBool::new(false);
    let (held_tx, held_rx) = std::sync::mpsc::channel();
    std::thread::scope(|s| {
        s.spawn(|| {
            log.hold_lock_for(
                hold,
                || held_tx.send(()).unwrap(),
                || released.store(true, std::sync::atomic::Ordering::SeqCst),
            )
        });
        held_rx.recv().unwrap();
        let start = Instant::now();
        for index in 0..3u64 {
            line.fire(TriggerEdge {
                index,
                device_time_ns: index * led_support::PERIOD_NS,
            });
            // Each controller latches the edge and says so at once.
            for address in 1..=8 {
                let deadline = Instant::now() + led_support::WAIT;
                while bus.status(address).unwrap().steps_latched <= index as u32 {
                    assert!(Instant::now() < deadline, "edge {index} never latched");
                }
            }
        }
        assert!(
            !released.load(std::sync::atomic::Ordering::SeqCst),
            "the controllers answered only after the log was let go ({:?})",
            start.elapsed()
        );
        assert!(log.unrecorded() > 0, "the edges wait for the lock");
    });
    // Once free, the log has every edge, as latched.
    assert_eq!(log.lit_at(2), BTreeMap::from([(3, 2000)]));
    assert_eq!(log.unrecorded(), 0);
    assert_eq!(log.trigger_count(), 3);
    assert_eq!(bus.stats().timeouts, 0);
}

#[test]
fn a_trigger_with_an_empty_ring_is_an_underrun_fault() {
    let line = TriggerLine::new();
    let (b, log) = board(BoardConfig::default(), &line);
    let mut bus = led_support::open(&b, BAUD);
    bus.arm().unwrap();
    let lit = StepLevels::Sparse(vec![Entry {
        address: 2,
        channel: 0,
        level: 1000,
    }]);
    bus.load(0, &[lit]).unwrap();
    // The status reply proves the LOAD was processed before the edges.
    assert_eq!(bus.checked_status(1).unwrap().loaded_until, 1);
    for index in 0..2 {
        line.fire(TriggerEdge {
            index,
            device_time_ns: 0,
        });
    }
    assert!(log.wait_for(1, 1, led_support::WAIT));
    assert_eq!(log.lit_at(0), BTreeMap::from([(2, 1000)]));
    assert!(log.lit_at(1).is_empty(), "an underrun goes dark");
    assert_eq!(log.underruns_at(1).len(), 8);
    let err = bus.checked_status(2).unwrap_err();
    assert!(
        matches!(err, LedError::DeviceFault { address: 2, flags: f, .. } if f & flags::UNDERRUN != 0),
        "{err}"
    );
    assert_eq!(bus.status(2).unwrap().underruns, 1);
    assert_eq!(b.stats().underruns, 8);
}

#[test]
fn levels_above_a_set_limit_are_refused() {
    let line = TriggerLine::new();
    let (b, _) = board(BoardConfig::default(), &line);
    let mut bus = led_support::open(&b, BAUD);
    bus.set_limit(4, 0, 1000).unwrap();
    let too_bright = StepLevels::Sparse(vec![Entry {
        address: 4,
        channel: 0,
        level: 2000,
    }]);
    let err = bus.set_levels(4, too_bright).unwrap_err();
    assert!(
        matches!(
            err,
            LedError::Nack {
                address: 4,
                code: NackCode::OverLimit,
                ..
            }
        ),
        "{err}"
    );
    let err = bus.set_limit(4, 9, 1000).unwrap_err();
    assert!(
        matches!(
            err,
            LedError::Nack {
                code: NackCode::BadChannel,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(bus.stats().nacks, 2);
    // The refusal stays flagged until the next ARM.
    let err = bus.checked_status(4).unwrap_err();
    assert!(
        matches!(err, LedError::DeviceFault { address: 4, flags: f, .. } if f == flags::OVER_LIMIT),
        "{err}"
    );
    // Broadcast previews and all-off need no reply.
    bus.set_levels(BROADCAST, StepLevels::off()).unwrap();
    bus.abort().unwrap();
    bus.arm().unwrap();
    assert_eq!(bus.checked_status(4).unwrap().error_flags, 0);
}

#[test]
fn a_port_in_use_a_missing_port_and_a_bad_baud_are_named() {
    let line = TriggerLine::new();
    let (b, _) = board(BoardConfig::default(), &line);
    let path = b.path().to_str().unwrap().to_string();
    let _first = SerialTransport::open(&path, BAUD).expect("first open");
    let err = SerialTransport::open(&path, BAUD).unwrap_err();
    assert!(matches!(err, SerialOpenError::InUse { .. }), "{err}");
    assert!(err.to_string().contains(&path), "{err}");
    let err = SerialTransport::open("/dev/does-not-exist-led", BAUD).unwrap_err();
    assert!(matches!(err, SerialOpenError::NotFound { .. }), "{err}");
    assert!(err.to_string().contains("/dev/does-not-exist-led"), "{err}");
    let err = SerialTransport::open(&path, 1_234_567).unwrap_err();
    assert!(err.to_string().contains("1234567"), "{err}");
}

#[test]
fn the_board_takes_at_least_the_wire_time() {
    // 115200 baud: 86.8 us a byte. A lower bound cannot fail on a slow
    // machine, only on a board that ignores the baud rate.
    let line = TriggerLine::new();
    let config = BoardConfig {
        baud: 115_200,
        ..BoardConfig::default()
    };
    let (b, _) = board(config, &line);
    let mut bus = led_support::open(&b, 115_200);
    let start = Instant::now();
    for _ in 0..20 {
        bus.identify(1).unwrap();
    }
    let elapsed_ns = start.elapsed().as_nanos() as u64;
    let s = bus.stats();
    let wire_ns = (s.bytes_sent + s.bytes_received) * protocol::byte_time_ns(115_200);
    assert!(
        elapsed_ns >= wire_ns,
        "{elapsed_ns} ns < {wire_ns} ns on the wire"
    );
}

#[test]
fn a_whole_run_with_corrupt_replies_and_garbage_still_latches_the_plan() {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(150),
    );
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(&dome, &config).unwrap();
    let steps: Vec<PlanStep> = plan.steps().collect();
    let plans = plan_buses(&dome, &steps).unwrap();
    let line = TriggerLine::new();
    let sim = SimLedDome::start(&dome, &line, |bus| BoardConfig {
        garbage_rate: 0.2,
        seed: u64::from(bus) + 11,
        faults: (1..=58)
            .map(|a| {
                (
                    a,
                    ControllerFaults {
                        corrupt_crc_rate: 0.1,
                        ..ControllerFaults::default()
                    },
                )
            })
            .collect(),
        ..BoardConfig::default()
    })
    .unwrap();
    let results = led_support::run_plan(
        &sim,
        &line,
        plans,
        BusConfig {
            reply_timeout_ms: 200,
            retries: 8,
        },
    );
    led_support::assert_latched_equals_plan(&sim.log, &steps, dome.lights.len());
    let (crc, garbage): (u64, u64) = results
        .iter()
        .map(|(bus, _)| (bus.stats().crc_errors, bus.stats().garbage_bytes))
        .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    assert!(crc > 0 && garbage > 0, "faults were injected and counted");
    for (bus, _) in &results {
        let board = sim.board(bus.bus()).unwrap().stats();
        assert_eq!(bus.stats().crc_errors, board.replies_corrupted);
    }
}

#[test]
fn abort_mid_run_darkens_and_disarms_every_bus() {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Olat, 1),
        TakeLength::Frames(400),
    );
    config.photosensitivity_acknowledged = true;
    let steps: Vec<PlanStep> = Plan::new(&dome, &config).unwrap().steps().collect();
    let plans = plan_buses(&dome, &steps).unwrap();
    let line = TriggerLine::new();
    let sim = SimLedDome::start(&dome, &line, |_| BoardConfig::default()).unwrap();
    let jobs = plans
        .into_iter()
        .map(|plan| {
            let mut bus = led_support::open(sim.board(plan.bus).unwrap(), BAUD);
            bus.set_config(BusConfig {
                reply_timeout_ms: 500,
                retries: 3,
            });
            lightstage_drivers::led::BusJob {
                bus,
                plan,
                ring_capacity: 256,
            }
        })
        .collect();
    let upload = lightstage_drivers::led::RigUpload::start(jobs, Default::default());
    for index in 0..10 {
        upload.wait_ready(index, led_support::WAIT).unwrap();
        line.fire(TriggerEdge {
            index,
            device_time_ns: 0,
        });
    }
    assert!(sim.log.wait_for(9, 8, led_support::WAIT));
    upload.abort();
    let results = upload.join().unwrap();
    assert_eq!(results.len(), 8);
    for (mut bus, result) in results {
        assert!(result.is_ok(), "an aborted stream is not an error");
        // Disarmed and dark: nothing loaded, nothing lit, and later edges
        // latch no step.
        let t = bus.checked_status(1).unwrap();
        assert_eq!((t.ring_fill, t.steps_latched), (0, 10));
    }
    line.fire(TriggerEdge {
        index: 10,
        device_time_ns: 0,
    });
    // A STATUS round trip on every bus orders the edge before the check.
    for board in &sim.boards {
        let mut bus = led_support::open(board, BAUD);
        assert_eq!(bus.status(1).unwrap().steps_latched, 10);
        assert_eq!(board.stats().triggers_latched, 10);
    }
    // The later edge is on record, every channel dark, so a camera
    // triggered by it needs no wait to see it dark.
    assert!(sim.log.wait_for(10, 8, Duration::ZERO));
    let after = sim.log.levels_at(10);
    assert_eq!(after.len(), sim.log.levels_at(9).len());
    assert!(after.iter().all(|c| c.level == 0), "{after:?}");
    assert!(sim.log.lit_codes_at(10).is_empty());
}

#[test]
fn the_board_uri_opens_the_bus_and_other_uris_are_refused() {
    use lightstage_drivers::uri::DeviceUri;
    let line = TriggerLine::new();
    let (b, _) = board(BoardConfig::default(), &line);
    let uri: DeviceUri = b.uri().parse().expect("the board's URI parses");
    let transport = SerialTransport::open_uri(&uri).expect("opens the pty");
    let mut bus = lightstage_drivers::led::LedBus::new(0, transport, BusConfig::default());
    assert_eq!(bus.identify(8).unwrap().channels, 1);
    let hid: DeviceUri = "hid://16c0:05df".parse().unwrap();
    let err = SerialTransport::open_uri(&hid).unwrap_err();
    assert!(matches!(err, SerialOpenError::NotSerial { .. }), "{err}");
    assert!(err.to_string().contains("hid://16c0:05df"), "{err}");
}

#[test]
fn controllers_that_miss_loads_are_resent_and_never_underrun() {
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Random, 5),
        TakeLength::Frames(400),
    );
    config.photosensitivity_acknowledged = true;
    let steps: Vec<PlanStep> = Plan::new(&dome, &config).unwrap().steps().collect();
    let plans = plan_buses(&dome, &steps).unwrap();
    let line = TriggerLine::new();
    // Every fifth controller misses a quarter of the LOAD frames.
    let sim = SimLedDome::start(&dome, &line, |bus| BoardConfig {
        seed: u64::from(bus) + 100,
        faults: (1..=58)
            .step_by(5)
            .map(|a| {
                (
                    a,
                    ControllerFaults {
                        lost_load_rate: 0.25,
                        ..ControllerFaults::default()
                    },
                )
            })
            .collect(),
        ..BoardConfig::default()
    })
    .unwrap();
    let results = led_support::run_plan(
        &sim,
        &line,
        plans,
        BusConfig {
            reply_timeout_ms: 500,
            retries: 3,
        },
    );
    led_support::assert_latched_equals_plan(&sim.log, &steps, dome.lights.len());
    let lost: u64 = sim.boards.iter().map(|b| b.stats().loads_lost).sum();
    let resent: u64 = results.iter().map(|(b, _)| b.stats().steps_resent).sum();
    assert!(
        lost > 0 && resent > 0,
        "lost {lost} LOADs, resent {resent} steps"
    );
    assert!(sim.boards.iter().all(|b| b.stats().underruns == 0));
}

#[test]
fn a_reply_cut_off_mid_frame_is_retried_and_the_stream_resyncs() {
    let line = TriggerLine::new();
    let truncating = ControllerFaults {
        truncate_rate: 0.3,
        ..ControllerFaults::default()
    };
    let (b, _) = board(with_fault(2, truncating), &line);
    let mut bus = led_support::open(&b, BAUD);
    bus.set_config(BusConfig {
        reply_timeout_ms: 20,
        retries: 8,
    });
    for _ in 0..40 {
        assert_eq!(bus.identify(2).expect("recovered").channels, 1);
    }
    let s = bus.stats();
    let cut = b.stats().replies_truncated;
    assert!(cut > 3, "{cut} replies cut");
    // Each cut reply costs a timeout (a loaded machine may add more), and
    // its bytes are discarded as garbage when the retry's reply begins.
    assert!(s.timeouts >= cut, "{s:?}");
    assert_eq!(s.retries, s.timeouts, "{s:?}");
    assert_eq!(s.crc_errors, 0, "{s:?}");
    assert!(s.garbage_bytes > 0, "{s:?}");
}
