//! Accuracy and stability of the device-to-host clock model, on synthetic
//! time (no waiting): an 8-hour run sampled at 1 Hz.

use lightstage_drivers::sync::clock::{ClockModel, ClockModelOptions, ClockSample, FitKind};

/// splitmix64: a tiny deterministic generator so the runs are reproducible.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `lo..hi`.
    fn range(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.next_u64() % (hi - lo)
    }

    fn chance(&mut self, p: f64) -> bool {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
}

const SECOND_NS: u64 = 1_000_000_000;
const EIGHT_HOURS_S: u64 = 8 * 3600;
/// Host uptime at the start of the run: large values stress the numerics.
const HOST_START_NS: u64 = 3 * 24 * 3600 * SECOND_NS;

/// The true device clock: `offset + host * (1 + ppm(host))`, integrated so a
/// drift that wanders is modelled too.
#[derive(Clone, Copy)]
struct TrueClock {
    offset_ns: f64,
    drift_ppm: f64,
    /// Amplitude and period of a slow sinusoidal wander of the drift.
    wander_ppm: f64,
    wander_period_s: f64,
}

impl TrueClock {
    fn device_at(&self, host_ns: u64) -> u64 {
        let t = (host_ns - HOST_START_NS) as f64 / 1e9;
        let w = 2.0 * std::f64::consts::PI / self.wander_period_s;
        // ∫ wander * sin(w t) dt = wander * (1 - cos(w t)) / w
        let wander_s = self.wander_ppm * 1e-6 * (1.0 - (w * t).cos()) / w;
        let extra_ns = self.offset_ns + t * 1e9 * self.drift_ppm * 1e-6 + wander_s * 1e9;
        (i128::from(host_ns) + extra_ns.round() as i128) as u64
    }
}

struct Link {
    /// Each leg's latency is uniform in this range.
    leg_ns: (u64, u64),
    outlier_rate: f64,
    /// An outlier adds this much to one leg (uniform).
    outlier_ns: (u64, u64),
}

struct RunResult {
    /// Max and RMS of |model(device) - true host| at each sample's read time
    /// and half a second after it (between samples, as triggers fall).
    max_error_ns: f64,
    rms_error_ns: f64,
    last_fit_skew_ppm: f64,
    rejected_on_arrival: u64,
    samples: u64,
}

fn run(clock: TrueClock, link: &Link, options: ClockModelOptions, seed: u64) -> RunResult {
    let mut rng = Rng(seed);
    let mut model = ClockModel::new(options);
    let (mut max_err, mut sum_sq, mut n_err) = (0f64, 0f64, 0u64);
    for i in 0..EIGHT_HOURS_S {
        let send = HOST_START_NS + i * SECOND_NS + rng.range(0, 1_000_000);
        let mut up = rng.range(link.leg_ns.0, link.leg_ns.1);
        let mut down = rng.range(link.leg_ns.0, link.leg_ns.1);
        if rng.chance(link.outlier_rate) {
            let extra = rng.range(link.outlier_ns.0, link.outlier_ns.1);
            if rng.chance(0.5) {
                up += extra;
            } else {
                down += extra;
            }
        }
        let read = send + up;
        model
            .add_sample(ClockSample {
                host_send_ns: send,
                device_ns: clock.device_at(read),
                host_recv_ns: read + down,
            })
            .expect("consistent sample");
        // Judged once the window is full (the first 5 minutes at 1 Hz).
        if i < options.window as u64 {
            continue;
        }
        let fit = model.fit().expect("a fit once the window is full");
        assert!(fit.skew.is_finite() && fit.residual_rms_ns.is_finite());
        for host in [read, read + SECOND_NS / 2] {
            let mapped = model.device_to_host_ns(clock.device_at(host)).expect("map");
            let err = (mapped as f64 - host as f64).abs();
            max_err = max_err.max(err);
            sum_sq += err * err;
            n_err += 1;
        }
    }
    RunResult {
        max_error_ns: max_err,
        rms_error_ns: (sum_sq / n_err as f64).sqrt(),
        last_fit_skew_ppm: model.fit().expect("fit").skew_ppm(),
        rejected_on_arrival: model.rejected_on_arrival(),
        samples: EIGHT_HOURS_S,
    }
}

fn report(name: &str, r: &RunResult) {
    println!(
        "{name}: max |error| {:.2} us, rms {:.2} us, skew {:.4} ppm, rejected {}/{}",
        r.max_error_ns / 1e3,
        r.rms_error_ns / 1e3,
        r.last_fit_skew_ppm,
        r.rejected_on_arrival,
        r.samples
    );
}

const DRIFT_50PPM: TrueClock = TrueClock {
    offset_ns: 1_234_567_891.0,
    drift_ppm: 50.0,
    wander_ppm: 0.0,
    wander_period_s: 7200.0,
};

