//! The inference engine: tract plans for backbone and head, built and warmed before serving
//! ([`network`]), and the whole scan-to-labels path around them ([`segmenter`]).

pub mod network;
pub mod segmenter;
