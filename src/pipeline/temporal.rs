//! The temporal stage (Bao et al. Sec. 6, 7, 8.3 and App. A), run when a shoot's frames are all
//! solved: frames without a solve (no face found, a hand over it) are infilled from their
//! neighbours through the plate flow, and the head's track is refined over time.
//!
//! - Infill: a gap between solved frames `a` and `b` starts from the interpolation of `a` and
//!   `b` and is swept from `a` forward, then from `b` backward (and so on, `infill_sweeps`
//!   times); each frame's head pose is fitted to [`FlowBlock`]s from its neighbours (held at
//!   their current values), one per camera and neighbour, on the skin that moves with the head
//!   alone; the jaw and the weights keep the interpolation (a hand over the lower face moves
//!   with the head, so the flow there says nothing of the jaw). A gap at the shoot's start or
//!   end is swept from its one solved side only.
//! - Interpolation: the same gaps filled by slerp of the rotation and linear interpolation of
//!   the rest (`interpolated.json`, the paper's Fig. 9 comparison).
//! - Refinement of the head pose: three-frame averaging (Markley et al.'s quaternion average
//!   for the rotation), plate-flow smoothing (each frame's pose averaged with its neighbours'
//!   carried to it by the plate flow, Gauss-Seidel or Jacobi sweeps), or the hybrid
//!   (averaging, then plate-flow smoothing).
//!
//! Conventions: rotations as `EulerXyz` (docs/conventions.md, "Rig"); a fitted rotation is
//! written as the Euler angles nearest its frame's previous ones, so tracks do not jump by 2 pi.
//!
//! Over 700 lines because its unit tests (about 220 lines) use the private helpers; the stage
//! itself is about 740.

use std::collections::BTreeMap;
use std::sync::Arc;

use facesolve_cameras::CameraSet;
use nalgebra::{Matrix4, UnitQuaternion, Vector3, Vector4};
use serde::{Deserialize, Serialize};

use super::PipelineError;
use super::camera::SolveCamera;
use super::flow::PlateFlows;
use crate::energies::{Appearance, FlowBlock, FlowOptions, RigBlock, RigBlocks};
use crate::render::MeshTopology;
use crate::rig::{EulerXyz, Pose, Rig, RigParams};
use crate::solver::{Loss, Problem, SolverOptions};

/// How the head's track is refined over time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Refinement {
    /// The per-frame solves as they are.
    None,
    /// Three-frame averaging of the head pose.
    Average,
    /// A local quadratic fit over `2 refine_half_width + 1` frames (Savitzky-Golay): removes
    /// jitter as averaging does but keeps the head's acceleration (a fast turn's start), which
    /// a three-frame average lags.
    Quadratic,
    /// Plate-flow smoothing of the head pose.
    PlateFlow,
    /// Averaging, then plate-flow smoothing (the paper's hybrid).
    Hybrid,
    /// Plate-flow smoothing, then averaging: the flow's accuracy, then the average's calm.
    PlateFlowAverage,
}

impl std::str::FromStr for Refinement {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Self::None),
            "average" => Ok(Self::Average),
            "quadratic" => Ok(Self::Quadratic),
            "plate-flow" => Ok(Self::PlateFlow),
            "hybrid" => Ok(Self::Hybrid),
            "plate-flow-average" => Ok(Self::PlateFlowAverage),
            _ => Err(format!(
                "unknown refinement '{s}' (none, average, quadratic, plate-flow, hybrid, plate-flow-average)"
            )),
        }
    }
}

/// The temporal stage's settings. They change only the assembled tracks, never a frame's own
/// solve, so a run can be assembled again with others (`solve --merge`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TemporalSettings {
    /// Fill the frames without a solve from the plate flow (else they stay out of the tracks).
    pub infill: bool,
    /// Sweeps over each gap, alternately forward and backward.
    pub infill_sweeps: usize,
    pub refinement: Refinement,
    /// Frames either side of a frame in the quadratic fit.
    pub refine_half_width: usize,
    /// Averaging and the quadratic fit leave out the frames whose head acceleration (the
    /// track's second difference, rotation or translation) is more than this many robust
    /// standard deviations of the shoot's: real fast motion (a head turn's start and end),
    /// which smoothing would lag, not jitter. 0: smooth every frame.
    pub motion_limit_sigmas: f64,
    /// Sweeps of averaging or plate-flow smoothing over the shoot.
    pub refine_sweeps: usize,
    /// Gauss-Seidel (each frame sees its neighbours' values of this sweep) or Jacobi (of the
    /// previous sweep).
    pub gauss_seidel: bool,
    /// Huber scale of each flow point's residual, in units of the flow sigma.
    pub flow_huber: f64,
    pub flow: FlowSettings,
    /// Treat a solved frame as failed (and infill it) when the plate flow from each solved
    /// neighbour disagrees with its solve by more than `max(reject_min_px, reject_factor x the
    /// shoot's median)` (median point distance, pixels): a solve the landmarks pulled off the
    /// face (a hand over the mouth) that the plate's motion contradicts.
    pub reject_outliers: bool,
    pub reject_min_px: f64,
    pub reject_factor: f64,
    /// After refinement, fit each solved frame's jaw and blendshape weights again with the
    /// refined head held (App. A.1). Off by default: on the 36-frame shoots of
    /// docs/accuracy.md it moved the median jaw error by -0.02 and +0.04 deg for about a
    /// second a frame.
    pub reestimate_expression: bool,
}

