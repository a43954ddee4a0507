//! Rig evaluation (paper Eq. 1) and its analytic derivatives:
//! `x(w) = neutral + sum_k w_k B_k`; jaw skinning `x_s = x + s (R_j (x - c) + c + t_j - x)`;
//! rigid pose `x_R = R x_s + t`. See docs/conventions.md, section "Rig".

use nalgebra::{Matrix3, Vector3};

use super::params::{ParamId, ParamSelection, RigParams};
use super::{Rig, RigError};
use crate::mesh::{TriangleMesh, VertexTangents};

impl Rig {
    fn check_weights(&self, p: &RigParams) -> Result<(), RigError> {
        if p.weights.len() != self.blendshapes.len() {
            return Err(RigError::WeightCount {
                expected: self.blendshapes.len(),
                found: p.weights.len(),
            });
        }
        Ok(())
    }

    /// `x(w)`: neutral plus weighted blendshape deltas, rig frame, before the jaw.
    pub fn blend(&self, p: &RigParams) -> Result<Vec<Vector3<f64>>, RigError> {
        self.check_weights(p)?;
        let mut x = self.neutral.clone();
        for (b, &w) in self.blendshapes.iter().zip(&p.weights.0) {
            if w != 0.0 {
                for (&i, d) in b.indices.iter().zip(&b.deltas) {
                    x[i as usize] += d * w;
                }
            }
        }
        Ok(x)
    }

    /// Vertices in the rig frame after blendshapes and jaw skinning, before the rigid pose.
    pub fn evaluate_rig_frame(&self, p: &RigParams) -> Result<Vec<Vector3<f64>>, RigError> {
        let mut x = self.blend(p)?;
        let rj = p.jaw.rotation.matrix();
        let c = self.jaw.pivot;
        let tj = p.jaw.translation;
        for (xi, &s) in x.iter_mut().zip(&self.jaw.weights) {
            if s != 0.0 {
                let moved = rj * (*xi - c) + c + tj;
                *xi += (moved - *xi) * s;
            }
        }
        Ok(x)
    }

    fn mesh_with(&self, positions: Vec<Vector3<f64>>) -> TriangleMesh {
        TriangleMesh {
            positions,
            triangles: self.triangles.clone(),
            uvs: self.uvs.clone(),
        }
    }

    /// The posed mesh in metres, in the reference frame.
    pub fn evaluate(&self, p: &RigParams) -> Result<TriangleMesh, RigError> {
        let r = p.pose.matrix();
        let t = p.pose.translation;
        let x = self
            .evaluate_rig_frame(p)?
            .into_iter()
            .map(|v| r * v + t)
            .collect();
        Ok(self.mesh_with(x))
    }

