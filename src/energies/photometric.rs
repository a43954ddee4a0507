//! The photometric residual block of one (camera, frame): `r = (F(p) - I) / sigma` per pixel
//! and colour channel, in linear light, over a window around the face. `F(p)` is the rig
//! rendered with the fitted appearance (texture and this camera's lighting) and composited over
//! the undistorted plate `I`, so pixels the face does not cover contribute nothing.
//!
//! Why a second energy beside the landmarks: FaceMesh's landmarks on a face carry view-dependent
//! biases of several pixels (docs/energies.md), and the landmark energy cancels them only as far
//! as the render looks like the plate to the network. Once the appearance is fitted, the pixels
//! themselves say where the face is far more precisely than 468 network outputs do. Each pixel's
//! colour triple is robustified on its own (`|g|^2 = rho(|r|^2)`, as the landmark pairs are), so
//! an occluding hand or a highlight the lighting model cannot make costs a bounded amount.
//!
//! Jacobian: rig parameter → vertex tangents → the renderer's tangent images (exact, with the
//! silhouette's antialiasing), divided by sigma and passed through the robust map.
//!
//! The window is the observation's crop made upright and laid on the plate's pixel grid (at
//! most `max_resolution` pixels a side, centred on the crop): the render is made straight into
//! it (`render::crop_camera`) and its target pixels are the plate's own, never resampled.

use std::sync::Arc;

use facesolve_calib::PinholeCamera;
use facesolve_cameras::LinearImage;

use super::EnergyError;
use super::blocks::{
    Appearance, EvalTimes, RigBlocks, check_blocks, check_parameter_sizes, posed_rig,
    resample_window, robust_map,
};
use crate::networks::crop::FaceCrop;
use crate::render::{
    Background, MeshTopology, ParameterSet, Renderer, RgbImage, Scene, TangentImages, crop_camera,
};
use crate::rig::{Rig, RigParams};
use crate::solver::{CostError, CostFunction, Loss};

/// The photometric energy of one camera at one frame as a solver residual block.
pub struct PhotometricBlock {
    rig: Arc<Rig>,
    topology: Arc<MeshTopology>,
    appearance: Arc<Appearance>,
    /// The window's camera (renders straight into the window).
    camera: PinholeCamera,
    /// The plate through the window: the target and (by default) the render's background.
    target: Background,
    /// What the render is composited over instead of the plate, if anything.
    background: Option<Background>,
    blocks: RigBlocks,
    sizes: Vec<usize>,
    base: RigParams,
    /// Colour difference (linear light) that counts as one unit of residual.
    sigma: f64,
    /// On each pixel's residual triple, in units of sigma.
    pixel_loss: Loss,
    /// sqrt of the block's weight, applied after the robust map.
    scale: f64,
    /// Residuals are the mean differences over bin x bin pixel cells.
    bin: u32,
    label: (String, i64),
    times: Option<Arc<EvalTimes>>,
}

