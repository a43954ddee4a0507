//! The `main()` set-up shared by facesolve's binaries (`facesolve`, `facesolve-synth`): logs to
//! stderr at the level the `-v` count asks for (`RUST_LOG` overrides it), and a failure prints
//! `error: ...` with its causes and exits with status 1. Not for library code, which only emits
//! `tracing` events.

use std::process::ExitCode;

use tracing_subscriber::EnvFilter;

/// The log filter for `-v` given `verbose` times: quiet but for `own_crate`'s info by default,
/// then info, debug and trace everywhere.
pub fn level(verbose: u8, own_crate: &str) -> String {
    match verbose {
        0 => format!("warn,{own_crate}=info"),
        1 => "info".into(),
        2 => "debug".into(),
        _ => "trace".into(),
    }
}

/// Installs the logger and runs `run`, mapping its result to the exit status.
pub fn run_main(
    verbose: u8,
    own_crate: &str,
    run: impl FnOnce() -> anyhow::Result<()>,
) -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| EnvFilter::new(level(verbose, own_crate))),
        )
        .with_writer(std::io::stderr)
        .init();
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
