//! The stereo consistency block of one frame seen by two calibrated cameras: at points spread
//! over the rig's surface, the colour one plate shows there minus the colour the other plate
//! shows there, `r = (I_a(pi_a(X(p))) - I_b(pi_b(X(p)))) / sigma` per colour channel, in
//! linear light, on plates blurred by a Gaussian of `spacing` pixels.
//!
//! Why a third energy: the photometric block compares the render with the plate, so it is only
//! as right as the fitted texture, and a texture fitted at a wrong pose keeps that pose (the
//! texture moves with the error). Two calibrated cameras need no texture at all: a point on the
//! rig's surface that sits where the actor's skin is shows the same skin to both cameras
//! (Lambertian skin, one light), and one that sits off it shows each camera a different patch.
//! That is a constraint on where the surface is, along both cameras' rays, and it holds for
//! every textured skin pixel, with no network or appearance model in between.
//!
//! Two cameras never expose alike: each channel of each plate is scaled so that its mean over
//! the block's points is the pair's mean (gains fixed when the block is built).
//!
//! What it does not see: a slide of the surface along itself (a rotation of a surface of
//! revolution about its axis) keeps every point on the skin, so it costs nothing here; the
//! landmarks, which know which skin point is which, hold that direction. Occlusion: the points
//! are chosen once, at the parameters the block is built at, among those both cameras see
//! (front-facing to both by `min_cos`, and not behind another part of the mesh in either
//! camera's depth buffer); an occluding hand or a highlight is bounded by the robust loss.
//!
//! Jacobian: rig parameter -> point (the rig's exact vertex tangents, interpolated with the
//! point's barycentric weights) -> pixel (the pinhole's projection Jacobian) -> colour (the
//! gradient of the bilinear interpolant of the blurred plate), so it is exact for the residual
//! as computed.
//!
//! Over 700 lines because its unit tests (the Jacobian against central differences, a rigid solve
//! on a rendered pair) live here and use the private helpers; the block is about 560 lines.

use std::sync::Arc;

use facesolve_calib::PinholeCamera;
use facesolve_cameras::LinearImage;
use nalgebra::{Matrix2x3, Vector2, Vector3};

use super::EnergyError;
use super::blocks::{
    Appearance, RigBlocks, check_blocks, check_parameter_sizes, posed_rig, robust_map,
    split_columns, triangle_grid,
};
use crate::render::{Background, MeshTopology, Renderer, Scene};
use crate::rig::{Rig, RigParams};
use crate::solver::{CostError, CostFunction, Loss};

/// How the block picks and compares its surface points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoOptions {
    /// Pixels between neighbouring surface points in the first camera, and the standard
    /// deviation of the Gaussian both plates are blurred by: coarse to fine, as the
    /// photometric block's cells.
    pub spacing_px: f64,
    /// Colour difference (linear light) that counts as one unit of residual.
    pub sigma: f64,
    /// A triangle is used only if its normal is within `acos(min_cos)` of the direction to
    /// each camera: grazing triangles mix the face with what lies behind its silhouette.
    pub min_cos: f64,
    /// How far (metres) a point may lie behind the depth buffer's surface and still count as
    /// seen.
    pub depth_tolerance_m: f64,
}

impl Default for StereoOptions {
    fn default() -> Self {
        StereoOptions {
            spacing_px: 2.0,
            sigma: 0.02,
            min_cos: 0.5,
            depth_tolerance_m: 0.003,
        }
    }
}

/// A point of the rig's surface: a triangle and barycentric weights in it.
#[derive(Clone, Copy, Debug)]
struct SurfacePoint {
    triangle: usize,
    bary: [f64; 3],
}

/// One camera's side: its undistorted pinhole, the blurred plate around the face, and the
/// per-channel gain that brings its colours to the pair's common exposure.
struct StereoView {
    camera: PinholeCamera,
    image: BlurredWindow,
    gain: [f64; 3],
}

/// The stereo consistency energy of one frame and one pair of cameras as a residual block.
pub struct StereoBlock {
    rig: Arc<Rig>,
    views: [StereoView; 2],
    points: Vec<SurfacePoint>,
    blocks: RigBlocks,
    sizes: Vec<usize>,
    base: RigParams,
    sigma: f64,
    loss: Loss,
    scale: f64,
    label: (String, i64),
}

