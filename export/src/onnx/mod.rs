//! Writing our networks as ONNX, the format the runtime loads with tract.
//!
//! No Rust training framework writes ONNX itself, so export builds the graph from the
//! trained weights with the prost-generated ONNX types that tract reads. The served graph
//! ends in logits: no Softmax (argmax does not need it, and tract's Softmax over
//! 20 x 64 x 2048 costs ~300 ms).

pub mod graph;
pub mod model;
pub mod read;
#[cfg(test)]
mod reference;
#[cfg(test)]
mod tests;
