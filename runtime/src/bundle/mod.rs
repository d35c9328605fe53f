//! Model bundles: the ONNX networks and the manifest that describes them, as export writes
//! them and the runtime verifies them.

pub mod hash;
pub mod manifest;
pub mod verify;
