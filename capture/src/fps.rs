//! The achieved frame rate, from measured trigger times.
//!
//! A sync generator times its pulses on its own clock, so its timestamps
//! always read the configured rate: a generator whose crystal runs 500 ppm
//! slow fires 89.955 frames per host second while its timestamps say 90.
//! The clock model fitted to its time queries maps them to host time, which
//! is what the rate is measured in. Software-timed frames carry the host's
//! own times.

use lightstage_drivers::sync::clock::{ClockFit, FitKind};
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

    /// The rate of hardware-triggered frames: device times through `fit`
    /// when it has a rate, else the device clock as it is.
    pub fn sync_fps(&self, fit: Option<&ClockFit>) -> (f64, FpsSource) {
        let measured = match fit.filter(|f| f.kind == FitKind::Linear) {
            Some(fit) => self
                .fps(|t| fit.device_to_host_ns(t).ok().map(i128::from))
                .map(|fps| (fps, FpsSource::SyncClockModel)),
            None => self
                .fps(|t| Some(i128::from(t)))
                .map(|fps| (fps, FpsSource::SyncDeviceClock)),
        };
        measured.unwrap_or((0.0, FpsSource::None))
    }

    /// The rate of software-timed frames, from the host's trigger times.
    pub fn host_fps(&self) -> (f64, FpsSource) {
        self.fps(|t| Some(i128::from(t)))
            .map_or((0.0, FpsSource::None), |fps| (fps, FpsSource::HostClock))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rate_is_measured_between_the_first_and_newest_trigger() {
        let mut m = FpsMeter::default();
        assert_eq!(m.host_fps(), (0.0, FpsSource::None));
        m.record(0, 1_000);
        assert_eq!(m.host_fps(), (0.0, FpsSource::None));
        // 90 triggers 1.001 s apart: a slow rig, not the configured 90.
        m.record(90, 1_000 + 1_001_000_000);
        m.record(45, 5); // late and older: ignored
        let (fps, source) = m.host_fps();
        assert_eq!(source, FpsSource::HostClock);
        assert!((fps - 90.0 / 1.001).abs() < 1e-9, "{fps}");
    }

    #[test]
    fn a_device_clock_without_a_fit_is_read_as_it_is() {
        let mut m = FpsMeter::default();
        m.record(3, 0);
        m.record(93, 1_000_000_000);
        assert_eq!(m.sync_fps(None), (90.0, FpsSource::SyncDeviceClock));
    }

    #[test]
    fn a_fitted_clock_model_corrects_the_generator_rate() {
        use lightstage_drivers::sync::{ClockModel, ClockModelOptions, ClockSample};
        // A generator 500 ppm slow: its clock gains 0.9995 s per host second.
        let mut model = ClockModel::new(ClockModelOptions::default());
        for k in 0..20u64 {
            let host = k * 250_000_000;
            let device = host * 9995 / 10_000;
            model
                .add_sample(ClockSample {
                    host_send_ns: host,
                    device_ns: device,
                    host_recv_ns: host + 20_000,
                })
                .unwrap();
        }
        let mut m = FpsMeter::default();
        // Pulses 1/90 s apart on the device clock.
        m.record(0, 0);
        m.record(900, 10_000_000_000);
        let (fps, source) = m.sync_fps(model.fit().ok());
        assert_eq!(source, FpsSource::SyncClockModel);
        assert!((fps - 89.955).abs() < 0.001, "{fps}");
    }
}
