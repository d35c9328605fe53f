//! The inference engine: tract plans for backbone and head, built and warmed before serving.

pub mod network;
