//! # lidarseg-export
//!
//! The offline half of lidarseg: synthetic SemanticKITTI data ([`synth`]), dataset statistics
//! ([`stats`]; pictures of scans are the runtime library's `render`); training samples ([`dataset`]), the
//! SalsaNext network ([`model`]) and its losses ([`loss`]), base training ([`train`]), few-shot
//! adaptation ([`fewshot`]),
//! evaluation ([`eval`]), the ONNX writer ([`onnx`]) and model bundles ([`bundle`]). The binary `lidarseg-export` is a
//! thin command line over this library.

pub mod bundle;
pub mod dataset;
pub mod eval;
pub mod fewshot;
pub mod loss;
pub mod model;
pub mod onnx;
pub mod stats;
pub mod synth;
pub mod train;

#[cfg(test)]
mod test_support;
