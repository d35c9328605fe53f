//! Training: the base stage of the paper (weighted CE + Lovasz-softmax) with burn, run
//! directories with resumable checkpoints, and evaluation of the trained model.

pub mod base;
pub mod checkpoint;
pub mod config;
pub mod device;
pub mod evaluate;
pub mod predict;
pub mod replicas;
pub mod tensors;
