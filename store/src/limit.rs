//! A token bucket over bytes sent: the push's bandwidth cap.

use std::time::{Duration, Instant};

/// Tokens are bytes; the bucket refills at `rate` bytes per second up to
/// one second's worth. A send larger than what is there takes the bucket
/// into debt, and the next one waits for it to be paid, so the average
/// rate over any long run is at most `rate` whatever the part size.
#[derive(Debug)]
pub struct TokenBucket {
    rate_bytes_per_s: f64,
    capacity_bytes: f64,
    tokens: f64,
    last: Instant,
}

impl TokenBucket {
    pub fn new(rate_bytes_per_s: u64, now: Instant) -> Self {
        let rate = rate_bytes_per_s.max(1) as f64;
        Self {
            rate_bytes_per_s: rate,
            capacity_bytes: rate,
            tokens: rate,
            last: now,
        }
    }

    /// Takes `bytes` at `now` and returns how long to wait before sending
    /// them (zero when the bucket holds enough).
    pub fn reserve(&mut self, bytes: u64, now: Instant) -> Duration {
        let elapsed = now.saturating_duration_since(self.last).as_secs_f64();
        self.last = self.last.max(now);
        self.tokens = (self.tokens + elapsed * self.rate_bytes_per_s).min(self.capacity_bytes);
        let wait = if self.tokens >= 0.0 {
            0.0
        } else {
            -self.tokens / self.rate_bytes_per_s
        };
        self.tokens -= bytes as f64;
        Duration::from_secs_f64(wait)
    }
}

/// A [`TokenBucket`] shared by a push's requests.
#[derive(Debug)]
pub struct RateLimiter(std::sync::Mutex<TokenBucket>);

impl RateLimiter {
    pub fn new(rate_bytes_per_s: u64) -> Self {
        Self(std::sync::Mutex::new(TokenBucket::new(
            rate_bytes_per_s,
            Instant::now(),
        )))
    }

    /// Waits until `bytes` may be sent.
    pub async fn acquire(&self, bytes: u64) {
        let wait = {
            let mut bucket = self.0.lock().unwrap_or_else(|p| p.into_inner());
            bucket.reserve(bytes, Instant::now())
        };
        if !wait.is_zero() {
            tokio::time::sleep(wait).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_average_rate_over_a_run_is_the_cap_whatever_the_send_size() {
        let start = Instant::now();
        for send_bytes in [1_000u64, 250_000, 3_000_000] {
            let mut bucket = TokenBucket::new(1_000_000, start);
            let mut now = start;
            let mut sent = 0u64;
            // Send 20 MB as fast as the bucket allows, on a simulated clock.
            while sent < 20_000_000 {
                now += bucket.reserve(send_bytes, now);
                sent += send_bytes;
            }
            let elapsed_s = (now - start).as_secs_f64();
            // The first second's burst (1 MB) and one send in debt at the end.
            let expected_s = (sent as f64 - 1_000_000.0 - send_bytes as f64) / 1_000_000.0;
            assert!(
                (elapsed_s - expected_s).abs() < 0.01,
                "sends of {send_bytes}: {elapsed_s} s, expected {expected_s} s"
            );
        }
    }

    #[test]
    fn an_idle_bucket_refills_to_one_second_only() {
        let start = Instant::now();
        let mut bucket = TokenBucket::new(100, start);
        let later = start + Duration::from_secs(60);
        assert_eq!(bucket.reserve(100, later), Duration::ZERO);
        // The minute idle did not bank 6,000 bytes: the next send waits.
        assert_eq!(bucket.reserve(50, later), Duration::ZERO);
        let wait = bucket.reserve(50, later);
        assert_eq!(wait, Duration::from_millis(500));
    }
}
