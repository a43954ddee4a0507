//! The landmark residual block of one (camera, frame):
//! `r = sqrt(w) ⊙ (N(F(p)) - N(F*))` in plate pixels, where `F(p)` is the rig rendered at the
//! parameters `p` through the camera and seen through the plate observation's fixed crop, and
//! `N(F*)` the observation's targets (docs/conventions.md, "Landmark residuals").
//!
//! Jacobian, with the crop held fixed (dD/dF = 0): rig parameter → vertex tangents
//! (`Rig::evaluate_with_tangents`) → the renderer's tangent images → the sRGB encoding's
//! derivative → the landmark network's exact forward-mode JVP → the crop-to-plate similarity.
//!
//! The render is made straight into the crop at network resolution ([`RenderPath::CropCamera`]:
//! the crop as a change of camera, `render::crop_camera`), which is ~(plate area / 192²) cheaper
//! than rendering the whole plate and resampling it ([`RenderPath::FullFrame`], the same
//! operations the plate went through). Where the crop's pixels are the plate's the two agree
//! (2.6e-3 px); on a downsampling crop they differ by the resampling's blur (median 0.38 px):
//! test `crop_camera_path_equals_full_frame_path`, numbers in docs/energies.md.
//!
//! Over 700 lines because its unit tests (a stand-in network with a closed-form JVP, Jacobian
//! checks of every block kind) live here and use the private helpers; the block itself is
//! about 550 lines. What it shares with the other blocks is in `blocks.rs`.

use std::sync::Arc;

use facesolve_calib::PinholeCamera;

use super::EnergyError;
use super::blocks::{
    Appearance, EvalTimes, RigBlocks, check_blocks, check_parameter_sizes, posed_rig,
    resample_window, robust_pair,
};
use super::encode::{encode_render, encode_tangent};
use super::observation::PlateObservation;
use super::weights::LandmarkWeights;
use crate::networks::crop::FloatImage;
use crate::networks::landmarks::{
    LandmarkNetwork, PointTangents, landmarks_in_plate, landmarks_jvp_in_plate,
};
use crate::render::{
    Background, MeshTopology, ParameterSet, Renderer, Scene, TangentImages, crop_camera,
};
use crate::rig::{Rig, RigParams};
use crate::solver::{CostError, CostFunction, Loss};
use facesolve_cameras::LinearImage;

/// An encoded render and, when derivatives were asked for, its encoded tangent images.
type EncodedRender = (FloatImage, Option<Vec<FloatImage>>);

/// A landmark network shared by every block (blocks are evaluated in parallel).
pub type SharedNetwork = Arc<dyn LandmarkNetwork + Send + Sync>;

/// Which image the network sees for the render.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RenderPath {
    /// Render directly into the crop at network resolution (the default; cheap).
    #[default]
    CropCamera,
    /// Render the whole plate and resample the crop as the plate was (reference path).
    FullFrame,
}

/// What the networks make of the render at some parameters.
#[derive(Clone, Debug)]
pub struct LandmarkBlockEval {
    /// The block's residuals (`2 × active landmarks`).
    pub residuals: Vec<f64>,
    /// `N(F(p))`: every landmark of the render, plate pixels.
    pub landmarks: Vec<[f64; 2]>,
    /// Per parameter block asked for, the row-major `residuals × block size` Jacobian.
    pub jacobians: Vec<Option<Vec<f64>>>,
}

/// The landmark energy of one camera at one frame as a solver residual block.
pub struct LandmarkBlock {
    rig: Arc<Rig>,
    topology: Arc<MeshTopology>,
    appearance: Arc<Appearance>,
    network: SharedNetwork,
    camera: PinholeCamera,
    observation: PlateObservation,
    active: Vec<(usize, f64)>,
    blocks: RigBlocks,
    sizes: Vec<usize>,
    base: RigParams,
    path: RenderPath,
    /// What the render is composited over: per observation crop (crop-camera path) or one
    /// full-frame image; `None` is the appearance's flat colour.
    plate_background: Option<PlateBackground>,
    /// Contour edges `(i, j, sqrt weight)` of the E2 term, both landmarks active.
    edges: Vec<(usize, usize, f64)>,
    /// Applied to each landmark's (and each edge's) residual pair on its own, so a few wrong
    /// landmarks cannot drag the block (a loss on the whole block could not single them out).
    landmark_loss: Loss,
    times: Option<Arc<EvalTimes>>,
}

