//! Few-shot adaptation (the paper's Section III-C): the base model learns the novel classes
//! from a few labelled scans per class without forgetting the base classes.
//!
//! - [`base`]: the model adapted — a base training run, or a deployed bundle read back from its
//!   ONNX files and checked against tract's run of them;
//! - [`shots`]: which scans a run may learn from — n per novel class, drawn with a fixed seed
//!   from the training scans that contain the class, and written into the run;
//! - [`init`]: the fine-tuned model — the base model plus a novel head initialised the MiB way,
//!   so that at step 0 it predicts exactly what the base model predicts.
//!
//! - [`method`]: the methods compared (ours, LwF, GFSS, GFSS-dyn, ours-head) and the loss
//!   ablation, each a combination of losses and of what trains;
//! - [`finetune`]: one adaptation run, into a run directory that `export` and `eval` read,
//!   its steps those of [`crate::train::steps`];
//! - [`reproduce`]: the grid of methods and shot counts, written up by [`crate::report`].
//!
//! The losses are in [`crate::loss::fewshot`]; the schedule in [`config`].

pub mod base;
pub mod config;
pub mod finetune;
pub mod init;
pub mod method;
pub mod reproduce;
pub mod shots;
