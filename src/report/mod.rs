//! Errors of a solved head track against a reference matchmove (docs/report.md).
//!
//! `track` reads Nuke `.chan` and the synthetic `matchmove.json` into a [`Track`], `compare`
//! measures per-frame errors in the reference camera's frame, `stats` summarises them, `output`
//! writes the JSON report and the Markdown table, `page` the self-contained `report.html`
//! (`html`: page scaffolding and atomic writes; `run`: a solve run's frame records and
//! overlays), `plot` and `heatmap` draw every figure through plotters (SVG or PNG), and
//! `calibration` is the calibration validation report of `facesolve calib report`.

pub mod calibration;
pub mod compare;
pub mod heatmap;
pub mod html;
pub mod output;
pub mod page;
pub mod plot;
pub mod run;
pub mod stats;
pub mod track;

use std::path::PathBuf;

pub use compare::{Alignment, CompareOptions, Comparison, FrameError, compare};
pub use stats::Summary;
pub use track::{RotationOrder, Track, TrackFrame};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: cannot write: {message}")]
    Write { path: PathBuf, message: String },
    #[error("{path}: line {line}: {message}")]
    Line {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{0}")]
    Compare(String),
    #[error("{0}")]
    Check(String),
}
