//! What `lidarseg inspect` reports about a bundle directory: the manifest and the state of
//! every file, gathered without stopping at the first problem, so one look shows all of
//! them (unlike [`verify`](crate::bundle::verify::verify), which refuses at the first).

use std::path::Path;

use super::load::{OpenError, open_full};
use crate::bundle::hash::sha256_hex;
use crate::bundle::manifest::{BundleKind, MANIFEST_FILE, Manifest};
use crate::bundle::read::{DEFAULT_MAX_FILE_BYTES, MAX_MANIFEST_BYTES, read_file};
use crate::bundle::verify::{BundleError, parse_manifest};

/// The state of one file the manifest lists.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FileStatus {
    /// Present, and its sha256 is the listed one.
    Ok,
    /// Not in the directory.
    Missing,
    /// Present with another sha256.
    Mismatch {
        /// The sha256 of the file.
        actual: String,
    },
    /// Present but unreadable.
    Unreadable(String),
}

/// One listed file and its state.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileReport {
    /// File name inside the bundle.
    pub name: String,
    /// The sha256 the manifest lists.
    pub expected: String,
    /// What was found.
    pub status: FileStatus,
}

/// Everything known about a bundle directory.
#[derive(Debug)]
pub struct Inspection {
    /// The manifest, if it parsed and validated.
    pub manifest: Result<Manifest, BundleError>,
    /// The listed files (empty when the manifest did not parse).
    pub files: Vec<FileReport>,
    /// The result of verifying and loading the networks with tract (`None` when the manifest
    /// or a file already failed, or for a head-only bundle, whose head needs a backbone).
    pub load: Option<Result<(), OpenError>>,
}

impl Inspection {
    /// True when the bundle can be served (or, for a head-only bundle, swapped in).
    pub fn is_sound(&self) -> bool {
        self.manifest.is_ok()
            && self.files.iter().all(|f| f.status == FileStatus::Ok)
            && !matches!(self.load, Some(Err(_)))
    }
}

/// Inspects the bundle at `dir`, loading its networks when everything else is sound.
pub fn inspect(dir: &Path) -> Inspection {
    let manifest = read_file(dir, MANIFEST_FILE, MAX_MANIFEST_BYTES, None)
        .and_then(|bytes| {
            String::from_utf8(bytes).map_err(|e| BundleError::Manifest {
                bundle: dir.to_path_buf(),
                message: format!("not UTF-8: {e}"),
            })
        })
        .and_then(|text| parse_manifest(dir, &text));
    let files: Vec<FileReport> = manifest
        .as_ref()
        .map(|m| {
            m.files
                .iter()
                .map(|(name, expected)| FileReport {
                    name: name.clone(),
                    expected: expected.clone(),
                    status: file_status(dir, name, expected, m.sizes.get(name).copied()),
                })
                .collect()
        })
        .unwrap_or_default();
    let files_ok = files.iter().all(|f| f.status == FileStatus::Ok);
    let load = match &manifest {
        Ok(m) if files_ok && m.bundle.kind == BundleKind::Full => {
            Some(open_full(dir, 1).map(|_| ()))
        }
        _ => None,
    };
    Inspection {
        manifest,
        files,
        load,
    }
}

/// The state of `name` in bundle `dir`, read as [`verify`](crate::bundle::verify::verify)
/// reads it (regular files of bounded size only).
fn file_status(dir: &Path, name: &str, expected: &str, size: Option<u64>) -> FileStatus {
    match read_file(dir, name, DEFAULT_MAX_FILE_BYTES, size) {
        Ok(bytes) => {
            let actual = sha256_hex(&bytes);
            if actual == expected {
                FileStatus::Ok
            } else {
                FileStatus::Mismatch { actual }
            }
        }
        Err(BundleError::MissingFile { .. }) => FileStatus::Missing,
        Err(e) => FileStatus::Unreadable(e.to_string()),
    }
}
