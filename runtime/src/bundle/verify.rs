//! Reading and verifying a bundle directory before anything from it is served.
//!
//! A bundle is refused, with the reason, when its manifest is unreadable, of an unknown
//! format version, has unknown keys or impossible values; when a file is missing, unlisted,
//! not a regular file, or its size or sha256 differs; when the policy asks for a signature
//! by a trusted key and `manifest.sig` is missing or does not match (see
//! [`super::signature`]); when a network does not load or its shapes disagree with the
//! manifest or the sensor; when the head's outputs disagree with the class table. File bytes
//! are hashed and loaded from the same read, so what is verified is what is served.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::config::{InvalidValue, parse_toml};
use crate::projection::{CHANNEL_NAMES, CHANNELS};

pub use super::error::BundleError;
use super::hash::sha256_hex;
use super::manifest::{BundleKind, FORMAT_VERSION, MANIFEST_FILE, Manifest, NetworkSpec};
use super::read::{DEFAULT_MAX_FILE_BYTES, MAX_MANIFEST_BYTES, read_file};
use super::signature::{MAX_SIGNATURE_BYTES, SIGNATURE_FILE, Signed, Trust, check};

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
    /// Who signed the manifest, as far as the policy looked.
    pub signed: Signed,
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

    /// The file table: safe names with lower-case sha256 hashes, one for every network file,
    /// and sizes for the same files when they are listed.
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
        if !self.sizes.is_empty() && self.sizes.keys().ne(self.files.keys()) {
            return Err(InvalidValue::new(
                "sizes",
                format!(
                    "lists {:?} but `files` lists {:?}: every file needs a size",
                    self.sizes.keys().collect::<Vec<_>>(),
                    self.files.keys().collect::<Vec<_>>()
                ),
            ));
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

/// What a bundle must satisfy besides its own manifest: the runtime's limits and the keys it
/// trusts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Policy {
    /// Most bytes of any one network file (the manifest has its own, smaller, limit).
    pub max_file_bytes: u64,
    /// Whose signatures are required.
    pub trust: Trust,
}

impl Default for Policy {
    /// The default limit, signatures unchecked: what offline tools use on bundles they made.
    fn default() -> Self {
        Self {
            max_file_bytes: DEFAULT_MAX_FILE_BYTES,
            trust: Trust::Unchecked,
        }
    }
}

/// The signature check of the manifest `text` of bundle `dir` under `trust`.
fn check_signature(dir: &Path, text: &[u8], trust: &Trust) -> Result<Signed, BundleError> {
    if *trust == Trust::Unchecked {
        return Ok(Signed::Unchecked);
    }
    let signature = match read_file(dir, SIGNATURE_FILE, MAX_SIGNATURE_BYTES, None) {
        Ok(bytes) => Some(String::from_utf8_lossy(&bytes).into_owned()),
        Err(BundleError::MissingFile { .. }) => None,
        Err(e) => return Err(e),
    };
    check(text, signature.as_deref(), trust).map_err(|source| BundleError::Signature {
        bundle: dir.to_path_buf(),
        source,
    })
}

/// [`verify_with`] under the default [`Policy`].
pub fn verify(dir: &Path) -> Result<VerifiedBundle, BundleError> {
    verify_with(dir, &Policy::default())
}

/// Reads the bundle at `dir`, validates its manifest and checks every listed file against
/// its size and hash, within `policy`. Networks are not loaded yet (see
/// [`crate::engine::load::load_full`]).
pub fn verify_with(dir: &Path, policy: &Policy) -> Result<VerifiedBundle, BundleError> {
    let text = read_file(dir, MANIFEST_FILE, MAX_MANIFEST_BYTES, None).map_err(|e| match e {
        BundleError::MissingFile { bundle, .. } => BundleError::NoManifest { bundle },
        other => other,
    })?;
    let signed = check_signature(dir, &text, &policy.trust)?;
    let text = String::from_utf8(text).map_err(|e| BundleError::Manifest {
        bundle: dir.to_path_buf(),
        message: format!("{MANIFEST_FILE} is not UTF-8: {e}"),
    })?;
    let manifest = parse_manifest(dir, &text)?;
    let mut contents: BTreeMap<&str, Vec<u8>> = BTreeMap::new();
    for (file, expected) in &manifest.files {
        let bytes = read_file(
            dir,
            file,
            policy.max_file_bytes,
            manifest.sizes.get(file).copied(),
        )?;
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
        signed,
    })
}
