//! Reading and verifying a bundle directory before anything from it is served.
//!
//! A bundle is refused, with the reason, when its manifest is unreadable, of an unknown
//! format version, has unknown keys or impossible values; when a file is missing, unlisted
//! or its sha256 differs; when a network does not load or its shapes disagree with the
//! manifest or the sensor; when the head's outputs disagree with the class table. File bytes
//! are hashed and loaded from the same read, so what is verified is what is served.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::config::{InvalidValue, parse_toml};
use crate::projection::{CHANNEL_NAMES, CHANNELS};

use super::hash::sha256_hex;
use super::manifest::{BundleKind, FORMAT_VERSION, MANIFEST_FILE, Manifest, NetworkSpec};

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
    /// A file listed by the manifest is missing.
    #[error("bundle {bundle}: {file} is listed in the manifest but missing")]
    MissingFile {
        /// The bundle directory.
        bundle: PathBuf,
        /// The file.
        file: String,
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
    fn invalid(bundle: &Path, e: InvalidValue) -> Self {
        Self::Invalid {
            bundle: bundle.to_path_buf(),
            key: e.key,
            reason: e.reason,
        }
    }
}

/// A bundle whose manifest is valid and whose files match their hashes, with the bytes of
/// its networks as read and hashed.
#[derive(Debug, Clone)]
pub struct VerifiedBundle {
    /// The bundle directory.
    pub dir: PathBuf,
    /// The manifest.
    pub manifest: Manifest,
    /// The backbone's ONNX bytes (full bundles).
    pub backbone: Option<Vec<u8>>,
    /// The head's ONNX bytes.
    pub head: Vec<u8>,
}

#[derive(Deserialize)]
struct FormatOnly {
    format_version: i64,
}

fn check_name(file: &str, key: &str) -> Result<(), InvalidValue> {
    let plain = !file.is_empty()
        && file != "."
        && file != ".."
        && !file.contains(['/', '\\'])
        && file != MANIFEST_FILE;
    if plain {
        Ok(())
    } else {
        Err(InvalidValue::new(
            key,
            format!("`{file}` must be a plain file name inside the bundle, not the manifest"),
        ))
    }
}

fn check_shape(spec: &NetworkSpec, key: &str) -> Result<(), InvalidValue> {
    for (which, shape) in [
        ("input_shape", &spec.input_shape),
        ("output_shape", &spec.output_shape),
    ] {
        if shape.len() != 4 || shape[0] != 1 || shape.contains(&0) {
            return Err(InvalidValue::new(
                format!("{key}.{which}"),
                format!("{shape:?} must be [1, channels, height, width] with no zero"),
            ));
        }
    }
    Ok(())
}

impl Manifest {
    /// Checks every value the schema alone cannot: the sensor, the input channels, the
    /// class table, the network shapes against the sensor and each other, the file names.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        self.validate_inputs()?;
        self.validate_head()?;
        self.validate_backbone()?;
        self.validate_files()
    }

    /// The format version, the sensor, the input channels and their normalisation, the
    /// class table.
    fn validate_inputs(&self) -> Result<(), InvalidValue> {
        if self.format_version != FORMAT_VERSION {
            return Err(InvalidValue::new(
                "format_version",
                format!("{} is not {FORMAT_VERSION}", self.format_version),
            ));
        }
        self.sensor
            .validate()
            .map_err(|e| InvalidValue::new(format!("sensor.{}", e.key), e.reason))?;
        if self.input.channels != CHANNEL_NAMES {
            return Err(InvalidValue::new(
                "input.channels",
                format!("{:?} must be {CHANNEL_NAMES:?}", self.input.channels),
            ));
        }
        self.input
            .normalization
            .validate()
            .map_err(|e| InvalidValue::new(format!("input.{}", e.key), e.reason))?;
        self.classes.validate()?;
        Ok(())
    }

    /// The head: its file name, and logits with one channel per class at the sensor's image
    /// size.
    fn validate_head(&self) -> Result<(), InvalidValue> {
        let image = self.sensor.image;
        check_name(&self.head.file, "head.file")?;
        check_shape(&self.head, "head")?;
        let logits = &self.head.output_shape;
        if logits[1] != self.classes.len() {
            return Err(InvalidValue::new(
                "head.output_shape",
                format!(
                    "{logits:?} has {} channels but the class table lists {} classes",
                    logits[1],
                    self.classes.len()
                ),
            ));
        }
        if logits[2..] != [image.height, image.width] || self.head.input_shape[2..] != logits[2..] {
            return Err(InvalidValue::new(
                "head.output_shape",
                format!(
                    "input {:?} and output {logits:?} must both be {}x{}, the sensor's image",
                    self.head.input_shape, image.height, image.width
                ),
            ));
        }
        Ok(())
    }

    /// The backbone: present exactly in a full bundle, taking the sensor's image and giving
    /// the head's input, in a file of its own.
    fn validate_backbone(&self) -> Result<(), InvalidValue> {
        let image = self.sensor.image;
        match (self.bundle.kind, &self.backbone) {
            (BundleKind::Full, None) => {
                return Err(InvalidValue::new(
                    "backbone",
                    "a full bundle must describe its backbone",
                ));
            }
            (BundleKind::HeadOnly, Some(_)) => {
                return Err(InvalidValue::new(
                    "backbone",
                    "a head-only bundle carries no backbone",
                ));
            }
            (BundleKind::HeadOnly, None) => {}
            (BundleKind::Full, Some(b)) => {
                check_name(&b.file, "backbone.file")?;
                check_shape(b, "backbone")?;
                let expected = [1, CHANNELS, image.height, image.width];
                if b.input_shape != expected {
                    return Err(InvalidValue::new(
                        "backbone.input_shape",
                        format!(
                            "{:?} disagrees with the sensor `{}`: expected {expected:?}",
                            b.input_shape, self.sensor.name
                        ),
                    ));
                }
                if b.output_shape != self.head.input_shape {
                    return Err(InvalidValue::new(
                        "head.input_shape",
                        format!(
                            "{:?} differs from the backbone's output {:?}",
                            self.head.input_shape, b.output_shape
                        ),
                    ));
                }
                if b.file == self.head.file {
                    return Err(InvalidValue::new(
                        "head.file",
                        "backbone and head must be different files",
                    ));
                }
            }
        }
        Ok(())
    }

    /// The file table: safe names with lower-case sha256 hashes, one for every network file.
    fn validate_files(&self) -> Result<(), InvalidValue> {
        for (name, hash) in &self.files {
            check_name(name, &format!("files.\"{name}\""))?;
            if hash.len() != 64
                || !hash
                    .bytes()
                    .all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
            {
                return Err(InvalidValue::new(
                    format!("files.\"{name}\""),
                    format!("`{hash}` is not a lower-case hex sha256"),
                ));
            }
        }
        for spec in self.backbone.iter().chain([&self.head]) {
            if !self.files.contains_key(&spec.file) {
                return Err(InvalidValue::new(
                    "files",
                    format!("lists no hash for {}", spec.file),
                ));
            }
        }
        Ok(())
    }
}

