//! Model bundles on disk: the ONNX networks and the manifest that describes them, as export
//! writes them and the runtime verifies them. Nothing here runs a network.
//!
//! Opening a bundle is two steps with their own errors: [`verify::verify`] reads the
//! directory (through [`read`], which takes only regular files of bounded size) and checks the
//! manifest and every file's size and hash ([`verify::BundleError`]), here;
//! building the tract networks and checking them against the manifest is the engine's
//! ([`crate::engine::load`]).

pub mod error;
pub mod hash;
pub mod manifest;
pub mod read;
pub mod root;
pub mod signature;
pub mod verify;
