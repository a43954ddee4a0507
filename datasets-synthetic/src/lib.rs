//! Synthetic witness-camera shoots with ground-truth matchmoves (issue 6): seeded camera rigs,
//! a seeded performance of the demo rig, plates rendered through the written lens models with
//! motion blur, noise and the cameras' photometric differences, and the ground truth the
//! solver is scored against. Formats: docs/shoot.md; conventions: docs/conventions.md,
//! "Synthetic shoots"; the crate layout: docs/architecture.md.
//!
//! Not for: the solver or its tests' fixtures at run time (the solver reads a written shoot
//! through `facesolve-cameras` and `facesolve::report::track`, never this crate), or real
//! footage. The file formats it writes are `facesolve`'s (`report::track`, `ShootManifest`).
//!
//! Over 700 lines because the shoot writer (manifest, camera files, plates and truth, frame by
//! frame) reads top to bottom in one place; the actor, cameras, performance, plates and truth
//! have their own files.

// Colour channels are fixed 3-loops indexing several arrays in lockstep.
#![allow(clippy::needless_range_loop)]

pub mod actor;
pub mod albedo;
pub mod cameras;
pub mod check;
pub mod knock;
pub mod performance;
pub mod plates;
pub mod truth;

use std::path::{Path, PathBuf};

