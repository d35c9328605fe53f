//! Serving: the runtime's settings ([`config`]), the hot path that turns one scan message into
//! one labels message ([`hot_path`]), the control requests answered between scans
//! ([`control`]), and the [`server`] that owns the iceoryx2 ports and runs the loop.
//!
//! Only [`hot_path`] is time-critical: everything it needs is allocated when the server is
//! built, and everything slow (verifying and building a new model) happens on the swap
//! loader's thread.

pub mod config;
pub mod control;
pub mod hot_path;
pub mod server;
