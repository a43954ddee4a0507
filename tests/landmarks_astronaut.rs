//! BlazeFace + crop + FaceMesh on scikit-image's astronaut.png: one face, landmarks on it, and
//! equivariance under similarity warps. Needs the fetched assets (scripts/fetch-assets.sh).

use facesolve::networks::crop::{CropOptions, FaceCrop, FloatImage};
use facesolve::networks::detector::{Detection, FaceDetector};
use facesolve::networks::landmarks::{FaceMeshLandmarks, landmarks_in_plate};
use facesolve::networks::{ModelStore, Network, store};
use opencv::core::{Mat, Point2f, Scalar, Size, Vec3b};
use opencv::prelude::*;

struct Pipeline {
    detector: FaceDetector<Network>,
    mesh: FaceMeshLandmarks<Network>,
}

fn setup() -> (Pipeline, image::RgbImage) {
    let fail = |e: &dyn std::fmt::Display| -> ! {
        panic!("{e}\nthe real-model tests need the fetched assets: run scripts/fetch-assets.sh")
    };
    let st = ModelStore::open_default().unwrap_or_else(|e| fail(&e));
    let detector = FaceDetector::load(&st).unwrap_or_else(|e| fail(&e));
    let mesh = FaceMeshLandmarks::load(&st).unwrap_or_else(|e| fail(&e));
    let path = store::astronaut_png().unwrap_or_else(|e| fail(&e));
    let img = image::open(&path).unwrap_or_else(|e| fail(&e)).to_rgb8();
    (Pipeline { detector, mesh }, img)
}

impl Pipeline {
    fn run(&self, img: &image::RgbImage) -> (Vec<Detection>, Vec<[f64; 2]>) {
        let plate = FloatImage::from_rgb8(img);
        let dets = self.detector.detect(&plate).unwrap();
        assert!(!dets.is_empty(), "no face found");
        let crop = FaceCrop::from_detection(&dets[0], &CropOptions::default());
        let lm = landmarks_in_plate(&self.mesh, &plate, &crop).unwrap();
        (dets, lm.points)
    }
}

fn mean(pts: &[[f64; 2]], idx: &[usize]) -> [f64; 2] {
    let n = idx.len() as f64;
    let s = idx
        .iter()
        .fold([0.0, 0.0], |a, &i| [a[0] + pts[i][0], a[1] + pts[i][1]]);
    [s[0] / n, s[1] / n]
}

