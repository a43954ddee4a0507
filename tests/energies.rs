//! Landmark residual blocks on the real networks (BlazeFace, FaceMesh through tract) and the
//! demo rig seen by a converging stereo pair 0.6 m from the face: the block's Jacobian against
//! central differences, the crop-camera render path against the full-frame one, and a
//! two-camera rigid solve with the Dogleg solver. Needs the fetched models
//! (scripts/fetch-assets.sh).

use std::f64::consts::PI;
use std::sync::Arc;
use std::time::Instant;

use facesolve::calib::{PinholeCamera, RigidTransform};
use facesolve::cameras::LinearImage;
use facesolve::energies::{
    Appearance, CropJitter, LandmarkBlock, LandmarkBlockEval, LandmarkWeights, ObserveOptions,
    PlateObservation, RenderPath, RigBlocks, SharedNetwork, observe_plate_linear,
};
use facesolve::networks::detector::FaceDetector;
use facesolve::networks::landmarks::FaceMeshLandmarks;
use facesolve::networks::{ModelStore, Network};
use facesolve::render::{Background, MeshTopology, Renderer, Scene};
use facesolve::rig::{DemoOptions, EulerXyz, Pose, Rig, RigParams};
use facesolve::solver::{CostFunction, Loss, Problem, SolverOptions};
use nalgebra::Vector3;

struct Setup {
    rig: Arc<Rig>,
    topology: Arc<MeshTopology>,
    appearance: Arc<Appearance>,
    network: SharedNetwork,
    detector: FaceDetector<Network>,
    cameras: Vec<(String, PinholeCamera)>,
    truth: RigParams,
}

/// A camera at `centre` (reference frame, metres) looking at `target`, image y down.
fn look_at(centre: Vector3<f64>, target: Vector3<f64>) -> PinholeCamera {
    PinholeCamera::centred(640, 480, 900.0, RigidTransform::look_at(&centre, &target))
}

fn setup() -> Setup {
    let fail = |e: &dyn std::fmt::Display| -> ! {
        panic!("{e}\nthe real-model tests need the fetched assets: run scripts/fetch-assets.sh")
    };
    let store = ModelStore::open_default().unwrap_or_else(|e| fail(&e));
    let detector = FaceDetector::load(&store).unwrap_or_else(|e| fail(&e));
    let mesh = FaceMeshLandmarks::load(&store).unwrap_or_else(|e| fail(&e));
    let rig = Rig::demo(&DemoOptions::default()).unwrap_or_else(|e| fail(&e));
    let topology = MeshTopology::new(rig.triangles());
    // Key light up and to the side of the cameras, in the reference frame (x right, y down).
    let appearance = Appearance::for_rig(&rig, Vector3::new(0.3, -0.5, -1.0));
    let face = Vector3::new(0.0, 0.0, 0.6);
    // A converging stereo pair, 30 cm baseline, 0.6 m from the face.
    let cameras = vec![
        (
            "left".to_string(),
            look_at(Vector3::new(-0.15, 0.0, 0.0), face),
        ),
        (
            "right".to_string(),
            look_at(Vector3::new(0.15, 0.0, 0.0), face),
        ),
    ];
    let mut truth = rig.neutral_params();
    truth.pose = Pose {
        rotation: EulerXyz::new(PI - 0.06, 0.08, 0.03),
        translation: Vector3::new(0.008, -0.004, 0.6),
    };
    Setup {
        rig: Arc::new(rig),
        topology: Arc::new(topology),
        appearance: Arc::new(appearance),
        network: Arc::new(mesh),
        detector,
        cameras,
        truth,
    }
}

impl Setup {
    /// The "plate": the rig at the true pose rendered at full resolution through `camera`.
    fn plate(&self, camera: &PinholeCamera) -> LinearImage {
        let mesh = self.rig.evaluate(&self.truth).unwrap();
        let background = Background::Colour(self.appearance.background);
        let scene = Scene {
            mesh: &mesh,
            topology: &self.topology,
            albedo: &self.appearance.albedo,
            lighting: &self.appearance.lighting,
            background: &background,
        };
        let r = Renderer::new(*camera, self.appearance.options)
            .render(&scene)
            .unwrap();
        let img = r.image();
        LinearImage {
            width: img.width,
            height: img.height,
            channels: 3,
            data: img
                .pixels
                .iter()
                .flat_map(|p| p.map(|v| v as f32))
                .collect(),
        }
    }