impl StereoBlock {
    /// A block comparing `plates[0]` with `plates[1]` (undistorted, linear RGB, seen through
    /// `cameras`) at surface points both cameras see at `base`; `base` also supplies every rig
    /// parameter the blocks do not. `appearance` is used only for the visibility render.
    /// `label`: the pair's name (for errors) and the frame.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        rig: Arc<Rig>,
        topology: &MeshTopology,
        appearance: &Appearance,
        cameras: [PinholeCamera; 2],
        plates: [&LinearImage; 2],
        blocks: RigBlocks,
        base: RigParams,
        options: &StereoOptions,
        label: (String, i64),
    ) -> Result<Self, EnergyError> {
        let invalid = |message: String| EnergyError::Invalid {
            camera: label.0.clone(),
            frame: label.1,
            message,
        };
        for (camera, plate) in cameras.iter().zip(plates) {
            if plate.channels != 3 || (plate.width, plate.height) != (camera.width, camera.height) {
                return Err(invalid(format!(
                    "a plate is {}x{} with {} channels; its camera is {}x{} RGB",
                    plate.width, plate.height, plate.channels, camera.width, camera.height
                )));
            }
        }
        let o = options;
        let positive = |v: f64| v > 0.0 && v.is_finite();
        let valid = positive(o.spacing_px)
            && positive(o.sigma)
            && (o.depth_tolerance_m > 0.0)
            && o.min_cos.is_finite();
        if !valid {
            return Err(invalid(format!("invalid stereo options {o:?}")));
        }
        let sizes = check_blocks(&rig, &blocks, &base).map_err(invalid)?;
        let mesh = rig.evaluate(&base).map_err(|e| invalid(e.to_string()))?;
        let depth: Vec<Vec<f64>> = cameras
            .iter()
            .map(|camera| {
                let scene = Scene {
                    mesh: &mesh,
                    topology,
                    albedo: &appearance.albedo,
                    lighting: &appearance.lighting,
                    background: &Background::Colour([0.0; 3]),
                };
                Renderer::new(*camera, appearance.options)
                    .render(&scene)
                    .map(|r| r.depth().to_vec())
                    .map_err(|e| invalid(e.to_string()))
            })
            .collect::<Result<_, _>>()?;
        let centres = cameras.map(|c| {
            let r = c.rt_cam_ref.rotation;
            -(r.inverse() * c.rt_cam_ref.translation)
        });
        let seen = |c: usize, x: &Vector3<f64>| -> Option<Vector2<f64>> {
            let camera = &cameras[c];
            let xc = camera.rt_cam_ref.apply(x);
            if xc.z <= 1e-6 {
                return None;
            }
            let q = camera.project(&xc);
            let (u, v) = (q.x.round(), q.y.round());
            if u < 0.0 || v < 0.0 || u >= camera.width as f64 || v >= camera.height as f64 {
                return None;
            }
            let d = depth[c][v as usize * camera.width as usize + u as usize];
            (xc.z <= d + o.depth_tolerance_m).then_some(q)
        };
        let mut points = Vec::new();
        let mut bounds = [[
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ]; 2];
        for (t, tri) in mesh.triangles.iter().enumerate() {
            let v = tri.map(|i| mesh.positions[i as usize]);
            let normal = (v[1] - v[0]).cross(&(v[2] - v[0]));
            let centroid = (v[0] + v[1] + v[2]) / 3.0;
            let facing = centres.iter().all(|c| {
                let to = c - centroid;
                normal.dot(&to) >= o.min_cos * normal.norm() * to.norm()
            });
            if !facing || normal.norm() == 0.0 {
                continue;
            }
            // Points on a triangular grid of the triangle, `spacing_px` apart in the first
            // camera.
            let xc = v.map(|x| cameras[0].rt_cam_ref.apply(&x));
            if xc.iter().any(|x| x.z <= 1e-6) {
                continue;
            }
            let q = xc.map(|x| cameras[0].project(&x));
            let area = 0.5 * ((q[1] - q[0]).perp(&(q[2] - q[0]))).abs();
            let levels = ((2.0 * area).sqrt() / o.spacing_px).ceil().max(1.0) as usize;
            for bary in triangle_grid(levels) {
                let x = v[0] * bary[0] + v[1] * bary[1] + v[2] * bary[2];
                let (Some(qa), Some(qb)) = (seen(0, &x), seen(1, &x)) else {
                    continue;
                };
                for (b, q) in bounds.iter_mut().zip([qa, qb]) {
                    *b = [b[0].min(q.x), b[1].min(q.y), b[2].max(q.x), b[3].max(q.y)];
                }
                points.push(SurfacePoint { triangle: t, bary });
            }
        }
        if points.is_empty() {
            return Err(invalid(
                "no point of the rig's surface is seen by both cameras".into(),
            ));
        }
        // Room for the head to move a few spacings before a point leaves its window.
        let margin = 8.0 * o.spacing_px + 16.0;
        let mut views = [0, 1].map(|c| {
            let b = bounds[c];
            StereoView {
                camera: cameras[c],
                image: BlurredWindow::new(
                    plates[c],
                    [b[0] - margin, b[1] - margin, b[2] + margin, b[3] + margin],
                    o.spacing_px,
                ),
                gain: [1.0; 3],
            }
        });
        // Two cameras differ in exposure and white balance: each channel of each plate is
        // scaled so that its mean over the points is the pair's mean, fixed here (the means
        // hardly move with the pose, and a fixed gain keeps the Jacobian exact).
        let mut means = [[0.0; 3]; 2];
        for (c, view) in views.iter().enumerate() {
            let mut n = 0usize;
            for point in &points {
                let tri = mesh.triangles[point.triangle];
                let x: Vector3<f64> = (0..3)
                    .map(|i| mesh.positions[tri[i] as usize] * point.bary[i])
                    .sum();
                let q = view.camera.project(&view.camera.rt_cam_ref.apply(&x));
                if let Some((value, _)) = view.image.sample(q.x, q.y) {
                    n += 1;
                    for ch in 0..3 {
                        means[c][ch] += value[ch];
                    }
                }
            }
            means[c] = means[c].map(|v| v / n.max(1) as f64);
        }
        let [first, second] = [means[0], means[1]];
        for (ch, (&m0, &m1)) in first.iter().zip(second.iter()).enumerate() {
            let pair = 0.5 * (m0 + m1);
            if m0 > 1e-6 && m1 > 1e-6 {
                for (c, view) in views.iter_mut().enumerate() {
                    view.gain[ch] = pair / means[c][ch];
                }
            }
        }
        Ok(Self {
            rig,
            views,
            points,
            blocks,
            sizes,
            base,
            sigma: o.sigma,
            loss: Loss::Trivial,
            scale: 1.0,
            label,
        })
    }

    /// A robust loss on each point's squared colour residual (in units of sigma).
    pub fn with_point_loss(mut self, loss: Loss) -> Self {
        self.loss = loss;
        self
    }

    /// The block's cost times `weight` (the robust scale stays in units of sigma).
    pub fn with_weight(mut self, weight: f64) -> Self {
        self.scale = weight.max(0.0).sqrt();
        self
    }

    /// How many surface points the block compares.
    pub fn num_points(&self) -> usize {
        self.points.len()
    }

    /// Residuals (3 per point) and the Jacobians of the blocks with `want[i]` (row-major,
    /// residuals x block size).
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
        let rig_err = |e: crate::rig::RigError| invalid(e.to_string());
        let (mesh, tangents) =
            posed_rig(&self.rig, &self.blocks, &self.base, parameters, want).map_err(rig_err)?;
        let n_sel = tangents.as_ref().map_or(0, |t| t.len());
        let m = 3 * self.points.len();
        let mut residuals = vec![0.0; m];
        // d residual / d selected parameter, row-major m x n_sel; split per block below.
        let mut jac = vec![0.0; if n_sel > 0 { m * n_sel } else { 0 }];
        let mut dx = vec![Vector3::zeros(); n_sel];
        for (k, point) in self.points.iter().enumerate() {
            let tri = mesh.triangles[point.triangle];
            let b = point.bary;
            let x: Vector3<f64> = (0..3).map(|i| mesh.positions[tri[i] as usize] * b[i]).sum();
            let mut colour = [[0.0; 3]; 2];
            // d colour / d X per camera, 3 x 3.
            let mut dcolour = [[[0.0; 3]; 3]; 2];
            let mut inside = true;
            for (c, view) in self.views.iter().enumerate() {
                let rt = &view.camera.rt_cam_ref;
                let xc = rt.apply(&x);
                if xc.z <= 1e-6 {
                    return Err(invalid("a surface point is behind a camera".into()));
                }
                let q = view.camera.project(&xc);
                let Some((value, gradient)) = view.image.sample(q.x, q.y) else {
                    inside = false;
                    break;
                };
                colour[c] = std::array::from_fn(|ch| value[ch] * view.gain[ch]);
                let dq: Matrix2x3<f64> = view.camera.project_jacobian(&xc) * rt.rotation.matrix();
                for ch in 0..3 {
                    for a in 0..3 {
                        dcolour[c][ch][a] = view.gain[ch]
                            * (gradient[ch][0] * dq[(0, a)] + gradient[ch][1] * dq[(1, a)]);
                    }
                }
            }
            if !inside {
                // Left its window: no residual, no pull, until the block is rebuilt.
                continue;
            }
            let inv = 1.0 / self.sigma;
            let r: [f64; 3] = std::array::from_fn(|ch| (colour[0][ch] - colour[1][ch]) * inv);
            let (g, dg) = robust_map(&self.loss, r);
            for ch in 0..3 {
                residuals[3 * k + ch] = g[ch] * self.scale;
            }
            let Some(t) = &tangents else { continue };
            for (col, d) in dx.iter_mut().enumerate() {
                *d = (0..3)
                    .map(|i| t.tangents[col][tri[i] as usize] * b[i])
                    .sum();
            }
            // d r / d X (3 x 3), then through the robust map.
            let dr: [[f64; 3]; 3] = std::array::from_fn(|ch| {
                std::array::from_fn(|a| (dcolour[0][ch][a] - dcolour[1][ch][a]) * inv)
            });
            let dgr: [[f64; 3]; 3] = std::array::from_fn(|ch| {
                std::array::from_fn(|a| {
                    (0..3).map(|e| dg[ch][e] * dr[e][a]).sum::<f64>() * self.scale
                })
            });
            for ch in 0..3 {
                let row = &mut jac[(3 * k + ch) * n_sel..(3 * k + ch + 1) * n_sel];
                for (v, d) in row.iter_mut().zip(&dx) {
                    *v = dgr[ch][0] * d.x + dgr[ch][1] * d.y + dgr[ch][2] * d.z;
                }
            }
        }
        let jacobians = split_columns(&jac, m, n_sel, &self.sizes, want);
        Ok((residuals, jacobians))
    }
}

