//! Serving: the runtime's settings ([`config`]), the hot path that turns one scan message into
//! one labels message ([`hot_path`]) and its sequence accounting ([`sequence`]), the control
//! requests answered between scans
//! ([`control`]), the health assessed on every tick ([`health`]), and the [`server`] that owns the iceoryx2 ports and runs the loop.
//!
//! Only [`hot_path`] is time-critical: everything it needs is allocated when the server is
//! built, and everything slow (verifying and building a new model) happens on the swap
//! loader's thread.

pub mod config;
pub mod control;
pub mod health;
pub mod hot_path;
pub mod sequence;
pub mod server;
