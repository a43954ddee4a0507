//! What the CLI test files share: running the `facesolve` binary as a user runs it, and
//! temporary directories that are removed when dropped. Each test file uses a part of it.
#![allow(dead_code)]

use std::ffi::OsStr;
use std::process::{Command, Output};

/// The `facesolve` binary Cargo built for these tests.
pub fn command() -> Command {
    Command::new(env!("CARGO_BIN_EXE_facesolve"))
}

/// Runs `facesolve ARGS` to completion, output captured.
pub fn output<I, S>(args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    command()
        .args(args)
        .output()
        .expect("the facesolve binary runs")
}

/// Runs `facesolve ARGS`: whether it succeeded, its stdout and its stderr.
pub fn facesolve(args: &[&str]) -> (bool, String, String) {
    let out = output(args);
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs `facesolve ARGS`, which must succeed; its stdout.
pub fn ok(args: &[&str]) -> String {
    let (success, stdout, stderr) = facesolve(args);
    assert!(success, "facesolve {args:?} failed:\n{stderr}");
    stdout
}

/// Runs `facesolve ARGS`, which must fail without a panic; its stderr.
pub fn fails(args: &[&str]) -> String {
    let (success, _, stderr) = facesolve(args);
    assert!(!success, "facesolve {args:?} should fail");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

/// A fresh temporary directory, removed with everything in it when the guard drops.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("a temporary directory")
}