    /// The posed mesh and `d positions / d p` for each selected parameter, in selection order,
    /// named as in docs/conventions.md, section "Rig".
    pub fn evaluate_with_tangents(
        &self,
        p: &RigParams,
        selection: &ParamSelection,
    ) -> Result<(TriangleMesh, VertexTangents), RigError> {
        let blended = self.blend(p)?;
        let n = blended.len();
        for id in &selection.0 {
            if let ParamId::Blendshape(k) = id
                && *k >= self.blendshapes.len()
            {
                return Err(RigError::Invalid {
                    rig: self.name.clone(),
                    message: format!(
                        "selection asks for blendshape {k} of {}",
                        self.blendshapes.len()
                    ),
                });
            }
        }
        let r = p.pose.matrix();
        let dr = p.pose.rotation.matrix_derivatives();
        let rj = p.jaw.rotation.matrix();
        let drj = p.jaw.rotation.matrix_derivatives();
        let c = self.jaw.pivot;
        let tj = p.jaw.translation;
        let s = &self.jaw.weights;
        let skinned: Vec<Vector3<f64>> = blended
            .iter()
            .zip(s)
            .map(|(x, &s)| x + (rj * (x - c) + c + tj - x) * s)
            .collect();
        let positions: Vec<Vector3<f64>> =
            skinned.iter().map(|x| r * x + p.pose.translation).collect();
        // d x_s / d x = (1 - s) I + s R_j, applied to a blendshape delta.
        let skin_jacobian =
            |i: usize| -> Matrix3<f64> { Matrix3::identity() * (1.0 - s[i]) + rj * s[i] };
        let mut tangents = Vec::with_capacity(selection.len());
        for id in &selection.0 {
            let tan: Vec<Vector3<f64>> = match *id {
                ParamId::Rotation(a) => skinned.iter().map(|x| dr[a] * x).collect(),
                ParamId::Translation(a) => vec![Vector3::ith(a, 1.0); n],
                ParamId::JawRotation(a) => {
                    let m = r * drj[a];
                    blended
                        .iter()
                        .zip(s)
                        .map(|(x, &s)| m * (x - c) * s)
                        .collect()
                }
                ParamId::JawTranslation(a) => {
                    let col = r.column(a).into_owned();
                    s.iter().map(|&s| col * s).collect()
                }
                ParamId::Blendshape(k) => {
                    let b = &self.blendshapes[k];
                    let mut tan = vec![Vector3::zeros(); n];
                    for (&i, d) in b.indices.iter().zip(&b.deltas) {
                        let i = i as usize;
                        tan[i] = r * (skin_jacobian(i) * d);
                    }
                    tan
                }
            };
            tangents.push(tan);
        }
        let names = selection
            .0
            .iter()
            .map(|id| id.name(&self.blendshape_names))
            .collect();
        Ok((
            self.mesh_with(positions),
            VertexTangents { names, tangents },
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::test_rigs::small_rig;
    use crate::rig::{EulerXyz, JawPose, Pose, Weights};

    fn test_params() -> RigParams {
        RigParams {
            pose: Pose {
                rotation: EulerXyz::new(2.9, 0.3, -0.4),
                translation: Vector3::new(0.01, -0.02, 0.6),
            },
            jaw: JawPose {
                rotation: EulerXyz::new(0.2, -0.05, 0.03),
                translation: Vector3::new(0.001, -0.002, 0.003),
            },
            weights: Weights(vec![0.7, -0.2, 0.4]),
        }
    }

    #[test]
    fn every_analytic_derivative_matches_central_differences() {
        let rig = small_rig();
        let p = test_params();
        let sel = ParamSelection::all(rig.blendshapes().len());
        let (mesh, tan) = rig.evaluate_with_tangents(&p, &sel).unwrap();
        let plain = rig.evaluate(&p).unwrap();
        for (a, b) in mesh.positions.iter().zip(&plain.positions) {
            assert!((a - b).norm() < 1e-15);
        }
        assert_eq!(tan.names[0], "rot_x");
        assert_eq!(tan.names[11], "jaw_tz");
        assert_eq!(tan.names[12], "s0");
        let h = 1e-6;
        for (k, id) in sel.0.iter().enumerate() {
            let mut plus = p.clone();
            let mut minus = p.clone();
            plus.set(*id, p.get(*id) + h);
            minus.set(*id, p.get(*id) - h);
            let xp = rig.evaluate(&plus).unwrap().positions;
            let xm = rig.evaluate(&minus).unwrap().positions;
            let mut num = 0.0;
            let mut den = 0.0;
            for i in 0..xp.len() {
                let fd = (xp[i] - xm[i]) / (2.0 * h);
                num += (fd - tan.tangents[k][i]).norm_squared();
                den += tan.tangents[k][i].norm_squared();
            }
            assert!(den > 0.0, "{}: zero tangent", tan.names[k]);
            let rel = (num / den).sqrt();
            assert!(rel < 1e-6, "{}: relative error {rel:e}", tan.names[k]);
        }
    }

    #[test]
    fn skinning_follows_weights() {
        let rig = small_rig();
        let mut p = rig.neutral_params();
        p.jaw.translation = Vector3::new(0.0, -0.01, 0.0);
        let x = rig.evaluate(&p).unwrap().positions;
        for (i, (a, b)) in x.iter().zip(rig.neutral()).enumerate() {
            let expected = -0.01 * rig.jaw().weights[i];
            assert!((a.y - b.y - expected).abs() < 1e-15);
        }
    }

    #[test]
    fn wrong_weight_count_is_an_error() {
        let rig = small_rig();
        let mut p = rig.neutral_params();
        p.weights.0.pop();
        let err = rig.evaluate(&p).unwrap_err().to_string();
        assert!(err.contains("3 blendshapes but 2 weights"), "{err}");
    }
}
