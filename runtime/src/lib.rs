//! # lidarseg-runtime
//!
//! The on-vehicle half of lidarseg, and the contract both halves share, in layers; each
//! folder imports only from the ones listed before it:
//!
//! 1. leaves: typed config files and their errors ([`config`]), atomic file writes ([`fs`]),
//!    the serving process's heap policy ([`heap`]), allocation-free latency histograms
//!    ([`stats`]);
//! 2. [`threads`]: the fork-join helper of the hot path and real-time thread placement;
//! 3. the contract both programs must agree on: the dataset's classes, label map and output
//!    channels ([`classes`]); points, sensors, scan files and the dataset layout ([`scan`]);
//!    the range projection that turns a scan into the network's input and the way labels
//!    go back to points ([`projection`]);
//! 4. [`bundle`]: the model bundle on disk — manifest, hashes, verification, the bundle
//!    root — without any inference code;
//! 5. [`ipc`] (feature `ipc`): the iceoryx2 side of the contract — every `#[repr(C)]` wire
//!    type, the services and their settings, the control client and the vehicle side;
//! 6. [`engine`]: tract networks, bundle loading and the scan-to-labels [`engine::segmenter`];
//! 7. [`swap`]: a new model verified and built off the serving thread and swapped in between
//!    two scans;
//! 8. [`serve`] (feature `ipc`): the runtime's config, the hot path, control between scans and
//!    the server that runs the loop;
//! 9. [`tools`] (feature `tools`): offline helpers — IoU metrics, pictures, a synthetic
//!    street for benchmarks.
//!
//! Training and serving call the same contract code, so they agree by construction.

pub mod config;
pub mod fs;
pub mod heap;
pub mod stats;

pub mod threads;

pub mod classes;
pub mod projection;
pub mod scan;

pub mod bundle;

#[cfg(feature = "ipc")]
pub mod ipc;

pub mod engine;

pub mod swap;

#[cfg(feature = "ipc")]
pub mod serve;

#[cfg(feature = "tools")]
pub mod tools;

pub use scan::point::Point;
