//! The iceoryx2 side of the contract: the `#[repr(C)]` wire types ([`wire`]) and the
//! services with the settings both sides must open them with ([`services`]).

pub mod control;
pub mod services;
pub mod vehicle;
pub mod wire;