/// The undistorted plate as the render's background, resampled for each render path.
#[derive(Clone, Debug)]
struct PlateBackground {
    full: Background,
    crops: Vec<Background>,
}

impl LandmarkBlock {
    /// A block for `observation` seen by `camera` (the undistorted pinhole of the plate, same
    /// size). `base` supplies every rig parameter the blocks do not (held fixed here).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        rig: Arc<Rig>,
        topology: Arc<MeshTopology>,
        appearance: Arc<Appearance>,
        network: SharedNetwork,
        camera: PinholeCamera,
        observation: PlateObservation,
        weights: &LandmarkWeights,
        blocks: RigBlocks,
        base: RigParams,
    ) -> Result<Self, EnergyError> {
        let invalid = |message: String| EnergyError::Invalid {
            camera: observation.camera.clone(),
            frame: observation.frame,
            message,
        };
        if weights.len() != observation.targets.len() {
            return Err(invalid(format!(
                "{} landmark weights for {} observed landmarks",
                weights.len(),
                observation.targets.len()
            )));
        }
        let active = weights.active();
        if active.is_empty() {
            return Err(invalid("every landmark weight is zero".into()));
        }
        if (camera.width as usize, camera.height as usize) != observation.plate_size {
            return Err(invalid(format!(
                "the camera is {}x{} but the plate was {}x{}",
                camera.width, camera.height, observation.plate_size.0, observation.plate_size.1
            )));
        }
        if topology.triangle_count() != rig.triangles().len() {
            return Err(invalid(format!(
                "the topology has {} triangles, the rig {}",
                topology.triangle_count(),
                rig.triangles().len()
            )));
        }
        if observation.crops.is_empty() {
            return Err(invalid("the observation has no crop".into()));
        }
        // The crop cameras must exist (a rolled crop needs square pixels).
        for c in &observation.crops {
            crop_camera(&camera, c, network.input_size() as u32)
                .map_err(|e| invalid(e.to_string()))?;
        }
        let sizes = check_blocks(&rig, &blocks, &base).map_err(invalid)?;
        Ok(Self {
            rig,
            topology,
            appearance,
            network,
            camera,
            observation,
            active,
            blocks,
            sizes,
            base,
            path: RenderPath::default(),
            plate_background: None,
            edges: Vec::new(),
            landmark_loss: Loss::Trivial,
            times: None,
        })
    }

    /// Composites every render over `plate` (the undistorted, linear plate this block's
    /// observation was made on), so the network sees the same hair, neck and background around
    /// the face in the plate and in the render (Bao et al. Sec. 3).
    pub fn with_plate_background(mut self, plate: &LinearImage) -> Result<Self, EnergyError> {
        let invalid = |message: String| EnergyError::Invalid {
            camera: self.observation.camera.clone(),
            frame: self.observation.frame,
            message,
        };
        if plate.channels != 3
            || (plate.width, plate.height) != (self.camera.width, self.camera.height)
        {
            return Err(invalid(format!(
                "the background plate is {}x{} with {} channels; the camera is {}x{} RGB",
                plate.width, plate.height, plate.channels, self.camera.width, self.camera.height
            )));
        }
        let full = crate::render::RgbImage::from_linear(plate);
        let size = self.network.input_size();
        let crops = self
            .observation
            .crops
            .iter()
            .map(|c| Background::Image(resample_window(&full, c, size as u32)))
            .collect();
        self.plate_background = Some(PlateBackground {
            full: Background::Image(full),
            crops,
        });
        Ok(self)
    }

    /// Adds the edge term E2: for each `(i, j)` of consecutive landmarks along a contour, the
    /// residual `(N_j - N_i)(F(p)) - (N_j - N_i)(F*)` with weight `weight` (squared). Edges with
    /// an inactive end are dropped.
    pub fn with_edges(mut self, edges: &[(usize, usize)], weight: f64) -> Self {
        let active: std::collections::HashSet<usize> =
            self.active.iter().map(|&(i, _)| i).collect();
        let s = weight.max(0.0).sqrt();
        self.edges = edges
            .iter()
            .filter(|(i, j)| active.contains(i) && active.contains(j) && s > 0.0)
            .map(|&(i, j)| (i, j, s))
            .collect();
        self
    }

    /// Adds this block's render and network time to `times`.
    pub fn with_times(mut self, times: Arc<EvalTimes>) -> Self {
        self.times = Some(times);
        self
    }

    fn timed<T>(&self, network: bool, f: impl FnOnce() -> T) -> T {
        let start = std::time::Instant::now();
        let out = f();
        if let Some(t) = &self.times {
            if network {
                t.add_network(start);
            } else {
                t.add_render(start);
            }
        }
        out
    }

    /// A robust loss on each landmark's squared residual pair (docs/energies.md).
    pub fn with_landmark_loss(mut self, loss: Loss) -> Self {
        self.landmark_loss = loss;
        self
    }

    pub fn with_render_path(mut self, path: RenderPath) -> Self {
        self.path = path;
        self
    }

    pub fn observation(&self) -> &PlateObservation {
        &self.observation
    }

    pub fn blocks(&self) -> &RigBlocks {
        &self.blocks
    }

    /// `(landmark, sqrt(weight))` per residual pair, in residual order.
    pub fn active_landmarks(&self) -> &[(usize, f64)] {
        &self.active
    }

    fn err_render(&self, source: crate::render::RenderError) -> EnergyError {
        EnergyError::Render {
            camera: self.observation.camera.clone(),
            frame: self.observation.frame,
            source,
        }
    }

    fn err_landmarks(&self, source: crate::networks::landmarks::LandmarkError) -> EnergyError {
        EnergyError::Landmarks {
            camera: self.observation.camera.clone(),
            frame: self.observation.frame,
            source,
        }
    }

    /// Residuals, landmarks and the Jacobians of the blocks with `want[i]`.
    pub fn evaluate_full(
        &self,
        parameters: &[&[f64]],
        want: &[bool],
    ) -> Result<LandmarkBlockEval, EnergyError> {
        let obs = &self.observation;
        check_parameter_sizes(&self.sizes, parameters, want).map_err(|message| {
            EnergyError::Invalid {
                camera: obs.camera.clone(),
                frame: obs.frame,
                message,
            }
        })?;
        let rig_err = |source| EnergyError::Rig {
            camera: obs.camera.clone(),
            frame: obs.frame,
            source,
        };
        let rig_start = std::time::Instant::now();
        let (mesh, tangents) =
            posed_rig(&self.rig, &self.blocks, &self.base, parameters, want).map_err(rig_err)?;
        if let Some(t) = &self.times {
            t.add_render(rig_start);
        }
        let flat = Background::Colour(self.appearance.background);
        let net: &dyn LandmarkNetwork = self.network.as_ref();
        let size = net.input_size();
        let params = tangents.as_ref().map(|vt| ParameterSet {
            vertex: Some(vt),
            lighting: false,
            albedo: None,
        });
        // Renders `camera`, returning the encoded image and, when asked, its encoded tangents.
        let shoot_inner = |camera: PinholeCamera,
                           background: &Background|
         -> Result<EncodedRender, EnergyError> {
            let scene = Scene {
                mesh: &mesh,
                topology: &self.topology,
                albedo: &self.appearance.albedo,
                lighting: &self.appearance.lighting,
                background,
            };
            let renderer = Renderer::new(camera, self.appearance.options);
            let render = renderer.render(&scene).map_err(|e| self.err_render(e))?;
            let (image, slope) = encode_render(render.image());
            let Some(params) = &params else {
                return Ok((image, None));
            };
            let mut t = TangentImages::default();
            renderer
                .tangents_into(&scene, &render, params, &mut t)
                .map_err(|e| self.err_render(e))?;
            let ts = t.images.iter().map(|i| encode_tangent(i, &slope)).collect();
            Ok((image, Some(ts)))
        };
        let shoot = |camera: PinholeCamera,
                     background: &Background|
         -> Result<EncodedRender, EnergyError> {
            self.timed(false, || shoot_inner(camera, background))
        };
        let full = match self.path {
            RenderPath::FullFrame => Some(shoot(
                self.camera,
                self.plate_background.as_ref().map_or(&flat, |b| &b.full),
            )?),
            RenderPath::CropCamera => None,
        };
        // Plate-pixel landmarks and, per selected parameter, their plate-pixel derivatives,
        // averaged over the observation's shifted crops.
        let n_crops = obs.crops.len() as f64;
        let mut landmarks = vec![[0.0; 2]; obs.targets.len()];
        let n_sel = tangents.as_ref().map_or(0, |t| t.len());
        let mut d = vec![vec![[0.0; 2]; obs.targets.len()]; n_sel];
        for (c, crop) in obs.crops.iter().enumerate() {
            let (pts, dp): (Vec<[f64; 2]>, Option<PointTangents>) = match &full {
                None => {
                    let camera = crop_camera(&self.camera, crop, size as u32)
                        .map_err(|e| self.err_render(e))?;
                    let background = self
                        .plate_background
                        .as_ref()
                        .map_or(&flat, |b| &b.crops[c]);
                    let (image, ts) = shoot(camera, background)?;
                    let to_plate = crop.crop_to_plate(size);
                    let j = to_plate.jacobian();
                    let lin = |d: &[f64; 2]| {
                        [
                            j[0][0] * d[0] + j[0][1] * d[1],
                            j[1][0] * d[0] + j[1][1] * d[1],
                        ]
                    };
                    match ts {
                        None => {
                            let lm = self
                                .timed(true, || net.run(&image))
                                .map_err(|e| self.err_landmarks(e))?;
                            (lm.points.iter().map(|&q| to_plate.apply(q)).collect(), None)
                        }
                        Some(ts) => {
                            let jvp = self
                                .timed(true, || net.jvp(&image, &ts))
                                .map_err(|e| self.err_landmarks(e))?;
                            (
                                jvp.value
                                    .points
                                    .iter()
                                    .map(|&q| to_plate.apply(q))
                                    .collect(),
                                Some(
                                    jvp.d_points
                                        .iter()
                                        .map(|dk| dk.iter().map(lin).collect())
                                        .collect(),
                                ),
                            )
                        }
                    }
                }
                Some((image, None)) => {
                    let lm =
                        landmarks_in_plate(net, image, crop).map_err(|e| self.err_landmarks(e))?;
                    (lm.points, None)
                }
                Some((image, Some(ts))) => {
                    let (lm, d) = landmarks_jvp_in_plate(net, image, crop, ts)
                        .map_err(|e| self.err_landmarks(e))?;
                    (lm.points, Some(d))
                }
            };
            if pts.len() != landmarks.len() {
                return Err(EnergyError::Invalid {
                    camera: obs.camera.clone(),
                    frame: obs.frame,
                    message: format!(
                        "{} gave {} landmarks on the render, {} on the plate",
                        net.name(),
                        pts.len(),
                        obs.targets.len()
                    ),
                });
            }
            for (a, q) in landmarks.iter_mut().zip(&pts) {
                a[0] += q[0] / n_crops;
                a[1] += q[1] / n_crops;
            }
            if let Some(dp) = dp {
                for (dk, sk) in d.iter_mut().zip(&dp) {
                    for (a, q) in dk.iter_mut().zip(sk) {
                        a[0] += q[0] / n_crops;
                        a[1] += q[1] / n_crops;
                    }
                }
            }
        }
        // Residual pairs: each active landmark, then each contour edge; each pair robustified on
        // its own as g(r) = sqrt(rho(|r|^2)) r / |r|, so that |g|^2 = rho and the solver's cost
        // stays the robust cost.
        let n_sel_total: usize = self
            .sizes
            .iter()
            .zip(want)
            .filter(|(_, w)| **w)
            .map(|(n, _)| *n)
            .sum();
        let pairs = self.active.len() + self.edges.len();
        let m = 2 * pairs;
        let mut residuals = Vec::with_capacity(m);
        // Row-major m x n_sel_total over the wanted blocks' columns.
        let mut jac_all = vec![0.0; m * n_sel_total];
        let mut push_pair = |k: usize, r: [f64; 2], dr: &dyn Fn(usize) -> [f64; 2]| {
            let (g, dg) = robust_pair(&self.landmark_loss, r);
            residuals.push(g[0]);
            residuals.push(g[1]);
            for col in 0..n_sel_total {
                let d = dr(col);
                jac_all[(2 * k) * n_sel_total + col] = dg[0][0] * d[0] + dg[0][1] * d[1];
                jac_all[(2 * k + 1) * n_sel_total + col] = dg[1][0] * d[0] + dg[1][1] * d[1];
            }
        };
        for (k, &(i, s)) in self.active.iter().enumerate() {
            let r = [
                s * (landmarks[i][0] - obs.targets[i][0]),
                s * (landmarks[i][1] - obs.targets[i][1]),
            ];
            push_pair(k, r, &|col| [s * d[col][i][0], s * d[col][i][1]]);
        }
        for (e, &(i, j, s)) in self.edges.iter().enumerate() {
            let r = [
                s * ((landmarks[j][0] - landmarks[i][0]) - (obs.targets[j][0] - obs.targets[i][0])),
                s * ((landmarks[j][1] - landmarks[i][1]) - (obs.targets[j][1] - obs.targets[i][1])),
            ];
            push_pair(self.active.len() + e, r, &|col| {
                [
                    s * (d[col][j][0] - d[col][i][0]),
                    s * (d[col][j][1] - d[col][i][1]),
                ]
            });
        }
        let mut jacobians = Vec::with_capacity(self.sizes.len());
        let mut offset = 0;
        for (&n, &w) in self.sizes.iter().zip(want) {
            if !w {
                jacobians.push(None);
                continue;
            }
            let mut jac = vec![0.0; m * n];
            for row in 0..m {
                jac[row * n..(row + 1) * n].copy_from_slice(
                    &jac_all[row * n_sel_total + offset..row * n_sel_total + offset + n],
                );
            }
            offset += n;
            jacobians.push(Some(jac));
        }
        Ok(LandmarkBlockEval {
            residuals,
            landmarks,
            jacobians,
        })
    }
}

