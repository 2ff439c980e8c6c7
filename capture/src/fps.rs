//! The achieved frame rate, from measured trigger times.
//!
//! A sync generator times its pulses on its own clock, so its timestamps
//! always read the configured rate: a generator whose crystal runs 500 ppm
//! slow fires 89.955 frames per host second while its timestamps say 90.
//! The clock model fitted to its time queries maps them to host time, which
//! is what the rate is measured in. Software-timed frames carry the host's
//! own times.

use lightstage_drivers::sync::ClockModel;
use lightstage_drivers::sync::clock::FitKind;
use lightstage_schemas::FpsSource;

/// The first and the newest trigger of a run: (index, time in ns).
#[derive(Debug, Default, Clone, Copy)]
pub struct FpsMeter {
    first: Option<(u64, u64)>,
    last: Option<(u64, u64)>,
}

impl FpsMeter {
    pub fn record(&mut self, index: u64, t_ns: u64) {
        self.first.get_or_insert((index, t_ns));
        if self.last.is_none_or(|(i, _)| index > i) {
            self.last = Some((index, t_ns));
        }
    }

    /// Triggers per second between the first and the newest trigger, their
    /// times first mapped by `to_ns`.
    pub fn fps(&self, to_ns: impl Fn(u64) -> Option<i128>) -> Option<f64> {
        let ((i0, t0), (i1, t1)) = (self.first?, self.last?);
        let span_ns = to_ns(t1)? - to_ns(t0)?;
        (i1 > i0 && span_ns > 0).then(|| (i1 - i0) as f64 / (span_ns as f64 / 1e9))
    }

    /// Triggers recorded so far, at most two kept (first and newest).
    fn has_span(&self) -> bool {
        matches!((self.first, self.last), (Some((a, _)), Some((b, _))) if b > a)
    }

    /// The rate of hardware-triggered frames: device times mapped to host
    /// time through the clock model's least-squares fit, whatever its skew
    /// (a skew the model refuses is a fault of the take, and the rate is
    /// still what the generator fired at). Nothing else is a measurement:
    /// the generator's own timestamps read the configured rate.
    pub fn sync_fps(&self, model: &ClockModel) -> FpsMeasured {
        if !self.has_span() {
            return FpsMeasured::none("fewer than two triggers fired");
        }
        match model.measured_fit() {
            None => FpsMeasured::none("the sync generator's clock was never sampled"),
            Some(fit) if fit.kind != FitKind::Linear => FpsMeasured::none(format!(
                "the sync generator's clock was sampled {} times over too short a span to fit its rate",
                fit.samples_used
            )),
            Some(fit) => match self.fps(|t| fit.device_to_host_ns(t).ok().map(i128::from)) {
                Some(fps) => FpsMeasured::measured(fps, FpsSource::SyncClockModel),
                None => FpsMeasured::none("the trigger times do not map to host time"),
            },
        }
    }

    /// The rate of software-timed frames, from the host's trigger times.
    pub fn host_fps(&self) -> FpsMeasured {
        match self.fps(|t| Some(i128::from(t))) {
            Some(fps) => FpsMeasured::measured(fps, FpsSource::HostClock),
            None => FpsMeasured::none("fewer than two triggers fired"),
        }
    }
}

/// A take's frame rate as measured, or why nothing was.
#[derive(Debug, Clone, PartialEq)]
pub struct FpsMeasured {
    pub fps: f64,
    pub source: FpsSource,
    /// Why nothing was measured (`source` is `None`).
    pub reason: Option<String>,
}

impl FpsMeasured {
    pub fn measured(fps: f64, source: FpsSource) -> Self {
        Self {
            fps,
            source,
            reason: None,
        }
    }

    pub fn none(reason: impl Into<String>) -> Self {
        Self {
            fps: 0.0,
            source: FpsSource::None,
            reason: Some(reason.into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_drivers::sync::{ClockModelOptions, ClockSample};

    #[test]
    fn the_rate_is_measured_between_the_first_and_newest_trigger() {
        let mut m = FpsMeter::default();
        assert_eq!(m.host_fps().source, FpsSource::None);
        m.record(0, 1_000);
        assert_eq!(m.host_fps().source, FpsSource::None);
        // 90 triggers 1.001 s apart: a slow rig, not the configured 90.
        m.record(90, 1_000 + 1_001_000_000);
        m.record(45, 5); // late and older: ignored
        let measured = m.host_fps();
        assert_eq!(measured.source, FpsSource::HostClock);
        assert!((measured.fps - 90.0 / 1.001).abs() < 1e-9, "{measured:?}");
    }

    /// A model of a generator `ppm` off the host (positive: fast).
    fn model_of(ppm: f64, samples: u64) -> ClockModel {
        let mut model = ClockModel::new(ClockModelOptions::default());
        for k in 0..samples {
            let host = k * 250_000_000;
            let device = (host as f64 * (1.0 + ppm * 1e-6)) as u64;
            model
                .add_sample(ClockSample {
                    host_send_ns: host,
                    device_ns: device,
                    host_recv_ns: host + 20_000,
                })
                .unwrap();
        }
        model
    }

    fn pulses_of(meter: &mut FpsMeter) {
        // Pulses 1/90 s apart on the device clock.
        meter.record(0, 0);
        meter.record(900, 10_000_000_000);
    }

    #[test]
    fn an_unfitted_clock_is_no_measurement_and_says_why() {
        let mut m = FpsMeter::default();
        pulses_of(&mut m);
        let one = model_of(0.0, 1);
        let measured = m.sync_fps(&one);
        assert_eq!(measured.source, FpsSource::None);
        assert_eq!(measured.fps, 0.0);
        assert!(measured.reason.unwrap().contains("too short"));
        let never = ClockModel::new(ClockModelOptions::default());
        assert!(m.sync_fps(&never).reason.unwrap().contains("never sampled"));
    }

    #[test]
    fn the_rate_is_measured_across_the_whole_fault_range() {
        for ppm in [-10_000.0, -2_000.0, -500.0, 0.0, 500.0, 2_000.0, 10_000.0] {
            let model = model_of(ppm, 20);
            // Beyond 1000 ppm the model refuses the fit as a fault...
            assert_eq!(model.fit().is_err(), f64::abs(ppm) > 1_000.0, "{ppm}");
            let mut m = FpsMeter::default();
            pulses_of(&mut m);
            // ...and the rate is still what the generator fired at.
            let measured = m.sync_fps(&model);
            assert_eq!(measured.source, FpsSource::SyncClockModel, "{ppm}");
            let want = 90.0 * (1.0 + ppm * 1e-6);
            assert!(
                (measured.fps - want).abs() < 1e-3,
                "{ppm}: {measured:?} vs {want}"
            );
        }
    }
}
