//! The deep energies' networks: model store, tract execution, exact forward-mode JVPs, the
//! detector and its crop, landmark networks, and plate optical flow.
//! See docs/architecture.md (networks row) and docs/conventions.md (sections "Network inputs"
//! and "Crops and landmarks").

pub mod blazeface;
pub mod crop;
pub mod detector;
pub mod engine;
pub mod facemesh;
pub mod flow;
pub mod jvp;
pub mod landmarks;
pub mod reference;
pub mod store;

pub use engine::{Network, NetworkError, OnnxModel, ndarray};
pub use jvp::{Jvp, JvpCheck, JvpModel, check_jvp, check_jvp_with, test_tangents};
pub use store::{ModelId, ModelStore, StoreError};
