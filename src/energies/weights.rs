//! Per-landmark weights of a landmark residual block. A landmark's two residuals (x, y) are
//! multiplied by `sqrt(w)`, so its cost is `w/2 · |Δ|²` (docs/conventions.md, "Landmark
//! residuals"); weight 0 drops the landmark from the block altogether.

use crate::networks::landmarks::FACEMESH_POINTS;

/// MediaPipe's FaceMesh face oval (the mask's silhouette, forehead to chin and back), landmark
/// indices. On a mask-only rig without hair, ears or neck these rim and jaw-contour landmarks are
/// the least trustworthy on renders (a judgement: no measurement of it is recorded in the
/// repository).
pub const FACEMESH_FACE_OVAL: [usize; 36] = [
    10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378, 400, 377, 152,
    148, 176, 149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21, 54, 103, 67, 109,
];

/// One non-negative weight per landmark of the network.
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkWeights(Vec<f64>);

impl LandmarkWeights {
    /// Weight 1 on each of `count` landmarks.
    pub fn uniform(count: usize) -> Self {
        Self(vec![1.0; count])
    }

    /// Checked: every weight finite and non-negative.
    pub fn new(weights: Vec<f64>) -> Result<Self, String> {
        if let Some((i, w)) = weights
            .iter()
            .enumerate()
            .find(|(_, w)| !(w.is_finite() && **w >= 0.0))
        {
            return Err(format!(
                "landmark {i} has weight {w}; weights must be finite and >= 0"
            ));
        }
        Ok(Self(weights))
    }

    /// FaceMesh's 468 landmarks: 1 on interior ones, `rim` on the face oval.
    pub fn facemesh_interior_over_rim(rim: f64) -> Self {
        let mut w = vec![1.0; FACEMESH_POINTS];
        for &i in &FACEMESH_FACE_OVAL {
            w[i] = rim.max(0.0);
        }
        Self(w)
    }

    /// Only the listed landmarks, weight 1 (e.g. a subset to make a block cheaper to solve).
    pub fn subset(count: usize, indices: &[usize]) -> Result<Self, String> {
        let mut w = vec![0.0; count];
        for &i in indices {
            *w.get_mut(i)
                .ok_or_else(|| format!("landmark {i} is out of range for {count} landmarks"))? =
                1.0;
        }
        Ok(Self(w))
    }

    /// Every weight times `factor` (clamped at 0).
    pub fn scaled(&self, factor: f64) -> Self {
        Self(self.0.iter().map(|w| w * factor.max(0.0)).collect())
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    pub fn get(&self, i: usize) -> f64 {
        self.0[i]
    }

    /// `(landmark, sqrt(weight))` of the landmarks with a positive weight, in index order: the
    /// block's residual rows are `2k, 2k + 1` for the k-th of them.
    pub fn active(&self) -> Vec<(usize, f64)> {
        self.0
            .iter()
            .enumerate()
            .filter(|(_, w)| **w > 0.0)
            .map(|(i, w)| (i, w.sqrt()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_and_validation() {
        let w = LandmarkWeights::facemesh_interior_over_rim(0.25);
        assert_eq!(w.len(), 468);
        assert_eq!(w.get(152), 0.25);
        assert_eq!(w.get(1), 1.0);
        let a = w.active();
        assert_eq!(a.len(), 468);
        assert_eq!(a[10].1, 0.5);
        assert_eq!(
            LandmarkWeights::facemesh_interior_over_rim(0.0)
                .active()
                .len(),
            468 - 36
        );
        assert!(LandmarkWeights::new(vec![1.0, -1.0]).is_err());
        assert!(LandmarkWeights::new(vec![f64::NAN]).is_err());
        assert!(LandmarkWeights::subset(10, &[3, 12]).is_err());
        assert_eq!(
            LandmarkWeights::subset(10, &[3, 7]).unwrap().active(),
            vec![(3, 1.0), (7, 1.0)]
        );
        let mut sorted = FACEMESH_FACE_OVAL.to_vec();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), 36);
    }
}
