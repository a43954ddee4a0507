use clap::Parser;
use tracing_subscriber::EnvFilter;

mod cli;

fn main() -> std::process::ExitCode {
    let args = cli::Cli::parse();
    let level = match args.verbose {
        0 => "warn,facesolve=info",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(level)),
        )
        .with_writer(std::io::stderr)
        .init();
    match cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