/// The flow blocks' point spacing and residual scale.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlowSettings {
    pub spacing_px: f64,
    pub sigma_px: f64,
    pub max_inconsistency_px: f64,
    /// Points on triangles with a jaw weight above this are left out of the head-pose fits
    /// (infill and plate-flow refinement; see `FlowOptions::max_jaw_weight`).
    pub max_jaw_weight: f64,
}

impl Default for TemporalSettings {
    fn default() -> Self {
        let f = FlowOptions::default();
        Self {
            infill: true,
            infill_sweeps: 2,
            refinement: Refinement::PlateFlowAverage,
            refine_half_width: 3,
            motion_limit_sigmas: 3.0,
            refine_sweeps: 2,
            gauss_seidel: true,
            flow_huber: 2.0,
            flow: FlowSettings {
                spacing_px: f.spacing_px,
                sigma_px: f.sigma_px,
                max_inconsistency_px: f.max_inconsistency_px,
                max_jaw_weight: 0.05,
            },
            reject_outliers: true,
            reject_min_px: 3.0,
            reject_factor: 4.0,
            reestimate_expression: false,
        }
    }
}

/// A run of frames without a solve, and the solved frames either side of it.
#[derive(Clone, Debug, PartialEq)]
pub struct Gap {
    pub first: i64,
    pub last: i64,
    pub before: Option<i64>,
    pub after: Option<i64>,
}

impl Gap {
    pub fn frames(&self) -> impl DoubleEndedIterator<Item = i64> {
        self.first..=self.last
    }
}

/// The gaps of `first..=last` in `solved` (those with no solved frame on either side are left
/// out: nothing to infill them from).
pub fn gaps<T>(solved: &BTreeMap<i64, T>, first: i64, last: i64) -> Vec<Gap> {
    let mut out: Vec<Gap> = Vec::new();
    let mut f = first;
    while f <= last {
        if solved.contains_key(&f) {
            f += 1;
            continue;
        }
        let start = f;
        while f <= last && !solved.contains_key(&f) {
            f += 1;
        }
        let gap = Gap {
            first: start,
            last: f - 1,
            before: (start > first).then_some(start - 1),
            after: (f <= last).then_some(f),
        };
        if gap.before.is_some() || gap.after.is_some() {
            out.push(gap);
        }
    }
    out
}

