//! Latency histograms (hdrhistogram) and their summary as protocol's
//! [`Percentiles`], as every service reports them.

use hdrhistogram::Histogram;
use protocol::Percentiles;

/// A histogram of nanoseconds from 1 ns to 100 s at 3 significant digits.
pub fn latency_histogram() -> Histogram<u64> {
    // The bounds are valid constants (low >= 1, high >= 2 low, sigfig <= 5).
    Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid histogram bounds")
}

/// min, p50, p99, p99.9 and max of a histogram (zeros when empty).
pub fn percentiles(h: &Histogram<u64>) -> Percentiles {
    if h.is_empty() {
        return Percentiles::default();
    }
    Percentiles {
        min_ns: h.min(),
        p50_ns: h.value_at_quantile(0.5),
        p99_ns: h.value_at_quantile(0.99),
        p999_ns: h.value_at_quantile(0.999),
        max_ns: h.max(),
    }
}
