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

use facesolve::pipeline::shape::vertex_normals;
use facesolve_synthetic::{actor, identity_offsets, rigid_part, skin_vertices};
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
            let (w, t) = rigid_part(x, &d, &used);
            let p2p = Vector6::new(w.x, w.y, w.z, t.x, t.y, t.z);
            let p2l = point_to_plane(x, &normals, &d, &used);
            println!(
                "{seed:>4} {yaw_deg:>+5.0}  | {} | {}",
                describe(&p2p),
                describe(&p2l)
            );
        }
    }
    Ok(())
}

/// The small rigid motion `[w; t]` whose displacement `w x x + t` best matches `d` along each
/// vertex normal (least squares over `used`): a slide along the surface costs nothing.
fn point_to_plane(
    x: &[Vector3<f64>],
    normals: &[Vector3<f64>],
    d: &[Vector3<f64>],
    used: &[usize],
) -> Vector6<f64> {
    let mut ata = Matrix6::zeros();
    let mut atb = Vector6::zeros();
    for &i in used {
        let (n, xn) = (normals[i], x[i].cross(&normals[i]));
        let row = Vector6::new(xn.x, xn.y, xn.z, n.x, n.y, n.z);
        ata += row * row.transpose();
        atb += row * n.dot(&d[i]);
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
