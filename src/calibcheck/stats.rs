//! Small statistics the check uses: medians and percentiles that skip NaN, and the face-size
//! normalisation that puts every camera's residuals on one scale.

/// Median of the finite values (NaN when there are none).
pub fn median(values: &[f64]) -> f64 {
    percentile(values, 50.0)
}

/// Linear-interpolated percentile `p` (0..=100) of the finite values (NaN when there are none).
pub fn percentile(values: &[f64], p: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let pos = (p / 100.0).clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// FaceMesh landmarks of the outer eye corners.
pub const EYE_CORNERS: [usize; 2] = [33, 263];

/// The eye-corner distance of one observation, pixels.
pub fn eye_distance(targets: &[[f64; 2]]) -> Option<f64> {
    let (a, b) = (targets.get(EYE_CORNERS[0])?, targets.get(EYE_CORNERS[1])?);
    let d = (a[0] - b[0]).hypot(a[1] - b[1]);
    (d.is_finite() && d > 0.0).then_some(d)
}

/// The eye-corner distance that normalised residuals refer to: a residual of `r` pixels in a
/// camera whose median eye distance is `e` pixels is `r * REFERENCE_EYE_PX / e` normalised
/// pixels. A knock of a given angle moves the face by the same fraction of its size in every
/// camera, and FaceMesh's error scales with the face's size too, so one threshold serves wide
/// and narrow lenses and every plate size.
pub const REFERENCE_EYE_PX: f64 = 100.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_skip_nan() {
        let v = [3.0, f64::NAN, 1.0, 2.0, 4.0];
        assert_eq!(median(&v), 2.5);
        assert_eq!(percentile(&v, 100.0), 4.0);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert!(median(&[f64::NAN]).is_nan());
    }
}
