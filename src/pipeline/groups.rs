//! Landmark groups of the solve's stages (Bao et al. Sec. 4 and 5): which FaceMesh landmarks move
//! with the jaw, which belong to the mouth, and the contours whose consecutive differences make
//! the edge term E2. The groups come from the rig's jaw skinning weights and `rig::regions`,
//! never from hand-written index lists: on a rig built on the MediaPipe canonical mesh (vertex i
//! is FaceMesh landmark i, docs/rig.md) a landmark is a jaw landmark when its vertex follows the
//! jaw; on any other rig the lower lip and chin regions stand in. Either way the groups only
//! weight residuals: no energy pairs a landmark with a vertex.

use crate::energies::{FACEMESH_FACE_OVAL, LandmarkWeights};
use crate::networks::landmarks::FACEMESH_POINTS;
use crate::rig::Rig;
use crate::rig::regions::*;

/// Landmark sets of the FaceMesh topology, derived from a rig.
#[derive(Clone, Debug)]
pub struct LandmarkGroups {
    /// `true` where the landmark moves with the jaw.
    pub jaw: Vec<bool>,
    /// `true` on the lips.
    pub mouth: Vec<bool>,
    /// `true` on the mask's rim (FaceMesh's face oval), the least trustworthy landmarks.
    pub rim: Vec<bool>,
    /// Consecutive landmark pairs along the lip, eye, brow and face-oval contours (E2).
    pub edges: Vec<(usize, usize)>,
}

/// A jaw skinning weight above this makes a landmark a jaw landmark (the mouth corners, at
/// about one half, are on the fence and count as jaw: they open with it).
const JAW_WEIGHT: f64 = 0.45;

impl LandmarkGroups {
    pub fn new(rig: &Rig) -> Self {
        let n = FACEMESH_POINTS;
        let mut jaw = vec![false; n];
        let canonical = rig.num_vertices() >= n && rig.jaw().weights.len() >= n;
        if canonical {
            for (i, j) in jaw.iter_mut().enumerate() {
                *j = rig.jaw().weights[i] > JAW_WEIGHT;
            }
        } else {
            let oval = &FACEMESH_FACE_OVAL;
            // The oval's lower half, around the chin (152).
            let chin = oval.iter().position(|&i| i == CHIN).unwrap_or(0);
            let lower = (chin.saturating_sub(7)..(chin + 8).min(oval.len())).map(|k| oval[k]);
            for i in LIP_LOWER_OUTER
                .iter()
                .chain(LIP_LOWER_INNER.iter())
                .copied()
                .chain([CHIN])
                .chain(lower)
            {
                jaw[i] = true;
            }
        }
        let mut mouth = vec![false; n];
        for c in [
            &LIP_UPPER_OUTER,
            &LIP_LOWER_OUTER,
            &LIP_UPPER_INNER,
            &LIP_LOWER_INNER,
        ] {
            for &i in c.iter() {
                mouth[i] = true;
            }
        }
        let mut rim = vec![false; n];
        for &i in &FACEMESH_FACE_OVAL {
            rim[i] = true;
        }
        let mut edges = Vec::new();
        let chains: [&[usize]; 12] = [
            &LIP_UPPER_OUTER,
            &LIP_LOWER_OUTER,
            &LIP_UPPER_INNER,
            &LIP_LOWER_INNER,
            &EYE_R_UPPER,
            &EYE_R_LOWER,
            &EYE_L_UPPER,
            &EYE_L_LOWER,
            &BROW_R[..5],
            &BROW_R[5..],
            &BROW_L[..5],
            &BROW_L[5..],
        ];
        for c in chains {
            edges.extend(c.windows(2).map(|w| (w[0], w[1])));
        }
        let oval = &FACEMESH_FACE_OVAL;
        edges.extend((0..oval.len()).map(|k| (oval[k], oval[(k + 1) % oval.len()])));
        Self {
            jaw,
            mouth,
            rim,
            edges,
        }
    }

    /// Per-landmark weights: `rim_weight` on the face oval, `jaw_weight` on the jaw landmarks,
    /// `mouth_weight` on the lips, 1 elsewhere (a landmark in several groups takes the product).
    pub fn weights(&self, rim_weight: f64, jaw_weight: f64, mouth_weight: f64) -> LandmarkWeights {
        let w = (0..self.jaw.len())
            .map(|i| {
                let mut w = 1.0;
                if self.rim[i] {
                    w *= rim_weight;
                }
                if self.jaw[i] {
                    w *= jaw_weight;
                }
                if self.mouth[i] {
                    w *= mouth_weight;
                }
                w
            })
            .collect();
        LandmarkWeights::new(w).expect("group weights are finite and non-negative")
    }

    pub fn jaw_count(&self) -> usize {
        self.jaw.iter().filter(|j| **j).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demo_rig_groups_follow_its_jaw() {
        let rig = Rig::demo(&Default::default())
            .expect("the demo rig needs the fetched canonical mesh: scripts/fetch-assets.sh");
        let g = LandmarkGroups::new(&rig);
        // The lower lip and chin open with the jaw; the eyes, brows and upper lip do not.
        assert!(LIP_LOWER_INNER[3..8].iter().all(|&i| g.jaw[i]));
        assert!(g.jaw[CHIN]);
        assert!(
            EYE_L_UPPER
                .iter()
                .chain(&BROW_R)
                .chain(&LIP_UPPER_INNER[3..8])
                .all(|&i| !g.jaw[i])
        );
        let n = g.jaw_count();
        assert!((40..250).contains(&n), "{n} jaw landmarks");
        let w = g.weights(0.25, 0.0, 4.0);
        assert_eq!(w.get(CHIN), 0.0);
        assert_eq!(w.get(LIP_UPPER_INNER[5]), 4.0);
        assert_eq!(w.get(FACEMESH_FACE_OVAL[0]), 0.25);
        assert!(g.edges.contains(&(61, 185)));
    }
}
