//! `facesolve rig ...`: inspect a rig and draw its shapes for the documentation.

use std::fmt::Write as _;
use std::io::Write as _;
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
    /// Writes a rig as a directory rig (rig.toml, OBJs, jaw weights) to edit in other tools.
    Export {
        #[arg(long, default_value = "demo")]
        rig: String,
        /// Loop subdivision levels (demo rig only).
        #[arg(long, default_value_t = 0)]
        subdivide: u32,
        #[arg(long)]
        out: PathBuf,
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

/// Appends a line to the command's output (written at the end, so `| head` does not panic).
macro_rules! outln {
    ($out:expr, $($arg:tt)*) => {
        writeln!($out, $($arg)*).expect("writing to a String")
    };
}

pub fn run(cmd: RigCommand) -> anyhow::Result<()> {
    let mut text = String::new();
    match cmd {
        RigCommand::Info { rig, subdivide } => {
            let r = load(&rig, subdivide)?;
            let (lo, hi) = r.bounds();
            outln!(text, "rig: {}", r.name());
            outln!(text, "vertices: {}", r.num_vertices());
            outln!(text, "triangles: {}", r.triangles().len());
            outln!(
                text,
                "size (m): {:.4} x {:.4} x {:.4}",
                hi.x - lo.x,
                hi.y - lo.y,
                hi.z - lo.z
            );
            outln!(
                text,
                "uvs: {}",
                if r.uvs().is_some() { "yes" } else { "no" }
            );
            for p in r.parts() {
                outln!(
                    text,
                    "part {}: {:?}, {} triangles",
                    p.name,
                    p.surface,
                    p.triangles.len()
                );
            }
            let jaw = r.jaw();
            let skinned = jaw.weights.iter().filter(|&&w| w > 0.0).count();
            outln!(
                text,
                "jaw pivot (m): [{:.4}, {:.4}, {:.4}], {} vertices skinned",
                jaw.pivot.x,
                jaw.pivot.y,
                jaw.pivot.z,
                skinned
            );
            for j in r.jaw_presets() {
                let rot = j.jaw.rotation;
                let t = j.jaw.translation;
                outln!(
                    text,
                    "jaw preset {}: rotation [{:.3}, {:.3}, {:.3}] rad, translation [{:.4}, {:.4}, {:.4}] m",
                    j.name,
                    rot.x,
                    rot.y,
                    rot.z,
                    t.x,
                    t.y,
                    t.z
                );
            }
            outln!(text, "blendshapes: {}", r.blendshapes().len());
            for b in r.blendshapes() {
                outln!(
                    text,
                    "  {:<16} {:>5} vertices, max {:.2} mm",
                    b.name,
                    b.indices.len(),
                    1000.0 * b.max_displacement()
                );
            }
            outln!(
                text,
                "parameters ({}): {}",
                r.num_params(),
                r.param_names().join(" ")
            );
        }
        RigCommand::Export {
            rig,
            subdivide,
            out,
        } => {
            let r = load(&rig, subdivide)?;
            facesolve::rig::dir_loader::save(&r, &out)?;
            outln!(
                text,
                "wrote {} ({} vertices, {} blendshapes)",
                out.join("rig.toml").display(),
                r.num_vertices(),
                r.blendshapes().len()
            );
        }
        RigCommand::Pictures { rig, out } => {
            let r = load(&rig, 0)?;
            let files = facesolve::rig::pictures::write_pictures(&r, &out)
                .with_context(|| format!("writing pictures to {}", out.display()))?;
            for (f, max) in files {
                outln!(
                    text,
                    "{}  (max displacement {:.2} mm)",
                    f.display(),
                    1000.0 * max
                );
            }
        }
    }
    match std::io::stdout().write_all(text.as_bytes()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => r.context("writing to stdout"),
    }
}
