//! # lidarseg-runtime
//!
//! The on-vehicle half of lidarseg, and the contract both halves share.
//!
//! Everything that the offline `lidarseg-export` and the on-vehicle `lidarseg` must agree on
//! lives here, once: sensor descriptions ([`sensor`]), the dataset's classes and label map
//! ([`classes`], [`labelmap`]), the SemanticKITTI file formats ([`scanfile`], [`dataset`]),
//! the range projection that turns a scan into the network's input ([`projection`]) and the
//! way per-pixel labels are turned back into per-point labels ([`unprojection`], [`knn`]).
//! Training and serving call the same code, so they agree by construction.

pub mod angle;
pub mod bundle;
pub mod class_table;
pub mod classes;
pub mod config;
pub mod dataset;
pub mod engine;
pub mod fork;
#[cfg(feature = "ipc")]
pub mod ipc;
pub mod knn;
pub mod labelmap;
pub mod metrics;
pub mod point;
pub mod projection;
pub mod realtime;
#[cfg(feature = "render")]
pub mod render;
pub mod runtime_config;
pub mod scanfile;
pub mod sensor;
#[cfg(feature = "ipc")]
pub mod serve;
pub mod stats;
pub mod street;
pub mod swap;
pub mod unprojection;

pub use point::Point;
