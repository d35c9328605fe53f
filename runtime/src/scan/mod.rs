//! Scans as they arrive and as they lie on disk: the LiDAR [`point`], the [`sensor`] that
//! produced it, the SemanticKITTI `.bin` / `.label` formats ([`file`]) and the dataset
//! layout of sequences and frames ([`dataset`]).

pub mod dataset;
pub mod file;
pub mod point;
pub mod sensor;
