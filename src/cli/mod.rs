//! The `facesolve` command line: one file per subcommand.

/// `println!` that returns an error instead of panicking when stdout is closed (`| head`).
macro_rules! say {
    ($($t:tt)*) => {
        writeln!(std::io::stdout(), $($t)*)?
    };
}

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
    /// Benchmarks (results go to docs/benchmarks.md).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Inspect a face rig and draw its shapes.
    #[command(subcommand)]
    Rig(rig::RigCommand),
    /// Dense optical flow between two images (OpenCV DIS).
    Flow(flow::FlowArgs),
    /// The main job on the embedded default: synthesise a stereo shoot, solve it, report the
    /// errors, and validate the example stereo rig's calibration.
    Demo(demo::DemoArgs),
    /// Fetch, list and verify the pinned pretrained networks.
    #[command(subcommand)]
    Models(models::ModelsCommand),
    /// Render a rig through a camera; --check-gradients verifies the renderer's derivatives.
    Render(render::RenderArgs),
    /// Detect faces and their landmarks in images (BlazeFace + FaceMesh or a heatmap model).
    Landmarks(landmarks::LandmarksArgs),
    /// Generate a synthetic shoot with ground truth (runs facesolve-synth).
    Synth(synth::SynthArgs),
    /// Errors of a solved head track against a reference matchmove: JSON, Markdown, plots.
    Report(report::ReportArgs),
    /// Solve a shoot: head pose, jaw and blendshape curves of every frame.
    Solve(Box<solve::SolveArgs>),
    /// Plate-against-render landmark offsets of a run's appearance at a reference track's
    /// poses (e.g. a synthetic shoot's ground truth).
    Offsets(offsets::OffsetsArgs),
    /// Run a shoot's solve on a render farm or cluster (Slurm, OpenCue) in chunks.
    #[command(subcommand)]
    Farm(farm::FarmCommand),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Calib(c) => calib::run(c),
        Command::Bench(c) => bench::run(c),
        Command::Rig(c) => rig::run(c),
        Command::Flow(a) => flow::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Models(c) => models::run(c),
        Command::Render(a) => render::run(a),
        Command::Landmarks(a) => landmarks::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Report(a) => report::run(a),
        Command::Solve(a) => solve::run(*a),
        Command::Offsets(a) => offsets::run(a),
        Command::Farm(c) => farm::run(c),
    }
}

mod bench;
mod calib;
mod demo;
mod farm;
mod flow;
mod landmarks;
mod models;
mod offsets;
mod render;
mod report;
mod rig;
mod solve;
mod synth;
