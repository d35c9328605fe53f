//! Training: the base stage of the paper (weighted CE + Lovasz-softmax) with burn
//! ([`base`]), the step loop it shares with few-shot adaptation ([`steps`]), data-parallel
//! steps ([`replicas`]), batches as tensors ([`tensors`]) and why training stops
//! ([`error`]). What a run is made of and leaves behind (its config, device, prepared inputs,
//! directory and checkpoints) is in [`crate::run`]; how a model is scored, in
//! [`crate::eval`].

pub mod base;
pub mod error;
pub mod replicas;
pub mod steps;
pub mod tensors;