#[test]
fn astronaut_one_face_and_landmarks_on_it() {
    let (p, img) = setup();
    let (dets, pts) = p.run(&img);
    assert_eq!(dets.len(), 1, "expected exactly one face: {dets:?}");
    let d = &dets[0];
    println!("score {:.3} box {:?}", d.score, d.bbox);
    assert!(d.score > 0.8, "score {}", d.score);
    assert_eq!(pts.len(), 468);
    let b = d.bbox;
    let (bw, bh) = (b.width() as f64, b.height() as f64);
    // FaceMesh's points cover the face: their box overlaps the detection box mostly, and
    // extends at most ~half a box beyond it (forehead and jaw lie outside BlazeFace's box).
    let (mut lx0, mut ly0, mut lx1, mut ly1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for q in &pts {
        lx0 = lx0.min(q[0]);
        ly0 = ly0.min(q[1]);
        lx1 = lx1.max(q[0]);
        ly1 = ly1.max(q[1]);
    }
    println!("landmark box [{lx0:.1}, {ly0:.1}, {lx1:.1}, {ly1:.1}]");
    assert!(lx0 > b.x0 as f64 - 0.5 * bw && lx1 < b.x1 as f64 + 0.5 * bw);
    assert!(ly0 > b.y0 as f64 - 0.5 * bh && ly1 < b.y1 as f64 + 0.5 * bh);
    // Interior landmarks lie inside the detection box.
    let right_eye = mean(&pts, &[33, 133, 159, 145]);
    let left_eye = mean(&pts, &[263, 362, 386, 374]);
    let nose = pts[1];
    let mouth = mean(&pts, &[13, 14, 78, 308]);
    for (name, q) in [
        ("right eye", right_eye),
        ("left eye", left_eye),
        ("nose", nose),
        ("mouth", mouth),
    ] {
        assert!(
            q[0] > b.x0 as f64 && q[0] < b.x1 as f64 && q[1] > b.y0 as f64 && q[1] < b.y1 as f64,
            "{name} {q:?} outside the box"
        );
    }
    // Anatomy: eyes above the nose above the mouth; the subject's right eye on the image's left.
    assert!(right_eye[0] < left_eye[0]);
    assert!(right_eye[1].max(left_eye[1]) < nose[1] && nose[1] < mouth[1]);
    assert!(nose[0] > right_eye[0] && nose[0] < left_eye[0]);
    // FaceMesh's eyes agree with BlazeFace's eye keypoints within 15% of the box width.
    for (q, k) in [(right_eye, 0), (left_eye, 1)] {
        let kp = d.keypoints[k];
        let e = (q[0] - kp[0] as f64).hypot(q[1] - kp[1] as f64);
        assert!(
            e < 0.15 * bw,
            "eye {k}: {e:.1} px from the detector's keypoint"
        );
    }
}

/// Warps with OpenCV: rotation `deg` (counter-clockwise on screen, OpenCV's sense) and scale
/// about `centre`, then a shift. Returns the image and the 2x3 map from old to new pixels.
fn warp(
    img: &image::RgbImage,
    centre: [f32; 2],
    deg: f64,
    scale: f64,
    shift: [f64; 2],
) -> (image::RgbImage, [[f64; 3]; 2]) {
    let (w, h) = (img.width() as i32, img.height() as i32);
    let px: Vec<Vec3b> = img
        .as_raw()
        .chunks_exact(3)
        .map(|c| Vec3b::from([c[0], c[1], c[2]]))
        .collect();
    let src = Mat::new_rows_cols_with_data(h, w, &px).unwrap();
    let mut m =
        opencv::imgproc::get_rotation_matrix_2d(Point2f::new(centre[0], centre[1]), deg, scale)
            .unwrap();
    *m.at_2d_mut::<f64>(0, 2).unwrap() += shift[0];
    *m.at_2d_mut::<f64>(1, 2).unwrap() += shift[1];
    let mut dst = Mat::default();
    opencv::imgproc::warp_affine(
        &src,
        &mut dst,
        &m,
        Size::new(w, h),
        opencv::imgproc::INTER_LINEAR,
        opencv::core::BORDER_CONSTANT,
        Scalar::all(0.0),
    )
    .unwrap();
    let data: Vec<u8> = dst
        .data_typed::<Vec3b>()
        .unwrap()
        .iter()
        .flat_map(|v| v.0)
        .collect();
    let mut a = [[0.0; 3]; 2];
    for (r, row) in a.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = *m.at_2d::<f64>(r as i32, c as i32).unwrap();
        }
    }
    (
        image::RgbImage::from_raw(w as u32, h as u32, data).unwrap(),
        a,
    )
}

#[test]
fn astronaut_landmarks_follow_similarity_warps() {
    let (p, img) = setup();
    let (dets, base) = p.run(&img);
    let c = dets[0].bbox.centre();
    let cases = [
        (10.0, 1.0, [0.0, 0.0]),
        (-10.0, 1.0, [0.0, 0.0]),
        (0.0, 0.8, [20.0, -15.0]),
        (0.0, 1.25, [-25.0, 10.0]),
        (7.0, 1.1, [30.0, 20.0]),
        (-8.0, 0.9, [-20.0, -30.0]),
    ];
    let mut worst = 0.0f64;
    for (deg, scale, shift) in cases {
        let (warped, m) = warp(&img, c, deg, scale, shift);
        let (d2, pts) = p.run(&warped);
        assert_eq!(d2.len(), 1, "rot {deg} scale {scale}: {} faces", d2.len());
        let mut err: Vec<f64> = base
            .iter()
            .zip(&pts)
            .map(|(q, r)| {
                let x = m[0][0] * q[0] + m[0][1] * q[1] + m[0][2];
                let y = m[1][0] * q[0] + m[1][1] * q[1] + m[1][2];
                (x - r[0]).hypot(y - r[1])
            })
            .collect();
        err.sort_by(f64::total_cmp);
        let med = err[err.len() / 2];
        let p90 = err[err.len() * 9 / 10];
        println!(
            "rot {deg:+5.1} deg scale {scale:.2} shift {shift:?}: median {med:.2} px, p90 {p90:.2} px"
        );
        worst = worst.max(med);
    }
    println!("worst median {worst:.2} px");
    assert!(worst < 1.5, "worst median {worst:.2} px");
}
