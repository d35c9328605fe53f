//! The runtime's own commands: `serve` a bundle, ask a running runtime (`status`, `load`,
//! `rollback`), `inspect` a bundle, `project` a scan to check a sensor config.

pub mod control;
pub mod inspect;
pub mod project;
pub mod serve;
