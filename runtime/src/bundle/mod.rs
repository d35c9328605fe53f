//! Model bundles on disk: the ONNX networks and the manifest that describes them, as export
//! writes them and the runtime verifies them. Nothing here runs a network.
//!
//! Opening a bundle is two steps with their own errors: [`verify::verify`] reads the
//! directory and checks the manifest and every file's hash ([`verify::BundleError`]), here;
//! building the tract networks and checking them against the manifest is the engine's
//! ([`crate::engine::load`]).

pub mod hash;
pub mod manifest;
pub mod root;
pub mod verify;
