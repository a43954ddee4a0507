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

use facesolve_synthetic::{actor, identity_offsets, skin_vertices};
use nalgebra::{Matrix6, Vector3, Vector6};

fn main() -> anyhow::Result<()> {
    let seeds: Vec<u64> = std::env::args()
        .skip(1)
        .map(|s| s.parse())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("seeds must be integers: {e}"))?;
    if seeds.is_empty() {
        anyhow::bail!("usage: identity_floor SEED [SEED ...]");
    }
    let rig = actor::plate_rig(1, false)?;
    let x = rig.neutral();
    let normals = vertex_normals(x, rig.triangles());
    let mut skin = vec![false; x.len()];
    for i in skin_vertices(&rig) {
        skin[i] = true;
    }
    println!("seed  yaw  | point-to-point: |w| (x, y, z) deg, |t| mm | point-to-plane: same");
    for seed in seeds {
        let d = identity_offsets(&rig, seed);
        for yaw_deg in [-20.0f64, -10.0, 0.0, 10.0, 20.0] {
            let view = Vector3::new(yaw_deg.to_radians().sin(), 0.0, yaw_deg.to_radians().cos());
            let used: Vec<usize> = (0..x.len())
                .filter(|&i| skin[i] && normals[i].dot(&view) > 0.5)
                .collect();
            let p2p = fit(&used, |i, row| {
                // w x x + t = d, one row per axis.
                for (a, &offset) in d[i].iter().enumerate() {
                    let e = Vector3::ith(a, 1.0);
                    let xe = x[i].cross(&e);
                    row.push((Vector6::new(xe.x, xe.y, xe.z, e.x, e.y, e.z), offset));
                }
            });
            let p2l = fit(&used, |i, row| {
                let xn = x[i].cross(&normals[i]);
                let n = normals[i];
                row.push((Vector6::new(xn.x, xn.y, xn.z, n.x, n.y, n.z), n.dot(&d[i])));
            });
            println!(
                "{seed:>4} {yaw_deg:>+5.0}  | {} | {}",
                describe(&p2p),
                describe(&p2l)
            );
        }
    }
    Ok(())
}

/// Least squares over the rows `rows(i)` adds for each used vertex: `[w; t]`.
fn fit(used: &[usize], rows: impl Fn(usize, &mut Vec<(Vector6<f64>, f64)>)) -> Vector6<f64> {
    let mut ata = Matrix6::zeros();
    let mut atb = Vector6::zeros();
    let mut buf = Vec::new();
    for &i in used {
        buf.clear();
        rows(i, &mut buf);
        for (a, b) in &buf {
            ata += a * a.transpose();
            atb += a * *b;
        }
    }
    ata.lu().solve(&atb).unwrap_or_else(Vector6::zeros)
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

fn vertex_normals(x: &[Vector3<f64>], triangles: &[[u32; 3]]) -> Vec<Vector3<f64>> {
    let mut n = vec![Vector3::zeros(); x.len()];
    for t in triangles {
        let [a, b, c] = t.map(|v| v as usize);
        let face = (x[b] - x[a]).cross(&(x[c] - x[a]));
        for v in [a, b, c] {
            n[v] += face;
        }
    }
    n.into_iter()
        .map(|v| v.try_normalize(1e-30).unwrap_or_else(Vector3::z))
        .collect()
}