use facesolve::mesh::TriangleMesh;
use facesolve::render::{Albedo, MeshTopology, Render, RenderOptions, Renderer, RgbImage, Scene};
use facesolve::rig::{Pose, Rig, RigParams};
use facesolve_calib::RigidTransform;
use facesolve_cameras::shoot::{CameraEntry, MatchmoveInfo, RigInfo, ShootInfo};
use facesolve_cameras::{ColorEncoding, LinearImage, Plate, SampleType, ShootManifest};
use nalgebra::{Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use actor::Hand;
use albedo::ActorAlbedo;
use facesolve::report::track::{Matchmove, Track};
use performance::Performance;
use plates::{Photometry, PlateCamera};

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("camera {0}")]
    Camera(String),
    #[error("options: {0}")]
    Options(String),
    #[error("the actor's albedo texture: {0}")]
    Albedo(String),
    #[error(transparent)]
    Rig(#[from] facesolve::rig::RigError),
    #[error(transparent)]
    Track(#[from] facesolve::report::ReportError),
    #[error(transparent)]
    Render(#[from] facesolve::render::RenderError),
    #[error(transparent)]
    Plate(#[from] facesolve_cameras::PlateError),
    #[error(transparent)]
    Calib(#[from] facesolve_calib::CalibError),
    #[error(transparent)]
    Shoot(#[from] facesolve_cameras::ShootError),
}

impl SynthError {
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            error,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// Two OPENCV8 witness cameras.
    StereoWitness,
    /// The witness pair plus a wide splined camera.
    TriRig,
    /// One OPENCV8 camera.
    Mono,
}

impl Preset {
    pub fn parse(s: &str) -> Result<Self, SynthError> {
        match s {
            "stereo-witness" => Ok(Self::StereoWitness),
            "tri-rig" => Ok(Self::TriRig),
            "mono" => Ok(Self::Mono),
            _ => Err(SynthError::Options(format!(
                "unknown preset '{s}' (stereo-witness, tri-rig, mono)"
            ))),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Self::StereoWitness => "stereo-witness",
            Self::TriRig => "tri-rig",
            Self::Mono => "mono",
        }
    }
}

#[derive(Clone, Debug)]
pub struct SynthOptions {
    pub preset: Preset,
    pub frames: u32,
    pub first_frame: i64,
    pub seed: u64,
    pub size: (u32, u32),
    pub fps: f64,
    /// Renders per frame across the 180-degree shutter (1 = no motion blur).
    pub shutter_samples: u32,
    /// Undistorted render resolution over the plate's, at the image centre.
    pub supersample: f64,
    /// Loop subdivision levels of the plate rig (the solver's rig is `demo`, level 0).
    pub plate_subdivisions: u32,
    /// Sensor noise on (off gives clean plates, for tests of geometry).
    pub noise: bool,
    /// The actor's albedo: the texture from the photograph (needs the photo and the models, see
    /// `albedo.rs`), or the rig's per-vertex colours.
    pub photo_albedo: bool,
    /// A camera knocked during the shoot (`--knock`), `None` for a steady rig.
    pub knock: Option<knock::KnockSpec>,
}

impl SynthOptions {
    pub fn new(preset: Preset, frames: u32, seed: u64, size: (u32, u32)) -> Self {
        Self {
            preset,
            frames,
            first_frame: 1,
            seed,
            size,
            fps: 24.0,
            shutter_samples: 3,
            supersample: if size.0 > 1920 { 1.5 } else { 2.0 },
            plate_subdivisions: 1,
            noise: true,
            photo_albedo: true,
            knock: None,
        }
    }

    fn check(&self) -> Result<(), SynthError> {
        let bad = |m: &str| Err(SynthError::Options(m.to_string()));
        if self.frames == 0 {
            return bad("--frames must be at least 1");
        }
        if self.size.0 < 64 || self.size.1 < 48 || self.size.0 > 8192 || self.size.1 > 8192 {
            return bad("--size must be between 64x48 and 8192x8192");
        }
        if self.shutter_samples == 0 || self.shutter_samples > 32 {
            return bad("shutter samples must be 1..=32");
        }
        if !(1.0..=4.0).contains(&self.supersample) {
            return bad("supersampling must be 1..=4");
        }
        if !(self.fps > 0.0 && self.fps.is_finite()) {
            return bad("fps must be positive");
        }
        if let Some(k) = &self.knock {
            let last = self.first_frame + self.frames as i64 - 1;
            if let Some(f) = k.frame
                && !(self.first_frame..=last).contains(&f)
            {
                return Err(SynthError::Options(format!(
                    "--knock frame {f} is outside the shoot's frames {}-{last}",
                    self.first_frame
                )));
            }
        }
        Ok(())
    }
}

/// The solver's rig spec written to shoot.toml (the plate rig is a finer variant of it).
pub const SOLVER_RIG: &str = "demo";

/// Everything needed to make a shoot's files, built once from the options.
pub struct Generator {
    pub options: SynthOptions,
    pub cameras: Vec<PlateCamera>,
    pub performance: Performance,
    pub plate_rig: Rig,
    /// Reference camera frame from the staging frame (see `cameras::Staging`).
    pub ref_from_staging: RigidTransform,
    /// Per-vertex identity offsets of the plate rig, rig frame, metres.
    identity_offsets: Vec<Vector3<f64>>,
    topology: MeshTopology,
    albedo: Albedo,
    lower_face: Vector3<f64>,
    /// The occluding hand (rig frame), and the topology and albedo of the actor holding it.
    hand: Hand,
    topology_with_hand: MeshTopology,
    /// `None`: the same as `albedo` (a texture, which the hand's UVs index).
    albedo_with_hand: Option<Albedo>,
    /// The knocked camera: its index, the knock, and its plate pipeline through the knocked
    /// pose (the written model keeps the calibrated one).
    knocked: Option<(usize, knock::KnockTruth, PlateCamera)>,
}

/// Per-vertex colour of the hand when the actor has no photo texture.
const HAND_SKIN: [f64; 3] = [0.60, 0.40, 0.31];
/// The plate rig vertex (a cheek, FaceMesh landmark 50) whose texture UV the hand's skin samples.
const CHEEK_VERTEX: usize = 50;

/// A smooth per-vertex offset field (a few millimetres), so the plate actor is not the solver's
/// rig: the solver must not be tested on its own model (no inverse crime).
///
/// The field is a change of shape, not of pose: its least-squares rigid part over the skin is
/// removed. Otherwise the waves carry a net turn of up to about 1.5 degrees (seed 3; measured by
/// `examples/identity_floor.rs`), the skin's best-fitting pose is that far from the pose
/// `matchmove.json` records, and no solve could be judged below it.
pub fn identity_offsets(rig: &Rig, seed: u64) -> Vec<Vector3<f64>> {
    use rand::RngExt;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x1D_E417);
    let waves: Vec<(Vector3<f64>, Vector3<f64>, f64)> = (0..6)
        .map(|_| {
            let mut u = || rng.random::<f64>() * 2.0 - 1.0;
            let k = Vector3::new(u(), u(), u()).normalize() * (30.0 + 30.0 * u().abs());
            let a = Vector3::new(u(), u(), u()) * 0.0008;
            (k, a, u() * std::f64::consts::PI)
        })
        .collect();
    let x = rig.neutral();
    let mut offsets: Vec<Vector3<f64>> = x
        .iter()
        .map(|p| {
            waves
                .iter()
                .map(|(k, a, ph)| a * (k.dot(p) + ph).sin())
                .sum()
        })
        .collect();
    let skin = skin_vertices(rig);
    let (w, t) = rigid_part(x, &offsets, &skin);
    for (d, p) in offsets.iter_mut().zip(x) {
        *d -= w.cross(p) + t;
    }
    offsets
}

/// The skin vertices and the small rigid part of a displacement field: the solver's own
/// (`facesolve::pipeline::shape`), so the offsets' rigid part is removed as the shape fit
/// defines it.
pub use facesolve::pipeline::shape::{rigid_part, skin_vertices};

impl Generator {
    pub fn new(options: SynthOptions) -> Result<Self, SynthError> {
        options.check()?;
        let staging = cameras::stage(options.preset, options.size, options.seed)?;
        let plate_rig = actor::plate_rig(options.plate_subdivisions, options.photo_albedo)?;
        let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0x0F07_0E7E);
        let wall = staging.actor_distance + 1.6;
        let cams = staging
            .cameras
            .iter()
            .map(|c| {
                let ph = Photometry::seeded(&mut rng);
                PlateCamera::new(
                    &c.name,
                    c.model.clone(),
                    options.supersample,
                    ph,
                    &staging.ref_from_staging,
                    wall,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        let knocked = match &options.knock {
            None => None,
            Some(spec) => {
                let i = cams
                    .iter()
                    .position(|c| c.name == spec.camera)
                    .ok_or_else(|| {
                        SynthError::Options(format!(
                            "--knock names camera '{}'; the {} preset has {}",
                            spec.camera,
                            options.preset.name(),
                            cams.iter()
                                .map(|c| c.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ))
                    })?;
                let truth = knock::KnockTruth::seeded(spec, options.seed, options.first_frame);
                let mut model = cams[i].model.clone();
                model.rt_cam_ref = truth.transform().compose(&model.rt_cam_ref);
                let pc = PlateCamera::new(
                    &spec.camera,
                    model,
                    options.supersample,
                    cams[i].photometry,
                    &staging.ref_from_staging,
                    wall,
                )?;
                Some((i, truth, pc))
            }
        };
        let last = options.first_frame + options.frames as i64 - 1;
        let performance = Performance::new(
            options.seed,
            options.first_frame,
            last,
            options.fps,
            staging.actor_distance,
            plate_rig.blendshape_names(),
        );
        let (lo, hi) = plate_rig.bounds();
        let lower_face = Vector3::new(0.5 * (lo.x + hi.x), lo.y + 0.22 * (hi.y - lo.y), hi.z);
        let uvs = plate_rig
            .uvs()
            .ok_or_else(|| SynthError::Options("the plate rig has no UVs".into()))?;
        let hand = Hand::over_lower_face(lower_face, uvs[CHEEK_VERTEX]);
        let (albedo, albedo_with_hand) = if options.photo_albedo {
            (Albedo::Texture(ActorAlbedo::load_or_build()?.texture), None)
        } else {
            let colours: Vec<[f64; 3]> = plate_rig
                .vertex_albedo()
                .ok_or_else(|| SynthError::Options("the plate rig has no vertex albedo".into()))?
                .iter()
                .map(|c| [c.x as f64, c.y as f64, c.z as f64])
                .collect();
            let mut with_hand = colours.clone();
            with_hand.extend(std::iter::repeat_n(HAND_SKIN, hand.positions.len()));
            (
                Albedo::PerVertex(colours),
                Some(Albedo::PerVertex(with_hand)),
            )
        };
        let n = plate_rig.num_vertices() as u32;
        let mut with_hand = plate_rig.triangles().to_vec();
        with_hand.extend(hand.triangles.iter().map(|t| t.map(|i| i + n)));
        Ok(Self {
            identity_offsets: identity_offsets(&plate_rig, options.seed),
            topology: MeshTopology::new(plate_rig.triangles()),
            topology_with_hand: MeshTopology::new(&with_hand),
            albedo_with_hand,
            knocked,
            hand,
            cameras: cams,
            performance,
            ref_from_staging: staging.ref_from_staging,
            albedo,
            lower_face,
            plate_rig,
            options,
        })
    }

    pub fn frames(&self) -> std::ops::RangeInclusive<i64> {
        self.performance.first..=self.performance.last
    }

    /// The plate pipeline camera `cam` renders `frame` through: the knocked one from the
    /// knock's frame on, else the calibrated one.
    pub fn plate_camera(&self, cam: usize, frame: i64) -> &PlateCamera {
        match &self.knocked {
            Some((i, k, pc)) if *i == cam && frame >= k.frame => pc,
            _ => &self.cameras[cam],
        }
    }

    /// The knock applied, if any.
    pub fn knock(&self) -> Option<&knock::KnockTruth> {
        self.knocked.as_ref().map(|(_, k, _)| k)
    }

    /// Ground-truth parameters at a (fractional) frame, head pose in the reference frame.
    pub fn params(&self, frame: f64) -> RigParams {
        let mut p = self
            .performance
            .params_staging(frame, self.plate_rig.blendshape_names().len());
        let r = self.ref_from_staging.rotation.matrix() * p.pose.matrix();
        let mut e = facesolve::rig::EulerXyz::from_matrix(&r);
        // A face looking at the cameras has rot_x near pi; keep it in [0, 2 pi) so the curves
        // do not wrap at +-pi (docs/conventions.md, "Synthetic shoots").
        if e.x < 0.0 {
            e.x += std::f64::consts::TAU;
        }
        p.pose = Pose {
            rotation: e,
            translation: self.ref_from_staging.apply(&p.pose.translation),
        };
        p
    }

    /// The plate actor's mesh (finer rig plus identity offsets), reference frame.
    pub fn plate_mesh(&self, p: &RigParams) -> Result<TriangleMesh, SynthError> {
        let mut rig_frame = self.plate_rig.evaluate_rig_frame(p)?;
        for (x, d) in rig_frame.iter_mut().zip(&self.identity_offsets) {
            *x += d;
        }
        let r = p.pose.matrix();
        Ok(TriangleMesh {
            positions: rig_frame
                .iter()
                .map(|x| r * x + p.pose.translation)
                .collect(),
            triangles: self.plate_rig.triangles().to_vec(),
            uvs: self.plate_rig.uvs().map(<[_]>::to_vec),
        })
    }

    /// The actor's mesh for parameters `p`: the plate mesh, holding the hand when `occluded`.
    fn actor_mesh(&self, p: &RigParams, occluded: bool) -> Result<TriangleMesh, SynthError> {
        let mut mesh = self.plate_mesh(p)?;
        if occluded {
            let n = mesh.positions.len() as u32;
            let r = p.pose.matrix();
            mesh.positions.extend(
                self.hand
                    .positions
                    .iter()
                    .map(|x| r * x + p.pose.translation),
            );
            mesh.triangles
                .extend(self.hand.triangles.iter().map(|t| t.map(|i| i + n)));
            if let Some(uv) = &mut mesh.uvs {
                uv.extend(&self.hand.uvs);
            }
        }
        Ok(mesh)
    }

    /// The actor's meshes at the shutter samples of `frame` (shared by every camera).
    pub fn shutter_meshes(&self, frame: i64) -> Result<Vec<TriangleMesh>, SynthError> {
        let occluded = self.performance.events(frame).occluded;
        let n = self.options.shutter_samples;
        (0..n)
            .map(|s| {
                // 180-degree shutter: half a frame interval centred on the frame.
                let dt = ((s as f64 + 0.5) / n as f64 - 0.5) * 0.5;
                self.actor_mesh(&self.params(frame as f64 + dt), occluded)
            })
            .collect()
    }

    /// The undistorted high-resolution image of camera `cam` at `frame`, averaged over the
    /// shutter, and the render of the shutter's middle sample when the sample count is odd.
    pub fn render_hi(
        &self,
        cam: usize,
        frame: i64,
    ) -> Result<(RgbImage, Option<Render>), SynthError> {
        self.render_hi_from(cam, frame, &self.shutter_meshes(frame)?)
    }

    fn render_hi_from(
        &self,
        cam: usize,
        frame: i64,
        meshes: &[TriangleMesh],
    ) -> Result<(RgbImage, Option<Render>), SynthError> {
        let c = self.plate_camera(cam, frame);
        let ev = self.performance.events(frame);
        let lighting = plates::plate_lighting(&self.ref_from_staging, ev.relit);
        let renderer = Renderer::new(c.hi, RenderOptions::default());
        let (topology, albedo) = if ev.occluded {
            (
                &self.topology_with_hand,
                self.albedo_with_hand.as_ref().unwrap_or(&self.albedo),
            )
        } else {
            (&self.topology, &self.albedo)
        };
        let n = meshes.len();
        let mut acc = RgbImage::filled(c.hi.width, c.hi.height, [0.0; 3]);
        let mut middle = None;
        let mut r = Render::empty();
        for (s, mesh) in meshes.iter().enumerate() {
            let scene = Scene {
                mesh,
                topology,
                albedo,
                lighting: &lighting,
                background: &c.background,
            };
            // One set of render buffers for the shutter's samples.
            renderer.render_into(&scene, &mut r)?;
            for (a, v) in acc.pixels.iter_mut().zip(&r.image().pixels) {
                for k in 0..3 {
                    a[k] += v[k] / n as f64;
                }
            }
            if n % 2 == 1 && s == n / 2 {
                middle = Some(std::mem::replace(&mut r, Render::empty()));
            }
        }
        Ok((acc, middle))
    }

    /// The plate of camera `cam` at `frame`, linear light, interleaved RGB.
    pub fn plate(&self, cam: usize, frame: i64) -> Result<LinearImage, SynthError> {
        self.plate_from(cam, frame, &self.shutter_meshes(frame)?)
    }

    fn plate_from(
        &self,
        cam: usize,
        frame: i64,
        meshes: &[TriangleMesh],
    ) -> Result<LinearImage, SynthError> {
        let c = self.plate_camera(cam, frame);
        let (hi, _) = self.render_hi_from(cam, frame, meshes)?;
        let img = c.resample(&hi);
        let (w, h) = c.model.imager_size;
        let data = c.develop(
            &img,
            noise_seed(self.options.seed, cam, frame),
            self.options.noise,
        );
        Ok(LinearImage {
            width: w,
            height: h,
            channels: 3,
            data,
        })
    }

    /// Writes the whole shoot under `out` (layout in docs/shoot.md). `progress` is called once
    /// per finished frame.
    pub fn write(&self, out: &Path, progress: &(dyn Fn() + Sync)) -> Result<(), SynthError> {
        let mkdir = |p: &Path| std::fs::create_dir_all(p).map_err(|e| SynthError::io(p, e));
        mkdir(&out.join("cameras"))?;
        let mut entries = Vec::new();
        for c in &self.cameras {
            mkdir(&out.join("plates").join(&c.name))?;
            let rel = PathBuf::from(format!("cameras/{}.cameramodel", c.name));
            c.model.write(&out.join(&rel))?;
            entries.push(CameraEntry {
                name: c.name.clone(),
                model: rel,
                plates: format!("plates/{}/plate.%04d.exr", c.name),
                plates_srgb: Some(format!("plates/{}/plate.%04d.png", c.name)),
            });
        }
        let frames: Vec<i64> = self.frames().collect();
        frames
            .par_iter()
            .try_for_each(|&f| -> Result<(), SynthError> {
                let meshes = self.shutter_meshes(f)?;
                for (i, c) in self.cameras.iter().enumerate() {
                    let img = self.plate_from(i, f, &meshes)?;
                    let dir = out.join("plates").join(&c.name);
                    Plate::from_linear_f32(&img, SampleType::F16, ColorEncoding::Linear)?
                        .write(&dir.join(format!("plate.{f:04}.exr")))?;
                    Plate::from_linear_f32(&img, SampleType::U8, ColorEncoding::Srgb)?
                        .write(&dir.join(format!("plate.{f:04}.png")))?;
                }
                progress();
                Ok(())
            })?;
        let names = self.plate_rig.blendshape_names().to_vec();
        let truth = Track {
            source: out.join("matchmove.json"),
            frames: (frames.iter())
                .map(|&f| {
                    let ev = self.performance.events(f);
                    let flags = (ev.occluded, ev.fast_turn, ev.relit);
                    (f, truth::truth_frame(&self.params(f as f64), &names, flags))
                })
                .collect(),
        };
        truth::write_chan(&out.join("matchmove.chan"), &truth)?;
        truth::write_chan(
            &out.join("artist_matchmove.chan"),
            &truth::artist_track(&truth, self.options.fps, self.options.seed),
        )?;
        let file = Matchmove {
            fps: Some(self.options.fps),
            reference_camera: Some(self.cameras[0].name.clone()),
            rig: Some(SOLVER_RIG.into()),
            track: truth,
        };
        file.write(&out.join("matchmove.json"))?;
        let manifest = ShootManifest {
            shoot: ShootInfo {
                name: format!(
                    "synth-{}-seed{}",
                    self.options.preset.name(),
                    self.options.seed
                ),
                fps: self.options.fps,
                first_frame: *frames.first().expect("at least one frame"),
                last_frame: *frames.last().expect("at least one frame"),
                reference_camera: self.cameras[0].name.clone(),
            },
            rig: RigInfo {
                spec: SOLVER_RIG.into(),
            },
            matchmove: MatchmoveInfo {
                truth_json: Some("matchmove.json".into()),
                truth_chan: Some("matchmove.chan".into()),
                artist_chan: Some("artist_matchmove.chan".into()),
            },
            solve: Default::default(),
            camera: entries,
        };
        manifest.write(&out.join("shoot.toml"))?;
        if let Some(k) = self.knock() {
            k.write(&out.join("knock.json"))?;
        }
        Ok(())
    }

    /// Rig-frame point of the lower face the occluder covers.
    pub fn lower_face(&self) -> Vector3<f64> {
        self.lower_face
    }

    /// Project a point of the reference frame into camera `cam`'s plate.
    pub fn project(&self, cam: usize, p_ref: &Vector3<f64>) -> Vector2<f64> {
        self.cameras[cam].model.project_reference(p_ref)
    }
}

fn noise_seed(seed: u64, cam: usize, frame: i64) -> u64 {
    // SplitMix-style mixing so neighbouring frames and cameras get unrelated noise.
    let mut z = seed
        .wrapping_add((cam as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add((frame as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_offsets_change_the_shape_not_the_pose() {
        let rig = actor::plate_rig(1, false).unwrap();
        let skin = skin_vertices(&rig);
        assert!(
            skin.len() < rig.neutral().len(),
            "the eyes and teeth are not skin"
        );
        for seed in [1, 3, 7] {
            let d = identity_offsets(&rig, seed);
            let (w, t) = rigid_part(rig.neutral(), &d, &skin);
            assert!(w.norm().to_degrees() < 1e-9, "seed {seed}: turn {w}");
            assert!(t.norm() < 1e-12, "seed {seed}: shift {t}");
            let largest = d.iter().map(|v| v.norm()).fold(0.0, f64::max);
            assert!(
                (5e-4..5e-3).contains(&largest),
                "seed {seed}: the field is still a change of a few mm: {largest}"
            );
        }
    }

    #[test]
    fn rigid_part_recovers_a_small_rigid_motion() {
        let x: Vec<Vector3<f64>> = (0..40)
            .map(|i| {
                let a = i as f64 * 0.7;
                Vector3::new(a.sin(), (1.3 * a).cos(), (0.4 * a).sin()) * 0.1
            })
            .collect();
        let w = Vector3::new(0.01, -0.02, 0.005);
        let t = Vector3::new(0.001, 0.0, -0.002);
        let d: Vec<Vector3<f64>> = x.iter().map(|p| w.cross(p) + t).collect();
        let used: Vec<usize> = (0..x.len()).collect();
        let (w_fit, t_fit) = rigid_part(&x, &d, &used);
        assert!((w_fit - w).norm() < 1e-12 && (t_fit - t).norm() < 1e-12);
    }
}