/// Parses and validates manifest text read from bundle `dir`.
pub fn parse_manifest(dir: &Path, text: &str) -> Result<Manifest, BundleError> {
    let origin = dir.join(MANIFEST_FILE);
    let manifest_error = |e: crate::config::ConfigError| BundleError::Manifest {
        bundle: dir.to_path_buf(),
        message: match e {
            crate::config::ConfigError::Parse { message, .. } => message,
            other => other.to_string(),
        },
    };
    let format: FormatOnly = parse_toml(text, &origin).map_err(manifest_error)?;
    if format.format_version != i64::from(FORMAT_VERSION) {
        return Err(BundleError::UnknownFormat {
            bundle: dir.to_path_buf(),
            found: format.format_version,
            supported: FORMAT_VERSION,
        });
    }
    let manifest: Manifest = parse_toml(text, &origin).map_err(manifest_error)?;
    manifest
        .validate()
        .map_err(|e| BundleError::invalid(dir, e))?;
    Ok(manifest)
}

fn read(dir: &Path, file: &str) -> Result<Vec<u8>, BundleError> {
    std::fs::read(dir.join(file)).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            BundleError::MissingFile {
                bundle: dir.to_path_buf(),
                file: file.to_string(),
            }
        } else {
            BundleError::Read {
                bundle: dir.to_path_buf(),
                file: file.to_string(),
                source,
            }
        }
    })
}

/// Reads the bundle at `dir`, validates its manifest and checks every listed file against
/// its hash. Networks are not loaded yet (see [`crate::engine::load::load_full`]).
pub fn verify(dir: &Path) -> Result<VerifiedBundle, BundleError> {
    let text = read(dir, MANIFEST_FILE)?;
    let text = String::from_utf8(text).map_err(|e| BundleError::Manifest {
        bundle: dir.to_path_buf(),
        message: format!("{MANIFEST_FILE} is not UTF-8: {e}"),
    })?;
    let manifest = parse_manifest(dir, &text)?;
    let mut contents: BTreeMap<&str, Vec<u8>> = BTreeMap::new();
    for (file, expected) in &manifest.files {
        let bytes = read(dir, file)?;
        let actual = sha256_hex(&bytes);
        if &actual != expected {
            return Err(BundleError::HashMismatch {
                bundle: dir.to_path_buf(),
                file: file.clone(),
                expected: expected.clone(),
                actual,
            });
        }
        contents.insert(file, bytes);
    }
    let mut take = |file: &str| contents.remove(file).unwrap_or_default();
    let backbone = manifest.backbone.as_ref().map(|b| take(&b.file));
    let head = take(&manifest.head.file);
    if let (Some(bytes), BundleKind::Full) = (&backbone, manifest.bundle.kind) {
        let id = sha256_hex(bytes);
        if id != manifest.bundle.backbone_id {
            return Err(BundleError::Invalid {
                bundle: dir.to_path_buf(),
                key: "bundle.backbone_id".to_string(),
                reason: format!(
                    "`{}` is not the sha256 of the bundle's backbone ({id})",
                    manifest.bundle.backbone_id
                ),
            });
        }
    }
    Ok(VerifiedBundle {
        dir: dir.to_path_buf(),
        manifest,
        backbone,
        head,
    })
}
