//! What every energy block shares: how the rig is shaded for a render ([`Appearance`]), which
//! rig parameters a block's solver parameter blocks hold ([`RigBlocks`], named through
//! `rig::params`, never by index), the robust map that puts a loss inside a block's residuals,
//! the block timing counters, and resampling the plate through a crop.

use crate::mesh::{TriangleMesh, VertexTangents};
use crate::networks::crop::FaceCrop;
use crate::render::{Albedo, RenderOptions, ShLighting};
use crate::rig::{ParamId, ParamSelection, Rig, RigError, RigParams};
use crate::solver::Loss;

/// How the rig is shaded when rendered for the energy. Lighting is in the reference frame, so
/// one appearance serves all cameras.
#[derive(Clone, Debug)]
pub struct Appearance {
    pub albedo: Albedo,
    pub lighting: ShLighting,
    /// Linear RGB behind the face.
    pub background: [f64; 3],
    pub options: RenderOptions,
}

impl Appearance {
    /// The rig's vertex albedo (grey-beige if it has none), an ambient plus key light from
    /// `towards_light` (reference frame), a grey background.
    pub fn for_rig(rig: &Rig, towards_light: nalgebra::Vector3<f64>) -> Self {
        let albedo = match rig.vertex_albedo() {
            Some(a) => Albedo::PerVertex(
                a.iter()
                    .map(|c| [c.x as f64, c.y as f64, c.z as f64])
                    .collect(),
            ),
            None => Albedo::PerVertex(vec![[0.7, 0.6, 0.55]; rig.num_vertices()]),
        };
        Self {
            albedo,
            lighting: ShLighting::ambient_and_linear([0.45; 3], [0.55; 3], towards_light),
            background: [0.2; 3],
            options: RenderOptions::default(),
        }
    }
}

/// CPU time spent inside landmark blocks, summed over every block and thread that shares it:
/// rendering (rig evaluation, render, tangent images, encoding) and the network (forward and
/// JVP). The solver's own linear algebra is in its `Summary`.
#[derive(Debug, Default)]
pub struct EvalTimes {
    render_ns: std::sync::atomic::AtomicU64,
    network_ns: std::sync::atomic::AtomicU64,
}

impl EvalTimes {
    pub fn render_seconds(&self) -> f64 {
        self.render_ns.load(std::sync::atomic::Ordering::Relaxed) as f64 * 1e-9
    }
    pub fn network_seconds(&self) -> f64 {
        self.network_ns.load(std::sync::atomic::Ordering::Relaxed) as f64 * 1e-9
    }
    /// Adds the time since `since` to the render counter.
    pub(crate) fn add_render(&self, since: std::time::Instant) {
        Self::add(&self.render_ns, since);
    }
    /// Adds the time since `since` to the network counter.
    pub(crate) fn add_network(&self, since: std::time::Instant) {
        Self::add(&self.network_ns, since);
    }
    fn add(counter: &std::sync::atomic::AtomicU64, since: std::time::Instant) {
        counter.fetch_add(
            since.elapsed().as_nanos() as u64,
            std::sync::atomic::Ordering::Relaxed,
        );
    }
}

/// One solver parameter block a landmark block touches. Each names its parameters through
/// [`ParamId`]'s variants (the flat layout of docs/conventions.md "Rig" lives in `rig::params`
/// only), so no block carries index literals.
#[derive(Clone, Debug, PartialEq)]
pub enum RigBlock {
    /// The rigid head pose: `[rot_x rot_y rot_z tx ty tz]` (radians, metres).
    Pose,
    /// The head rotation alone: `[rot_x rot_y rot_z]`.
    Rotation,
    /// The head translation alone: `[tx ty tz]`.
    Translation,
    /// The jaw: `[jaw_rx jaw_ry jaw_rz jaw_tx jaw_ty jaw_tz]`.
    Jaw,
    /// The jaw's opening alone: `[jaw_rx]` (positive opens the mouth).
    JawOpen,
    /// The jaw without its opening: `[jaw_ry jaw_rz jaw_tx jaw_ty jaw_tz]`.
    JawRest,
    /// The listed blendshape weights, in this order.
    Weights(Vec<usize>),
}

const AXES: [usize; 3] = [0, 1, 2];

impl RigBlock {
    pub fn params(&self) -> Vec<ParamId> {
        let rot = AXES.map(ParamId::Rotation);
        let trans = AXES.map(ParamId::Translation);
        let jaw_rot = AXES.map(ParamId::JawRotation);
        let jaw_trans = AXES.map(ParamId::JawTranslation);
        match self {
            RigBlock::Pose => rot.into_iter().chain(trans).collect(),
            RigBlock::Rotation => rot.to_vec(),
            RigBlock::Translation => trans.to_vec(),
            RigBlock::Jaw => jaw_rot.into_iter().chain(jaw_trans).collect(),
            RigBlock::JawOpen => jaw_rot[..1].to_vec(),
            RigBlock::JawRest => jaw_rot[1..].iter().copied().chain(jaw_trans).collect(),
            RigBlock::Weights(k) => k.iter().map(|&k| ParamId::Blendshape(k)).collect(),
        }
    }

