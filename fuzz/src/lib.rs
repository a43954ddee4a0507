//! What the fuzz targets share: readers that take a path get the input written to a scratch
//! file first (one directory per process, in the system's temporary directory).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// This process's scratch directory.
pub fn scratch_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("facesolve-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("a scratch directory");
        d
    })
}

/// Writes `data` to `name` in the scratch directory and returns its path.
pub fn scratch(name: &str, data: &[u8]) -> PathBuf {
    let p = scratch_dir().join(name);
    std::fs::write(&p, data).expect("the scratch file is written");
    p
}

/// Splits a fuzz input into up to `n` parts at NUL bytes (the seeds join files so), padding with
/// empty parts.
pub fn parts(data: &[u8], n: usize) -> Vec<&[u8]> {
    let mut v: Vec<&[u8]> = data.splitn(n, |&b| b == 0).collect();
    v.resize(n, &[]);
    v
}
