//! Model bundles as export writes them: the trained model's two ONNX graphs and the
//! manifest the runtime verifies ([`build`]), written as one directory atomically
//! ([`write`]), from a training run's latest checkpoint ([`run`]), and deployed into a
//! running runtime's bundle root ([`deploy`]); key pairs and signatures ([`sign`]); a
//! bundle written again by today's writer from its own files ([`upgrade`]).

pub mod build;
pub mod deploy;
pub mod run;
pub mod sign;
pub mod upgrade;
pub mod write;
