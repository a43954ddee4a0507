//! `facesolve calib ...`: calibration validation in the spirit of mrcal's tools.

use std::path::PathBuf;

use clap::Subcommand;

#[derive(Subcommand)]
pub enum CalibCommand {
    /// Summary of a camera file.
    Show {
        /// An mrcal .cameramodel or OpenCV camera file.
        camera: PathBuf,
    },
}

pub fn run(cmd: CalibCommand) -> anyhow::Result<()> {
    match cmd {
        CalibCommand::Show { camera } => {
            anyhow::bail!("{}: camera readers are not built yet", camera.display())
        }
    }
}
