//! Training and evaluation samples from a dataset in the SemanticKITTI layout, made with the
//! runtime library's projection so training sees exactly what serving will.

pub mod augment;
pub mod focus;
pub mod loader;
pub mod normalization;
pub mod perturb;
pub mod remission;
pub mod sample;
