use clap::Parser;

mod cli;

fn main() -> std::process::ExitCode {
    let args = cli::Cli::parse();
    facesolve::logging::run_main(args.verbose, "facesolve", || cli::run(args))
}
