//! # lidarseg-export
//!
//! The offline half of lidarseg. The binary `lidarseg-export` is a thin command line over
//! this library. Its modules, each using only those listed before it:
//!
//! - [`seed`]: the seed mixing every reproducible random stream is keyed by;
//! - [`synth`]: synthetic SemanticKITTI data; [`import`]: other datasets' scan files in the
//!   SemanticKITTI layout; [`holdout`]: labelled scans split by azimuth into a part to
//!   learn from and a part to score;
//! - [`stats`]: dataset statistics (pictures of scans are the runtime library's `render`);
//! - [`dataset`]: training samples and their background loader;
//! - [`model`]: the SalsaNext network; [`loss`]: its losses;
//! - [`run`]: what a training run is made of and leaves behind: its config, device, prepared
//!   inputs, run directory and checkpoints;
//! - [`eval`]: evaluation of models and runs, the way the runtime labels points;
//! - [`train`]: base training and the step loop every training stage shares;
//! - [`report`]: the tables and the plot of an experiment grid;
//! - [`fewshot`]: few-shot adaptation and the experiment grid;
//! - [`onnx`]: the ONNX writer; [`bundle`]: model bundles.

pub mod bundle;
pub mod dataset;
pub mod eval;
pub mod fewshot;
pub mod holdout;
pub mod import;
pub mod loss;
pub mod model;
pub mod onnx;
pub mod report;
pub mod run;
pub mod seed;
pub mod stats;
pub mod synth;
pub mod train;

#[cfg(test)]
mod test_support;
