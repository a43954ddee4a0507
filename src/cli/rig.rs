//! `facesolve rig ...`: inspect a rig and draw its shapes for the documentation.

use std::path::PathBuf;

use anyhow::Context;
use clap::Subcommand;
use facesolve::rig::{DemoOptions, Rig};

#[derive(Subcommand)]
pub enum RigCommand {
    /// Vertex and triangle counts, parts, blendshapes and jaw of a rig.
    Info {
        /// `demo`, a rig directory (or its rig.toml), or a .glb/.gltf file.
        #[arg(long, default_value = "demo")]
        rig: String,
        /// Loop subdivision levels (demo rig only).
        #[arg(long, default_value_t = 0)]
        subdivide: u32,
    },
    /// Wireframe pictures of every shape (docs/rig.md): one PNG per blendshape and jaw preset.
    Pictures {
        #[arg(long, default_value = "demo")]
        rig: String,
        #[arg(long, default_value = "docs/img/rig")]
        out: PathBuf,
    },
}

fn load(spec: &str, subdivisions: u32) -> anyhow::Result<Rig> {
    let rig = if spec == "demo" {
        Rig::demo(&DemoOptions {
            subdivisions,
            ..Default::default()
        })?
    } else {
        anyhow::ensure!(
            subdivisions == 0,
            "--subdivide applies to the demo rig only"
        );
        Rig::load(spec)?
    };
    Ok(rig)
}

pub fn run(cmd: RigCommand) -> anyhow::Result<()> {
    match cmd {
        RigCommand::Info { rig, subdivide } => {
            let r = load(&rig, subdivide)?;
            let (lo, hi) = r.bounds();
            println!("rig: {}", r.name());
            println!("vertices: {}", r.num_vertices());
            println!("triangles: {}", r.triangles().len());
            println!(
                "size (m): {:.4} x {:.4} x {:.4}",
                hi.x - lo.x,
                hi.y - lo.y,
                hi.z - lo.z
            );
            println!("uvs: {}", if r.uvs().is_some() { "yes" } else { "no" });
            for p in r.parts() {
                println!(
                    "part {}: {:?}, {} triangles",
                    p.name,
                    p.surface,
                    p.triangles.len()
                );
            }
            let jaw = r.jaw();
            let skinned = jaw.weights.iter().filter(|&&w| w > 0.0).count();
            println!(
                "jaw pivot (m): [{:.4}, {:.4}, {:.4}], {} vertices skinned",
                jaw.pivot.x, jaw.pivot.y, jaw.pivot.z, skinned
            );
            for j in r.jaw_presets() {
                let rot = j.jaw.rotation;
                let t = j.jaw.translation;
                println!(
                    "jaw preset {}: rotation [{:.3}, {:.3}, {:.3}] rad, translation [{:.4}, {:.4}, {:.4}] m",
                    j.name, rot.x, rot.y, rot.z, t.x, t.y, t.z
                );
            }
            println!("blendshapes: {}", r.blendshapes().len());
            for b in r.blendshapes() {
                println!(
                    "  {:<16} {:>5} vertices, max {:.2} mm",
                    b.name,
                    b.indices.len(),
                    1000.0 * b.max_displacement()
                );
            }
            println!(
                "parameters ({}): {}",
                r.num_params(),
                r.param_names().join(" ")
            );
        }
        RigCommand::Pictures { rig, out } => {
            let r = load(&rig, 0)?;
            let files = facesolve::rig::pictures::write_pictures(&r, &out)
                .with_context(|| format!("writing pictures to {}", out.display()))?;
            for (f, max) in files {
                println!("{}  (max displacement {:.2} mm)", f.display(), 1000.0 * max);
            }
        }
    }
    Ok(())
}
