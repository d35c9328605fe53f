//! [`BundleError`]: why a bundle was refused, naming the bundle, the file or key, and what
//! was expected. Reading ([`super::read`]), the signature check and verification
//! ([`super::verify`]) all refuse with it.

use std::path::{Path, PathBuf};

use crate::config::InvalidValue;

use super::manifest::MANIFEST_FILE;
use super::signature::SignatureError;

/// Why a bundle was refused.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    /// A file of the bundle could not be read.
    #[error("bundle {bundle}: cannot read {file}: {source}")]
    Read {
        /// The bundle directory.
        bundle: PathBuf,
        /// The file.
        file: String,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The manifest is not valid TOML for the manifest schema.
    #[error("bundle {bundle}: {message}")]
    Manifest {
        /// The bundle directory.
        bundle: PathBuf,
        /// What the parser found, naming the key.
        message: String,
    },
    /// The manifest's format version is not one this runtime reads.
    #[error(
        "bundle {bundle}: manifest format_version {found} is not supported (this runtime reads {supported})"
    )]
    UnknownFormat {
        /// The bundle directory.
        bundle: PathBuf,
        /// The version found.
        found: i64,
        /// The version this runtime reads.
        supported: u32,
    },
    /// A manifest value is impossible.
    #[error("bundle {bundle}: manifest key `{key}`: {reason}")]
    Invalid {
        /// The bundle directory.
        bundle: PathBuf,
        /// The key.
        key: String,
        /// Why.
        reason: String,
    },
    /// The directory has no manifest: it is not a bundle.
    #[error("bundle {bundle}: there is no {MANIFEST_FILE}: not a bundle directory")]
    NoManifest {
        /// The directory.
        bundle: PathBuf,
    },
    /// A file listed by the manifest is missing.
    #[error("bundle {bundle}: {file} is listed in the manifest but missing")]
    MissingFile {
        /// The bundle directory.
        bundle: PathBuf,
        /// The file.
        file: String,
    },
    /// A path the manifest lists is not a regular file (a FIFO, device, link, directory).
    #[error("bundle {bundle}: {file} is {kind}, not a regular file")]
    NotAFile {
        /// The bundle directory.
        bundle: PathBuf,
        /// The file.
        file: String,
        /// What it is instead.
        kind: &'static str,
    },
    /// A file is larger than the runtime accepts.
    #[error("bundle {bundle}: {file} has {bytes} bytes, more than the limit of {limit}")]
    TooLarge {
        /// The bundle directory.
        bundle: PathBuf,
        /// The file.
        file: String,
        /// Its size (or the bytes read before stopping).
        bytes: u64,
        /// The limit.
        limit: u64,
    },
    /// A file's size differs from the size the manifest lists.
    #[error("bundle {bundle}: {file} has {bytes} bytes, the manifest lists {listed}")]
    SizeMismatch {
        /// The bundle directory.
        bundle: PathBuf,
        /// The file.
        file: String,
        /// The size in the manifest.
        listed: u64,
        /// The file's size.
        bytes: u64,
    },
    /// A file changed size while it was read (it is being written).
    #[error(
        "bundle {bundle}: {file} had {before} bytes but {read} were read: it changed while it was read"
    )]
    Changed {
        /// The bundle directory.
        bundle: PathBuf,
        /// The file.
        file: String,
        /// Its size when opened.
        before: u64,
        /// Bytes read.
        read: u64,
    },
    /// The signature check refused the bundle.
    #[error("bundle {bundle}: {source}")]
    Signature {
        /// The bundle directory.
        bundle: PathBuf,
        /// Why.
        source: SignatureError,
    },
    /// A file's content differs from the hash the manifest lists.
    #[error("bundle {bundle}: {file} has sha256 {actual}, the manifest lists {expected}")]
    HashMismatch {
        /// The bundle directory.
        bundle: PathBuf,
        /// The file.
        file: String,
        /// The hash in the manifest.
        expected: String,
        /// The hash of the file.
        actual: String,
    },
}

impl BundleError {
    /// An [`BundleError::Invalid`] for bundle `bundle` from a manifest check's `e`.
    pub(crate) fn invalid(bundle: &Path, e: InvalidValue) -> Self {
        Self::Invalid {
            bundle: bundle.to_path_buf(),
            key: e.key,
            reason: e.reason,
        }
    }
}
