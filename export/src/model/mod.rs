//! The segmentation network: SalsaNext's topology (context blocks, dilated residual encoder with
//! average-pool downsampling, pixel-shuffle decoder with skips, no uncertainty part) in burn.
//!
//! burn 0.22 models carry no backend type parameter: the backend is chosen by the [`Device`]
//! the model is created on (`Device::flex()` for the CPU, `Device::flex().autodiff()` to train,
//! a GPU device behind a cargo feature), so the same code runs on every backend.
//!
//! The model is split where the bundle splits it: [`Backbone`] (`backbone.onnx`) and
//! concatenated 1x1 [`Head`]s (`head.onnx`), see [`SegmentationModel`].
//!
//! [`Device`]: burn::tensor::Device

pub mod blocks;
pub mod config;
pub mod conv;
pub mod dropout;
pub mod flops;
pub mod salsanext;

pub use blocks::{BN_EPSILON, BN_MOMENTUM, LEAKY_RELU_SLOPE};
pub use config::{ModelConfig, ModelConfigError, PRESETS};
pub use flops::{StageCost, stage_costs};
pub use salsanext::{Backbone, Head, ModelError, SegmentationModel, Tail};
