//! Offline helpers that are not part of serving: point-wise IoU ([`metrics`]), pictures of
//! labelled scans ([`render`]) and a synthetic street for benchmarks ([`street`]). Behind the
//! `tools` feature, which the `lidarseg` binary and the export tool turn on; a vehicle
//! process that links only the serving library does without them.

pub mod metrics;
pub mod render;
pub mod street;
