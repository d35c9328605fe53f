//! The vehicle side, for trying the runtime without a vehicle: `replay` drives a dataset
//! sequence through a running runtime in real time, `demo` does the whole system in one
//! command (with `--adapt`, adapting the served model live: [`adapt`]), and both print what
//! they saw ([`report`]); `soak` serves for an hour with swaps and watches for growth
//! ([`soak`]).

pub mod adapt;
pub mod demo;
pub mod drive;
pub mod replay;
pub mod report;
pub mod scans;
pub mod soak;
