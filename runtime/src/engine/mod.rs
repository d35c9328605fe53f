//! The inference engine: tract plans for backbone and head, built and warmed before serving
//! ([`network`]), their convolutions run by a kernel of our own where it applies
//! ([`direct_conv`]); a verified bundle's networks built and checked against its manifest
//! ([`load`]); a bundle's full report for a person ([`inspect`]); and the whole
//! scan-to-labels path around the networks ([`segmenter`]).

pub mod direct_conv;
pub mod inspect;
pub mod load;
pub mod network;
pub mod segmenter;
