//! Rendered cameras end to end: the LED buses are driven by the production
//! LED driver over ptys, the cameras are read by the production U3V and
//! GigE Vision drivers, and every frame must equal, byte for byte, a fresh
//! render of what the controllers latched at its trigger.

mod led_support;

use std::collections::BTreeSet;
use std::net::{Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::time::Duration;

use lightstage_drivers::camera::{CameraControl, CameraStream, Feature, FeatureValue, Frame};
use lightstage_drivers::gige::gvcp::GVCP_PORT;
use lightstage_drivers::gige::{GigeCamera, GvcpConfig, StreamOptions, UdpTransport};
use lightstage_drivers::led::{BusConfig, plan_buses};
use lightstage_drivers::u3v::{U3vCamera, U3vConfig};
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, PlanStep, SessionConfig, SimDomeSpec, TakeLength,
};
use lightstage_simulator::dome::SimDome;
use lightstage_simulator::gige_camera::SimGigeConfig;
use lightstage_simulator::latched::{LatchedChannel, LatchedLog};
use lightstage_simulator::render::{
    ImageSource, RenderConfig, RenderService, RenderedCamera, Renderer, SensorConfig,
};
use lightstage_simulator::trigger::{TriggerEdge, TriggerLine};
use lightstage_simulator::u3v_camera::{SimU3vCamera, SimU3vConfig};

use led_support::PERIOD_NS;

const FRAMES: u64 = 12;
const SEED: u64 = 99;
const FRAME_TIMEOUT_MS: u32 = 10_000;

fn dome() -> DomeCalibration {
    DomeCalibration::simulated(&SimDomeSpec {
        lights: 40,
        cameras: 2,
        ..SimDomeSpec::default()
    })
}

fn group5(dome: &DomeCalibration) -> Vec<PlanStep> {
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(FRAMES),
    );
    config.photosensitivity_acknowledged = true;
    Plan::new(dome, &config).expect("plan").steps().collect()
}

fn render_config() -> RenderConfig {
    RenderConfig {
        sensor: SensorConfig {
            seed: SEED,
            ..SensorConfig::default()
        },
        ..RenderConfig::default()
    }
}

/// Uploads `steps` through the production LED driver and fires each
/// step's edge on the LED line, then the camera line, as the sync
/// generator does.
fn drive_leds(sim: &SimDome, dome: &DomeCalibration, steps: &[PlanStep]) {
    let plans = plan_buses(dome, steps).expect("levels are valid");
    let config = BusConfig {
        reply_timeout_ms: 500,
        retries: 3,
    };
    led_support::run_plan_firing(&sim.leds, plans, config, |edge| {
        sim.led_line.fire(edge);
        sim.camera_line.fire(edge);
    });
}

/// The frame a fresh renderer (no shared cache) forms for `camera` at
/// `trigger` from the latched log, with these register values.
fn rerender(
    sim: &SimDome,
    dome: &DomeCalibration,
    camera: u32,
    trigger: u64,
    exposure_us: f64,
    gain_db: f64,
    seed: u64,
) -> Vec<u8> {
    let config = render_config();
    let fresh = Renderer::new(dome, config.subject, config.scale).expect("renderer");
    let sensor = SensorConfig {
        exposure_us,
        gain_db,
        seed,
        ..config.sensor
    };
    fresh
        .capture_latched(camera, &sim.leds.log, trigger, trigger * PERIOD_NS, &sensor)
        .expect("render")
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let sum: u64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| u64::from(x.abs_diff(y)))
        .sum();
    sum as f64 / a.len() as f64
}

fn set(ctl: &mut impl CameraControl, feature: Feature, value: FeatureValue) {
    ctl.set_feature(feature, value).expect("set feature");
}

fn enumeration(s: &str) -> FeatureValue {
    FeatureValue::Enumeration(s.to_owned())
}

/// A Group-5 take on a rendered dome, one U3V camera read through the
/// production driver: the frames with their trigger counters and the
/// ExposureTime each was read under.
struct U3vTake {
    sim: SimDome,
    dome: DomeCalibration,
    camera: u32,
    steps: Vec<PlanStep>,
    frames: Vec<(u64, f64, Vec<u8>)>,
}

/// High: a pattern frame lights 5 LEDs, at the exposure that suits a fully-lit one.
const GAIN_DB: f64 = 18.0;

