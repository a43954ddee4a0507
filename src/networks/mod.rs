//! The deep energies' networks: model store, tract execution, exact forward-mode JVPs; the
//! detector, crops, landmark wrappers and plate optical flow around them.
//! See docs/architecture.md (networks row) and docs/conventions.md (sections "Network inputs",
//! "Crops and landmarks").

pub mod crop;
pub mod detector;
pub mod engine;
pub mod flow;
pub mod jvp;
pub mod landmarks;
pub mod native;
pub mod reference;
pub mod store;
pub mod tensor;

pub use engine::{Network, NetworkError, OnnxModel, ndarray};
pub use jvp::{Jvp, JvpCheck, JvpModel, check_jvp, check_jvp_with, test_tangents};
pub use native::{EngineKind, Kernels, NativeNetwork, OpTime};
pub use store::{ModelId, ModelStore, StoreError};
