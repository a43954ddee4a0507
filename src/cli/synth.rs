//! `facesolve synth`: forwards to the `facesolve-synth` binary of the `facesolve-synthetic`
//! crate, which sits next to this executable. The synthetic-shoot code depends on this package's
//! library (rig, renderer), so this package cannot depend on it; see docs/architecture.md,
//! "Synthetic shoots".

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::{Context, bail};

#[derive(clap::Args)]
#[command(disable_help_flag = true)]
pub struct SynthArgs {
    /// Arguments for `facesolve-synth` (try `facesolve synth --help`).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<OsString>,
}

fn synth_binary() -> anyhow::Result<PathBuf> {
    let me = std::env::current_exe().context("locating the facesolve executable")?;
    let name = format!("facesolve-synth{}", std::env::consts::EXE_SUFFIX);
    let beside = me.with_file_name(&name);
    if beside.is_file() {
        return Ok(beside);
    }
    bail!(
        "{} not found next to {}; build it with `cargo build -p facesolve-synthetic` \
         (or `cargo build --workspace`)",
        name,
        me.display()
    )
}

pub fn run(a: SynthArgs) -> anyhow::Result<()> {
    let bin = synth_binary()?;
    let status = std::process::Command::new(&bin)
        .args(&a.args)
        .status()
        .with_context(|| format!("running {}", bin.display()))?;
    if !status.success() {
        bail!("{} failed ({status})", bin.display());
    }
    Ok(())
}
