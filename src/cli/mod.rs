//! The `facesolve` command line: one file per subcommand.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "facesolve",
    version,
    about = "Facial pose and expression from calibrated plates"
)]
pub struct Cli {
    /// More log output (-v info, -vv debug, -vvv trace).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Inspect and validate camera calibrations.
    #[command(subcommand)]
    Calib(calib::CalibCommand),
    /// Fetch, list and verify the pinned pretrained networks.
    #[command(subcommand)]
    Models(models::ModelsCommand),
    /// Detect faces and their landmarks in images (BlazeFace + FaceMesh or a heatmap model).
    Landmarks(landmarks::LandmarksArgs),
    /// Dense optical flow between two images (OpenCV DIS).
    Flow(flow::FlowArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Calib(c) => calib::run(c),
        Command::Models(c) => models::run(c),
        Command::Landmarks(a) => landmarks::run(a),
        Command::Flow(a) => flow::run(a),
    }
}

mod calib;
mod models;
mod flow;
mod landmarks;