fn u3v_take() -> U3vTake {
    let dome = dome();
    let steps = group5(&dome);
    let sim = SimDome::start_rendered(&dome, 3_000_000, render_config()).expect("dome");
    let camera = dome.cameras[1].id;
    let uri = format!("sim://dome/camera/{camera}").parse().unwrap();
    let device = sim
        .open_camera(&uri, SimU3vConfig::default())
        .expect("camera");
    let (mut ctl, mut st) = U3vCamera::open(device, U3vConfig::default()).expect("bootstrap");
    // The registers report the rendered (CI scale) size.
    assert_eq!(
        ctl.feature(Feature::Width).unwrap(),
        FeatureValue::Integer(42)
    );
    assert_eq!(
        ctl.feature(Feature::Height).unwrap(),
        FeatureValue::Integer(64)
    );
    assert!(
        ctl.set_feature(Feature::Width, FeatureValue::Integer(43))
            .is_err(),
        "the sensor is the rendered size"
    );
    set(&mut ctl, Feature::TriggerMode, enumeration("On"));
    set(&mut ctl, Feature::TriggerSource, enumeration("Line0"));
    set(&mut ctl, Feature::ExposureTime, FeatureValue::Float(3000.0));
    set(&mut ctl, Feature::Gain, FeatureValue::Float(GAIN_DB));
    st.start(&mut ctl).expect("start");
    drive_leds(&sim, &dome, &steps);
    let mut frames = Vec::new();
    let mut exposure_us = 3000.0;
    for i in 0..FRAMES {
        if i == FRAMES / 2 {
            // The camera exposes with the register as it is now.
            exposure_us = 1500.0;
            set(
                &mut ctl,
                Feature::ExposureTime,
                FeatureValue::Float(exposure_us),
            );
        }
        let frame: Frame = st.next_frame(FRAME_TIMEOUT_MS).expect("frame");
        assert!(frame.status.is_complete(), "{:?}", frame.status);
        assert_eq!((frame.width, frame.height), (42, 64));
        let trigger = frame.trigger_counter.expect("trigger counter chunk");
        frames.push((trigger, exposure_us, frame.image().to_vec()));
        st.requeue(frame);
    }
    let stats = sim.render_service().expect("rendered dome").stats();
    assert_eq!(stats.latch_timeouts, 0, "{stats:?}");
    assert_eq!(stats.errors, 0, "{stats:?}");
    U3vTake {
        sim,
        dome,
        camera,
        steps,
        frames,
    }
}

#[test]
fn u3v_frames_equal_the_rerender_of_what_the_leds_latched() {
    let take = u3v_take();
    let triggers: Vec<u64> = take.frames.iter().map(|f| f.0).collect();
    assert_eq!(triggers, (0..FRAMES).collect::<Vec<_>>());
    for (trigger, exposure_us, image) in &take.frames {
        // What was latched is what the plan asked for (none failed).
        assert!(!take.sim.leds.log.lit_at(*trigger).is_empty());
        let want = rerender(
            &take.sim,
            &take.dome,
            take.camera,
            *trigger,
            *exposure_us,
            GAIN_DB,
            SEED,
        );
        assert!(
            image == &want,
            "trigger {trigger}: frame differs from its re-render"
        );
    }
    // The frames show the lights: well above the black level (4 DN). The
    // schedule alternates sides of the dome, so a group behind the subject
    // (as seen from this camera) lights only a rim; fully-lit frames light
    // a large part of the image.
    for (trigger, _, image) in &take.frames {
        let bright = image.iter().filter(|&&v| v > 20).count();
        let fully_lit = take.steps[*trigger as usize].lights.len() == take.dome.lights.len();
        let least = if fully_lit {
            image.len() / 5
        } else {
            image.len() / 100
        };
        assert!(
            bright > least,
            "trigger {trigger}: {bright} bright pixels, want more than {least}"
        );
    }
}

#[test]
fn a_frame_latched_under_the_wrong_pattern_differs_measurably() {
    let take = u3v_take();
    let pattern: Vec<usize> = (0..take.frames.len())
        .filter(|&i| take.steps[i].lights.len() < 10)
        .collect();
    assert!(pattern.len() >= 4, "{pattern:?}");
    for pair in pattern.windows(2) {
        let (trigger, exposure_us, image) = &take.frames[pair[0]];
        let (other, ..) = take.frames[pair[1]];
        let re = |t: u64, seed: u64| {
            rerender(
                &take.sim,
                &take.dome,
                take.camera,
                t,
                *exposure_us,
                GAIN_DB,
                seed,
            )
        };
        // Same lights, other noise: the noise floor of a comparison.
        let noise = mean_abs_diff(image, &re(*trigger, SEED + 1));
        // The light set of another pattern frame, same noise seed.
        let wrong = mean_abs_diff(image, &re(other, SEED));
        assert_eq!(mean_abs_diff(image, &re(*trigger, SEED)), 0.0);
        let differing = image
            .iter()
            .zip(&re(other, SEED))
            .filter(|(a, b)| a.abs_diff(**b) > 8)
            .count();
        assert!(
            wrong > 4.0 * noise && differing > image.len() / 50,
            "trigger {trigger} vs the set of {other}: {wrong:.2} DN mean, \
             {differing} pixels off by > 8 DN; noise floor {noise:.2} DN"
        );
    }
}