impl PhotometricBlock {
    /// A block comparing the render through `camera` (the undistorted pinhole of `plate`) with
    /// `plate` inside the square window `crop`, sampled at one sample per plate pixel or
    /// `max_resolution`² samples, whichever is fewer (a window that shrank the plate would
    /// compare a resampled plate with a render made at the coarser scale: aliasing either
    /// way, and not the same). `base`
    /// supplies every rig parameter the blocks do not (held fixed here).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        rig: Arc<Rig>,
        topology: Arc<MeshTopology>,
        appearance: Arc<Appearance>,
        camera: PinholeCamera,
        plate: &LinearImage,
        crop: &FaceCrop,
        max_resolution: u32,
        blocks: RigBlocks,
        base: RigParams,
        sigma: f64,
        label: (String, i64),
    ) -> Result<Self, EnergyError> {
        let invalid = |message: String| EnergyError::Invalid {
            camera: label.0.clone(),
            frame: label.1,
            message,
        };
        if plate.channels != 3 || (plate.width, plate.height) != (camera.width, camera.height) {
            return Err(invalid(format!(
                "the plate is {}x{} with {} channels; the camera is {}x{} RGB",
                plate.width, plate.height, plate.channels, camera.width, camera.height
            )));
        }
        if !(sigma > 0.0 && sigma.is_finite()) || max_resolution == 0 {
            return Err(invalid(format!(
                "sigma {sigma} and resolution {max_resolution} must be positive"
            )));
        }
        if topology.triangle_count() != rig.triangles().len() {
            return Err(invalid(format!(
                "the topology has {} triangles, the rig {}",
                topology.triangle_count(),
                rig.triangles().len()
            )));
        }
        let sizes = check_blocks(&rig, &blocks, &base).map_err(invalid)?;
        // Upright and on the plate's pixel grid, one sample per plate pixel: the window's
        // pixels are the plate's own (no resampling to differ from the render), and the
        // render into it equals the full-frame render there.
        let n = (crop.size.ceil().max(1.0) as u32).min(max_resolution);
        let half = (n as f64 - 1.0) / 2.0;
        let window = FaceCrop {
            centre: [
                (crop.centre[0] - half).round() + half,
                (crop.centre[1] - half).round() + half,
            ],
            size: n as f64,
            roll: 0.0,
        };
        let window_camera = crop_camera(&camera, &window, n).map_err(|e| invalid(e.to_string()))?;
        let target = Background::Image(resample_window(&RgbImage::from_linear(plate), &window, n));
        Ok(Self {
            rig,
            topology,
            appearance,
            camera: window_camera,
            target,
            background: None,
            blocks,
            sizes,
            base,
            sigma,
            pixel_loss: Loss::Trivial,
            scale: 1.0,
            bin: 1,
            label,
            times: None,
        })
    }

    /// A robust loss on each pixel's squared colour residual (in units of sigma).
    pub fn with_pixel_loss(mut self, loss: Loss) -> Self {
        self.pixel_loss = loss;
        self
    }

    /// Composites the render over a flat colour instead of the plate. Over the plate, the
    /// silhouette's antialiased pixels blend the face with the plate's own face edge, which
    /// biases the minimum slightly; a flat colour is exact when the plate has that background.
    pub fn with_flat_background(mut self, colour: [f64; 3]) -> Self {
        self.background = Some(Background::Colour(colour));
        self
    }

    /// Compares the mean colours of `bin` x `bin` pixel cells instead of pixels: a coarser
    /// image whose linear range (how far the head can be off before the Gauss-Newton model
    /// stops describing the difference) is `bin` times wider. A pixel's differences fall within
    /// a texture feature's width; from the landmark solve's few pixels off, only a coarse
    /// comparison sees the way to go. Solve coarse to fine.
    pub fn with_bin(mut self, bin: u32) -> Self {
        self.bin = bin.max(1);
        self
    }

    /// The block's cost times `weight` (the robust scale stays in units of sigma).
    pub fn with_weight(mut self, weight: f64) -> Self {
        self.scale = weight.max(0.0).sqrt();
        self
    }

    /// Adds this block's render time to `times`.
    pub fn with_times(mut self, times: Arc<EvalTimes>) -> Self {
        self.times = Some(times);
        self
    }

    fn target(&self) -> &RgbImage {
        match &self.target {
            Background::Image(i) => i,
            _ => unreachable!("the target is always an image"),
        }
    }

    /// Residuals (3 per window pixel) and the Jacobians of the blocks with `want[i]`
    /// (row-major, residuals x block size).
    pub fn evaluate_full(
        &self,
        parameters: &[&[f64]],
        want: &[bool],
    ) -> Result<super::BlockEval, EnergyError> {
        let invalid = |message: String| EnergyError::Invalid {
            camera: self.label.0.clone(),
            frame: self.label.1,
            message,
        };
        check_parameter_sizes(&self.sizes, parameters, want).map_err(invalid)?;
        let start = std::time::Instant::now();
        let rig_err = |e: crate::rig::RigError| invalid(e.to_string());
        let (mesh, vertex_tangents) =
            posed_rig(&self.rig, &self.blocks, &self.base, parameters, want).map_err(rig_err)?;
        let scene = Scene {
            mesh: &mesh,
            topology: &self.topology,
            albedo: &self.appearance.albedo,
            lighting: &self.appearance.lighting,
            background: self.background.as_ref().unwrap_or(&self.target),
        };
        let renderer = Renderer::new(self.camera, self.appearance.options);
        let render_err = |e: crate::render::RenderError| invalid(e.to_string());
        let render = renderer.render(&scene).map_err(render_err)?;
        let mut tangents = TangentImages::default();
        if let Some(vt) = &vertex_tangents {
            renderer
                .tangents_into(
                    &scene,
                    &render,
                    &ParameterSet {
                        vertex: Some(vt),
                        lighting: false,
                        albedo: None,
                    },
                    &mut tangents,
                )
                .map_err(render_err)?;
        }
        if let Some(t) = &self.times {
            t.add_render(start);
        }
        let target = self.target();
        let side = target.width as usize;
        let b = self.bin as usize;
        let cells_side = side / b;
        let cells = cells_side * cells_side;
        let cell_of = |i: usize| {
            let (x, y) = (i % side / b, i / side / b);
            (x < cells_side && y < cells_side).then_some(y * cells_side + x)
        };
        // Residual of each cell: the mean colour difference over its b x b pixels.
        let inv = 1.0 / (self.sigma * (b * b) as f64);
        let mut raw = vec![[0.0; 3]; cells];
        for (i, (f, t)) in render.image().pixels.iter().zip(&target.pixels).enumerate() {
            if let Some(c) = cell_of(i) {
                for ch in 0..3 {
                    raw[c][ch] += (f[ch] - t[ch]) * inv;
                }
            }
        }
        let mut residuals = vec![0.0; 3 * cells];
        // Per cell, the robust map's 3x3 derivative (identity for the trivial loss).
        let mut dg = vec![[[0.0; 3]; 3]; cells];
        for (c, r) in raw.iter().enumerate() {
            let (g, d) = robust_triple(&self.pixel_loss, *r);
            residuals[3 * c..3 * c + 3].copy_from_slice(&g.map(|v| v * self.scale));
            dg[c] = d.map(|row| row.map(|v| v * self.scale));
        }
        let n_sel: usize = self
            .sizes
            .iter()
            .zip(want)
            .filter(|(_, w)| **w)
            .map(|(n, _)| *n)
            .sum();
        let mut jacobians = Vec::with_capacity(self.sizes.len());
        let mut col = 0;
        for (&n, &w) in self.sizes.iter().zip(want) {
            if !w {
                jacobians.push(None);
                continue;
            }
            let mut jac = vec![0.0; 3 * cells * n];
            let mut d = vec![[0.0; 3]; cells];
            for k in 0..n {
                d.iter_mut().for_each(|v| *v = [0.0; 3]);
                for (i, v) in tangents.images[col + k].iter() {
                    if let Some(c) = cell_of(i) {
                        for ch in 0..3 {
                            d[c][ch] += v[ch] as f64 * inv;
                        }
                    }
                }
                for (c, dc) in d.iter().enumerate() {
                    for a in 0..3 {
                        jac[(3 * c + a) * n + k] =
                            dg[c][a][0] * dc[0] + dg[c][a][1] * dc[1] + dg[c][a][2] * dc[2];
                    }
                }
            }
            col += n;
            jacobians.push(Some(jac));
        }
        debug_assert_eq!(col, n_sel);
        Ok((residuals, jacobians))
    }
}

