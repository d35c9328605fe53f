//! Few-shot adaptation (the paper's Section III-C): the base model learns the novel classes
//! from a few labelled scans per class without forgetting the base classes.
//!
//! - [`shots`]: which scans a run may learn from — n per novel class, drawn with a fixed seed
//!   from the training scans that contain the class, and written into the run;
//! - [`init`]: the fine-tuned model — the base model plus a novel head initialised the MiB way,
//!   so that at step 0 it predicts exactly what the base model predicts.
//!
//! The losses are in [`crate::loss::fewshot`].

pub mod init;
pub mod shots;