impl CostFunction for LandmarkBlock {
    fn num_residuals(&self) -> usize {
        2 * (self.active.len() + self.edges.len())
    }

    fn parameter_block_sizes(&self) -> &[usize] {
        &self.sizes
    }

    fn evaluate(
        &self,
        parameters: &[&[f64]],
        residuals: &mut [f64],
        jacobians: Option<&mut [Option<&mut [f64]>]>,
    ) -> Result<(), CostError> {
        super::evaluate_into(self.sizes.len(), residuals, jacobians, |want| {
            self.evaluate_full(parameters, want)
                .map(|e| (e.residuals, e.jacobians))
        })
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // pixel loops index parallel images and windows
mod tests {

    #[test]
    fn robust_pairs_carry_the_loss_and_its_exact_derivative() {
        for loss in [Loss::Huber(3.0), Loss::Cauchy(2.0), Loss::SoftL1(1.5)] {
            for r in [[0.5, -0.2], [2.9, 0.4], [12.0, -30.0], [-0.001, 1e-4]] {
                let (g, dg) = robust_pair(&loss, r);
                let s = r[0] * r[0] + r[1] * r[1];
                let rho = loss.evaluate(s)[0];
                assert!(((g[0] * g[0] + g[1] * g[1]) - rho).abs() < 1e-9 * rho.max(1.0));
                let h = 1e-6;
                for a in 0..2 {
                    let mut p = r;
                    let mut m = r;
                    p[a] += h;
                    m[a] -= h;
                    let (gp, _) = robust_pair(&loss, p);
                    let (gm, _) = robust_pair(&loss, m);
                    for b in 0..2 {
                        let fd = (gp[b] - gm[b]) / (2.0 * h);
                        assert!(
                            (fd - dg[b][a]).abs() < 1e-6,
                            "{loss:?} {r:?}: {fd} vs {}",
                            dg[b][a]
                        );
                    }
                }
            }
        }
        // Inside Huber's quadratic zone the pair is untouched; far out it is shrunk.
        assert_eq!(robust_pair(&Loss::Huber(3.0), [1.0, 2.0]).0, [1.0, 2.0]);
        let far = robust_pair(&Loss::Huber(3.0), [30.0, 40.0]).0;
        assert!((far[0].hypot(far[1]) - (2.0f64 * 3.0 * 50.0 - 9.0).sqrt()).abs() < 1e-9);
    }

    use super::*;
    use crate::energies::blocks::RigBlock;
    use crate::energies::observation::PlateObservation;
    use crate::networks::crop::FaceCrop;
    use crate::networks::detector::{BoundingBox, Detection};
    use crate::networks::landmarks::{CropLandmarks, CropLandmarksJvp, LandmarkError};
    use crate::rig::{DemoOptions, EulerXyz, Pose};
    use facesolve_calib::RigidTransform;
    use nalgebra::{Rotation3, Vector3};

    const S: usize = 48;

    /// A smooth stand-in for a landmark network with a closed-form JVP: landmark k is the
    /// darkness-weighted centroid of the crop under a smooth window around one of 4 anchors.
    struct Centroids;

    fn windows() -> Vec<Vec<f64>> {
        let anchors = [[14.0, 16.0], [34.0, 16.0], [24.0, 26.0], [24.0, 36.0]];
        anchors
            .iter()
            .map(|a| {
                (0..S * S)
                    .map(|i| {
                        let (x, y) = ((i % S) as f64, (i / S) as f64);
                        (-((x - a[0]).powi(2) + (y - a[1]).powi(2)) / (2.0 * 8.0 * 8.0)).exp()
                    })
                    .collect()
            })
            .collect()
    }

    fn darkness(img: &FloatImage, i: usize) -> f64 {
        let p = &img.data[i * 3..i * 3 + 3];
        255.0 - (p[0] + p[1] + p[2]) as f64 / 3.0
    }

    impl LandmarkNetwork for Centroids {
        fn name(&self) -> &str {
            "centroids"
        }
        fn input_size(&self) -> usize {
            S
        }
        fn run(&self, crop: &FloatImage) -> Result<CropLandmarks, LandmarkError> {
            let points = windows()
                .iter()
                .map(|m| {
                    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
                    for i in 0..S * S {
                        let w = m[i] * darkness(crop, i);
                        sw += w;
                        sx += w * (i % S) as f64;
                        sy += w * (i / S) as f64;
                    }
                    [sx / sw, sy / sw]
                })
                .collect();
            Ok(CropLandmarks {
                points,
                z: None,
                presence: None,
            })
        }
        fn jvp(
            &self,
            crop: &FloatImage,
            tangents: &[FloatImage],
        ) -> Result<CropLandmarksJvp, LandmarkError> {
            let value = self.run(crop)?;
            let ws = windows();
            let d_points = tangents
                .iter()
                .map(|t| {
                    ws.iter()
                        .zip(&value.points)
                        .map(|(m, c)| {
                            let (mut sw, mut dx, mut dy) = (0.0, 0.0, 0.0);
                            for i in 0..S * S {
                                sw += m[i] * darkness(crop, i);
                                let p = &t.data[i * 3..i * 3 + 3];
                                let dd = -(p[0] + p[1] + p[2]) as f64 / 3.0;
                                dx += m[i] * dd * ((i % S) as f64 - c[0]);
                                dy += m[i] * dd * ((i / S) as f64 - c[1]);
                            }
                            [dx / sw, dy / sw]
                        })
                        .collect()
                })
                .collect();
            Ok(CropLandmarksJvp { value, d_points })
        }
    }

    struct Fixture {
        rig: Arc<Rig>,
        topology: Arc<MeshTopology>,
        appearance: Arc<Appearance>,
        camera: PinholeCamera,
        observation: PlateObservation,
        truth: RigParams,
    }

    fn fixture() -> Fixture {
        let rig = Rig::demo(&DemoOptions::default()).unwrap();
        let topology = MeshTopology::new(rig.triangles());
        let appearance = Appearance::for_rig(&rig, Vector3::new(0.3, -0.5, -1.0));
        let camera = PinholeCamera {
            fx: 300.0,
            fy: 300.0,
            cx: 79.5,
            cy: 59.5,
            width: 160,
            height: 120,
            rt_cam_ref: RigidTransform {
                rotation: Rotation3::from_euler_angles(0.0, 0.1, 0.0),
                translation: Vector3::new(0.05, 0.0, 0.0),
            },
        };
        let mut truth = rig.neutral_params();
        truth.pose = Pose {
            rotation: EulerXyz::new(std::f64::consts::PI - 0.05, 0.05, 0.02),
            translation: Vector3::new(0.0, 0.0, 0.6),
        };
        let centre = camera.project(&camera.rt_cam_ref.apply(&truth.pose.translation));
        let crop = FaceCrop {
            centre: [centre.x, centre.y],
            size: 70.0,
            roll: 0.1,
        };
        let observation = PlateObservation {
            camera: "cam0".into(),
            frame: 7,
            plate: None,
            detection: Detection {
                score: 1.0,
                bbox: BoundingBox {
                    x0: 0.0,
                    y0: 0.0,
                    x1: 1.0,
                    y1: 1.0,
                },
                keypoints: [[0.0; 2]; 6],
            },
            crop,
            crops: crate::energies::CropJitter::grid(2, 1.0).crops(&crop, S),
            targets: vec![[centre.x, centre.y]; 4],
            presence: None,
            plate_size: (160, 120),
        };
        Fixture {
            rig: Arc::new(rig),
            topology: Arc::new(topology),
            appearance: Arc::new(appearance),
            camera,
            observation,
            truth,
        }
    }

    impl Fixture {
        fn block(&self, blocks: RigBlocks) -> Result<LandmarkBlock, EnergyError> {
            LandmarkBlock::new(
                self.rig.clone(),
                self.topology.clone(),
                self.appearance.clone(),
                Arc::new(Centroids),
                self.camera,
                self.observation.clone(),
                &LandmarkWeights::new(vec![1.0, 0.5, 2.0, 1.0]).unwrap(),
                blocks,
                self.truth.clone(),
            )
        }
    }

    /// With a smooth network the whole chain (rig tangents, renderer tangent images, sRGB
    /// derivative, crop, JVP, uncrop, weights, averaging over jittered crops) must match
    /// central differences of the residual closely, for pose, jaw and blendshape blocks.
    /// Steps: 1e-5 rad and 1e-6 m (~0.005 px at this camera) and 1e-4 for weights. Measured
    /// worst column errors 2e-4..6e-3; smaller steps hit the f32 images' rounding, and
    /// translation steps of 1e-4 m (~0.05 px) are 1-10x off: the render itself jumps there.
    #[test]
    fn jacobian_of_pose_jaw_and_weights_blocks_matches_central_differences() {
        let f = fixture();
        let blocks = RigBlocks(vec![
            RigBlock::Pose,
            RigBlock::Jaw,
            RigBlock::Weights(vec![0, 1]),
        ]);
        let mut p = f.truth.clone();
        p.jaw.rotation.x = 0.1;
        p.weights.0[0] = 0.3;
        let values = blocks.values(&p);
        for path in [RenderPath::CropCamera, RenderPath::FullFrame] {
            let block = f.block(blocks.clone()).unwrap().with_render_path(path);
            let refs: Vec<&[f64]> = values.iter().map(|v| v.as_slice()).collect();
            let eval = block.evaluate_full(&refs, &[true, true, true]).unwrap();
            let m = block.num_residuals();
            assert_eq!(m, 8);
            for (b, v) in values.iter().enumerate() {
                let jac = eval.jacobians[b].as_ref().unwrap();
                let n = v.len();
                for c in 0..n {
                    let h = match (b, c) {
                        (0 | 1, 0..3) => 1e-5,
                        (0 | 1, _) => 1e-6,
                        _ => 1e-4,
                    };
                    let mut vp = values.clone();
                    vp[b][c] += h;
                    let mut vm = values.clone();
                    vm[b][c] -= h;
                    let r = |vals: &Vec<Vec<f64>>| {
                        let refs: Vec<&[f64]> = vals.iter().map(|v| v.as_slice()).collect();
                        block
                            .evaluate_full(&refs, &[false, false, false])
                            .unwrap()
                            .residuals
                    };
                    let (rp, rm) = (r(&vp), r(&vm));
                    let mut num = 0.0;
                    let mut den = 0.0;
                    for k in 0..m {
                        let fd = (rp[k] - rm[k]) / (2.0 * h);
                        num += (fd - jac[k * n + c]).powi(2);
                        den += jac[k * n + c].powi(2);
                    }
                    let rel = (num / den.max(1e-300)).sqrt();
                    assert!(
                        den.sqrt() > 1e-2 && rel < 1e-2,
                        "{path:?} block {b} column {c}: |J| {} relative error {rel}",
                        den.sqrt()
                    );
                }
            }
        }
    }

    #[test]
    fn residuals_are_weighted_render_minus_target() {
        let f = fixture();
        let block = f.block(RigBlocks::rigid()).unwrap();
        let v = RigBlocks::rigid().values(&f.truth);
        let eval = block.evaluate_full(&[&v[0]], &[false]).unwrap();
        let w = [1.0f64, 0.5, 2.0, 1.0];
        for i in 0..4 {
            for a in 0..2 {
                let want = w[i].sqrt() * (eval.landmarks[i][a] - f.observation.targets[i][a]);
                assert!((eval.residuals[2 * i + a] - want).abs() < 1e-12);
            }
        }
        // Through the CostFunction interface too.
        let mut r = vec![0.0; 8];
        let mut j = vec![0.0; 48];
        let mut jac = [Some(j.as_mut_slice())];
        block.evaluate(&[&v[0]], &mut r, Some(&mut jac)).unwrap();
        assert_eq!(r, eval.residuals);
        assert!(j.iter().any(|x| *x != 0.0));
    }

    #[test]
    fn bad_blocks_are_clear_errors() {
        let f = fixture();
        let msg = |b: RigBlocks| f.block(b).err().map(|e| e.to_string()).unwrap_or_default();
        let dup = msg(RigBlocks(vec![RigBlock::Pose, RigBlock::Pose]));
        assert!(
            dup.contains("rot_x is in two blocks") && dup.contains("cam0"),
            "{dup}"
        );
        let out = msg(RigBlocks(vec![RigBlock::Weights(vec![10_000])]));
        assert!(out.contains("blendshape 10000"), "{out}");
        assert!(msg(RigBlocks(vec![RigBlock::Weights(vec![])])).contains("empty"));
        let mut wrong = f.observation.clone();
        wrong.plate_size = (640, 480);
        let e = LandmarkBlock::new(
            f.rig.clone(),
            f.topology.clone(),
            f.appearance.clone(),
            Arc::new(Centroids),
            f.camera,
            wrong,
            &LandmarkWeights::uniform(4),
            RigBlocks::rigid(),
            f.truth.clone(),
        )
        .err()
        .unwrap()
        .to_string();
        assert!(
            e.contains("160x120") && e.contains("640x480") && e.contains("frame 7"),
            "{e}"
        );
        let e = LandmarkBlock::new(
            f.rig.clone(),
            f.topology.clone(),
            f.appearance.clone(),
            Arc::new(Centroids),
            f.camera,
            f.observation.clone(),
            &LandmarkWeights::uniform(5),
            RigBlocks::rigid(),
            f.truth.clone(),
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("5 landmark weights for 4"), "{e}");
        // A wrongly sized parameter block fails the evaluation, saying why, instead of panicking.
        let block = f.block(RigBlocks::rigid()).unwrap();
        let mut r = vec![0.0; 8];
        let why = block.evaluate(&[&[0.0; 3]], &mut r, None).unwrap_err();
        assert!(why.reason.contains("size"), "{why}");
    }
}
