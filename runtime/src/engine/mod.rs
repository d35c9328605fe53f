//! The inference engine: tract plans for backbone and head, built and warmed before serving
//! ([`network`]); a verified bundle's networks built and checked against its manifest
//! ([`load`]); a bundle's full report for a person ([`inspect`]); and the whole
//! scan-to-labels path around the networks ([`segmenter`]).

pub mod inspect;
pub mod load;
pub mod network;
pub mod segmenter;
