//! A single change point in a per-frame series of one or more components (docs/accuracy.md,
//! "Calibration check"): the split into two segments whose component-wise means differ by the
//! most standard errors of the series' own frame-to-frame noise. Entries with a NaN (frames
//! without the statistic) are skipped.

use serde::Serialize;

use super::stats::median;

/// The robust noise scale of a series: its first differences are insensitive to one step.
pub fn noise(values: &[f64]) -> f64 {
    let d: Vec<f64> = values.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    1.4826 * median(&d) / std::f64::consts::SQRT_2
}

/// The best split of a multi-component series (every entry the same length; an entry with a
/// non-finite component is skipped).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChangeNd {
    /// Index (into the series) of the first entry of the second segment.
    pub index: usize,
    /// Per component, the mean of the first segment and of the second.
    pub before: Vec<f64>,
    pub after: Vec<f64>,
    /// `after - before` per component.
    pub step: Vec<f64>,
    /// Per component, the frame-to-frame noise (as [`noise`], floored).
    pub noise: Vec<f64>,
    /// The step's length in standard errors: `sqrt(sum_j (step_j / se_j)^2)`, where `se_j` is
    /// the standard error of a difference of two means under component `j`'s noise.
    pub score: f64,
}

/// The split of a multi-component series (e.g. a camera's per-frame rotation, degrees) whose
/// step between the two segments' component-wise means is the most standard errors, with at
/// least `min_segment` usable entries on each side. Means, not medians: FaceMesh's bias drifts
/// with the head's pose, and a segment's median follows the drift to wherever its middle entry
/// is, which pulls the best split off a knock's frame (measured: 4 frames late on a pair of
/// tri-rig seed 1); the callers leave outlier frames out first. Both directions count: the components are
/// signed (a knock moves the image one way), so there is no "rise". `noise_floor[j]` keeps a
/// nearly constant component from scoring an arbitrarily large step.
pub fn best_change_nd(
    series: &[Vec<f64>],
    min_segment: usize,
    noise_floor: &[f64],
) -> Option<ChangeNd> {
    let d = noise_floor.len();
    let idx: Vec<usize> = (0..series.len())
        .filter(|&i| series[i].len() == d && series[i].iter().all(|v| v.is_finite()))
        .collect();
    let n = idx.len();
    let m = min_segment.max(1);
    if d == 0 || n < 2 * m {
        return None;
    }
    let comp: Vec<Vec<f64>> = (0..d)
        .map(|j| idx.iter().map(|&i| series[i][j]).collect())
        .collect();
    let sigma: Vec<f64> = comp
        .iter()
        .zip(noise_floor)
        .map(|(x, f)| noise(x).max(*f))
        .collect();
    let mut best: Option<ChangeNd> = None;
    for k in m..=n - m {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let before: Vec<f64> = comp.iter().map(|x| mean(&x[..k])).collect();
        let after: Vec<f64> = comp.iter().map(|x| mean(&x[k..])).collect();
        let step: Vec<f64> = after.iter().zip(&before).map(|(a, b)| a - b).collect();
        let w = (1.0 / k as f64 + 1.0 / (n - k) as f64).sqrt();
        let score = step
            .iter()
            .zip(&sigma)
            .map(|(s, g)| (s / (w * g)).powi(2))
            .sum::<f64>()
            .sqrt();
        if best.as_ref().is_none_or(|b| score > b.score) {
            best = Some(ChangeNd {
                index: idx[k],
                before,
                after,
                step,
                noise: sigma.clone(),
                score,
            });
        }
    }
    best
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

    fn one(x: &[f64]) -> Vec<Vec<f64>> {
        x.iter().map(|v| vec![*v]).collect()
    }

    #[test]
    fn a_step_is_found_at_its_frame_and_a_flat_series_scores_low() {
        let mut x = noisy(24, 1);
        for v in &mut x[13..] {
            *v += 1.0;
        }
        let c = best_change_nd(&one(&x), 2, &[1e-3]).unwrap();
        assert_eq!(c.index, 13);
        assert!((c.step[0] - 1.0).abs() < 0.15, "{c:?}");
        assert!(c.score > 10.0, "{c:?}");
        let flat = best_change_nd(&one(&noisy(24, 1)), 2, &[1e-3]).unwrap();
        assert!(
            flat.score < c.score / 4.0 && flat.step[0].abs() < 0.2,
            "{flat:?}"
        );
        // A fall is found as well as a rise.
        let down: Vec<f64> = x.iter().map(|v| -v).collect();
        let d = best_change_nd(&one(&down), 2, &[1e-3]).unwrap();
        assert_eq!(d.index, 13);
        assert!((d.score - c.score).abs() < 1e-9);
    }

    #[test]
    fn nan_frames_are_skipped_and_short_series_have_no_change() {
        let mut x = noisy(12, 2);
        for v in &mut x[6..] {
            *v += 2.0;
        }
        x[6] = f64::NAN;
        x[2] = f64::NAN;
        let c = best_change_nd(&one(&x), 2, &[1e-3]).unwrap();
        assert_eq!(c.index, 7, "the first finite entry after the step");
        assert!(best_change_nd(&one(&[1.0, 2.0, 3.0]), 2, &[1e-3]).is_none());
    }

    #[test]
    fn a_step_in_a_two_component_series_is_found_and_scored_in_both_directions() {
        // Two components, a step of (0.3, -0.4) from index 10 on, noise about 0.05.
        let mut x: Vec<Vec<f64>> = noisy(24, 3)
            .iter()
            .zip(noisy(24, 7))
            .map(|(a, b)| vec![0.5 * (a - 1.0), 0.5 * (b - 1.0) + 2.0])
            .collect();
        let flat = best_change_nd(&x, 2, &[1e-3, 1e-3]).unwrap();
        for v in &mut x[10..] {
            v[0] += 0.3;
            v[1] -= 0.4;
        }
        x[4] = vec![f64::NAN, 0.0];
        let c = best_change_nd(&x, 2, &[1e-3, 1e-3]).unwrap();
        assert_eq!(c.index, 10, "{c:?}");
        assert!((c.step[0] - 0.3).abs() < 0.06, "{c:?}");
        assert!((c.step[1] + 0.4).abs() < 0.06, "{c:?}");
        assert!(
            c.score > 10.0 && c.score > 4.0 * flat.score,
            "{c:?} {flat:?}"
        );
        // A component with no step adds little: the score is about the moving one's alone.
        let one: Vec<Vec<f64>> = x.iter().map(|v| vec![v[0]]).collect();
        let c1 = best_change_nd(&one, 2, &[1e-3]).unwrap();
        assert!(c1.score <= c.score + 1e-9);
        // The floor caps a noiseless series' score.
        let exact: Vec<Vec<f64>> = (0..12)
            .map(|i| vec![if i < 6 { 0.0 } else { 1.0 }])
            .collect();
        let e = best_change_nd(&exact, 2, &[0.1]).unwrap();
        assert_eq!(e.index, 6);
        let se = 0.1 * (2.0f64 / 6.0).sqrt();
        assert!((e.score - 1.0 / se).abs() < 1e-9, "{e:?}");
        assert!(best_change_nd(&exact[..3], 2, &[0.1]).is_none());
    }
}
