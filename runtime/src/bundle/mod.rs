//! Model bundles: the ONNX networks and the manifest that describes them, as export writes
//! them and the runtime verifies and loads them.
//!
//! Opening a bundle is two steps with their own errors: [`verify::verify`] reads the
//! directory and checks the manifest and every file's hash ([`verify::BundleError`]);
//! [`load::load_full`] / [`load::load_head`] build the tract networks and check them against
//! the manifest ([`load::LoadError`]). [`open_full`] does both.

use std::path::Path;

pub mod hash;
pub mod inspect;
pub mod load;
pub mod manifest;
pub mod root;
pub mod verify;

/// Why [`open_full`] refused a bundle.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The directory, manifest or file hashes are wrong.
    #[error(transparent)]
    Verify(#[from] verify::BundleError),
    /// The networks do not load or disagree with the manifest.
    #[error(transparent)]
    Load(#[from] load::LoadError),
}

/// Verifies the full bundle at `dir` and loads its networks for `threads` threads.
pub fn open_full(dir: &Path, threads: usize) -> Result<load::LoadedBundle, OpenError> {
    let verified = verify::verify(dir)?;
    Ok(load::load_full(&verified, threads)?)
}
