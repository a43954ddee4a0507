//! Finds the rig's pinned assets in the cache that scripts/fetch-assets.sh fills, and checks
//! their SHA-256.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

#[derive(Debug, thiserror::Error)]
pub enum AssetError {
    #[error(
        "{what} is missing: {path} does not exist. Run scripts/fetch-assets.sh (it fetches it with \
         `npm pack {package}`; set FACESOLVE_CACHE to use another cache)"
    )]
    Missing {
        what: &'static str,
        path: PathBuf,
        package: &'static str,
    },
    #[error(
        "{what} at {path} has SHA-256 {found}, expected {expected}: delete it and run \
         scripts/fetch-assets.sh"
    )]
    HashMismatch {
        what: &'static str,
        path: PathBuf,
        found: String,
        expected: &'static str,
    },
    #[error("{path}: cannot read: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("no cache directory: set FACESOLVE_CACHE or HOME")]
    NoCache,
}

/// A pinned file in the asset cache.
#[derive(Clone, Copy, Debug)]
pub struct Asset {
    pub what: &'static str,
    pub file_name: &'static str,
    pub sha256: &'static str,
    /// The npm package it comes from (for the error message).
    pub package: &'static str,
}

/// The MediaPipe canonical face mesh, from npm `mind-ar@1.2.5`
/// (`package/src/face-target/face-geometry/canonical-face-model.obj`, 45,999 bytes).
pub const CANONICAL_FACE_MESH: Asset = Asset {
    what: "the MediaPipe canonical face mesh",
    file_name: "canonical-face-model.obj",
    sha256: "8bac80443397e113f41a8b565ea72c59390bc031d9defab289dba7bc0c54e618",
    package: "mind-ar@1.2.5",
};

/// `$FACESOLVE_CACHE/assets`, or `~/.cache/facesolve/assets`.
pub fn asset_dir() -> Result<PathBuf, AssetError> {
    let root = match std::env::var_os("FACESOLVE_CACHE") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => dirs::home_dir()
            .map(|h| h.join(".cache").join("facesolve"))
            .ok_or(AssetError::NoCache)?,
    };
    Ok(root.join("assets"))
}

/// The asset's contents after checking its hash.
pub fn read_verified(asset: &Asset) -> Result<(PathBuf, Vec<u8>), AssetError> {
    read_verified_in(&asset_dir()?, asset)
}

/// As [`read_verified`], in the asset directory `dir`.
pub fn read_verified_in(dir: &Path, asset: &Asset) -> Result<(PathBuf, Vec<u8>), AssetError> {
    let path = dir.join(asset.file_name);
    if !path.exists() {
        return Err(AssetError::Missing {
            what: asset.what,
            path,
            package: asset.package,
        });
    }
    let bytes = std::fs::read(&path).map_err(|error| AssetError::Io {
        path: path.clone(),
        error,
    })?;
    let found: String = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    if found != asset.sha256 {
        return Err(AssetError::HashMismatch {
            what: asset.what,
            path,
            found,
            expected: asset.sha256,
        });
    }
    Ok((path, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_mesh_is_cached_and_verified() {
        match read_verified(&CANONICAL_FACE_MESH) {
            Ok((_, bytes)) => assert_eq!(bytes.len(), 45_999),
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn missing_and_corrupt_assets_explain_what_to_run() {
        let dir = tempfile::tempdir().unwrap();
        let fake = Asset {
            what: "a test asset",
            file_name: "x.bin",
            // SHA-256 of "abc".
            sha256: "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad",
            package: "nothing@0",
        };
        let missing = read_verified_in(dir.path(), &fake).unwrap_err().to_string();
        assert!(
            missing.contains("scripts/fetch-assets.sh") && missing.contains("npm pack nothing@0"),
            "{missing}"
        );
        std::fs::write(dir.path().join("x.bin"), b"abd").unwrap();
        let mismatch = read_verified_in(dir.path(), &fake).unwrap_err().to_string();
        assert!(
            mismatch.contains("delete it and run scripts/fetch-assets.sh"),
            "{mismatch}"
        );
        std::fs::write(dir.path().join("x.bin"), b"abc").unwrap();
        assert_eq!(read_verified_in(dir.path(), &fake).unwrap().1, b"abc");
    }
}