/// `e`'s rotation written as the Euler angles nearest `reference` (of the two angle triples
/// of every rotation, and up to whole turns of each angle).
pub fn euler_near(e: &EulerXyz, reference: &EulerXyz) -> EulerXyz {
    use std::f64::consts::{PI, TAU};
    let wrap = |a: f64, r: f64| a + ((r - a) / TAU).round() * TAU;
    let candidates = [[e.x, e.y, e.z], [e.x + PI, PI - e.y, e.z + PI]];
    let r = reference.as_array();
    let best = candidates
        .iter()
        .map(|c| {
            let w: [f64; 3] = std::array::from_fn(|i| wrap(c[i], r[i]));
            let d: f64 = (0..3).map(|i| (w[i] - r[i]).powi(2)).sum();
            (d, w)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .expect("two candidates")
        .1;
    EulerXyz::from_array(best)
}

/// Markley et al.'s weighted quaternion average: the unit eigenvector of the largest eigenvalue
/// of `sum w_i q_i q_i^T` (sign-free, so `q` and `-q` count alike).
pub fn average_rotations(weighted: &[(f64, UnitQuaternion<f64>)]) -> Option<UnitQuaternion<f64>> {
    let mut m = Matrix4::zeros();
    for (w, q) in weighted {
        let v: Vector4<f64> = q.as_ref().coords;
        m += v * v.transpose() * *w;
    }
    let eig = m.symmetric_eigen();
    let (i, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(i).into_owned();
    let q = nalgebra::Quaternion::from(v);
    (q.norm() > 0.0).then(|| UnitQuaternion::from_quaternion(q))
}

/// `a` at `t = 0` to `b` at `t = 1`: slerp of the head rotation, linear in everything else.
pub fn interpolate(a: &RigParams, b: &RigParams, t: f64) -> RigParams {
    let (qa, qb) = (
        a.pose.rotation.to_quaternion(),
        b.pose.rotation.to_quaternion(),
    );
    let q = qa
        .try_slerp(&qb, t, 1e-12)
        .unwrap_or(if t < 0.5 { qa } else { qb });
    let lerp = |x: f64, y: f64| x + (y - x) * t;
    let lerp3 = |x: &Vector3<f64>, y: &Vector3<f64>| x + (y - x) * t;
    let mut out = a.clone();
    out.pose = Pose {
        rotation: euler_near(&EulerXyz::from_quaternion(&q), &a.pose.rotation),
        translation: lerp3(&a.pose.translation, &b.pose.translation),
    };
    let (ja, jb) = (a.jaw.rotation.as_array(), b.jaw.rotation.as_array());
    out.jaw.rotation = EulerXyz::from_array(std::array::from_fn(|i| lerp(ja[i], jb[i])));
    out.jaw.translation = lerp3(&a.jaw.translation, &b.jaw.translation);
    for (w, (x, y)) in out
        .weights
        .0
        .iter_mut()
        .zip(a.weights.0.iter().zip(&b.weights.0))
    {
        *w = lerp(*x, *y);
    }
    out
}

/// The gaps' frames by interpolation between their solved ends (held at the one end of a gap
/// at the shoot's start or end).
pub fn interpolated(solved: &BTreeMap<i64, RigParams>, gaps: &[Gap]) -> BTreeMap<i64, RigParams> {
    let mut out = BTreeMap::new();
    for g in gaps {
        let ends = (
            g.before.and_then(|f| solved.get(&f).map(|p| (f, p))),
            g.after.and_then(|f| solved.get(&f).map(|p| (f, p))),
        );
        for f in g.frames() {
            let p = match ends {
                (Some((a, pa)), Some((b, pb))) => {
                    interpolate(pa, pb, (f - a) as f64 / (b - a) as f64)
                }
                (Some((_, p)), None) | (None, Some((_, p))) => p.clone(),
                (None, None) => continue,
            };
            out.insert(f, p);
        }
    }
    out
}

/// The frames of `track` whose head acceleration is within `limit_sigmas` robust standard
/// deviations (1.4826 x the median absolute second difference, rotation and translation
/// apart) of the shoot's; frames without both neighbours count as steady. `limit_sigmas` 0:
/// every frame.
pub fn steady_frames(
    track: &BTreeMap<i64, RigParams>,
    limit_sigmas: f64,
) -> std::collections::BTreeSet<i64> {
    let mut accel: Vec<(i64, f64, f64)> = Vec::new();
    for (f, p) in track {
        let (Some(prev), Some(next)) = (track.get(&(f - 1)), track.get(&(f + 1))) else {
            continue;
        };
        let q = |x: &RigParams| x.pose.rotation.to_quaternion();
        let back = (q(prev).inverse() * q(p)).scaled_axis();
        let ahead = (q(p).inverse() * q(next)).scaled_axis();
        let t = next.pose.translation - 2.0 * p.pose.translation + prev.pose.translation;
        accel.push((*f, (ahead - back).norm(), t.norm()));
    }
    let robust = |k: usize| {
        let mut v: Vec<f64> = accel
            .iter()
            .map(|a| if k == 0 { a.1 } else { a.2 })
            .collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0) * 1.4826
    };
    let (sr, st) = (robust(0), robust(1));
    let fast: std::collections::BTreeSet<i64> = accel
        .iter()
        .filter(|a| limit_sigmas > 0.0 && (a.1 > limit_sigmas * sr || a.2 > limit_sigmas * st))
        .map(|a| a.0)
        .collect();
    track
        .keys()
        .copied()
        .filter(|f| !fast.contains(f))
        .collect()
}

/// Whether frame `f`'s pose may be averaged with neighbour `n`'s: a frame with its own solve
/// (`trusted`) only with another (an infill is the less accurate of the two, and averaging
/// would spread its error into the solve); an infilled frame with either.
fn may_use(trusted: &std::collections::BTreeSet<i64>, f: i64, n: i64) -> bool {
    !trusted.contains(&f) || trusted.contains(&n)
}

/// Three-frame averaging of the head pose (equal weights; rotations by Markley's average) at
/// every `steady` frame with both neighbours in `track` (for a `trusted` frame, both trusted
/// too); the other parameters are kept.
pub fn average_poses(
    track: &BTreeMap<i64, RigParams>,
    steady: &std::collections::BTreeSet<i64>,
    trusted: &std::collections::BTreeSet<i64>,
) -> BTreeMap<i64, RigParams> {
    let mut out = track.clone();
    for (f, p) in track {
        if !steady.contains(f) || !may_use(trusted, *f, f - 1) || !may_use(trusted, *f, f + 1) {
            continue;
        }
        let (Some(prev), Some(next)) = (track.get(&(f - 1)), track.get(&(f + 1))) else {
            continue;
        };
        let three = [prev.pose, p.pose, next.pose];
        out.get_mut(f).expect("same keys").pose = average_pose(&three, &p.pose.rotation);
    }
    out
}

/// Savitzky-Golay weights of a quadratic fitted over `2m + 1` equally spaced frames,
/// evaluated at the middle one: `(3 (3m^2 + 3m - 1) - 15 k^2) / ((2m + 1)(4m^2 + 4m - 3))`.
pub fn quadratic_weights(m: usize) -> Vec<f64> {
    let mf = m as f64;
    let den = (2.0 * mf + 1.0) * (4.0 * mf * mf + 4.0 * mf - 3.0);
    (-(m as i64)..=m as i64)
        .map(|k| (3.0 * (3.0 * mf * mf + 3.0 * mf - 1.0) - 15.0 * (k * k) as f64) / den)
        .collect()
}

/// The head pose of every frame from a quadratic fitted over the `2 half_width + 1` frames
/// around it (rotations as rotation vectors relative to the frame's own, so the fit does not
/// depend on the Euler angles' branch); where the shoot's ends, a missing frame or a fast
/// (not `steady`) frame cut the window, the widest window of at least 5 frames without them,
/// else the frame is kept.
pub fn quadratic_poses(
    track: &BTreeMap<i64, RigParams>,
    half_width: usize,
    steady: &std::collections::BTreeSet<i64>,
) -> BTreeMap<i64, RigParams> {
    let mut out = track.clone();
    for (f, p) in track {
        // Every frame of the window present, and steady where it has both neighbours inside.
        let Some(m) = (2..=half_width.max(2)).rev().find(|&m| {
            let k = m as i64;
            (-k..=k).all(|j| track.contains_key(&(f + j)))
                && (1 - k..k).all(|j| steady.contains(&(f + j)))
        }) else {
            continue;
        };
        let w = quadratic_weights(m);
        let own = p.pose.rotation.to_quaternion();
        let mut rotvec = Vector3::zeros();
        let mut translation = Vector3::zeros();
        for (i, k) in (-(m as i64)..=m as i64).enumerate() {
            let q = &track[&(f + k)].pose;
            rotvec += (own.inverse() * q.rotation.to_quaternion()).scaled_axis() * w[i];
            translation += q.translation * w[i];
        }
        let fitted = own * UnitQuaternion::from_scaled_axis(rotvec);
        let entry = out.get_mut(f).expect("same keys");
        entry.pose.rotation = euler_near(&EulerXyz::from_quaternion(&fitted), &p.pose.rotation);
        entry.pose.translation = translation;
    }
    out
}

/// What the flow fits share: the rig, the cameras and the run's plate flows.
pub struct FlowSolver<'a> {
    pub rig: Arc<Rig>,
    pub topology: Arc<MeshTopology>,
    /// Only for the flow blocks' visibility renders.
    pub appearance: &'a Appearance,
    pub cameras: &'a [SolveCamera],
    pub set: &'a CameraSet,
    pub flows: &'a PlateFlows,
    pub settings: &'a TemporalSettings,
}

impl FlowSolver<'_> {
    /// One flow block per camera from neighbour `n` (at `from`) to `frame`, over `blocks` of
    /// `frame`'s parameters with `base` for the rest; cameras without a consistent flow are
    /// left out (logged).
    #[allow(clippy::too_many_arguments)]
    fn blocks(
        &self,
        frame: i64,
        n: i64,
        from: &RigParams,
        blocks: &RigBlocks,
        base: &RigParams,
        max_jaw_weight: f64,
    ) -> Result<Vec<FlowBlock>, PipelineError> {
        let s = self.settings;
        let options = FlowOptions {
            spacing_px: s.flow.spacing_px,
            sigma_px: s.flow.sigma_px,
            max_inconsistency_px: s.flow.max_inconsistency_px,
            max_jaw_weight,
            ..Default::default()
        };
        let mut out = Vec::new();
        for cam in self.cameras {
            let forward = self.flows.flow(self.set, cam, n, frame)?;
            let backward = self.flows.flow(self.set, cam, frame, n)?;
            match FlowBlock::new(
                self.rig.clone(),
                &self.topology,
                self.appearance,
                cam.pinhole,
                from,
                &forward,
                &backward,
                blocks.clone(),
                base.clone(),
                &options,
                (cam.name().to_string(), frame),
            ) {
                Ok(block) => out.push(block),
                Err(e) => tracing::warn!(frame, neighbour = n, "no flow block: {e}"),
            }
        }
        Ok(out)
    }

    /// The median distance (pixels, over every camera's points) between where `params` puts
    /// the surface points seen at neighbour `n` and where the plate flow from `n` puts them;
    /// `None` without a consistent flow.
    pub fn flow_disagreement_px(
        &self,
        frame: i64,
        params: &RigParams,
        n: i64,
        from: &RigParams,
    ) -> Result<Option<f64>, PipelineError> {
        let mut errors = Vec::new();
        for block in self.blocks(frame, n, from, &RigBlocks::rigid(), params, 1.0)? {
            errors.extend(block.point_errors_px(params)?);
        }
        if errors.is_empty() {
            return Ok(None);
        }
        errors.sort_by(f64::total_cmp);
        Ok(Some(errors[errors.len() / 2]))
    }

    /// The solved frames whose solve the plate flow from every solved neighbour contradicts
    /// (see [`TemporalSettings::reject_outliers`]), with the reason.
    pub fn outliers(
        &self,
        solved: &BTreeMap<i64, RigParams>,
        mut on_frame: impl FnMut(),
    ) -> Result<BTreeMap<i64, String>, PipelineError> {
        let mut best: BTreeMap<i64, f64> = BTreeMap::new();
        for (&f, p) in solved {
            let mut d: Option<f64> = None;
            for n in [f - 1, f + 1] {
                if let Some(q) = solved.get(&n)
                    && let Some(e) = self.flow_disagreement_px(f, p, n, q)?
                {
                    d = Some(d.map_or(e, |d: f64| d.min(e)));
                }
            }
            if let Some(d) = d {
                best.insert(f, d);
            }
            on_frame();
        }
        let mut all: Vec<f64> = best.values().copied().collect();
        if all.is_empty() {
            return Ok(BTreeMap::new());
        }
        all.sort_by(f64::total_cmp);
        let median = all[all.len() / 2];
        let s = self.settings;
        let limit = s.reject_min_px.max(s.reject_factor * median);
        Ok(best
            .into_iter()
            .filter(|(_, d)| *d > limit)
            .map(|(f, d)| {
                (
                    f,
                    format!(
                        "the plate flow from its solved neighbours contradicts its solve: \
                         {d:.1} px median (limit {limit:.1} px, the shoot's median {median:.2} px)"
                    ),
                )
            })
            .collect())
    }

    /// `frame`'s head pose fitted to the plate flow from `neighbours` (held), from `start`, on
    /// the skin that moves with the head alone; every other parameter stays `start`'s. `start`
    /// is returned when no camera has a consistent flow from any neighbour.
    pub fn fit(
        &self,
        frame: i64,
        start: &RigParams,
        neighbours: &[(i64, &RigParams)],
    ) -> Result<RigParams, PipelineError> {
        let blocks = RigBlocks(vec![RigBlock::Rotation, RigBlock::Translation]);
        let mut problem = Problem::new();
        let ids: Vec<_> = blocks
            .values(start)
            .iter()
            .map(|v| problem.add_parameter_block(v))
            .collect();
        let invalid = |e: crate::solver::SolverError| PipelineError::Invalid(e.to_string());
        let s = self.settings;
        let mut added = 0;
        for &(n, from) in neighbours {
            for block in self.blocks(frame, n, from, &blocks, start, s.flow.max_jaw_weight)? {
                problem
                    .add_residual_block(
                        block.with_point_loss(Loss::Huber(s.flow_huber)),
                        Loss::Trivial,
                        &ids,
                    )
                    .map_err(invalid)?;
                added += 1;
            }
        }
        if added == 0 {
            return Ok(start.clone());
        }
        let summary = problem
            .solve(&SolverOptions {
                max_iterations: 15,
                function_tolerance: 1e-6,
                initial_trust_region_radius: 1.0,
                ..Default::default()
            })
            .map_err(|e| PipelineError::Invalid(format!("flow fit of frame {frame}: {e}")))?;
        tracing::debug!(frame, "{}", summary.brief_report());
        let mut out = start.clone();
        let values: Vec<&[f64]> = ids.iter().map(|id| problem.parameters(*id)).collect();
        blocks.apply(&mut out, &values);
        out.pose.rotation = euler_near(&out.pose.rotation, &start.pose.rotation);
        Ok(out)
    }

    /// The gaps' frames from the plate flow (see the module's notes), starting from
    /// `interpolation`; `on_frame` after each fitted frame.
    pub fn infill(
        &self,
        solved: &BTreeMap<i64, RigParams>,
        gaps: &[Gap],
        interpolation: &BTreeMap<i64, RigParams>,
        mut on_frame: impl FnMut(),
    ) -> Result<BTreeMap<i64, RigParams>, PipelineError> {
        let mut out: BTreeMap<i64, RigParams> = BTreeMap::new();
        for g in gaps {
            let mut estimate: BTreeMap<i64, RigParams> = g
                .frames()
                .filter_map(|f| interpolation.get(&f).map(|p| (f, p.clone())))
                .collect();
            let mut visited = std::collections::BTreeSet::new();
            for sweep in 0..self.settings.infill_sweeps.max(1) {
                let forward = match (g.before, g.after) {
                    (Some(_), Some(_)) => sweep % 2 == 0,
                    (Some(_), None) => true,
                    _ => false,
                };
                let order: Vec<i64> = if forward {
                    g.frames().collect()
                } else {
                    g.frames().rev().collect()
                };
                for f in order {
                    let known = |n: i64| -> Option<RigParams> {
                        solved.get(&n).cloned().or_else(|| {
                            visited
                                .contains(&n)
                                .then(|| estimate.get(&n).cloned())
                                .flatten()
                        })
                    };
                    let nbrs: Vec<(i64, RigParams)> = [f - 1, f + 1]
                        .into_iter()
                        .filter_map(|n| known(n).map(|p| (n, p)))
                        .collect();
                    let Some(start) = estimate.get(&f).cloned() else {
                        continue;
                    };
                    let refs: Vec<(i64, &RigParams)> = nbrs.iter().map(|(n, p)| (*n, p)).collect();
                    let fitted = self.fit(f, &start, &refs)?;
                    estimate.insert(f, fitted);
                    visited.insert(f);
                    on_frame();
                }
            }
            out.extend(estimate);
        }
        Ok(out)
    }

    /// Plate-flow smoothing of the head pose over `track`: each frame's pose averaged (equal
    /// weights, Markley's average for the rotation) with its neighbours' poses carried to it
    /// by the plate flow (each neighbour's flow blocks alone, fitted from the frame's pose).
    /// A three-frame average that follows the motion the plates show instead of lagging it. A
    /// `trusted` frame (its own solve) takes only trusted neighbours. (Leaving every frame of a fast motion as solved, as the averaging does, was measured and
    /// dropped: the jitter fell 39-51 % instead of 58-76 % on the 36-frame shoots of
    /// docs/accuracy.md.)
    pub fn smooth(
        &self,
        track: &BTreeMap<i64, RigParams>,
        trusted: &std::collections::BTreeSet<i64>,
        mut on_frame: impl FnMut(),
    ) -> Result<BTreeMap<i64, RigParams>, PipelineError> {
        let mut current = track.clone();
        for _ in 0..self.settings.refine_sweeps.max(1) {
            let previous = current.clone();
            for &f in track.keys() {
                let source = if self.settings.gauss_seidel {
                    &current
                } else {
                    &previous
                };
                let own = previous[&f].clone();
                let mut poses = vec![own.pose];
                for n in [f - 1, f + 1] {
                    if !may_use(trusted, f, n) {
                        continue;
                    }
                    let Some(from) = source.get(&n) else { continue };
                    let fitted = self.fit(f, &own, &[(n, from)])?;
                    if fitted != own {
                        poses.push(fitted.pose);
                    }
                }
                let mut out = own.clone();
                out.pose = average_pose(&poses, &own.pose.rotation);
                current.insert(f, out);
                on_frame();
            }
        }
        Ok(current)
    }
}

