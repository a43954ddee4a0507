//! How far the plate actor's identity offsets alone move the head pose that best fits its skin:
//! the floor under any pose error measured against a synthetic shoot's `matchmove.json`, whose
//! truth is the pose of the rig *without* the offsets.
//!
//! `cargo run -p facesolve-synthetic --example identity_floor -- SEED [SEED ...]`
//!
//! For each seed and each view (head yaw -20..20 degrees), the small rigid motion `(w, t)` that
//! best moves the plate rig's neutral skin onto the same skin with the offsets added, over the
//! vertices facing that view (normal within 60 degrees of it, as the stereo block's `min_cos`),
//! fitted two ways: point to point (what a correspondence-based fit such as landmarks sees) and
//! point to plane (what a surface fit such as the stereo block sees: a slide along the skin is
//! free). Prints the rotation's size and its components in the rig frame (x: pitch, y: yaw, z:
//! roll), degrees, and the translation, millimetres. `identity_offsets` removes the field's rigid
//! part over the whole skin, so what is printed is what one view's skin still sees of it.
//!
//! `--shape DEGREE` (repeatable) adds, per view, what is left after the best shape correction of
//! that degree (`facesolve::pipeline::shape::ShapeBasis` on the same vertices): the offsets'
//! normal component fitted jointly by the basis and a rigid motion (point to plane), printing
//! the rigid motion (the turn a surface fit with a perfect shape step would still make) and the
//! share of the normal component's RMS the basis leaves unexplained. Then, per seed and degree,
//! the same fitted over the five views at once, one rigid motion per view and one shape shared
//! by them (as the shape step fits several frames): each view's turn.

use facesolve::pipeline::shape::{ShapeBasis, vertex_normals};
use facesolve_synthetic::{actor, identity_offsets, rigid_part, skin_vertices};
use nalgebra::{DMatrix, DVector, Vector3, Vector6};

fn main() -> anyhow::Result<()> {
    let usage = "usage: identity_floor [--shape DEGREE ...] SEED [SEED ...]";
    let (mut seeds, mut degrees) = (Vec::<u64>::new(), Vec::<u32>::new());
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--shape" {
            let d = args.next().ok_or_else(|| anyhow::anyhow!("{usage}"))?;
            degrees.push(d.parse().map_err(|e| anyhow::anyhow!("--shape {d}: {e}"))?);
        } else {
            seeds.push(
                a.parse()
                    .map_err(|e| anyhow::anyhow!("seed {a}: {e}; {usage}"))?,
            );
        }
    }
    if seeds.is_empty() {
        anyhow::bail!("{usage}");
    }
    let rig = actor::plate_rig(1, false)?;
    let x = rig.neutral();
    let normals = vertex_normals(x, rig.triangles());
    let mut skin = vec![false; x.len()];
    for i in skin_vertices(&rig) {
        skin[i] = true;
    }
    let shape_header: String = degrees
        .iter()
        .map(|d| format!(" | after a degree-{d} shape: same, unexplained %"))
        .collect();
    println!(
        "seed  yaw  | point-to-point: |w| (x, y, z) deg, |t| mm | point-to-plane: same{shape_header}"
    );
    let yaws = [-20.0f64, -10.0, 0.0, 10.0, 20.0];
    let seen = |yaw_deg: f64| -> Vec<usize> {
        let view = Vector3::new(yaw_deg.to_radians().sin(), 0.0, yaw_deg.to_radians().cos());
        (0..x.len())
            .filter(|&i| skin[i] && normals[i].dot(&view) > 0.5)
            .collect()
    };
    for seed in seeds {
        let d = identity_offsets(&rig, seed);
        for &degree in &degrees {
            let views: Vec<Vec<usize>> = yaws.iter().map(|&y| seen(y)).collect();
            let mut all: Vec<usize> = views.concat();
            all.sort_unstable();
            all.dedup();
            let basis = ShapeBasis::new(&rig, degree, &all);
            let (turns, _) = jointly(x, &normals, &d, &views, &basis);
            let listed: Vec<String> = yaws
                .iter()
                .zip(&turns)
                .map(|(y, t)| format!("{y:+.0}: {}", describe(t)))
                .collect();
            println!(
                "{seed:>4} all five views, degree-{degree} shape | {}",
                listed.join(" | ")
            );
        }
        for yaw_deg in yaws {
            let used = seen(yaw_deg);
            let (w, t) = rigid_part(x, &d, &used);
            let p2p = Vector6::new(w.x, w.y, w.z, t.x, t.y, t.z);
            // Point to plane is the joint fit with no shape.
            let no_shape = ShapeBasis { modes: Vec::new() };
            let p2l = jointly(x, &normals, &d, std::slice::from_ref(&used), &no_shape).0[0];
            let mut shaped = String::new();
            for &degree in &degrees {
                let basis = ShapeBasis::new(&rig, degree, &used);
                let (rigid, unexplained) =
                    jointly(x, &normals, &d, std::slice::from_ref(&used), &basis);
                shaped += &format!(" | {}, {:.0}", describe(&rigid[0]), 100.0 * unexplained);
            }
            println!(
                "{seed:>4} {yaw_deg:>+5.0}  | {} | {}{shaped}",
                describe(&p2p),
                describe(&p2l)
            );
        }
    }
    Ok(())
}

/// The offsets' normal component over several views' vertices, fitted by one rigid motion per
/// view and one shape for all (least squares): each view's rigid motion, and the residual's RMS
/// over the component's.
fn jointly(
    x: &[Vector3<f64>],
    normals: &[Vector3<f64>],
    d: &[Vector3<f64>],
    views: &[Vec<usize>],
    basis: &ShapeBasis,
) -> (Vec<Vector6<f64>>, f64) {
    let (k, nv) = (basis.len(), views.len());
    let rows: usize = views.iter().map(Vec::len).sum();
    let mut a = DMatrix::zeros(rows, 6 * nv + k);
    let mut b = DVector::zeros(rows);
    let mut row = 0;
    for (v, used) in views.iter().enumerate() {
        for &i in used {
            let (n, xn) = (normals[i], x[i].cross(&normals[i]));
            for (c, value) in [xn.x, xn.y, xn.z, n.x, n.y, n.z].into_iter().enumerate() {
                a[(row, 6 * v + c)] = value;
            }
            for (m, mode) in basis.modes.iter().enumerate() {
                a[(row, 6 * nv + m)] = mode[i].dot(&n);
            }
            b[row] = n.dot(&d[i]);
            row += 1;
        }
    }
    let solved = a
        .clone()
        .svd(true, true)
        .solve(&b, 1e-12)
        .unwrap_or_else(|_| DVector::zeros(6 * nv + k));
    let unexplained = (&a * &solved - &b).norm() / b.norm().max(f64::MIN_POSITIVE);
    let turns = (0..nv)
        .map(|v| Vector6::from_iterator(solved.iter().skip(6 * v).take(6).copied()))
        .collect();
    (turns, unexplained)
}

fn describe(s: &Vector6<f64>) -> String {
    let w = Vector3::new(s[0], s[1], s[2]).map(f64::to_degrees);
    let t = Vector3::new(s[3], s[4], s[5]) * 1e3;
    format!(
        "{:.2} ({:+.2}, {:+.2}, {:+.2}), {:.2}",
        w.norm(),
        w.x,
        w.y,
        w.z,
        t.norm()
    )
}
