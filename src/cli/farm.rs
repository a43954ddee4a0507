//! `facesolve farm`: submit a shoot's solve to Slurm or OpenCue in chunks, see how far it got,
//! resubmit what is missing (docs/farm.md). The job is built and written by
//! `facesolve::farm`; this file parses and prints.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use facesolve::farm::{self, EngineKind, JobSpec, RunStatus};
use facesolve::pipeline::{SolveRequest, open_run};

use super::solve::{SolveOptions, TemporalOptions};

#[derive(Subcommand)]
pub enum FarmCommand {
    /// Split a shoot into chunk tasks plus a merge task and submit them to a farm engine.
    Submit(Box<SubmitArgs>),
    /// Frames of a farm run done, failed (with the reason) and missing.
    Status(StatusArgs),
    /// Submit again only the chunks of a run's missing frames (and its merge).
    Resubmit(ResubmitArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum Engine {
    Slurm,
    Opencue,
}

#[derive(Args)]
pub struct SubmitArgs {
    /// The shoot's manifest (docs/shoot.md), on storage every farm node sees.
    shoot: PathBuf,
    /// Run directory, on storage every farm node sees (docs/farm.md).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, value_enum)]
    engine: Engine,
    /// Frames per chunk task (a multiple of the keyframe interval avoids warm-up frames).
    #[arg(long)]
    chunk: usize,
    /// Write the job files and print the submit commands without running them.
    #[arg(long)]
    dry_run: bool,
    /// The facesolve binary as the farm nodes see it [default: this one].
    #[arg(long)]
    facesolve: Option<PathBuf>,
    /// Job name on the engine [default: facesolve-SHOOTNAME].
    #[arg(long)]
    name: Option<String>,
    /// An extra `#SBATCH` line for every Slurm script (repeatable), e.g. --slurm-option=--partition=cpu.
    #[arg(long, allow_hyphen_values = true)]
    slurm_option: Vec<String>,
    /// Python with opencue-pyoutline, for the OpenCue job script.
    #[arg(long, default_value = "python3")]
    python: String,
    /// OpenCue show.
    #[arg(long, default_value = "facesolve")]
    show: String,
    /// OpenCue shot [default: the shoot's name].
    #[arg(long)]
    shot: Option<String>,
    #[command(flatten)]
    options: SolveOptions,
    /// The temporal stage's options, for whichever task assembles the tracks.
    #[command(flatten)]
    temporal: TemporalOptions,
}

#[derive(Args)]
pub struct StatusArgs {
    /// A run directory made by `facesolve farm submit`.
    run: PathBuf,
    /// Print the status as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct ResubmitArgs {
    /// A run directory made by `facesolve farm submit`.
    run: PathBuf,
    /// Write the job files and print the submit commands without running them.
    #[arg(long)]
    dry_run: bool,
}

pub fn run(command: FarmCommand) -> anyhow::Result<()> {
    match command {
        FarmCommand::Submit(a) => submit(*a),
        FarmCommand::Status(a) => status(a),
        FarmCommand::Resubmit(a) => resubmit(a),
    }
}

/// Letters, digits and underscores (an OpenCue shot, a job name on any engine).
fn word(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect()
}

fn submit(args: SubmitArgs) -> anyhow::Result<()> {
    if args.chunk == 0 {
        bail!("--chunk must be at least 1");
    }
    let settings = args.options.settings()?;
    let request = SolveRequest {
        shoot: args.shoot.clone(),
        out: args.out.clone(),
        cameras: args.options.cameras.clone(),
        frames: None,
        overlays: vec![],
        merge_only: false,
        prepare_only: false,
        jobs: 1,
        settings: settings.clone(),
        temporal: args.temporal.settings()?,
        progress: false,
    };
    // Refuses a run directory holding another run's settings before anything reaches the farm.
    let open =
        open_run(&request).with_context(|| format!("submitting {}", args.shoot.display()))?;
    let absolute = |p: &PathBuf| {
        std::fs::canonicalize(p).with_context(|| format!("{}: cannot resolve", p.display()))
    };
    let program = match &args.facesolve {
        Some(p) => p.clone(),
        None => std::env::current_exe().context("the facesolve binary's path")?,
    };
    let shoot_name = word(&open.shoot.manifest.shoot.name);
    let spec = JobSpec {
        name: args
            .name
            .map(|n| word(&n))
            .unwrap_or_else(|| format!("facesolve-{shoot_name}")),
        program,
        shoot: absolute(&args.shoot)?,
        run: absolute(&args.out)?,
        // The temporal options change only the assembly, but every task may be the one that
        // assembles (the last chunk to finish, then the merge).
        solve_args: [args.options.to_args()?, args.temporal.to_args()].concat(),
        shoot_frames: open.shoot_frames,
        chunk: args.chunk,
        keyframe_interval: settings.keyframe_interval,
        engine: match args.engine {
            Engine::Slurm => EngineKind::Slurm,
            Engine::Opencue => EngineKind::Opencue,
        },
        slurm_options: args.slurm_option,
        python: args.python,
        show: args.show,
        shot: args.shot.map(|s| word(&s)).unwrap_or(shoot_name),
    };
    if let Some(note) = spec.warm_up_note() {
        eprintln!("note: {note}");
    }
    let ranges = farm::split(spec.shoot_frames.0, spec.shoot_frames.1, spec.chunk);
    let job = spec.job(&ranges, true);
    spec.write()?;
    let done = farm::submit(&spec, &job, args.dry_run)?;
    report(&spec, &job, &done);
    Ok(())
}

fn report(spec: &JobSpec, job: &farm::FarmJob, done: &farm::Submitted) {
    println!(
        "{} job {}: {} chunk task(s) ({}){}, merge",
        spec.engine.name(),
        job.name,
        job.chunks.len(),
        job.chunks
            .iter()
            .map(|c| format!("{}-{}", c.frames.0, c.frames.1))
            .collect::<Vec<_>>()
            .join(", "),
        if job.prepare.is_some() {
            ", after prepare"
        } else {
            ""
        }
    );
    for f in &done.files {
        println!("wrote {}", f.display());
    }
    match &done.output {
        None => {
            println!(
                "dry run; submit with `sh {}`, which runs:",
                done.script.display()
            );
            for c in &done.commands {
                println!("  {c}");
            }
        }
        Some(out) => print!("submitted: {out}"),
    }
}

fn print_status(run: &std::path::Path, s: &RunStatus) {
    let (a, b) = s.shoot_frames;
    println!(
        "{}: frames {a}-{b}: {} done, {} failed, {} missing{}{}",
        run.display(),
        s.done.len(),
        s.failed.len(),
        s.missing.len(),
        if s.broken.is_empty() {
            String::new()
        } else {
            format!(", {} unreadable", s.broken.len())
        },
        if s.merged {
            "; solved.json is merged"
        } else {
            "; solved.json not merged yet"
        }
    );
    for (f, reason) in &s.failed {
        println!("failed {f:04}: {reason}");
    }
    for (f, problem) in &s.broken {
        println!("unreadable {f:04}: {problem}");
    }
    if !s.missing.is_empty() {
        println!("missing: {}", farm::ranges_text(&s.missing));
    }
    if !s.submissions.is_empty() {
        println!("submissions: {}", s.submissions.join(", "));
    }
}

fn status(args: StatusArgs) -> anyhow::Result<()> {
    let spec = JobSpec::read(&args.run)?;
    let s = farm::status(&args.run, spec.shoot_frames)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print_status(&args.run, &s);
    }
    Ok(())
}

fn resubmit(args: ResubmitArgs) -> anyhow::Result<()> {
    let spec = JobSpec::read(&args.run)?;
    let s = farm::status(&args.run, spec.shoot_frames)?;
    if let Some((f, problem)) = s.broken.first() {
        bail!("frame {f} cannot be read ({problem}); delete the file and resubmit");
    }
    if s.missing.is_empty() && s.merged {
        println!(
            "{}: every frame is finished and solved.json is merged; nothing to submit",
            args.run.display()
        );
        return Ok(());
    }
    let ranges = farm::missing_chunks(spec.shoot_frames.0, spec.chunk, &s.missing);
    let job = spec.job(&ranges, true);
    let done = farm::submit(&spec, &job, args.dry_run)?;
    report(&spec, &job, &done);
    Ok(())
}