    pub fn size(&self) -> usize {
        self.params().len()
    }
}

/// The parameter blocks of a landmark block, in the order it is added to the problem with.
#[derive(Clone, Debug, PartialEq)]
pub struct RigBlocks(pub Vec<RigBlock>);

impl RigBlocks {
    /// Only the rigid pose.
    pub fn rigid() -> Self {
        Self(vec![RigBlock::Pose])
    }

    /// Every parameter of a rig with `num_blendshapes` shapes, split so that a solve stage can
    /// hold any of them constant: rotation, translation, jaw opening, the rest of the jaw, the
    /// weights.
    pub fn staged(num_blendshapes: usize) -> Self {
        Self(vec![
            RigBlock::Rotation,
            RigBlock::Translation,
            RigBlock::JawOpen,
            RigBlock::JawRest,
            RigBlock::Weights((0..num_blendshapes).collect()),
        ])
    }

    /// Where `block` sits in this list.
    pub fn position(&self, block: &RigBlock) -> Option<usize> {
        self.0.iter().position(|b| b == block)
    }

    /// Each block's current values in `p`, to initialise the problem's parameter blocks.
    pub fn values(&self, p: &RigParams) -> Vec<Vec<f64>> {
        self.0
            .iter()
            .map(|b| b.params().iter().map(|&id| p.get(id)).collect())
            .collect()
    }

    /// The rig parameters of the blocks with `want[i]`, in block order (a Jacobian's columns).
    pub fn selected(&self, want: &[bool]) -> Vec<ParamId> {
        self.0
            .iter()
            .zip(want)
            .filter(|(_, w)| **w)
            .flat_map(|(b, _)| b.params())
            .collect()
    }

    /// Writes block values (e.g. a solution) into `p`.
    pub fn apply(&self, p: &mut RigParams, values: &[&[f64]]) {
        for (b, v) in self.0.iter().zip(values) {
            for (id, x) in b.params().into_iter().zip(v.iter()) {
                p.set(id, *x);
            }
        }
    }
}

/// The blocks' sizes, or why `blocks` and `base` do not fit `rig`: an empty block, an unknown
/// blendshape, a parameter in two blocks, or base weights of the wrong count.
/// Why `parameters` (and the Jacobian request `want`) do not fit a block whose parameter blocks
/// have `sizes`, if they do not: the solver hands every residual block its own layout, so a
/// mismatch is a caller's bug, reported rather than indexed out of bounds.
pub(crate) fn check_parameter_sizes(
    sizes: &[usize],
    parameters: &[&[f64]],
    want: &[bool],
) -> Result<(), String> {
    let fits = parameters.len() == sizes.len()
        && want.len() == sizes.len()
        && parameters.iter().zip(sizes).all(|(p, &n)| p.len() == n);
    if fits {
        return Ok(());
    }
    Err(format!(
        "parameter blocks of sizes {:?} given (Jacobians asked for {} of them), the block takes {:?}",
        parameters.iter().map(|p| p.len()).collect::<Vec<_>>(),
        want.len(),
        sizes
    ))
}

pub(crate) fn check_blocks(
    rig: &Rig,
    blocks: &RigBlocks,
    base: &RigParams,
) -> Result<Vec<usize>, String> {
    if base.weights.len() != rig.blendshapes().len() {
        return Err(format!(
            "base parameters hold {} blendshape weights, the rig has {}",
            base.weights.len(),
            rig.blendshapes().len()
        ));
    }
    let mut seen = std::collections::HashSet::new();
    for b in &blocks.0 {
        if b.size() == 0 {
            return Err("an empty parameter block".into());
        }
        for id in b.params() {
            if let ParamId::Blendshape(k) = id
                && k >= rig.blendshapes().len()
            {
                return Err(format!(
                    "blendshape {k} asked for, the rig has {}",
                    rig.blendshapes().len()
                ));
            }
            if !seen.insert(id) {
                return Err(format!(
                    "parameter {} is in two blocks",
                    id.name(rig.blendshape_names())
                ));
            }
        }
    }
    Ok(blocks.0.iter().map(RigBlock::size).collect())
}

/// The robust map of one residual pair, `g(r) = sqrt(rho(|r|^2)) r / |r|`, and `dg/dr`.
/// `|g|^2 = rho(|r|^2)`; for the trivial loss `g = r`.
pub(crate) fn robust_pair(loss: &Loss, r: [f64; 2]) -> ([f64; 2], [[f64; 2]; 2]) {
    robust_map(loss, r)
}