/// The equal-weight average of `poses` (Markley's for the rotation, written near `reference`).
fn average_pose(poses: &[Pose], reference: &EulerXyz) -> Pose {
    let w = 1.0 / poses.len().max(1) as f64;
    let q: Vec<(f64, UnitQuaternion<f64>)> = poses
        .iter()
        .map(|p| (w, p.rotation.to_quaternion()))
        .collect();
    let rotation = average_rotations(&q)
        .map(|m| euler_near(&EulerXyz::from_quaternion(&m), reference))
        .unwrap_or(*reference);
    Pose {
        rotation,
        translation: poses.iter().map(|p| p.translation).sum::<Vector3<f64>>() * w,
    }
}

/// The refined head track of `track` by `settings.refinement` (`flow` is needed for the
/// plate-flow methods). `trusted`: the frames with their own solve (the others are infilled).
pub fn refine(
    track: &BTreeMap<i64, RigParams>,
    trusted: &std::collections::BTreeSet<i64>,
    settings: &TemporalSettings,
    flow: Option<&FlowSolver>,
    on_frame: impl FnMut(),
) -> Result<BTreeMap<i64, RigParams>, PipelineError> {
    let need = || {
        flow.ok_or_else(|| PipelineError::Invalid("plate-flow refinement needs the plates".into()))
    };
    let steady = steady_frames(track, settings.motion_limit_sigmas);
    // Each averaging sweep reaches one frame further: after n sweeps a frame depends on the
    // frames within n of it, so only frames whose n - 1 neighbours each side are steady too are
    // averaged (the next sweep would carry a fast frame's lag into them).
    let reach = settings.refine_sweeps.max(1) as i64 - 1;
    let steady: std::collections::BTreeSet<i64> = steady
        .iter()
        .copied()
        .filter(|f| {
            (-reach..=reach).all(|k| !track.contains_key(&(f + k)) || steady.contains(&(f + k)))
        })
        .collect();
    let average = |track: &BTreeMap<i64, RigParams>| {
        let mut out = track.clone();
        for _ in 0..settings.refine_sweeps.max(1) {
            out = average_poses(&out, &steady, trusted);
        }
        out
    };
    match settings.refinement {
        Refinement::None => Ok(track.clone()),
        Refinement::Average => Ok(average(track)),
        Refinement::Quadratic => Ok(quadratic_poses(track, settings.refine_half_width, &steady)),
        Refinement::PlateFlow => need()?.smooth(track, trusted, on_frame),
        Refinement::Hybrid => need()?.smooth(&average(track), trusted, on_frame),
        Refinement::PlateFlowAverage => Ok(average(&need()?.smooth(track, trusted, on_frame)?)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::Weights;

    fn params(rx: f64, ry: f64, tx: f64, jaw: f64) -> RigParams {
        let mut p = RigParams {
            weights: Weights(vec![0.0, 1.0]),
            ..RigParams::default()
        };
        p.pose.rotation = EulerXyz::new(rx, ry, 0.0);
        p.pose.translation = Vector3::new(tx, 0.0, 0.9);
        p.jaw.rotation.x = jaw;
        p
    }

    fn angle(a: &EulerXyz, b: &EulerXyz) -> f64 {
        (a.to_quaternion().inverse() * b.to_quaternion()).angle()
    }

    #[test]
    fn gaps_are_found_with_their_solved_ends() {
        let solved: BTreeMap<i64, ()> = [1, 2, 5, 6, 9].into_iter().map(|f| (f, ())).collect();
        assert_eq!(
            gaps(&solved, 1, 11),
            vec![
                Gap {
                    first: 3,
                    last: 4,
                    before: Some(2),
                    after: Some(5)
                },
                Gap {
                    first: 7,
                    last: 8,
                    before: Some(6),
                    after: Some(9)
                },
                Gap {
                    first: 10,
                    last: 11,
                    before: Some(9),
                    after: None
                },
            ]
        );
        let late: BTreeMap<i64, ()> = [(4, ())].into_iter().collect();
        assert_eq!(gaps(&late, 1, 4)[0].before, None);
        assert!(gaps(&BTreeMap::<i64, ()>::new(), 1, 4).is_empty());
    }

    #[test]
    fn euler_angles_stay_near_their_reference() {
        let pi = std::f64::consts::PI;
        // The same rotation as (pi + 0.1, 0.2, -0.05), written the other way round.
        let e = EulerXyz::new(0.1 - pi, 0.2, -0.05);
        let near = euler_near(&e, &EulerXyz::new(pi + 0.09, 0.21, -0.04));
        assert!((near.x - (pi + 0.1)).abs() < 1e-12, "{near:?}");
        assert!(angle(&near, &e) < 1e-12);
        // The second triple: (x + pi, pi - y, z + pi).
        let other = EulerXyz::new(0.3 + pi, pi - 0.4, 0.1 + pi);
        let near = euler_near(&other, &EulerXyz::new(0.31, 0.39, 0.09));
        assert!(
            (near.x - 0.3).abs() < 1e-12 && (near.y - 0.4).abs() < 1e-12,
            "{near:?}"
        );
        assert!(angle(&near, &other) < 1e-12);
    }

    #[test]
    fn the_quaternion_average_of_symmetric_turns_is_the_middle() {
        let mid = UnitQuaternion::from_euler_angles(0.3, -0.2, 0.1);
        let axis = Vector3::y_axis();
        let turn = |a: f64| UnitQuaternion::from_axis_angle(&axis, a) * mid;
        // Sign-free: -q counts as q.
        let minus = UnitQuaternion::new_unchecked(-turn(-0.1).into_inner());
        let avg = average_rotations(&[(1.0, turn(0.1)), (1.0, minus), (2.0, mid)]).unwrap();
        assert!(avg.angle_to(&mid) < 1e-9, "{}", avg.angle_to(&mid));
        let skewed = average_rotations(&[(1.0, turn(0.2)), (3.0, mid)]).unwrap();
        let a = skewed.angle_to(&mid);
        assert!(a > 0.03 && a < 0.07, "{a}");
    }

    #[test]
    fn interpolation_slerps_the_head_and_lerps_the_rest() {
        let pi = std::f64::consts::PI;
        let a = params(pi - 0.05, 0.1, 0.01, 0.0);
        let mut b = params(-pi + 0.15, 0.3, 0.03, 0.2);
        b.weights.0 = vec![1.0, 0.0];
        let m = interpolate(&a, &b, 0.5);
        let expect = a
            .pose
            .rotation
            .to_quaternion()
            .slerp(&b.pose.rotation.to_quaternion(), 0.5);
        assert!(m.pose.rotation.to_quaternion().angle_to(&expect) < 1e-12);
        // Written near a's angles, across the +-pi seam.
        assert!(
            (m.pose.rotation.x - (pi + 0.05)).abs() < 0.02,
            "{:?}",
            m.pose.rotation
        );
        assert!((m.pose.translation.x - 0.02).abs() < 1e-15);
        assert!((m.jaw.rotation.x - 0.1).abs() < 1e-15);
        assert_eq!(m.weights.0, vec![0.5, 0.5]);
        let solved: BTreeMap<i64, RigParams> = [(1, a.clone()), (4, b.clone())].into();
        let g = gaps(&solved, 1, 5);
        let filled = interpolated(&solved, &g);
        assert_eq!(filled.keys().copied().collect::<Vec<_>>(), vec![2, 3, 5]);
        assert!((filled[&2].jaw.rotation.x - 0.2 / 3.0).abs() < 1e-12);
        assert_eq!(filled[&5], b, "the shoot's end holds its last solve");
    }

    #[test]
    fn averaging_removes_alternating_jitter_and_keeps_a_steady_turn() {
        // A steady turn of 1 deg a frame plus +-0.3 deg of jitter.
        let track: BTreeMap<i64, RigParams> = (0..10)
            .map(|f| {
                let jitter = if f % 2 == 0 { 0.3 } else { -0.3 };
                let ry = (f as f64 + jitter).to_radians();
                (f, params(0.1, ry, 0.001 * f as f64, 0.0))
            })
            .collect();
        let all: std::collections::BTreeSet<i64> = track.keys().copied().collect();
        let avg = average_poses(&track, &all, &all);
        for f in 1..9 {
            let truth = EulerXyz::new(0.1, (f as f64).to_radians(), 0.0);
            let before = angle(&track[&f].pose.rotation, &truth).to_degrees();
            let after = angle(&avg[&f].pose.rotation, &truth).to_degrees();
            assert!(
                before > 0.29 && after < 0.11,
                "frame {f}: {before} -> {after}"
            );
            assert!((avg[&f].pose.translation.x - 0.001 * f as f64).abs() < 1e-12);
        }
        // The ends have one neighbour only and are kept.
        assert_eq!(avg[&0], track[&0]);
        assert_eq!(avg[&9], track[&9]);
        // Frame 5 infilled (not trusted): its solved neighbours 4 and 6 are kept as solved,
        // and it is averaged with them.
        let mut trusted = all.clone();
        trusted.remove(&5);
        let avg = average_poses(&track, &all, &trusted);
        assert_eq!(avg[&4], track[&4]);
        assert_eq!(avg[&6], track[&6]);
        assert_ne!(avg[&5], track[&5]);
        assert_ne!(avg[&3], track[&3]);
    }

    #[test]
    fn quadratic_weights_are_savitzky_golay_and_keep_a_parabola() {
        let w = quadratic_weights(2);
        let expect = [-3.0, 12.0, 17.0, 12.0, -3.0].map(|v| v / 35.0);
        for (a, b) in w.iter().zip(expect) {
            assert!((a - b).abs() < 1e-15, "{w:?}");
        }
        for m in 2..6 {
            let w = quadratic_weights(m);
            let k = |i: usize| i as f64 - m as f64;
            let sum: f64 = w.iter().sum();
            let second: f64 = w.iter().enumerate().map(|(i, w)| w * k(i) * k(i)).sum();
            assert!((sum - 1.0).abs() < 1e-12 && second.abs() < 1e-12, "m {m}");
        }
        // A head accelerating steadily (a parabola in yaw and x) is kept exactly.
        let track: BTreeMap<i64, RigParams> = (0..12)
            .map(|f| {
                let t = f as f64;
                (f, params(0.2, 0.004 * t * t, 1e-4 * t * t, 0.0))
            })
            .collect();
        let all = track.keys().copied().collect();
        let q = quadratic_poses(&track, 3, &all);
        for f in 0..12 {
            assert!(
                angle(&q[&f].pose.rotation, &track[&f].pose.rotation) < 1e-9,
                "{f}"
            );
            assert!((q[&f].pose.translation - track[&f].pose.translation).norm() < 1e-12);
        }
    }

    #[test]
    fn fast_frames_are_not_steady_and_are_left_as_solved() {
        // Jitter of +-0.1 deg on a slow drift, and a 20 degree turn over frames 10-12.
        let track: BTreeMap<i64, RigParams> = (0..24)
            .map(|f| {
                let jitter = [0.1, -0.07, 0.05, -0.1, 0.08][f as usize % 5];
                let s = ((f as f64 - 9.5) / 3.0).clamp(0.0, 1.0);
                let turn = 20.0 * s * s * (3.0 - 2.0 * s);
                (
                    f,
                    params(
                        0.1,
                        (0.05 * f as f64 + jitter + turn).to_radians(),
                        0.0,
                        0.0,
                    ),
                )
            })
            .collect();
        let steady = steady_frames(&track, 3.0);
        // The turn accelerates at frame 10 and brakes at 12 (11 is its inflection: no lag to
        // fear there).
        for f in [10, 12] {
            assert!(!steady.contains(&f), "frame {f} is in the turn");
        }
        assert!(steady.contains(&5) && steady.contains(&20));
        let all: std::collections::BTreeSet<i64> = track.keys().copied().collect();
        let avg = average_poses(&track, &steady, &all);
        assert_eq!(avg[&10], track[&10]);
        assert_ne!(avg[&5], track[&5]);
        // Limit 0: every frame is smoothed.
        assert_eq!(steady_frames(&track, 0.0).len(), track.len());
        // Two sweeps reach two frames: the turn's neighbours are kept too.
        let settings = TemporalSettings {
            refinement: Refinement::Average,
            refine_sweeps: 2,
            ..Default::default()
        };
        let refined = refine(&track, &all, &settings, None, || {}).unwrap();
        for f in 9..=13 {
            assert_eq!(refined[&f], track[&f], "frame {f} is next to the turn");
        }
        assert_ne!(refined[&5], track[&5]);
        let flow = TemporalSettings {
            refinement: Refinement::PlateFlowAverage,
            ..Default::default()
        };
        assert!(
            refine(&track, &all, &flow, None, || {}).is_err(),
            "needs the plates"
        );
    }
}
