//! Agreement with mrcal 2.2 on the fixtures written by calib/scripts/gen_mrcal_fixtures.py:
//! projection within 1e-6 px, unprojection within 1e-9 rad, and mrcal's own gradients, for every
//! lens model. mrcal is not needed here; the fixtures are committed.

#![allow(clippy::needless_range_loop)] // index loops over matrix entries read clearer here
use std::path::PathBuf;

use facesolve_calib::LensModel;
use nalgebra::{Vector2, Vector3};
use serde_json::Value;

const MODELS: [&str; 8] = [
    "pinhole",
    "opencv4",
    "opencv5",
    "opencv8",
    "opencv12",
    "stereographic",
    "splined3",
    "splined2",
];

pub fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

struct Fixture {
    lens: LensModel,
    intrinsics: Vec<f64>,
    json: Value,
}

fn load(key: &str) -> Fixture {
    let text = std::fs::read_to_string(fixture_dir().join(format!("{key}.json"))).unwrap();
    let json: Value = serde_json::from_str(&text).unwrap();
    let lens = LensModel::parse(json["lensmodel"].as_str().unwrap()).unwrap();
    let intrinsics = floats(&json["intrinsics"]);
    assert_eq!(intrinsics.len(), lens.num_intrinsics());
    Fixture {
        lens,
        intrinsics,
        json,
    }
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().unwrap().iter().map(floats).collect()
}

#[test]
fn projection_matches_mrcal_within_1e6_px() {
    for key in MODELS {
        let f = load(key);
        let pts = rows(&f.json["points"]);
        let qs = rows(&f.json["q"]);
        assert!(pts.len() >= 30);
        let mut worst = 0.0f64;
        for (p, q) in pts.iter().zip(&qs) {
            let got = f
                .lens
                .project_q(&f.intrinsics, &Vector3::new(p[0], p[1], p[2]));
            worst = worst.max((got - Vector2::new(q[0], q[1])).norm());
        }
        assert!(
            worst < 1e-6,
            "{key}: worst projection difference {worst} px"
        );
        eprintln!("{key}: projection max |dq| = {worst:.3e} px");
    }
}

#[test]
fn unprojection_matches_mrcal_within_1e9_rad() {
    for key in MODELS {
        let f = load(key);
        let pix = rows(&f.json["pixels"]);
        let vs = rows(&f.json["unprojected"]);
        assert!(pix.len() >= 40, "{key}: too few pixels");
        let mut worst = 0.0f64;
        for (q, v) in pix.iter().zip(&vs) {
            let got = f.lens.unproject(&f.intrinsics, &Vector2::new(q[0], q[1]));
            let want = Vector3::new(v[0], v[1], v[2]).normalize();
            // Angle via atan2(|a x b|, a.b): accurate for tiny angles.
            let ang = got.cross(&want).norm().atan2(got.dot(&want));
            assert!(ang.is_finite(), "{key}: unprojection of {q:?} failed");
            worst = worst.max(ang);
        }
        assert!(worst < 1e-9, "{key}: worst unprojection angle {worst} rad");
        eprintln!("{key}: unprojection max angle = {worst:.3e} rad");
    }
}

#[test]
fn gradients_match_mrcal() {
    for key in MODELS {
        let f = load(key);
        let pts = rows(&f.json["points"]);
        let dq_dp: Vec<Vec<Vec<f64>>> = f.json["dq_dp"]
            .as_array()
            .unwrap()
            .iter()
            .map(rows)
            .collect();
        let dq_di: Option<Vec<Vec<Vec<f64>>>> = f
            .json
            .get("dq_dintrinsics")
            .map(|v| v.as_array().unwrap().iter().map(rows).collect());
        let mut worst = 0.0f64;
        for (i, p) in pts.iter().enumerate() {
            let pr = f
                .lens
                .project(&f.intrinsics, &Vector3::new(p[0], p[1], p[2]));
            for k in 0..2 {
                for j in 0..3 {
                    let want = dq_dp[i][k][j];
                    let got = pr.dq_dp[(k, j)];
                    worst = worst.max((got - want).abs() / (1.0 + want.abs()));
                    assert!(
                        (got - want).abs() <= 1e-12 * (1.0 + want.abs()),
                        "{key} point {i}: dq_dp[{k}][{j}] {got} vs mrcal {want}"
                    );
                }
                if let Some(di) = &dq_di {
                    for j in 0..f.lens.num_intrinsics() {
                        let want = di[i][k][j];
                        let got = pr.dq_dintrinsics[(k, j)];
                        worst = worst.max((got - want).abs() / (1.0 + want.abs()));
                        assert!(
                            (got - want).abs() <= 1e-12 * (1.0 + want.abs()),
                            "{key} point {i}: dq_dintrinsics[{k}][{j}] {got} vs mrcal {want}"
                        );
                    }
                }
            }
        }
        eprintln!("{key}: gradients vs mrcal, max |a - m| / (1 + |m|) = {worst:.2e}");
    }
}