#[test]
fn a_rendered_gige_camera_streams_the_rerender_of_what_was_latched() {
    let dome = dome();
    let steps = group5(&dome);
    let mut sim = SimDome::start_rendered(&dome, 3_000_000, render_config()).expect("dome");
    sim.expose_gige(&SimGigeConfig::default())
        .expect("bind 127.0.1.x");
    let address = Ipv4Addr::new(127, 0, 1, 1);
    let camera_id = dome.cameras[0].id;
    let transport = |to: Ipv4Addr| {
        UdpTransport::bind(Ipv4Addr::LOCALHOST, SocketAddr::from((to, GVCP_PORT))).unwrap()
    };
    let mut camera = GigeCamera::open(transport(address), GvcpConfig::default()).expect("open");
    assert_eq!(
        camera.feature(Feature::Width).unwrap(),
        FeatureValue::Integer(42)
    );
    assert_eq!(
        camera.feature(Feature::Height).unwrap(),
        FeatureValue::Integer(64)
    );
    set(&mut camera, Feature::TriggerMode, enumeration("On"));
    set(&mut camera, Feature::TriggerSource, enumeration("Line0"));
    set(
        &mut camera,
        Feature::ExposureTime,
        FeatureValue::Float(2000.0),
    );
    set(&mut camera, Feature::Gain, FeatureValue::Float(1.0));
    let socket = transport(address);
    socket.set_recv_buffer(4 << 20).unwrap();
    let port = socket.local_addr().unwrap().port();
    let mut stream = camera
        .open_stream(socket, Ipv4Addr::LOCALHOST, port, StreamOptions::default())
        .expect("stream");
    camera.execute(Feature::AcquisitionStart).unwrap();
    drive_leds(&sim, &dome, &steps);
    for trigger in 0..FRAMES {
        let frame = stream.next_frame(FRAME_TIMEOUT_MS).expect("frame");
        assert!(frame.status.is_complete(), "{:?}", frame.status);
        // Block ids count from 1, one per trigger.
        assert_eq!(frame.block_id, trigger + 1);
        let want = rerender(&sim, &dome, camera_id, trigger, 2000.0, 1.0, SEED);
        assert!(
            frame.image() == want.as_slice(),
            "trigger {trigger} differs"
        );
        stream.requeue(frame);
    }
    camera.execute(Feature::AcquisitionStop).unwrap();
    let stats = sim.render_service().unwrap().stats();
    assert_eq!((stats.latch_timeouts, stats.errors), (0, 0), "{stats:?}");
}

#[test]
fn a_rendering_u3v_camera_answers_its_control_pipe_while_it_waits_for_the_latch() {
    let dome = dome();
    let log = LatchedLog::new();
    let config = RenderConfig {
        latch_timeout_ms: 120_000,
        ..render_config()
    };
    let service = Arc::new(RenderService::new(&dome, Arc::clone(&log), config).unwrap());
    let cam = dome.cameras[0].id;
    let (width, height) = service.size(cam).unwrap();
    let line = TriggerLine::new();
    let device = SimU3vCamera::new(
        SimU3vConfig {
            width,
            height,
            image_source: ImageSource::Rendered(RenderedCamera {
                service: Arc::clone(&service),
                camera_id: cam,
            }),
            ..SimU3vConfig::default()
        },
        Some(line.subscribe()),
    );
    let (mut ctl, mut st) = U3vCamera::open(device, U3vConfig::default()).expect("bootstrap");
    set(&mut ctl, Feature::TriggerMode, enumeration("On"));
    set(&mut ctl, Feature::TriggerSource, enumeration("Line0"));
    st.start(&mut ctl).expect("start");
    line.fire(TriggerEdge {
        index: 0,
        device_time_ns: 0,
    });
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::scope(|s| {
        s.spawn(move || {
            let frame = st.next_frame(120_000).map(|f| f.image().to_vec());
            let _ = tx.send(frame);
        });
        // The service counts a frame as the camera starts forming it.
        while service.stats().frames == 0 {
            std::thread::yield_now();
        }
        // The stream is blocked on the latch; the control pipe answers
        // (a held register lock would time the driver out at 200 ms).
        assert_eq!(
            ctl.feature(Feature::Width).unwrap(),
            FeatureValue::Integer(i64::from(width))
        );
        set(&mut ctl, Feature::Gain, FeatureValue::Float(6.0));
        assert!(rx.try_recv().is_err(), "the frame waits for its latch");
        // The boards latch edge 0: every light at level code 30000.
        let buses: BTreeSet<u16> = dome.lights.iter().map(|l| l.bus).collect();
        for bus in buses {
            let channels = dome
                .lights
                .iter()
                .filter(|l| l.bus == bus)
                .map(|l| LatchedChannel {
                    light: Some(l.id),
                    bus,
                    address: l.address as u8,
                    channel: l.channel as u8,
                    level: 30_000,
                });
            log.record_bus(0, bus, channels, []);
        }
        let image = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("the frame comes once latched")
            .expect("frame");
        // Exposed with the registers as they were when the frame began
        // (the service's initial 2500 us and 0 dB), under what was latched.
        let fresh = Renderer::new(&dome, config.subject, config.scale).unwrap();
        let sensor = SensorConfig {
            seed: SEED,
            ..SensorConfig::default()
        };
        assert!(image == fresh.capture_latched(cam, &log, 0, 0, &sensor).unwrap());
        assert!(image.iter().filter(|&&v| v > 20).count() > image.len() / 20);
    });
    assert_eq!(service.stats().latch_timeouts, 0);
}
