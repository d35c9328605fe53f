//! Latency histograms and counters of the serving loop, recorded on the hot path without
//! allocating: a [`Histogram`] is a fixed array of log-linear buckets (16 per power of two,
//! so a percentile is within about 4% of the true value), sized once.

use std::time::Duration;

const SUB_BUCKETS: usize = 16;
const SUB_BITS: u32 = 4;
/// Powers of two covered: up to 2^36 ns (about 68 s).
const POWERS: usize = 37;
const BUCKETS: usize = POWERS * SUB_BUCKETS;

/// A histogram of durations with nanosecond input and ~4% resolution.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: Box<[u64; BUCKETS]>,
    total: u64,
    min_ns: u64,
    max_ns: u64,
    sum_ns: u128,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

fn bucket_of(ns: u64) -> usize {
    if ns < SUB_BUCKETS as u64 {
        return ns as usize;
    }
    let power = 63 - ns.leading_zeros();
    let sub = ((ns >> (power - SUB_BITS)) as usize) & (SUB_BUCKETS - 1);
    let index = (power - SUB_BITS + 1) as usize * SUB_BUCKETS + sub;
    index.min(BUCKETS - 1)
}

/// The largest value that falls into bucket `index`.
fn bucket_upper(index: usize) -> u64 {
    if index < SUB_BUCKETS {
        return index as u64;
    }
    let power = (index / SUB_BUCKETS) as u32 + SUB_BITS - 1;
    let sub = (index % SUB_BUCKETS) as u64;
    let low = (1u64 << power) | (sub << (power - SUB_BITS));
    low + (1u64 << (power - SUB_BITS)) - 1
}

impl Histogram {
    /// An empty histogram (allocates its buckets once, here).
    pub fn new() -> Self {
        Self {
            counts: Box::new([0; BUCKETS]),
            total: 0,
            min_ns: u64::MAX,
            max_ns: 0,
            sum_ns: 0,
        }
    }

    /// Adds one observation.
    pub fn record(&mut self, d: Duration) {
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        self.counts[bucket_of(ns)] += 1;
        self.total += 1;
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns += u128::from(ns);
    }

    /// Observations recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// The smallest observation (zero when empty).
    pub fn min(&self) -> Duration {
        Duration::from_nanos(if self.total == 0 { 0 } else { self.min_ns })
    }

    /// The largest observation.
    pub fn max(&self) -> Duration {
        Duration::from_nanos(self.max_ns)
    }

    /// The mean observation.
    pub fn mean(&self) -> Duration {
        if self.total == 0 {
            return Duration::ZERO;
        }
        Duration::from_nanos(u64::try_from(self.sum_ns / u128::from(self.total)).unwrap_or(0))
    }

    /// The `q`-quantile (`0.5` median, `0.99`), as the upper edge of its bucket, never above
    /// the maximum; zero when empty.
    pub fn quantile(&self, q: f64) -> Duration {
        if self.total == 0 {
            return Duration::ZERO;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Duration::from_nanos(bucket_upper(i).min(self.max_ns));
            }
        }
        self.max()
    }

    /// `p50 / p99 / max` in milliseconds, for tables.
    pub fn summary_ms(&self) -> (f64, f64, f64) {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        (
            ms(self.quantile(0.5)),
            ms(self.quantile(0.99)),
            ms(self.max()),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn quantiles_of_a_known_set() {
        let mut h = Histogram::new();
        for ms in 1..=100u64 {
            h.record(Duration::from_millis(ms));
        }
        assert_eq!(h.count(), 100);
        assert_eq!(h.max(), Duration::from_millis(100));
        assert_eq!(h.min(), Duration::from_millis(1));
        let p50 = h.quantile(0.5).as_secs_f64() * 1e3;
        assert!((50.0..=50.0 * 1.07).contains(&p50), "{p50}");
        let p99 = h.quantile(0.99).as_secs_f64() * 1e3;
        assert!((99.0..=100.0).contains(&p99), "{p99}");
        assert_eq!(Histogram::new().quantile(0.5), Duration::ZERO);
    }

    proptest! {
        #[test]
        fn every_value_lies_in_its_bucket(ns in 0u64..(1u64 << 40)) {
            let b = bucket_of(ns);
            prop_assert!(bucket_upper(b) >= ns || b == BUCKETS - 1);
            if b > 0 && b < BUCKETS - 1 {
                prop_assert!(bucket_upper(b - 1) < ns);
                // Resolution: the bucket is at most 1/16 of its value wide.
                prop_assert!(bucket_upper(b) - ns <= ns / 16 + 1);
            }
        }
    }
}
