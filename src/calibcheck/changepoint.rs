//! A single change point in a per-frame series (docs/accuracy.md, "Calibration check"): the split
//! into two segments with the least total absolute deviation from their medians, its step
//! scored against the series' own frame-to-frame noise. NaN entries (frames without the statistic) are skipped.

use serde::Serialize;

use super::stats::median;

/// The best split of a series.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Change {
    /// Index (into the series) of the first entry of the second segment.
    pub index: usize,
    pub median_before: f64,
    pub median_after: f64,
    /// `median_after - median_before`.
    pub step: f64,
    /// Frame-to-frame noise of the series: 1.4826 MAD of the first differences over √2.
    pub noise: f64,
    /// `|step|` over its standard error under that noise.
    pub score: f64,
}

/// The robust noise scale of a series: its first differences are insensitive to one step.
pub fn noise(values: &[f64]) -> f64 {
    let d: Vec<f64> = values.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    1.4826 * median(&d) / std::f64::consts::SQRT_2
}

/// The best single rise (the second segment's median above the first's) with at least `min_segment` finite entries on each side.
/// `noise_floor` keeps a nearly constant series from scoring an arbitrarily large step.
pub fn best_change(series: &[f64], min_segment: usize, noise_floor: f64) -> Option<Change> {
    let idx: Vec<usize> = (0..series.len())
        .filter(|&i| series[i].is_finite())
        .collect();
    let x: Vec<f64> = idx.iter().map(|&i| series[i]).collect();
    let n = x.len();
    let m = min_segment.max(1);
    if n < 2 * m {
        return None;
    }
    let sigma = noise(&x).max(noise_floor);
    // The split: least total absolute deviation from the two segments' medians (the robust
    // two-segment fit); then its step is scored.
    let l1 = |v: &[f64], m: f64| v.iter().map(|x| (x - m).abs()).sum::<f64>();
    // Only rises: a calibration made before the shoot fits its first frames best.
    let k = (m..=n - m)
        .filter(|&k| median(&x[k..]) > median(&x[..k]))
        .min_by(|&i, &j| {
            let c = |k: usize| l1(&x[..k], median(&x[..k])) + l1(&x[k..], median(&x[k..]));
            c(i).total_cmp(&c(j))
        })?;
    let (a, b) = (median(&x[..k]), median(&x[k..]));
    let step = b - a;
    // A median's standard error is about 1.25 sigma / sqrt(n).
    let se = 1.25 * sigma * (1.0 / k as f64 + 1.0 / (n - k) as f64).sqrt();
    Some(Change {
        index: idx[k],
        median_before: a,
        median_after: b,
        step,
        noise: sigma,
        score: step.abs() / se,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noisy(n: usize, seed: u64) -> Vec<f64> {
        // A deterministic wobble standing in for per-frame noise.
        (0..n)
            .map(|i| 1.0 + 0.1 * ((i as f64 * 1.7 + seed as f64).sin() + (i as f64 * 0.61).cos()))
            .collect()
    }

    #[test]
    fn a_step_is_found_at_its_frame_and_a_flat_series_scores_low() {
        let mut x = noisy(24, 1);
        for v in &mut x[13..] {
            *v += 1.0;
        }
        let c = best_change(&x, 2, 1e-3).unwrap();
        assert_eq!(c.index, 13);
        assert!((c.step - 1.0).abs() < 0.15, "{c:?}");
        assert!(c.score > 10.0, "{c:?}");
        let flat = best_change(&noisy(24, 1), 2, 1e-3).unwrap();
        assert!(
            flat.score < c.score / 4.0 && flat.step.abs() < 0.2,
            "{flat:?}"
        );
    }

    #[test]
    fn nan_frames_are_skipped_and_short_series_have_no_change() {
        let mut x = noisy(12, 2);
        for v in &mut x[6..] {
            *v += 2.0;
        }
        x[6] = f64::NAN;
        x[2] = f64::NAN;
        let c = best_change(&x, 2, 1e-3).unwrap();
        assert_eq!(c.index, 7, "the first finite entry after the step");
        assert!(best_change(&[1.0, 2.0, 3.0], 2, 1e-3).is_none());
    }
}
