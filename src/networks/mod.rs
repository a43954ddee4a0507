//! The deep energies' networks: model store, tract execution, exact forward-mode JVPs.
//! See docs/architecture.md (networks row) and docs/conventions.md (section "Network inputs").

pub mod blazeface;
pub mod engine;
pub mod facemesh;
pub mod jvp;
pub mod reference;
pub mod store;

pub use engine::{Network, NetworkError, OnnxModel, ndarray};
pub use jvp::{Jvp, JvpCheck, JvpModel, check_jvp, check_jvp_with, test_tangents};
pub use store::{ModelId, ModelStore, StoreError};
