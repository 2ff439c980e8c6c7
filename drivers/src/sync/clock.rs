//! Mapping the generator's clock to the host's.
//!
//! The host sends a time query at `host_send_ns`, the device answers with its
//! clock `device_ns`, and the reply is read at `host_recv_ns`. The device read
//! its clock somewhere inside that round trip; the midpoint is the best guess
//! and its error is at most half the round-trip time (RTT). So samples with a
//! long RTT (a USB hiccup, a descheduled host thread) are the ones that lie:
//! like strawlab's braid triggerbox, the model discards samples whose RTT is
//! too long, then fits `host = a + b * device` by least squares over a sliding
//! window of the rest.
//!
//! Numerics: nanosecond timestamps hours into a run are ~1e13, and squaring
//! them in f64 would lose everything below a microsecond. So every quantity
//! is taken relative to a reference sample in exact i128 first, the data are
//! centred, and the slope is fitted as a skew `b - 1` on the offsets
//! `host - device`, which are small. The fit never yields NaN: degenerate
//! windows fall back to an offset-only model or give a typed error.

use std::collections::VecDeque;
use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// The host's monotonic clock, in ns since an arbitrary epoch.
pub trait HostClock: Send + Sync + fmt::Debug {
    fn now_ns(&self) -> u64;
}

/// The real host clock: ns since this value was created.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    epoch: Instant,
}

impl MonotonicClock {
    pub fn new() -> Self {
        Self {
            epoch: Instant::now(),
        }
    }

    /// The instant that is `0` on this clock.
    pub fn epoch(&self) -> Instant {
        self.epoch
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl HostClock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        u64::try_from(self.epoch.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }
}

/// A host clock that moves only when told: synthetic time for tests.
#[derive(Debug, Default)]
pub struct ManualClock {
    ns: AtomicU64,
}

impl ManualClock {
    pub fn new(start_ns: u64) -> Arc<Self> {
        Arc::new(Self {
            ns: AtomicU64::new(start_ns),
        })
    }

    pub fn set_ns(&self, ns: u64) {
        self.ns.store(ns, Ordering::SeqCst);
    }

    pub fn advance_ns(&self, ns: u64) {
        self.ns.fetch_add(ns, Ordering::SeqCst);
    }
}

impl HostClock for ManualClock {
    fn now_ns(&self) -> u64 {
        self.ns.load(Ordering::SeqCst)
    }
}

/// One time query's round trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockSample {
    pub host_send_ns: u64,
    pub device_ns: u64,
    pub host_recv_ns: u64,
}