    fn observe(&self, name: &str, camera: &PinholeCamera, jitter: &CropJitter) -> PlateObservation {
        let plate = self.plate(camera);
        let options = ObserveOptions {
            jitter: jitter.clone(),
            ..Default::default()
        };
        let obs = observe_plate_linear(
            &self.detector,
            self.network.as_ref(),
            &plate,
            name,
            1,
            &options,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        println!(
            "{name}: detection score {:.3}, crop side {:.1} px, roll {:.3} rad, presence {:?}",
            obs.detection.score, obs.crop.size, obs.crop.roll, obs.presence
        );
        obs
    }

    fn block(
        &self,
        name: &str,
        camera: &PinholeCamera,
        weights: &LandmarkWeights,
        jitter: &CropJitter,
    ) -> LandmarkBlock {
        LandmarkBlock::new(
            self.rig.clone(),
            self.topology.clone(),
            self.appearance.clone(),
            self.network.clone(),
            *camera,
            self.observe(name, camera, jitter),
            weights,
            RigBlocks::rigid(),
            self.truth.clone(),
        )
        .unwrap_or_else(|e| panic!("{e}"))
    }
}

fn pose_vector(p: &RigParams) -> Vec<f64> {
    RigBlocks::rigid().values(p).remove(0)
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Analytic Jacobian columns of the rigid block against central differences of its residual.
/// FaceMesh is piecewise linear (ReLU, PReLU, max-pool) and runs in f32: its landmarks jump as
/// the face moves by hundredths of a pixel, so a difference quotient over a pixel-sized step is a
/// secant over many linear pieces (measured: 0.2-5x off at 0.015 px and more), while below
/// ~1e-4 px it is f32 noise. The steps here move the face by ~0.002 px (rotations 1e-5 rad,
/// translations 1e-6 m), on the antialiased render, where the quotient stays on one piece for
/// most landmarks; each whole column is compared by `|J_fd - J| / |J|`. Measured 0.03-0.10
/// (docs/energies.md); a wrong sign, scale (a missing crop or sRGB factor) or axis is O(1).
#[test]
fn rigid_jacobian_matches_central_differences() {
    let s = setup();
    let (name, cam) = &s.cameras[0];
    let block = s.block(
        name,
        cam,
        &LandmarkWeights::facemesh_interior_over_rim(0.25),
        &CropJitter::none(),
    );
    let x0 = pose_vector(&s.truth);
    let t = Instant::now();
    let eval = block.evaluate_full(&[&x0], &[true]).unwrap();
    println!(
        "residuals + Jacobian: {:.0} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
    let jac = eval.jacobians[0].clone().unwrap();
    let m = block.num_residuals();
    let steps = [1e-5, 1e-5, 1e-5, 1e-6, 1e-6, 1e-6];
    let names = ["rot_x", "rot_y", "rot_z", "tx", "ty", "tz"];
    let mut worst: f64 = 0.0;
    for c in 0..6 {
        let h = steps[c];
        let mut xp = x0.clone();
        xp[c] += h;
        let mut xm = x0.clone();
        xm[c] -= h;
        let rp = block.evaluate_full(&[&xp], &[false]).unwrap().residuals;
        let rm = block.evaluate_full(&[&xm], &[false]).unwrap().residuals;
        let fd: Vec<f64> = rp
            .iter()
            .zip(&rm)
            .map(|(a, b)| (a - b) / (2.0 * h))
            .collect();
        let an: Vec<f64> = (0..m).map(|k| jac[k * 6 + c]).collect();
        let diff: Vec<f64> = fd.iter().zip(&an).map(|(a, b)| a - b).collect();
        let rel = norm(&diff) / norm(&an);
        let cos = fd.iter().zip(&an).map(|(a, b)| a * b).sum::<f64>() / (norm(&fd) * norm(&an));
        println!(
            "{}: |J| {:.1} px/unit, relative error {:.4}, cosine {:.5}",
            names[c],
            norm(&an),
            rel,
            cos
        );
        worst = worst.max(rel);
    }
    assert!(worst < 0.15, "worst relative column error {worst}");
}

/// Both render paths on one crop: rendered straight into the crop window as a camera, and
/// rendered over the whole plate then bilinearly resampled as the plate is.
fn both_paths(
    s: &Setup,
    cam: &PinholeCamera,
    obs: PlateObservation,
    x: &[f64],
) -> [LandmarkBlockEval; 2] {
    let make = |path| {
        LandmarkBlock::new(
            s.rig.clone(),
            s.topology.clone(),
            s.appearance.clone(),
            s.network.clone(),
            *cam,
            obs.clone(),
            &LandmarkWeights::uniform(468),
            RigBlocks::rigid(),
            s.truth.clone(),
        )
        .unwrap()
        .with_render_path(path)
    };
    let mut out = Vec::new();
    for path in [RenderPath::CropCamera, RenderPath::FullFrame] {
        let t = Instant::now();
        out.push(make(path).evaluate_full(&[x], &[true]).unwrap());
        println!("{path:?}: {:.0} ms", t.elapsed().as_secs_f64() * 1e3);
    }
    [out.remove(0), out.remove(0)]
}

/// (median, max) landmark distance and the worst relative Jacobian column difference.
fn compare(a: &LandmarkBlockEval, b: &LandmarkBlockEval) -> (f64, f64, f64) {
    let d: Vec<f64> = a
        .landmarks
        .iter()
        .zip(&b.landmarks)
        .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt())
        .collect();
    let n = d.len() as f64;
    let offset: [f64; 2] = std::array::from_fn(|c| {
        let sum: f64 = a
            .landmarks
            .iter()
            .zip(&b.landmarks)
            .map(|(p, q)| p[c] - q[c])
            .sum();
        sum / n
    });
    println!("mean landmark offset (crop camera - full frame): {offset:.3?} px");
    let (ja, jb) = (
        a.jacobians[0].as_ref().unwrap(),
        b.jacobians[0].as_ref().unwrap(),
    );
    let m = a.residuals.len();
    let mut worst: f64 = 0.0;
    for c in 0..6 {
        let ca: Vec<f64> = (0..m).map(|k| ja[k * 6 + c]).collect();
        let cb: Vec<f64> = (0..m).map(|k| jb[k * 6 + c]).collect();
        let diff: Vec<f64> = ca.iter().zip(&cb).map(|(u, v)| u - v).collect();
        worst = worst.max(norm(&diff) / norm(&cb));
    }
    (
        median(d.clone()),
        d.iter().cloned().fold(0.0, f64::max),
        worst,
    )
}

/// Where the crop's pixel grid is the plate's (side 192 plate pixels, no roll, centre on a
/// pixel corner) the resampling is the identity, so the two render paths must give the same
/// landmarks and Jacobians: this checks that the crop camera is the crop. On the detector's crop
/// (~1.9 plate pixels per crop pixel) they differ by the resampling's blur: landmarks by a
/// fraction of a pixel, Jacobians much more, since FaceMesh's derivative is that of the linear
/// piece the exact input falls on (printed, docs/energies.md).
#[test]
fn crop_camera_path_equals_full_frame_path() {
    let s = setup();
    let (name, cam) = &s.cameras[1];
    let obs = s.observe(name, cam, &CropJitter::none());
    let mut p = s.truth.clone();
    p.pose.translation.x += 0.004;
    p.pose.rotation.y += 0.02;
    let x = pose_vector(&p);
    let mut aligned = obs.clone();
    aligned.crop = facesolve::networks::crop::FaceCrop {
        centre: [
            obs.crop.centre[0].floor() + 0.5,
            obs.crop.centre[1].floor() + 0.5,
        ],
        size: 192.0,
        roll: 0.0,
    };
    aligned.crops = vec![aligned.crop];
    let [a, b] = both_paths(&s, cam, aligned, &x);
    let (med, max, jac) = compare(&a, &b);
    println!(
        "aligned crop: landmarks median {med:.2e} px, max {max:.2e} px apart; Jacobian columns {jac:.2e}"
    );
    // Measured 0 and 0 with the edge-band antialiasing (2.6e-3 px and 1.8e-2 with the earlier
    // pair rule, whose crop-border pixels had no partner outside the crop).
    assert!(max < 1e-2 && jac < 5e-2, "max {max} px, Jacobian {jac}");
    let [a, b] = both_paths(&s, cam, obs, &x);
    let (med, max, jac) = compare(&a, &b);
    println!(
        "detector crop: landmarks median {med:.3} px, max {max:.3} px apart; Jacobian columns {jac:.3}"
    );
    // The edge band straddles silhouettes against the background (docs/conventions.md,
    // "Rendering"), so neither path biases their position; self-occlusion edges (lips over the
    // mouth bag, teeth over the bag) still spread half a pixel of each render's own resolution,
    // and FaceMesh answers to the mouth: median 0.39 px with the teeth 4.5 mm behind the lips,
    // 0.69 px since they sit 9 mm behind (docs/accuracy.md, "Renderer").
    assert!(med < 0.8 && max < 4.0, "median {med} max {max}");
}

fn rotation_error_deg(a: &Pose, b: &Pose) -> f64 {
    let r = a.matrix().transpose() * b.matrix();
    let c = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// Rigid alignment from a perturbed start with both cameras' blocks in one problem.
#[test]
fn stereo_rigid_alignment_recovers_the_pose() {
    let start_time = Instant::now();
    let s = setup();
    let weights = LandmarkWeights::facemesh_interior_over_rim(0.25);
    // Landmarks averaged over a 2x2 grid of crops one crop pixel apart (docs/energies.md).
    let jitter = CropJitter::grid(2, 1.0);
    let mut start = s.truth.clone();
    start.pose.rotation.x += 3f64.to_radians();
    start.pose.rotation.y -= 2.5f64.to_radians();
    start.pose.rotation.z += 2f64.to_radians();
    start.pose.translation += Vector3::new(0.012, -0.008, 0.015);
    let mut problem = Problem::new();
    let pose = problem.add_parameter_block(&pose_vector(&start));
    for (name, cam) in &s.cameras {
        problem
            .add_residual_block(
                s.block(name, cam, &weights, &jitter),
                Loss::Huber(3.0),
                &[pose],
            )
            .unwrap();
    }
    let options = SolverOptions {
        max_iterations: 40,
        function_tolerance: 1e-5,
        // In Jacobi-scaled units; the default 1e4 wastes the first rejections shrinking it.
        initial_trust_region_radius: 1.0,
        ..Default::default()
    };
    println!(
        "start: rotation error {:.2} deg, translation error {:.1} mm",
        rotation_error_deg(&start.pose, &s.truth.pose),
        (start.pose.translation - s.truth.pose.translation).norm() * 1e3
    );
    let summary = problem.solve(&options).unwrap();
    println!("{}", summary.full_report());
    let mut got = s.truth.clone();
    RigBlocks::rigid().apply(&mut got, &[problem.parameters(pose)]);
    let rot = rotation_error_deg(&got.pose, &s.truth.pose);
    let dt = (got.pose.translation - s.truth.pose.translation) * 1e3;
    println!(
        "solved: rotation error {rot:.3} deg, translation error {:.2} mm ({:.2}, {:.2}, {:.2})",
        dt.norm(),
        dt.x,
        dt.y,
        dt.z
    );
    println!("total {:.1} s", start_time.elapsed().as_secs_f64());
    assert!(summary.is_usable(), "{}", summary.brief_report());
    // The native and tract engines agree to 1e-5 per output (tests/native_engine.rs), yet this
    // piecewise-linear energy ends at 0.316 deg (native, converged) and 0.142 deg (tract, at 20
    // iterations): sub-degree, from a 4.3 deg start.
    assert!(rot < 0.5, "rotation error {rot} deg");
    assert!(dt.norm() < 1.0, "translation error {} mm", dt.norm());
}
