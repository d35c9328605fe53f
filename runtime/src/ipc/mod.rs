//! The iceoryx2 side of the contract: the `#[repr(C)]` wire types ([`wire`]), the services
//! with the settings both sides must open them with ([`services`]), and the two clients of
//! the runtime: the control client ([`control`]) and the vehicle side that publishes scans
//! and receives labels ([`vehicle`]).

pub mod control;
pub mod services;
pub mod vehicle;
pub mod wire;
