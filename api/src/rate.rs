//! A token bucket: at most `per_s` requests a second on average, with
//! bursts of up to `per_s`. The previews use it so that however many
//! consoles poll, thumbnails cost the capture a bounded share of a core.

use std::sync::Mutex;
use std::time::Instant;

#[derive(Debug)]
pub struct RateLimit {
    per_s: f64,
    bucket: Mutex<(f64, Instant)>,
}

impl RateLimit {
    /// `per_s` requests a second (at least one).
    pub fn new(per_s: u32) -> Self {
        let per_s = f64::from(per_s.max(1));
        Self {
            per_s,
            bucket: Mutex::new((per_s, Instant::now())),
        }
    }

    /// Takes a token at `now`; false when the bucket is empty.
    pub fn try_take(&self, now: Instant) -> bool {
        let mut bucket = self.bucket.lock().unwrap_or_else(|p| p.into_inner());
        let (tokens, last) = *bucket;
        let refilled = (tokens + now.saturating_duration_since(last).as_secs_f64() * self.per_s)
            .min(self.per_s);
        if refilled >= 1.0 {
            *bucket = (refilled - 1.0, now);
            true
        } else {
            *bucket = (refilled, now);
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_burst_is_bounded_and_the_rate_refills() {
        let limit = RateLimit::new(20);
        let t0 = Instant::now();
        let burst = (0..100).filter(|_| limit.try_take(t0)).count();
        assert_eq!(burst, 20);
        // Over the next 10 s at 1 kHz of requests, 20 per second pass.
        let passed = (1..=10_000)
            .filter(|ms| limit.try_take(t0 + Duration::from_millis(*ms)))
            .count();
        assert!((199..=201).contains(&passed), "{passed}");
    }
}
