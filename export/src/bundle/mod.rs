//! Model bundles as export writes them: the trained model's two ONNX graphs and the
//! manifest the runtime verifies ([`build`]), written as one directory atomically
//! ([`write`]), from a training run's latest checkpoint ([`run`]).

pub mod build;
pub mod run;
pub mod write;
