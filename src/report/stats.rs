//! Summary statistics of a per-frame error (docs/report.md, "Statistics").

use serde::Serialize;

/// Statistics over frames. Percentiles interpolate linearly between order statistics (the
/// sample at rank `p (n - 1)`, NumPy's default), so the median of an even count is the mean of
/// the middle two.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub count: usize,
    pub mean: f64,
    pub median: f64,
    pub p90: f64,
    /// The headline's tail (report.html).
    pub p95: f64,
    pub max: f64,
    /// Root mean square.
    pub rms: f64,
}

/// `None` for no values. NaNs are not expected (errors are finite by construction).
pub fn summarize(values: &[f64]) -> Option<Summary> {
    if values.is_empty() {
        return None;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len() as f64;
    Some(Summary {
        count: sorted.len(),
        mean: sorted.iter().sum::<f64>() / n,
        median: percentile(&sorted, 0.5),
        p90: percentile(&sorted, 0.9),
        p95: percentile(&sorted, 0.95),
        max: sorted[sorted.len() - 1],
        rms: (sorted.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
    })
}

/// `sorted` must be non-empty and ascending; `p` in [0, 1].
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    let rank = p * (sorted.len() - 1) as f64;
    let lo = rank.floor() as usize;
    let hi = rank.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (rank - lo as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_summary() {
        // Sorted: 1 2 3 4 10. Median 3; p90 at rank 3.6: 4 + 0.6 * 6 = 7.6.
        let s = summarize(&[4.0, 1.0, 10.0, 3.0, 2.0]).unwrap();
        assert_eq!(s.count, 5);
        assert_eq!(s.mean, 4.0);
        assert_eq!(s.median, 3.0);
        assert!((s.p90 - 7.6).abs() < 1e-12, "{}", s.p90);
        // p95 at rank 3.8: 4 + 0.8 * 6 = 8.8.
        assert!((s.p95 - 8.8).abs() < 1e-12, "{}", s.p95);
        assert_eq!(s.max, 10.0);
        assert!((s.rms - (130.0f64 / 5.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn even_count_median_and_single_value() {
        let s = summarize(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(s.median, 2.5);
        assert!((s.p90 - 3.7).abs() < 1e-12);
        let one = summarize(&[5.0]).unwrap();
        assert_eq!(
            (one.median, one.p90, one.max, one.rms),
            (5.0, 5.0, 5.0, 5.0)
        );
        assert!(summarize(&[]).is_none());
    }
}