/// The robust map of one residual vector of any length (a landmark's pair, a pixel's colour
/// triple): `g(r) = sqrt(rho(|r|^2)) r / |r|` and `dg/dr`, so `|g|^2 = rho(|r|^2)`.
pub(crate) fn robust_map<const N: usize>(loss: &Loss, r: [f64; N]) -> ([f64; N], [[f64; N]; N]) {
    let identity: [[f64; N]; N] =
        std::array::from_fn(|a| std::array::from_fn(|b| if a == b { 1.0 } else { 0.0 }));
    if loss.is_trivial() {
        return (r, identity);
    }
    let s: f64 = r.iter().map(|v| v * v).sum();
    let [rho, rho1, _] = loss.evaluate(s);
    if s < 1e-300 {
        let k = rho1.max(0.0).sqrt();
        return (r.map(|v| k * v), identity.map(|row| row.map(|v| k * v)));
    }
    // phi(s) = sqrt(rho / s): g = phi r, dg/dr = phi I + 2 phi'(s) r r^T.
    let phi = (rho / s).max(0.0).sqrt();
    let dphi = (rho1 * s - rho) / (2.0 * s * s * phi.max(1e-300));
    let g = r.map(|v| phi * v);
    let dg = std::array::from_fn(|a| {
        std::array::from_fn(|b| identity[a][b] * phi + 2.0 * dphi * r[a] * r[b])
    });
    (g, dg)
}

/// Resamples `image` through `crop` at `n` x `n` pixels (bilinear, clamped at the border): the
/// plate as the crop camera sees it.
pub(crate) fn resample_window(
    image: &crate::render::RgbImage,
    crop: &FaceCrop,
    n: u32,
) -> crate::render::RgbImage {
    let to_plate = crop.crop_to_plate(n as usize);
    let (iw, ih) = (image.width as i64, image.height as i64);
    let at = |x: i64, y: i64| image.pixels[(y.clamp(0, ih - 1) * iw + x.clamp(0, iw - 1)) as usize];
    let pixels = (0..n * n)
        .map(|k| {
            let [qx, qy] = to_plate.apply([(k % n) as f64, (k / n) as f64]);
            let (x0, y0) = (qx.floor(), qy.floor());
            let (fx, fy) = (qx - x0, qy - y0);
            let (x0, y0) = (x0 as i64, y0 as i64);
            let (a, b, c, d) = (
                at(x0, y0),
                at(x0 + 1, y0),
                at(x0, y0 + 1),
                at(x0 + 1, y0 + 1),
            );
            std::array::from_fn(|ch| {
                (a[ch] * (1.0 - fx) + b[ch] * fx) * (1.0 - fy)
                    + (c[ch] * (1.0 - fx) + d[ch] * fx) * fy
            })
        })
        .collect();
    crate::render::RgbImage {
        width: n,
        height: n,
        pixels,
    }
}

/// Barycentric centres of the `levels`² sub-triangles of a triangle cut into a `levels` grid.
pub(crate) fn triangle_grid(levels: usize) -> Vec<[f64; 3]> {
    let l = levels as f64;
    let mut out = Vec::with_capacity(levels * levels);
    for i in 0..levels {
        for j in 0..levels - i {
            let (a, b) = ((i as f64 + 1.0 / 3.0) / l, (j as f64 + 1.0 / 3.0) / l);
            out.push([1.0 - a - b, a, b]);
            if i + j + 1 < levels {
                let (a, b) = ((i as f64 + 2.0 / 3.0) / l, (j as f64 + 2.0 / 3.0) / l);
                out.push([1.0 - a - b, a, b]);
            }
        }
    }
    out
}

/// Splits a row-major `m x n_sel` Jacobian over the selected parameters (the blocks with
/// `want[i]`, in block order, as [`RigBlocks::selected`] lists them) into one row-major
/// `m x size` Jacobian per block, `None` for the blocks not wanted.
pub(crate) fn split_columns(
    jac: &[f64],
    m: usize,
    n_sel: usize,
    sizes: &[usize],
    want: &[bool],
) -> Vec<Option<Vec<f64>>> {
    let mut jacobians = Vec::with_capacity(sizes.len());
    let mut col = 0;
    for (&n, &w) in sizes.iter().zip(want) {
        if !w {
            jacobians.push(None);
            continue;
        }
        let mut block = vec![0.0; m * n];
        for row in 0..m {
            block[row * n..(row + 1) * n]
                .copy_from_slice(&jac[row * n_sel + col..row * n_sel + col + n]);
        }
        col += n;
        jacobians.push(Some(block));
    }
    jacobians
}

/// A block's rig at its solver parameters (`parameters` applied to `base` through `blocks`): the
/// posed mesh and, when any block is wanted, the vertex tangents of the wanted blocks'
/// parameters (in block order, the Jacobian's columns).
pub(crate) fn posed_rig(
    rig: &Rig,
    blocks: &RigBlocks,
    base: &RigParams,
    parameters: &[&[f64]],
    want: &[bool],
) -> Result<(TriangleMesh, Option<VertexTangents>), RigError> {
    let mut p = base.clone();
    blocks.apply(&mut p, parameters);
    let selection = blocks.selected(want);
    if selection.is_empty() {
        return Ok((rig.evaluate(&p)?, None));
    }
    let (mesh, tangents) = rig.evaluate_with_tangents(&p, &ParamSelection(selection))?;
    Ok((mesh, Some(tangents)))
}
