//! The `facesolve calib ...` and `facesolve demo` commands, run as a user runs them.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use facesolve::calib::{self, CameraModel};
use nalgebra::{Rotation3, Vector3};

const RIG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/cameras/examples/stereo-witness"
);

fn cam(name: &str) -> PathBuf {
    Path::new(RIG).join(format!("{name}.cameramodel"))
}

fn run(args: &[&str]) -> Output {
    common::output(args)
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Runs a command that must fail cleanly; returns its stderr.
fn fails(args: &[&str]) -> String {
    let out = run(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{args:?} succeeded");
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    err
}

fn parse_csv(text: &str, header: &str) -> Vec<Vec<f64>> {
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(header));
    lines
        .map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect())
        .collect()
}

fn points() -> Vec<Vector3<f64>> {
    // Spread over the field of view at 0.3 to 4 m.
    let mut pts = Vec::new();
    for i in 0..7 {
        for j in 0..5 {
            let z = 0.3 + 0.55 * ((i * 5 + j) % 7) as f64;
            pts.push(Vector3::new(
                (i as f64 - 3.0) * 0.12 * z,
                (j as f64 - 2.0) * 0.12 * z,
                z,
            ));
        }
    }
    pts
}

fn write_points(path: &Path, pts: &[Vector3<f64>]) {
    let mut s = String::from("x,y,z\n");
    for p in pts {
        s.push_str(&format!("{:?},{:?},{:?}\n", p.x, p.y, p.z));
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn project_unproject_round_trip_at_full_precision() {
    let tmp = common::tempdir();
    let dir = tmp.path();
    let pts = points();
    let pts_csv = dir.join("points.csv");
    write_points(&pts_csv, &pts);
    let c0 = cam("cam0");
    let model = calib::read_camera_file(&c0).unwrap();

    let uv = parse_csv(
        &ok(&[
            "calib",
            "project",
            c0.to_str().unwrap(),
            "--points",
            pts_csv.to_str().unwrap(),
        ]),
        "u,v",
    );
    assert_eq!(uv.len(), pts.len());
    for (q, p) in uv.iter().zip(&pts) {
        // Printed round-trippably: bit-identical to the library's projection.
        let want = model.project(p);
        assert_eq!((q[0], q[1]), (want.x, want.y));
    }

    let mut s = String::from("u,v\n");
    for q in &uv {
        s.push_str(&format!("{:?},{:?}\n", q[0], q[1]));
    }
    let px_csv = dir.join("pixels.csv");
    std::fs::write(&px_csv, s).unwrap();
    let xyz = parse_csv(
        &ok(&[
            "calib",
            "unproject",
            c0.to_str().unwrap(),
            "--pixels",
            px_csv.to_str().unwrap(),
        ]),
        "x,y,z",
    );
    for (v, p) in xyz.iter().zip(&pts) {
        let v = Vector3::new(v[0], v[1], v[2]);
        assert!((v.norm() - 1.0).abs() < 1e-12);
        let angle = v.cross(&p.normalize()).norm();
        assert!(angle < 1e-9, "round trip off by {angle} rad");
    }
}

#[test]
fn project_in_the_reference_frame_applies_the_extrinsics() {
    let tmp = common::tempdir();
    let dir = tmp.path();
    let pts = points();
    let pts_csv = dir.join("points.csv");
    write_points(&pts_csv, &pts);
    let c1 = cam("cam1");
    let model = calib::read_camera_file(&c1).unwrap();
    let uv = parse_csv(
        &ok(&[
            "calib",
            "project",
            c1.to_str().unwrap(),
            "--points",
            pts_csv.to_str().unwrap(),
            "--frame",
            "reference",
        ]),
        "u,v",
    );
    for (q, p) in uv.iter().zip(&pts) {
        let want = model.project(&model.rt_cam_ref.apply(p));
        assert_eq!((q[0], q[1]), (want.x, want.y));
    }
}

#[test]
fn show_prints_the_summary_and_writes_a_png() {
    let tmp = common::tempdir();
    let dir = tmp.path();
    let png = dir.join("dist.png");
    let out = ok(&[
        "calib",
        "show",
        cam("cam0").to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    for want in [
        "LENSMODEL_OPENCV8",
        "720 x 540",
        "k1",
        "field of view horizontal",
        "distortion",
    ] {
        assert!(out.contains(want), "missing '{want}' in\n{out}");
    }
    // The map at the imager's resolution inside pixel axes and a colour bar: its full-width
    // rows are 720 pixels of colour map between the white margins.
    let img = image::open(&png).unwrap().to_rgb8();
    assert!(
        img.width() > 720 && img.height() > 540,
        "axes and colour bar around the map"
    );
    let mid = img.height() / 2;
    let coloured = (0..img.width())
        .filter(|&x| {
            let p = img.get_pixel(x, mid).0;
            p != [255, 255, 255] && p.iter().any(|&c| c > 20)
        })
        .count();
    assert!(
        (720..760).contains(&coloured),
        "{coloured} coloured pixels across the middle row"
    );
}

fn diff_rms(out: &str) -> f64 {
    let line = out.lines().find(|l| l.starts_with("difference")).unwrap();
    line.split_whitespace().nth(2).unwrap().parse().unwrap()
}

#[test]
fn diff_of_a_rotated_copy_is_zero_after_fitting() {
    let tmp = common::tempdir();
    let dir = tmp.path();
    let c0 = cam("cam0");
    let a = calib::read_camera_file(&c0).unwrap();
    // The same lens, turned by a known rotation (as if re-mounted).
    let mut b: CameraModel = a.clone();
    b.rt_cam_ref.rotation = Rotation3::from_scaled_axis(Vector3::new(0.004, -0.006, 0.002));
    let b_path = dir.join("rotated.cameramodel");
    calib::write_cameramodel(&b_path, &b).unwrap();
    let png = dir.join("diff.png");
    let fitted = ok(&[
        "calib",
        "diff",
        c0.to_str().unwrap(),
        b_path.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(diff_rms(&fitted) < 1e-6, "{fitted}");
    assert!(png.is_file());
    let through_extrinsics = ok(&[
        "calib",
        "diff",
        c0.to_str().unwrap(),
        b_path.to_str().unwrap(),
        "--focus-radius",
        "0",
    ]);
    // ~f * 0.0075 rad = ~6.7 px when the rotation is not fitted away.
    assert!(diff_rms(&through_extrinsics) > 4.0, "{through_extrinsics}");
}

#[test]
fn stereo_reports_the_rig() {
    let out = ok(&[
        "calib",
        "stereo",
        cam("cam0").to_str().unwrap(),
        cam("cam1").to_str().unwrap(),
    ]);
    assert!(out.contains("baseline     0.300087 m"), "{out}");
    assert!(out.contains("rotation     16.70"), "{out}");
    let line = out
        .lines()
        .find(|l| l.starts_with("rectification check"))
        .unwrap();
    let max: f64 = line
        .split("max ")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(max < 1e-6, "{line}");
}

#[test]
fn demo_writes_its_files() {
    let tmp = common::tempdir();
    let dir = tmp.path().join("out");
    let out = ok(&["demo", "--out", dir.to_str().unwrap()]);
    for f in [
        "cam0.cameramodel",
        "cam1.cameramodel",
        "distortion-cam0.png",
        "distortion-cam1.png",
        "cam0-recalibrated.cameramodel",
        "diff-cam0-recalibrated.png",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
        assert!(out.contains(f), "{f} not reported");
    }
    assert!(out.contains("baseline"));
    assert!(out.contains("temporal stage: frames infilled"), "{out}");
    assert!(dir.join("run/unrefined.json").is_file());
    // The calibration report page, and where it is said last.
    let page = dir.join("calib-report/report.html");
    assert!(page.is_file() && dir.join("calib-report/report.json").is_file());
    let last = out.lines().last().unwrap();
    assert_eq!(last, format!("calibration report: {}", page.display()));
}

#[test]
fn bad_inputs_fail_with_the_file_named() {
    let tmp = common::tempdir();
    let dir = tmp.path();
    let c0 = cam("cam0");
    let c0s = c0.to_str().unwrap();

    let missing = dir.join("nope.cameramodel");
    let err = fails(&["calib", "show", missing.to_str().unwrap()]);
    assert!(err.contains("nope.cameramodel"), "{err}");

    let garbage = dir.join("garbage.cameramodel");
    std::fs::write(
        &garbage,
        "{ 'lensmodel': 'LENSMODEL_OPENCV8', 'intrinsics': [1, 2,",
    )
    .unwrap();
    let err = fails(&["calib", "show", garbage.to_str().unwrap()]);
    assert!(err.contains("garbage.cameramodel"), "{err}");

    let header = dir.join("header.csv");
    std::fs::write(&header, "x,y\n1,2\n").unwrap();
    let err = fails(&[
        "calib",
        "project",
        c0s,
        "--points",
        header.to_str().unwrap(),
    ]);
    assert!(
        err.contains("header.csv:1") && err.contains("x,y,z"),
        "{err}"
    );

    let number = dir.join("number.csv");
    std::fs::write(&number, "x,y,z\n0,0,1\n0,zero,1\n").unwrap();
    let err = fails(&[
        "calib",
        "project",
        c0s,
        "--points",
        number.to_str().unwrap(),
    ]);
    assert!(
        err.contains("number.csv:3") && err.contains("zero"),
        "{err}"
    );

    let short = dir.join("short.csv");
    std::fs::write(&short, "u,v\n1,2\n3\n").unwrap();
    let err = fails(&[
        "calib",
        "unproject",
        c0s,
        "--pixels",
        short.to_str().unwrap(),
    ]);
    assert!(err.contains("short.csv:3"), "{err}");

    let nan = dir.join("nan.csv");
    std::fs::write(&nan, "u,v\nNaN,2\n").unwrap();
    let err = fails(&["calib", "unproject", c0s, "--pixels", nan.to_str().unwrap()]);
    assert!(
        err.contains("nan.csv:2") && err.contains("not finite"),
        "{err}"
    );

    let err = fails(&[
        "calib",
        "unproject",
        c0s,
        "--pixels",
        dir.join("absent.csv").to_str().unwrap(),
    ]);
    assert!(err.contains("absent.csv"), "{err}");

    // A PNG that cannot be written names the file.
    let bad_png = dir.join("no-such-dir").join("x.png");
    let err = fails(&["calib", "show", c0s, "--out", bad_png.to_str().unwrap()]);
    assert!(err.contains("x.png"), "{err}");

    // Different imager sizes cannot be diffed.
    let mut small = calib::read_camera_file(&c0).unwrap();
    small.imager_size = (640, 480);
    let small_path = dir.join("small.cameramodel");
    calib::write_cameramodel(&small_path, &small).unwrap();
    let err = fails(&["calib", "diff", c0s, small_path.to_str().unwrap()]);
    assert!(err.contains("imager sizes"), "{err}");
}

#[test]
fn unproject_of_the_principal_point_is_the_axis() {
    let tmp = common::tempdir();
    let dir = tmp.path();
    let model = calib::read_camera_file(&cam("cam0")).unwrap();
    let (cx, cy) = model.principal_point();
    let px = dir.join("c.csv");
    std::fs::write(&px, format!("u,v\n{cx:?},{cy:?}\n")).unwrap();
    let xyz = parse_csv(
        &ok(&[
            "calib",
            "unproject",
            cam("cam0").to_str().unwrap(),
            "--pixels",
            px.to_str().unwrap(),
        ]),
        "x,y,z",
    );
    let v = Vector3::new(xyz[0][0], xyz[0][1], xyz[0][2]);
    assert!((v - Vector3::z()).norm() < 1e-12, "{v}");
}

#[test]
fn every_malformed_camera_file_fails_cleanly_in_every_command() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/tests/malformed");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&corpus)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(files.len() >= 10, "corpus at {}", corpus.display());
    let good = cam("cam0");
    let tmp = common::tempdir();
    let dir = tmp.path();
    let pts = dir.join("p.csv");
    std::fs::write(&pts, "x,y,z\n0,0,1\n").unwrap();
    for f in &files {
        let name = f.file_name().unwrap().to_str().unwrap();
        let fs = f.to_str().unwrap();
        for args in [
            vec!["calib", "show", fs],
            vec!["calib", "diff", good.to_str().unwrap(), fs],
            vec!["calib", "stereo", fs, good.to_str().unwrap()],
            vec!["calib", "project", fs, "--points", pts.to_str().unwrap()],
        ] {
            let err = fails(&args);
            assert!(
                err.contains(name),
                "{args:?}: message does not name the file: {err}"
            );
        }
    }
}

#[test]
fn opencv_camera_files_work_too() {
    let yml = Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/fixtures/opencv8_opencv.yml");
    let out = ok(&["calib", "show", yml.to_str().unwrap()]);
    assert!(out.contains("LENSMODEL_OPENCV8"), "{out}");
}

#[test]
fn undistort_writes_plates_of_the_same_type_and_the_pinhole_camera() {
    use facesolve::cameras::{ColorEncoding, Plate, PlateData, SampleType};
    let tmp = common::tempdir();
    let dir = tmp.path();
    let c0 = cam("cam0");
    // A 16-bit grey gradient plate and a half-float EXR plate of cam0's size.
    let (w, h) = (720u32, 540u32);
    let g16: Vec<u16> = (0..w * h).map(|i| (20000 + (i % w) * 50) as u16).collect();
    let p16 = Plate::new(w, h, 1, ColorEncoding::Srgb, PlateData::U16(g16)).unwrap();
    let png = dir.join("plate.0001.png");
    p16.write(&png).unwrap();
    let exr = dir.join("plate.0001.exr");
    p16.convert(SampleType::F16, ColorEncoding::Linear)
        .unwrap()
        .write(&exr)
        .unwrap();
    let out_dir = dir.join("und");
    let pin = dir.join("pinhole.cameramodel");
    let out = ok(&[
        "calib",
        "undistort",
        c0.to_str().unwrap(),
        png.to_str().unwrap(),
        exr.to_str().unwrap(),
        "--out-dir",
        out_dir.to_str().unwrap(),
        "--fov",
        "crop-valid",
        "--camera-out",
        pin.to_str().unwrap(),
    ]);
    assert!(out.contains("wrote        2 plate(s)"), "{out}");
    let a = Plate::read(&out_dir.join("plate.0001.png")).unwrap();
    assert_eq!(
        (a.sample_type(), a.width, a.height),
        (SampleType::U16, w, h)
    );
    let b = Plate::read(&out_dir.join("plate.0001.exr")).unwrap();
    assert_eq!(b.sample_type(), SampleType::F16);
    let pm = calib::read_camera_file(&pin).unwrap();
    assert_eq!(pm.lens.name(), "LENSMODEL_PINHOLE");
    // This barrel lens sees more than its pinhole at the same focal length, so even the
    // crop-valid camera has a shorter focal length.
    assert!(pm.intrinsics[0] < 905.2);
    // Crop-valid leaves no black: every output pixel samples inside the plate.
    let PlateData::U16(d) = &a.data else { panic!() };
    let min = d.iter().copied().min().unwrap();
    assert!(min > 10000, "darkest output pixel {min}");

    let missing = dir.join("plate.0002.png");
    let err = fails(&[
        "calib",
        "undistort",
        c0.to_str().unwrap(),
        missing.to_str().unwrap(),
        "--out-dir",
        out_dir.to_str().unwrap(),
    ]);
    assert!(err.contains("plate.0002.png"), "{err}");
}
