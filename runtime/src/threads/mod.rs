//! The serving process's threads: the two-way fork-join that lets the hot path use a second
//! core without spawning ([`fork`]), and the real-time placement of the serving thread
//! ([`realtime`]).

pub mod fork;
pub mod realtime;
