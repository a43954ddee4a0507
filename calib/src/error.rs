use std::path::PathBuf;

/// Every failure in this crate names what was being read and what was expected there.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// A camera file that cannot be parsed or does not describe a valid camera.
    #[error("{path}:{line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A lens-model name that is not one of the supported mrcal models.
    #[error("unknown lens model '{0}'")]
    UnknownLensModel(String),
    /// Intrinsics whose count does not match the lens model.
    #[error("lens model {model} takes {expected} intrinsics, got {got}")]
    IntrinsicsCount {
        model: String,
        expected: usize,
        got: usize,
    },
    #[error("{0}")]
    Invalid(String),
}