impl CostFunction for StereoBlock {
    fn num_residuals(&self) -> usize {
        3 * self.points.len()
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

/// A window of a linear RGB plate blurred by a Gaussian, sampled bilinearly (pixel centres at
/// integers, docs/conventions.md "Pixels") with the interpolant's gradient.
struct BlurredWindow {
    x0: i64,
    y0: i64,
    width: usize,
    height: usize,
    pixels: Vec<[f32; 3]>,
}

impl BlurredWindow {
    /// The part of `plate` within `[xmin, ymin, xmax, ymax]` (clipped to the plate), blurred
    /// by a Gaussian of standard deviation `sigma_px` (clamped at the plate's border).
    fn new(plate: &LinearImage, window: [f64; 4], sigma_px: f64) -> Self {
        let (w, h) = (plate.width as i64, plate.height as i64);
        let x0 = (window[0].floor() as i64).clamp(0, w - 1);
        let y0 = (window[1].floor() as i64).clamp(0, h - 1);
        let x1 = (window[2].ceil() as i64).clamp(x0, w - 1);
        let y1 = (window[3].ceil() as i64).clamp(y0, h - 1);
        let kernel = gaussian_kernel(sigma_px);
        let radius = (kernel.len() / 2) as i64;
        let at = |x: i64, y: i64| -> [f32; 3] {
            let i = ((y.clamp(0, h - 1) * w + x.clamp(0, w - 1)) * 3) as usize;
            [plate.data[i], plate.data[i + 1], plate.data[i + 2]]
        };
        let (width, height) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
        // Rows first over the window widened by the radius, then columns.
        let rows = (height as i64 + 2 * radius) as usize;
        let mut horizontal = vec![[0.0f32; 3]; rows * width];
        for r in 0..rows {
            let y = y0 - radius + r as i64;
            for c in 0..width {
                let x = x0 + c as i64;
                let mut acc = [0.0f32; 3];
                for (k, wk) in kernel.iter().enumerate() {
                    let p = at(x + k as i64 - radius, y);
                    for ch in 0..3 {
                        acc[ch] += wk * p[ch];
                    }
                }
                horizontal[r * width + c] = acc;
            }
        }
        let mut pixels = vec![[0.0f32; 3]; width * height];
        for r in 0..height {
            for c in 0..width {
                let mut acc = [0.0f32; 3];
                for (k, wk) in kernel.iter().enumerate() {
                    let p = horizontal[(r + k) * width + c];
                    for ch in 0..3 {
                        acc[ch] += wk * p[ch];
                    }
                }
                pixels[r * width + c] = acc;
            }
        }
        BlurredWindow {
            x0,
            y0,
            width,
            height,
            pixels,
        }
    }

    /// The bilinear colour at plate pixel `(u, v)` and its gradient `[d/du, d/dv]` per channel;
    /// `None` outside the window.
    fn sample(&self, u: f64, v: f64) -> Option<([f64; 3], [[f64; 2]; 3])> {
        let (x, y) = (u - self.x0 as f64, v - self.y0 as f64);
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (xf, yf) = (x.floor(), y.floor());
        let (i, j) = (xf as usize, yf as usize);
        if i + 1 >= self.width || j + 1 >= self.height {
            return None;
        }
        let (fx, fy) = (x - xf, y - yf);
        let p = |i: usize, j: usize| self.pixels[j * self.width + i];
        let (a, b, c, d) = (p(i, j), p(i + 1, j), p(i, j + 1), p(i + 1, j + 1));
        let mut value = [0.0; 3];
        let mut gradient = [[0.0; 2]; 3];
        for ch in 0..3 {
            let (a, b, c, d) = (a[ch] as f64, b[ch] as f64, c[ch] as f64, d[ch] as f64);
            value[ch] = (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy;
            gradient[ch] = [
                (b - a) * (1.0 - fy) + (d - c) * fy,
                (c - a) * (1.0 - fx) + (d - b) * fx,
            ];
        }
        Some((value, gradient))
    }
}

/// A normalised Gaussian of standard deviation `sigma` pixels over `±ceil(3 sigma)`; a single
/// tap (no blur) below half a pixel.
fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    if sigma < 0.5 {
        return vec![1.0];
    }
    let radius = (3.0 * sigma).ceil() as i64;
    let w: Vec<f64> = (-radius..=radius)
        .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f64 = w.iter().sum();
    w.iter().map(|v| (v / total) as f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{Albedo, Texture};
    use crate::rig::{DemoOptions, EulerXyz, Pose};
    use facesolve_calib::RigidTransform;
    use nalgebra::Rotation3;

    /// Two 240x180 cameras 6 cm apart, verged on a point 0.5 m ahead.
    fn cameras() -> [PinholeCamera; 2] {
        [-0.03, 0.03].map(|x: f64| {
            let toe = Rotation3::from_axis_angle(&Vector3::y_axis(), -(x / 0.5).atan());
            let centre = Vector3::new(x, 0.0, 0.0);
            PinholeCamera {
                fx: 330.0,
                fy: 330.0,
                cx: 119.5,
                cy: 89.5,
                width: 240,
                height: 180,
                rt_cam_ref: RigidTransform {
                    rotation: toe,
                    translation: -(toe * centre),
                },
            }
        })
    }

    fn at(rig: &Rig, rotation: [f64; 3], translation: [f64; 3]) -> RigParams {
        let mut p = rig.neutral_params();
        p.pose = Pose {
            rotation: EulerXyz::new(rotation[0], rotation[1], rotation[2]),
            translation: Vector3::from(translation),
        };
        p
    }

    /// The demo rig with a skin-like pattern in UV space, and its renders through both
    /// cameras at `truth` over a flat background: a stereo pair whose truth is known.
    fn fixture(
        truth_pose: ([f64; 3], [f64; 3]),
    ) -> (
        Arc<Rig>,
        MeshTopology,
        Appearance,
        RigParams,
        [LinearImage; 2],
    ) {
        let rig = Arc::new(Rig::demo(&DemoOptions::default()).expect("demo rig"));
        let topology = MeshTopology::new(rig.triangles());
        let size = 128u32;
        let texels = (0..size * size)
            .map(|i| {
                let (u, v) = (
                    (i % size) as f64 / size as f64,
                    (i / size) as f64 / size as f64,
                );
                let a = (31.0 * u).sin() * (23.0 * v).cos() + 0.5 * (57.0 * (u + v)).sin();
                [
                    0.5 + 0.2 * a,
                    0.4 + 0.15 * (19.0 * v).sin(),
                    0.35 + 0.1 * a * a,
                ]
            })
            .collect();
        let mut appearance = Appearance::for_rig(&rig, Vector3::new(0.3, -0.5, -1.0));
        appearance.albedo = Albedo::Texture(Texture::new(size, size, texels).expect("texture"));
        let truth = at(&rig, truth_pose.0, truth_pose.1);
        let mesh = rig.evaluate(&truth).expect("evaluates");
        let plates = cameras().map(|camera| {
            let scene = Scene {
                mesh: &mesh,
                topology: &topology,
                albedo: &appearance.albedo,
                lighting: &appearance.lighting,
                background: &Background::Colour([0.3, 0.25, 0.2]),
            };
            let image = Renderer::new(camera, appearance.options)
                .render(&scene)
                .expect("renders")
                .into_image();
            LinearImage {
                width: camera.width,
                height: camera.height,
                channels: 3,
                data: image
                    .pixels
                    .iter()
                    .flat_map(|p| p.map(|v| v as f32))
                    .collect(),
            }
        });
        (rig, topology, appearance, truth, plates)
    }

    const TRUTH: ([f64; 3], [f64; 3]) = (
        [std::f64::consts::PI + 0.05, 0.12, -0.03],
        [0.003, -0.008, 0.5],
    );

    /// The pair's block at `base`; the second camera exposes 10% brighter and bluer, as two
    /// witness cameras do.
    fn block(spacing: f64, base: &RigParams) -> (StereoBlock, RigParams) {
        let (rig, topology, appearance, truth, mut plates) = fixture(TRUTH);
        for (i, v) in plates[1].data.iter_mut().enumerate() {
            *v *= [1.08, 1.1, 1.16][i % 3];
        }
        let block = StereoBlock::new(
            rig,
            &topology,
            &appearance,
            cameras(),
            [&plates[0], &plates[1]],
            RigBlocks::rigid(),
            base.clone(),
            &StereoOptions {
                spacing_px: spacing,
                ..Default::default()
            },
            ("cam0+cam1".into(), 1),
        )
        .expect("block");
        (block, truth)
    }

    #[test]
    fn the_jacobian_matches_central_differences() {
        let rig = Rig::demo(&DemoOptions::default()).expect("demo rig");
        let mut base = at(&rig, TRUTH.0, TRUTH.1);
        base.pose.translation.x += 0.002;
        let (block, _) = block(2.0, &base);
        assert!(block.num_points() > 500, "{} points", block.num_points());
        let x0 = RigBlocks::rigid().values(&base)[0].clone();
        let (r0, jac) = block.evaluate_full(&[&x0], &[true]).expect("evaluates");
        let jac = jac[0].as_ref().expect("jacobian");
        let m = r0.len();
        for col in 0..6 {
            let h = if col < 3 { 1e-6 } else { 1e-7 };
            let (mut p, mut q) = (x0.clone(), x0.clone());
            p[col] += h;
            q[col] -= h;
            let rp = block.evaluate_full(&[&p], &[false]).expect("evaluates").0;
            let rq = block.evaluate_full(&[&q], &[false]).expect("evaluates").0;
            let fd: Vec<f64> = rp
                .iter()
                .zip(&rq)
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect();
            let analytic: Vec<f64> = (0..m).map(|row| jac[row * 6 + col]).collect();
            // The bilinear interpolant's gradient jumps where a point crosses a pixel edge, so
            // compare whole columns, not single entries.
            let err: f64 = fd
                .iter()
                .zip(&analytic)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                .sqrt();
            let norm: f64 = analytic.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!(
                norm > 0.0 && err < 2e-2 * norm,
                "column {col}: |fd - J| {err} vs |J| {norm}"
            );
        }
    }

    #[test]
    fn a_rigid_solve_on_the_stereo_pair_returns_to_the_truth() {
        let rig = Rig::demo(&DemoOptions::default()).expect("demo rig");
        let truth = at(&rig, TRUTH.0, TRUTH.1);
        let want = RigBlocks::rigid().values(&truth)[0].clone();
        let mut start = truth.clone();
        start.pose.rotation =
            EulerXyz::new(TRUTH.0[0] + 0.02, TRUTH.0[1] - 0.02, TRUTH.0[2] + 0.01);
        start.pose.translation += Vector3::new(0.002, -0.002, 0.003);
        let mut x = RigBlocks::rigid().values(&start)[0].clone();
        // Coarse to fine, each level's points chosen where the last one left the head.
        for spacing in [4.0, 2.0, 1.0] {
            let mut base = start.clone();
            RigBlocks::rigid().apply(&mut base, &[&x]);
            let (block, _) = block(spacing, &base);
            let mut problem = crate::solver::Problem::new();
            let id = problem.add_parameter_block(&x);
            let block = block.with_point_loss(Loss::Huber(2.0));
            problem
                .add_residual_block(block, Loss::Trivial, &[id])
                .expect("adds");
            problem
                .solve(&crate::solver::SolverOptions {
                    max_iterations: 20,
                    initial_trust_region_radius: 1e3,
                    ..Default::default()
                })
                .expect("solves");
            x = problem.parameters(id).to_vec();
        }
        let rot = (0..3).map(|k| (x[k] - want[k]).abs()).fold(0.0, f64::max);
        let trans = (3..6).map(|k| (x[k] - want[k]).abs()).fold(0.0, f64::max);
        // The start is 1.2 deg and 4.7 mm off. What is left is mostly the roll about the view
        // direction, which slides the near-planar front of the face along itself: the
        // direction this energy is blind to and the landmarks are not.
        assert!(
            rot < 0.4f64.to_radians() && trans < 1e-3,
            "off by {:.3} deg, {:.3} mm",
            rot.to_degrees(),
            trans * 1e3
        );
    }

    #[test]
    fn the_grid_covers_the_triangle_evenly() {
        for levels in 1..6 {
            let g = triangle_grid(levels);
            assert_eq!(g.len(), levels * levels);
            let mean: [f64; 3] =
                std::array::from_fn(|i| g.iter().map(|b| b[i]).sum::<f64>() / g.len() as f64);
            for (i, m) in mean.iter().enumerate() {
                assert!(
                    (m - 1.0 / 3.0).abs() < 1e-12,
                    "levels {levels} axis {i}: {m}"
                );
            }
            assert!(
                g.iter()
                    .all(|b| b.iter().all(|v| *v > 0.0)
                        && (b.iter().sum::<f64>() - 1.0).abs() < 1e-12)
            );
        }
    }

    #[test]
    fn bad_options_and_plates_are_errors() {
        let rig = Rig::demo(&DemoOptions::default()).expect("demo rig");
        let base = at(&rig, TRUTH.0, TRUTH.1);
        let (rig, topology, appearance, _, plates) = fixture(TRUTH);
        let make = |options: StereoOptions, plate: &LinearImage| {
            StereoBlock::new(
                rig.clone(),
                &topology,
                &appearance,
                cameras(),
                [&plates[0], plate],
                RigBlocks::rigid(),
                base.clone(),
                &options,
                ("cam0+cam1".into(), 3),
            )
            .err()
            .map(|e| e.to_string())
        };
        let e = make(
            StereoOptions {
                spacing_px: 0.0,
                ..Default::default()
            },
            &plates[1],
        )
        .expect("an error");
        assert!(e.contains("cam0+cam1") && e.contains("frame 3"), "{e}");
        let small = LinearImage {
            width: 10,
            height: 10,
            channels: 3,
            data: vec![0.0; 300],
        };
        let e = make(StereoOptions::default(), &small).expect("an error");
        assert!(e.contains("10x10"), "{e}");
    }
}