/// The robust map of one pixel's colour residual triple.
fn robust_triple(loss: &Loss, r: [f64; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    robust_map(loss, r)
}

impl CostFunction for PhotometricBlock {
    fn num_residuals(&self) -> usize {
        let cells_side = (self.target().width / self.bin) as usize;
        3 * cells_side * cells_side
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
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::{DemoOptions, EulerXyz, Pose};
    use facesolve_calib::RigidTransform;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn robust_triples_carry_the_loss_and_its_exact_derivative() {
        for loss in [Loss::Huber(2.0), Loss::Cauchy(1.0)] {
            for r in [[0.3, -0.2, 0.1], [4.0, 1.0, -2.0], [-0.01, 1e-3, 0.0]] {
                let (g, dg) = robust_triple(&loss, r);
                let s: f64 = r.iter().map(|v| v * v).sum();
                let rho = loss.evaluate(s)[0];
                assert!((g.iter().map(|v| v * v).sum::<f64>() - rho).abs() < 1e-9 * rho.max(1.0));
                let h = 1e-6;
                for b in 0..3 {
                    let (mut p, mut m) = (r, r);
                    p[b] += h;
                    m[b] -= h;
                    let (gp, gm) = (robust_triple(&loss, p).0, robust_triple(&loss, m).0);
                    for a in 0..3 {
                        let fd = (gp[a] - gm[a]) / (2.0 * h);
                        assert!(
                            (fd - dg[a][b]).abs() < 1e-6,
                            "{loss:?} {r:?}: {fd} vs {}",
                            dg[a][b]
                        );
                    }
                }
            }
        }
    }

    /// From 1.6 degrees and 5 mm off, a few Dogleg steps on one block bring the head back to
    /// the pose the plate was rendered at.
    #[test]
    fn a_rigid_solve_on_its_own_render_returns_to_the_truth() {
        let truth = at(
            [std::f64::consts::PI + 0.05, 0.1, -0.02],
            [0.004, -0.01, 0.5],
        );
        let (rig, topology, appearance, camera, plate, crop) = fixture(&truth);
        let block = PhotometricBlock::new(
            rig,
            topology,
            appearance,
            camera,
            &plate,
            &crop,
            192,
            RigBlocks::rigid(),
            truth.clone(),
            0.02,
            ("cam0".into(), 1),
        )
        .expect("block")
        .with_flat_background(BACKGROUND)
        .with_pixel_loss(Loss::Huber(2.0));
        let want = RigBlocks::rigid().values(&truth)[0].clone();
        let mut start = want.clone();
        start[0] += 0.02;
        start[1] -= 0.02;
        start[3] += 0.005;
        let (r, _) = block.evaluate_full(&[&want], &[false]).expect("evaluates");
        let floor = 0.5 * r.iter().map(|v| v * v).sum::<f64>();
        let mut problem = crate::solver::Problem::new();
        let id = problem.add_parameter_block(&start);
        problem
            .add_residual_block(block, Loss::Trivial, &[id])
            .expect("adds");
        let summary = problem
            .solve(&crate::solver::SolverOptions {
                max_iterations: 30,
                ..Default::default()
            })
            .expect("solves");
        let got = problem.parameters(id);
        let rot = (0..3).map(|k| (got[k] - want[k]).abs()).fold(0.0, f64::max);
        let trans = (3..6).map(|k| (got[k] - want[k]).abs()).fold(0.0, f64::max);
        // Only the plate's f32 rounding separates it from the render at the truth.
        assert!(floor < 1e-3, "cost {floor} at the truth");
        assert!(
            rot < 0.01f64.to_radians() && trans < 2e-5,
            "off by {rot} rad, {trans} m after {} iterations",
            summary.num_iterations()
        );
    }

    const BACKGROUND: [f64; 3] = [0.3, 0.25, 0.2];

    /// The demo rig 0.5 m in front of a 160x120 camera, the plate its own render at `truth`.
    fn fixture(
        truth: &RigParams,
    ) -> (
        Arc<Rig>,
        Arc<MeshTopology>,
        Arc<Appearance>,
        PinholeCamera,
        LinearImage,
        FaceCrop,
    ) {
        let rig = Arc::new(Rig::demo(&DemoOptions::default()).expect("demo rig"));
        let topology = Arc::new(MeshTopology::new(rig.triangles()));
        // A smooth pattern in UV space: the pixels carry detail the way a skin photo does.
        let size = 64u32;
        let texels = (0..size * size)
            .map(|i| {
                let (u, v) = (
                    (i % size) as f64 / size as f64,
                    (i / size) as f64 / size as f64,
                );
                let a = (12.0 * u).sin() * (9.0 * v).cos();
                [
                    0.5 + 0.3 * a,
                    0.4 + 0.2 * (7.0 * v).sin(),
                    0.35 + 0.25 * a * a,
                ]
            })
            .collect();
        let mut appearance = Appearance::for_rig(&rig, Vector3::new(0.3, -0.5, -1.0));
        appearance.albedo = crate::render::Albedo::Texture(
            crate::render::Texture::new(size, size, texels).expect("texture"),
        );
        let appearance = Arc::new(appearance);
        let camera = PinholeCamera {
            fx: 220.0,
            fy: 220.0,
            cx: 79.5,
            cy: 59.5,
            width: 160,
            height: 120,
            rt_cam_ref: RigidTransform {
                rotation: Rotation3::identity(),
                translation: Vector3::zeros(),
            },
        };
        let mesh = rig.evaluate(truth).expect("evaluates");
        let background = Background::Colour(BACKGROUND);
        let scene = Scene {
            mesh: &mesh,
            topology: &topology,
            albedo: &appearance.albedo,
            lighting: &appearance.lighting,
            background: &background,
        };
        let image = Renderer::new(camera, appearance.options)
            .render(&scene)
            .expect("renders")
            .into_image();
        let plate = LinearImage {
            width: camera.width,
            height: camera.height,
            channels: 3,
            data: image
                .pixels
                .iter()
                .flat_map(|p| p.map(|v| v as f32))
                .collect(),
        };
        let centre = camera.project(&truth.pose.translation);
        let crop = FaceCrop {
            centre: [centre.x, centre.y],
            size: 90.0,
            roll: 0.05,
        };
        (rig, topology, appearance, camera, plate, crop)
    }

    fn at(rotation: [f64; 3], translation: [f64; 3]) -> RigParams {
        let rig = Rig::demo(&DemoOptions::default()).expect("demo rig");
        let mut p = rig.neutral_params();
        p.pose = Pose {
            rotation: EulerXyz::new(rotation[0], rotation[1], rotation[2]),
            translation: Vector3::from(translation),
        };
        p
    }

    #[test]
    fn the_jacobian_matches_central_differences_and_the_truth_costs_nothing() {
        let truth = at(
            [std::f64::consts::PI + 0.05, 0.1, -0.02],
            [0.004, -0.01, 0.5],
        );
        let (rig, topology, appearance, camera, plate, crop) = fixture(&truth);
        let block = PhotometricBlock::new(
            rig,
            topology,
            appearance,
            camera,
            &plate,
            &crop,
            48,
            RigBlocks::rigid(),
            truth.clone(),
            0.05,
            ("cam0".into(), 1),
        )
        .expect("block")
        .with_pixel_loss(Loss::Huber(2.0));
        let values = RigBlocks::rigid().values(&truth);
        let (r, _) = block
            .evaluate_full(&[&values[0]], &[false])
            .expect("evaluates");
        // The plate went through f32 and a resampling at the window's scale: near, not zero.
        let rms_truth = (r.iter().map(|v| v * v).sum::<f64>() / r.len() as f64).sqrt();
        let mut off = values[0].clone();
        off[1] += 0.05;
        let (r_off, jac) = block.evaluate_full(&[&off], &[true]).expect("evaluates");
        let rms_off = (r_off.iter().map(|v| v * v).sum::<f64>() / r.len() as f64).sqrt();
        assert!(
            rms_off > 2.0 * rms_truth,
            "off {rms_off} vs truth {rms_truth}"
        );
        let jac = jac[0].as_ref().expect("jacobian");
        let n = 6;
        for k in 0..n {
            let h = if k < 3 { 1e-6 } else { 1e-8 };
            let (mut p, mut m) = (off.clone(), off.clone());
            p[k] += h;
            m[k] -= h;
            let (rp, _) = block.evaluate_full(&[&p], &[false]).expect("evaluates");
            let (rm, _) = block.evaluate_full(&[&m], &[false]).expect("evaluates");
            let fd: Vec<f64> = rp
                .iter()
                .zip(&rm)
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect();
            let col: Vec<f64> = (0..r.len()).map(|i| jac[i * n + k]).collect();
            let norm = fd.iter().map(|v| v * v).sum::<f64>().sqrt();
            let diff = fd
                .iter()
                .zip(&col)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(norm > 0.0, "parameter {k} moves nothing");
            assert!(
                diff <= 2e-3 * norm,
                "parameter {k}: |fd - J| {diff} of |fd| {norm}"
            );
        }
    }
}