impl ClockSample {
    pub fn rtt_ns(&self) -> u64 {
        self.host_recv_ns.saturating_sub(self.host_send_ns)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockModelOptions {
    /// Samples kept in the sliding window (the newest ones).
    pub window: usize,
    /// A sample is used when its RTT is at most
    /// `rtt_factor * percentile(rtt_percentile) + rtt_slack_ns` of the window's RTTs.
    pub rtt_percentile: f64,
    pub rtt_factor: f64,
    pub rtt_slack_ns: u64,
    /// Below this span of device time the slope is not estimable and the
    /// model falls back to offset only (slope 1).
    pub min_span_ns: u64,
    /// A fitted skew beyond this is a fault (wrong clock rate, bad data).
    pub max_skew_ppm: f64,
}

impl Default for ClockModelOptions {
    fn default() -> Self {
        Self {
            window: 300,
            rtt_percentile: 0.5,
            rtt_factor: 1.5,
            rtt_slack_ns: 20_000,
            min_span_ns: 1_000_000,
            max_skew_ppm: 1_000.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClockError {
    #[error("clock model has no samples yet")]
    NoSamples,
    #[error(
        "clock sample: reply read at {host_recv_ns} ns before the query was sent at {host_send_ns} ns"
    )]
    ReplyBeforeQuery {
        host_send_ns: u64,
        host_recv_ns: u64,
    },
    #[error(
        "clock sample: device time went backwards from {previous_ns} ns to {got_ns} ns (device reset?)"
    )]
    DeviceTimeWentBackwards { previous_ns: u64, got_ns: u64 },
    #[error("clock fit: skew {skew_ppm:.3} ppm exceeds the limit of {limit_ppm} ppm")]
    ImplausibleSkew { skew_ppm: f64, limit_ppm: f64 },
    #[error("clock map: {value_ns} ns is out of the representable range")]
    OutOfRange { value_ns: i128 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitKind {
    /// Offset and slope by least squares.
    Linear,
    /// Too few samples or too short a span: slope taken as exactly 1.
    OffsetOnly,
}

/// `host = ref_host + d + offset + skew * (d - mean_d)`, with
/// `d = device - ref_device`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockFit {
    pub kind: FitKind,
    ref_device_ns: u64,
    ref_host_ns: u64,
    mean_d_ns: f64,
    /// Mean of `host - device` over the used samples, relative to the references.
    offset_ns: f64,
    /// `b - 1`: the device clock's rate error as seen by the host.
    pub skew: f64,
    pub samples_used: usize,
    pub samples_rejected: usize,
    pub rtt_threshold_ns: u64,
    /// RMS of the used samples' residuals.
    pub residual_rms_ns: f64,
}

impl ClockFit {
    pub fn skew_ppm(&self) -> f64 {
        self.skew * 1e6
    }

    pub fn device_to_host_ns(&self, device_ns: u64) -> Result<i64, ClockError> {
        let d = i128::from(device_ns) - i128::from(self.ref_device_ns);
        let delta = self.offset_ns + self.skew * (d as f64 - self.mean_d_ns);
        let host = i128::from(self.ref_host_ns) + d + delta.round() as i128;
        i64::try_from(host).map_err(|_| ClockError::OutOfRange { value_ns: host })
    }

    pub fn host_to_device_ns(&self, host_ns: u64) -> Result<u64, ClockError> {
        // Invert host = ref_h + d(1 + skew) + offset - skew * mean_d.
        let h = i128::from(host_ns) - i128::from(self.ref_host_ns);
        let d = (h as f64 - self.offset_ns + self.skew * self.mean_d_ns) / (1.0 + self.skew);
        let device = i128::from(self.ref_device_ns) + d.round() as i128;
        u64::try_from(device).map_err(|_| ClockError::OutOfRange { value_ns: device })
    }
}

/// Sliding-window least-squares clock model with RTT outlier rejection.
#[derive(Debug, Clone)]
pub struct ClockModel {
    options: ClockModelOptions,
    samples: VecDeque<ClockSample>,
    fit: Result<ClockFit, ClockError>,
    /// The least-squares fit whatever its skew: what the generator's rate
    /// is measured by, also when `fit` refuses the skew as a fault.
    measured: Option<ClockFit>,
    /// Samples whose RTT was over the threshold when they arrived.
    rejected_on_arrival: u64,
}

impl ClockModel {
    pub fn new(options: ClockModelOptions) -> Self {
        Self {
            options: ClockModelOptions {
                window: options.window.max(1),
                ..options
            },
            samples: VecDeque::new(),
            fit: Err(ClockError::NoSamples),
            measured: None,
            rejected_on_arrival: 0,
        }
    }

    pub fn options(&self) -> &ClockModelOptions {
        &self.options
    }

    /// Forgets every sample (after a device reset).
    pub fn clear(&mut self) {
        self.samples.clear();
        self.fit = Err(ClockError::NoSamples);
        self.measured = None;
    }

    pub fn rejected_on_arrival(&self) -> u64 {
        self.rejected_on_arrival
    }

    /// Adds a sample and refits. A sample that is inconsistent on its face
    /// is refused and leaves the model as it was.
    pub fn add_sample(&mut self, sample: ClockSample) -> Result<(), ClockError> {
        if sample.host_recv_ns < sample.host_send_ns {
            return Err(ClockError::ReplyBeforeQuery {
                host_send_ns: sample.host_send_ns,
                host_recv_ns: sample.host_recv_ns,
            });
        }
        if let Some(last) = self.samples.back()
            && sample.device_ns < last.device_ns
        {
            return Err(ClockError::DeviceTimeWentBackwards {
                previous_ns: last.device_ns,
                got_ns: sample.device_ns,
            });
        }
        self.samples.push_back(sample);
        while self.samples.len() > self.options.window {
            self.samples.pop_front();
        }
        self.measured = self.least_squares();
        self.fit = self.checked(self.measured);
        if let Ok(fit) = &self.fit
            && sample.rtt_ns() > fit.rtt_threshold_ns
        {
            self.rejected_on_arrival += 1;
        }
        Ok(())
    }

    pub fn fit(&self) -> Result<&ClockFit, ClockError> {
        self.fit.as_ref().map_err(Clone::clone)
    }

    /// The fit over the window without the plausibility limit on its skew:
    /// a generator 5000 ppm off is a fault ([`Self::fit`] refuses it), and
    /// still fires at a rate this measures.
    pub fn measured_fit(&self) -> Option<&ClockFit> {
        self.measured.as_ref()
    }

    pub fn device_to_host_ns(&self, device_ns: u64) -> Result<i64, ClockError> {
        self.fit()?.device_to_host_ns(device_ns)
    }

    pub fn host_to_device_ns(&self, host_ns: u64) -> Result<u64, ClockError> {
        self.fit()?.host_to_device_ns(host_ns)
    }

    fn rtt_threshold_ns(&self) -> u64 {
        let mut rtts: Vec<u64> = self.samples.iter().map(ClockSample::rtt_ns).collect();
        rtts.sort_unstable();
        let q = self.options.rtt_percentile.clamp(0.0, 1.0);
        let at = ((rtts.len() - 1) as f64 * q).round() as usize;
        let base = rtts.get(at).copied().unwrap_or(0) as f64;
        let threshold = base * self.options.rtt_factor.max(1.0) + self.options.rtt_slack_ns as f64;
        // Saturates on overflow; a threshold that large just accepts all.
        threshold as u64
    }

    /// `fit` unless its skew is beyond the plausible.
    fn checked(&self, fit: Option<ClockFit>) -> Result<ClockFit, ClockError> {
        let fit = fit.ok_or(ClockError::NoSamples)?;
        if !fit.skew.is_finite() || fit.skew.abs() * 1e6 > self.options.max_skew_ppm {
            return Err(ClockError::ImplausibleSkew {
                skew_ppm: fit.skew * 1e6,
                limit_ppm: self.options.max_skew_ppm,
            });
        }
        Ok(fit)
    }

    fn least_squares(&self) -> Option<ClockFit> {
        let threshold = self.rtt_threshold_ns();
        let used: Vec<&ClockSample> = self
            .samples
            .iter()
            .filter(|s| s.rtt_ns() <= threshold)
            .collect();
        // The threshold is at least the percentile itself, so the sample at
        // that percentile always passes: `used` is never empty here.
        let first = used.first()?;
        let ref_device_ns = first.device_ns;
        let ref_host_ns = first.host_send_ns;
        // d: device time since the reference; r: host minus device, both
        // relative to the references. r is small (offset drift over the
        // window), so it is safe in f64 after an exact i128 difference.
        let points: Vec<(f64, f64)> = used
            .iter()
            .map(|s| {
                let d = i128::from(s.device_ns) - i128::from(ref_device_ns);
                let h = i128::from(s.host_send_ns) - i128::from(ref_host_ns);
                let r = (h - d) as f64 + s.rtt_ns() as f64 / 2.0;
                (d as f64, r)
            })
            .collect();
        let n = points.len() as f64;
        let mean_d = points.iter().map(|p| p.0).sum::<f64>() / n;
        let mean_r = points.iter().map(|p| p.1).sum::<f64>() / n;
        let (sxx, sxr) = points.iter().fold((0.0, 0.0), |(sxx, sxr), &(d, r)| {
            let cd = d - mean_d;
            (sxx + cd * cd, sxr + cd * (r - mean_r))
        });
        let span = used.last().map_or(0, |l| l.device_ns - ref_device_ns);
        let (kind, skew) = if used.len() < 2 || span < self.options.min_span_ns || sxx <= 0.0 {
            (FitKind::OffsetOnly, 0.0)
        } else {
            (FitKind::Linear, sxr / sxx)
        };
        let sse: f64 = points
            .iter()
            .map(|&(d, r)| {
                let e = r - mean_r - skew * (d - mean_d);
                e * e
            })
            .sum();
        Some(ClockFit {
            kind,
            ref_device_ns,
            ref_host_ns,
            mean_d_ns: mean_d,
            offset_ns: mean_r,
            skew,
            samples_used: used.len(),
            samples_rejected: self.samples.len() - used.len(),
            rtt_threshold_ns: threshold,
            residual_rms_ns: (sse / n).sqrt(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(host_send_ns: u64, device_ns: u64, rtt_ns: u64) -> ClockSample {
        ClockSample {
            host_send_ns,
            device_ns,
            host_recv_ns: host_send_ns + rtt_ns,
        }
    }

    #[test]
    fn no_samples_is_a_typed_error() {
        let model = ClockModel::new(ClockModelOptions::default());
        assert_eq!(model.device_to_host_ns(5), Err(ClockError::NoSamples));
    }

    #[test]
    fn one_sample_gives_an_offset_only_fit() {
        let mut model = ClockModel::new(ClockModelOptions::default());
        model.add_sample(sample(1_000, 500, 100)).unwrap();
        let fit = model.fit().unwrap();
        assert_eq!(fit.kind, FitKind::OffsetOnly);
        assert_eq!(fit.skew, 0.0);
        // Host midpoint 1050 at device 500.
        assert_eq!(model.device_to_host_ns(500), Ok(1_050));
        assert_eq!(model.device_to_host_ns(1_500), Ok(2_050));
        assert_eq!(model.host_to_device_ns(2_050), Ok(1_500));
    }

    #[test]
    fn identical_device_times_do_not_give_nan() {
        let mut model = ClockModel::new(ClockModelOptions::default());
        for i in 0..10 {
            model.add_sample(sample(1_000 + i * 1_000, 7, 0)).unwrap();
        }
        let fit = model.fit().unwrap();
        assert_eq!(fit.kind, FitKind::OffsetOnly);
        assert!(fit.residual_rms_ns.is_finite());
        assert_eq!(model.device_to_host_ns(7), Ok(5_500));
    }

    #[test]
    fn inconsistent_samples_are_refused() {
        let mut model = ClockModel::new(ClockModelOptions::default());
        let bad = ClockSample {
            host_send_ns: 10,
            device_ns: 0,
            host_recv_ns: 9,
        };
        assert!(matches!(
            model.add_sample(bad),
            Err(ClockError::ReplyBeforeQuery { .. })
        ));
        model.add_sample(sample(0, 100, 0)).unwrap();
        assert_eq!(
            model.add_sample(sample(10, 99, 0)),
            Err(ClockError::DeviceTimeWentBackwards {
                previous_ns: 100,
                got_ns: 99
            })
        );
        assert_eq!(model.fit().unwrap().samples_used, 1);
    }

    #[test]
    fn implausible_skew_is_a_typed_error() {
        let mut model = ClockModel::new(ClockModelOptions::default());
        // The device runs at half speed: -500000 ppm.
        for i in 0..10u64 {
            model
                .add_sample(sample(i * 1_000_000_000, i * 500_000_000, 0))
                .unwrap();
        }
        let err = model.fit().unwrap_err();
        assert!(
            err.to_string().contains("exceeds the limit of 1000 ppm"),
            "{err}"
        );
    }
}
