//! Scans as they arrive and as they lie on disk: the LiDAR [`point`], the [`sensor`] that
//! produced it, the SemanticKITTI `.bin` / `.label` formats ([`file`]), the dataset
//! layout of sequences and frames ([`dataset`]) and predictions in the benchmark's layout
//! ([`predictions`]).

pub mod dataset;
pub mod file;
pub mod point;
pub mod predictions;
pub mod sensor;