/// USB full-speed HID: 1 ms polling, so each leg is 0.1 to 1.1 ms.
const USB_LINK: Link = Link {
    leg_ns: (100_000, 1_100_000),
    outlier_rate: 0.0,
    outlier_ns: (0, 1),
};

#[test]
fn exact_samples_map_to_the_nanosecond_after_eight_hours() {
    let link = Link {
        leg_ns: (0, 1),
        ..USB_LINK
    };
    let r = run(DRIFT_50PPM, &link, ClockModelOptions::default(), 1);
    report("exact", &r);
    assert!(r.max_error_ns <= 2.0, "max error {} ns", r.max_error_ns);
    // The device runs 50 ppm fast, so host time per device ns is 1/(1 + 50e-6).
    assert!(
        (r.last_fit_skew_ppm + 49.9975).abs() < 1e-3,
        "{}",
        r.last_fit_skew_ppm
    );
}

#[test]
fn jitter_and_heavy_rtt_outliers_stay_within_bound_over_eight_hours() {
    let link = Link {
        outlier_rate: 0.3,
        outlier_ns: (2_000_000, 50_000_000),
        ..USB_LINK
    };
    let robust = run(DRIFT_50PPM, &link, ClockModelOptions::default(), 2);
    report("jitter + 30% outliers, rejection on", &robust);
    // A single sample's midpoint is off by up to 500 us here (rms ~200 us);
    // the fit averages a window of them. Theory for 300 samples: ~12 us rms
    // offset error plus ~20 us from the slope at the window's end.
    assert!(
        robust.max_error_ns < 200_000.0,
        "max {} ns",
        robust.max_error_ns
    );
    assert!(
        robust.rms_error_ns < 40_000.0,
        "rms {} ns",
        robust.rms_error_ns
    );
    assert!((robust.last_fit_skew_ppm + 50.0).abs() < 1.0);
    // About 30% of the samples are outliers, and most are caught on arrival.
    let rejected = robust.rejected_on_arrival as f64 / robust.samples as f64;
    assert!((0.25..0.40).contains(&rejected), "rejected {rejected}");

    // The same data without rejection is far worse: the outliers are what
    // the rejection is for.
    let naive = run(
        DRIFT_50PPM,
        &link,
        ClockModelOptions {
            rtt_factor: 1e12,
            ..ClockModelOptions::default()
        },
        2,
    );
    report("jitter + 30% outliers, rejection off", &naive);
    assert!(
        naive.max_error_ns > 5.0 * robust.max_error_ns,
        "naive {} vs robust {}",
        naive.max_error_ns,
        robust.max_error_ns
    );
}

#[test]
fn a_wandering_drift_is_tracked_by_the_sliding_window() {
    let clock = TrueClock {
        wander_ppm: 1.0,
        ..DRIFT_50PPM
    };
    let r = run(clock, &USB_LINK, ClockModelOptions::default(), 3);
    report("jitter + 1 ppm wander over 2 h", &r);
    // Curvature adds at most ~7 us over a 300 s window at this wander.
    assert!(r.max_error_ns < 200_000.0, "max {} ns", r.max_error_ns);
    assert!(r.rms_error_ns < 40_000.0, "rms {} ns", r.rms_error_ns);
}

#[test]
fn a_high_speed_link_maps_within_microseconds() {
    // USB high-speed HID: 125 us microframes, so each leg is 25 to 150 us.
    let link = Link {
        leg_ns: (25_000, 150_000),
        outlier_rate: 0.1,
        outlier_ns: (1_000_000, 20_000_000),
    };
    let r = run(DRIFT_50PPM, &link, ClockModelOptions::default(), 4);
    report("high-speed link + 10% outliers", &r);
    assert!(r.max_error_ns < 25_000.0, "max {} ns", r.max_error_ns);
    assert!(r.rms_error_ns < 5_000.0, "rms {} ns", r.rms_error_ns);
}

#[test]
fn an_outlier_first_sample_does_not_poison_the_fit() {
    let mut model = ClockModel::new(ClockModelOptions::default());
    let device = |host: u64| host + 5_000;
    // First sample: a 40 ms reply leg.
    model
        .add_sample(ClockSample {
            host_send_ns: 0,
            device_ns: device(100_000),
            host_recv_ns: 40_200_000,
        })
        .unwrap();
    for i in 1..20u64 {
        let send = i * SECOND_NS;
        model
            .add_sample(ClockSample {
                host_send_ns: send,
                device_ns: device(send + 100_000),
                host_recv_ns: send + 200_000,
            })
            .unwrap();
    }
    let fit = model.fit().unwrap();
    assert_eq!(fit.kind, FitKind::Linear);
    assert_eq!(fit.samples_rejected, 1);
    let mapped = model.device_to_host_ns(device(30 * SECOND_NS)).unwrap();
    assert!((mapped - 30 * SECOND_NS as i64).abs() <= 2, "{mapped}");
}
