//! Pretrained networks and what runs around them (see docs/architecture.md, networks row).

pub mod crop;
pub mod detector;
pub mod flow;
pub mod landmarks;
pub mod tensor;
