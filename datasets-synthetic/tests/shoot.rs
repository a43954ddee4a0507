//! End-to-end tests of a small shoot: determinism, files readable by independent readers
//! (ImageMagick over libOpenEXR/libpng, installed by scripts/install-system-deps.sh), the
//! manifest, and the ground-truth bar (issue 6): the ground-truth rig projected through the
//! written cameras lands where the plate renderer put it.

use std::path::Path;
use std::process::Command;

use facesolve::report::track::read_chan;
use facesolve_calib::CameraModel;
use facesolve_cameras::Shoot;
use facesolve_synthetic::truth::{read_truth, truth_params};
use facesolve_synthetic::{Generator, Preset, SynthOptions};

fn small(preset: Preset, seed: u64) -> SynthOptions {
    let mut o = SynthOptions::new(preset, 4, seed, (160, 120));
    o.shutter_samples = 1;
    o
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

fn identify(path: &Path) -> String {
    let out = Command::new("identify")
        .args(["-format", "%m %w %h %[fx:mean]"])
        .arg(path)
        .output()
        .expect("ImageMagick `identify` (scripts/install-system-deps.sh installs it)");
    assert!(
        out.status.success(),
        "identify {}: {:?}",
        path.display(),
        out
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn same_seed_same_files_and_independent_readers_open_them() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let opts = SynthOptions {
        shutter_samples: 2,
        ..small(Preset::StereoWitness, 11)
    };
    Generator::new(opts.clone())
        .unwrap()
        .write(a.path(), &|| {})
        .unwrap();
    Generator::new(opts)
        .unwrap()
        .write(b.path(), &|| {})
        .unwrap();
    let fa = files(a.path());
    let fb = files(b.path());
    // 2 cameras x 4 frames x (EXR + PNG), 2 camera models, 3 matchmoves, the manifest.
    assert_eq!(
        fa.len(),
        2 * 4 * 2 + 2 + 3 + 1,
        "{:?}",
        fa.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    assert_eq!(fa.len(), fb.len());
    for (x, y) in fa.iter().zip(&fb) {
        assert_eq!(x.0, y.0);
        assert!(
            x.1 == y.1,
            "{} differs between two runs with the same seed",
            x.0
        );
    }
    // Another seed gives another shoot.
    let c = tempfile::tempdir().unwrap();
    Generator::new(small(Preset::StereoWitness, 12))
        .unwrap()
        .write(c.path(), &|| {})
        .unwrap();
    let fc = files(c.path());
    let exr = "plates/cam0/plate.0002.exr";
    let get = |v: &[(String, Vec<u8>)]| v.iter().find(|f| f.0 == exr).unwrap().1.clone();
    assert_ne!(get(&fa), get(&fc));

    for name in ["plates/cam0/plate.0001.exr", "plates/cam1/plate.0004.png"] {
        let s = identify(&a.path().join(name));
        let v: Vec<&str> = s.split_whitespace().collect();
        assert_eq!(&v[1..3], ["160", "120"], "{name}: {s}");
        let mean: f64 = v[3].parse().unwrap();
        assert!(mean > 0.02 && mean < 0.9, "{name}: mean {mean}");
    }
    // The exr crate's own reader, and `image` for PNG.
    let img = exr::prelude::read_first_rgba_layer_from_file(
        a.path().join("plates/cam1/plate.0003.exr"),
        |res, _| vec![[0f32; 3]; res.width() * res.height()],
        |px: &mut Vec<[f32; 3]>, pos, (r, g, b, _a): (f32, f32, f32, f32)| {
            px[pos.y() * 160 + pos.x()] = [r, g, b];
        },
    )
    .unwrap();
    let px = &img.layer_data.channel_data.pixels;
    assert_eq!(px.len(), 160 * 120);
    assert!(
        px.iter()
            .all(|p| p.iter().all(|v| v.is_finite() && *v >= 0.0))
    );
    let png = image::open(a.path().join("plates/cam0/plate.0003.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(png.dimensions(), (160, 120));
}

#[test]
fn manifest_and_ground_truth_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let g = Generator::new(small(Preset::TriRig, 5)).unwrap();
    g.write(dir.path(), &|| {}).unwrap();
    let shoot = Shoot::read(&dir.path().join("shoot.toml")).unwrap();
    assert_eq!(shoot.cameras.len(), 3);
    assert_eq!(shoot.cameras.reference().name, "cam0");
    for c in shoot.cameras.iter() {
        assert_eq!(shoot.cameras.plate_paths(&c.name).unwrap().len(), 4);
    }
    let truth = read_truth(&dir.path().join("matchmove.json")).unwrap();
    assert_eq!(truth.rig.as_deref(), Some("demo"));
    assert_eq!(truth.reference_camera.as_deref(), Some("cam0"));
    let frames = &truth.track.frames;
    assert_eq!(frames.len(), 4);
    assert!(frames.values().any(|f| f.occluded == Some(true)));
    assert!(frames.values().any(|f| f.occluded == Some(false)));
    assert_eq!(
        frames
            .values()
            .next()
            .unwrap()
            .weights
            .as_ref()
            .unwrap()
            .len(),
        g.plate_rig.blendshape_names().len()
    );
    let chan = read_chan(&dir.path().join("matchmove.chan")).unwrap();
    let artist = read_chan(&dir.path().join("artist_matchmove.chan")).unwrap();
    let rows = frames.iter().zip(&chan.frames).zip(&artist.frames);
    for (((ft, t), (fc, c)), (_, a)) in rows {
        assert_eq!(ft, fc);
        assert!((t.pose.matrix() - c.pose.matrix()).norm() < 1e-7);
        assert!((t.pose.translation - c.pose.translation).norm() < 1e-8);
        let drift = (a.pose.translation - c.pose.translation).norm();
        assert!(drift > 1e-5 && drift < 0.02, "{drift}");
    }
}

#[test]
fn ground_truth_rig_lands_where_the_plate_renderer_put_it() {
    let dir = tempfile::tempdir().unwrap();
    let g = Generator::new(small(Preset::TriRig, 9)).unwrap();
    g.write(dir.path(), &|| {}).unwrap();
    let truth = read_truth(&dir.path().join("matchmove.json")).unwrap();
    let (&frame_no, frame) = (truth.track.frames.iter())
        .find(|f| f.1.occluded == Some(false))
        .unwrap();
    let params = truth_params(frame);
    let mesh = g.plate_mesh(&params).unwrap();
    for (ci, cam) in g.cameras.iter().enumerate() {
        let written =
            CameraModel::read(&dir.path().join(format!("cameras/{}.cameramodel", cam.name)))
                .unwrap();
        let (_, render) = g.render_hi(ci, frame_no).unwrap();
        let render = render.expect("one shutter sample gives the middle render");
        let mut errors = Vec::new();
        for (i, x) in mesh.positions.iter().enumerate() {
            let p_hi = render.projected_vertices()[i];
            let (px, py) = (p_hi.x.round(), p_hi.y.round());
            if px < 0.0 || py < 0.0 || px >= cam.hi.width as f64 || py >= cam.hi.height as f64 {
                continue;
            }
            let z = cam.hi.rt_cam_ref.apply(x).z;
            let k = py as usize * cam.hi.width as usize + px as usize;
            if render.triangle_at(px as u32, py as u32).is_none()
                || (render.depth()[k] - z).abs() > 2e-3
            {
                continue;
            }
            let q = written.project_reference(x);
            let Some(shown) = cam.plate_to_hi(&q) else {
                continue;
            };
            errors.push((shown - p_hi).norm() / cam.supersample);
        }
        assert!(
            errors.len() > 100,
            "{}: only {} visible vertices",
            cam.name,
            errors.len()
        );
        let worst = errors.iter().cloned().fold(0.0, f64::max);
        eprintln!(
            "{}: {} visible vertices, worst {worst:.2e} px",
            cam.name,
            errors.len()
        );
        assert!(worst < 0.5, "{}: worst {worst} px", cam.name);
    }
}
