//! Building the tract networks of a [`VerifiedBundle`] and checking them against the
//! manifest: what tract computes from the ONNX files must have the shapes the manifest
//! promises, and a head-only bundle must name the backbone it is loaded onto.
//!
//! Loading is set-up work (tens of milliseconds, allocations): it runs before serving or on
//! the loader thread, never between receiving a scan and publishing its labels. [`open_full`]
//! verifies and loads in one call.

use std::path::{Path, PathBuf};

use super::network::{Convolutions, Network, NetworkError};
use crate::bundle::manifest::{BundleKind, Manifest, NetworkSpec};
use crate::bundle::verify::{self, VerifiedBundle};

/// Why a verified bundle's networks could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// tract could not read, type or optimise a network (e.g. a truncated ONNX file).
    #[error("bundle {bundle}: {source}")]
    Network {
        /// The bundle directory.
        bundle: PathBuf,
        /// tract's failure, naming the file.
        source: NetworkError,
    },
    /// A network's actual output shape differs from the manifest's.
    #[error(
        "bundle {bundle}: {file} outputs {actual:?}, but the manifest says {expected:?} ({what})"
    )]
    OutputShape {
        /// The bundle directory.
        bundle: PathBuf,
        /// The ONNX file.
        file: String,
        /// The manifest's output shape.
        expected: Vec<usize>,
        /// The shape tract computes.
        actual: Vec<usize>,
        /// Which promise of the manifest it breaks.
        what: &'static str,
    },
    /// A head-only bundle was offered where a full one is needed, or the other way round.
    #[error("bundle {bundle}: is a {found:?} bundle, expected a {expected:?} bundle")]
    Kind {
        /// The bundle directory.
        bundle: PathBuf,
        /// What it is.
        found: BundleKind,
        /// What the caller needs.
        expected: BundleKind,
    },
    /// A head-only bundle was trained on another backbone than the one loaded.
    #[error(
        "bundle {bundle}: its head needs backbone {needed}, but the loaded backbone is {loaded}"
    )]
    WrongBackbone {
        /// The bundle directory.
        bundle: PathBuf,
        /// The backbone id the head was trained on.
        needed: String,
        /// The backbone id of the loaded model.
        loaded: String,
    },
    /// A head-only bundle's input differs from the loaded backbone's features.
    #[error(
        "bundle {bundle}: its head takes {head:?}, but the loaded backbone produces {features:?}"
    )]
    FeatureShape {
        /// The bundle directory.
        bundle: PathBuf,
        /// The head's input shape.
        head: Vec<usize>,
        /// The backbone's output shape.
        features: Vec<usize>,
    },
}

/// A full bundle's networks, loaded and checked, ready to warm and serve.
#[derive(Debug)]
pub struct LoadedBundle {
    /// The bundle directory.
    pub dir: PathBuf,
    /// The manifest (class table, sensor, normalisation, version).
    pub manifest: Manifest,
    /// `[1, 5, H, W]` -> `[1, C, H, W]`.
    pub backbone: Network,
    /// `[1, C, H, W]` -> `[1, K, H, W]`.
    pub head: Network,
}

/// A head-only bundle's head, loaded and checked against the backbone it will run on.
#[derive(Debug)]
pub struct LoadedHead {
    /// The bundle directory.
    pub dir: PathBuf,
    /// The manifest (class table, version).
    pub manifest: Manifest,
    /// `[1, C, H, W]` -> `[1, K, H, W]`.
    pub head: Network,
}

fn network(
    bundle: &VerifiedBundle,
    spec: &NetworkSpec,
    bytes: &[u8],
    (threads, convolutions): (usize, Convolutions),
    what: &'static str,
) -> Result<Network, LoadError> {
    let net = Network::from_bytes_with(&spec.file, bytes, &spec.input_shape, threads, convolutions)
        .map_err(|source| LoadError::Network {
            bundle: bundle.dir.clone(),
            source,
        })?;
    if net.output_shape() != spec.output_shape.as_slice() {
        return Err(LoadError::OutputShape {
            bundle: bundle.dir.clone(),
            file: spec.file.clone(),
            expected: spec.output_shape.clone(),
            actual: net.output_shape().to_vec(),
            what,
        });
    }
    Ok(net)
}

const HEAD_PROMISE: &str = "one logit channel per class of the class table";

fn expect_kind(bundle: &VerifiedBundle, expected: BundleKind) -> Result<(), LoadError> {
    let found = bundle.manifest.bundle.kind;
    if found == expected {
        Ok(())
    } else {
        Err(LoadError::Kind {
            bundle: bundle.dir.clone(),
            found,
            expected,
        })
    }
}

/// Loads both networks of a full bundle for `threads` threads each.
pub fn load_full(bundle: &VerifiedBundle, threads: usize) -> Result<LoadedBundle, LoadError> {
    load_full_with(bundle, threads, Convolutions::default())
}

/// [`load_full`] with the convolutions run by `convolutions` (to compare the two).
pub fn load_full_with(
    bundle: &VerifiedBundle,
    threads: usize,
    convolutions: Convolutions,
) -> Result<LoadedBundle, LoadError> {
    let how = (threads, convolutions);
    expect_kind(bundle, BundleKind::Full)?;
    let (Some(spec), Some(bytes)) = (&bundle.manifest.backbone, &bundle.backbone) else {
        return Err(LoadError::Kind {
            bundle: bundle.dir.clone(),
            found: BundleKind::HeadOnly,
            expected: BundleKind::Full,
        });
    };
    let backbone = network(bundle, spec, bytes, how, "the head's input")?;
    let head = network(
        bundle,
        &bundle.manifest.head,
        &bundle.head,
        how,
        HEAD_PROMISE,
    )?;
    Ok(LoadedBundle {
        dir: bundle.dir.clone(),
        manifest: bundle.manifest.clone(),
        backbone,
        head,
    })
}

/// Loads the head of a head-only bundle to run on the loaded backbone `backbone_id`, whose
/// features have shape `features`.
pub fn load_head(
    bundle: &VerifiedBundle,
    backbone_id: &str,
    features: &[usize],
    threads: usize,
) -> Result<LoadedHead, LoadError> {
    load_head_with(
        bundle,
        backbone_id,
        features,
        threads,
        Convolutions::default(),
    )
}

/// [`load_head`] with the convolution run by `convolutions`.
pub fn load_head_with(
    bundle: &VerifiedBundle,
    backbone_id: &str,
    features: &[usize],
    threads: usize,
    convolutions: Convolutions,
) -> Result<LoadedHead, LoadError> {
    expect_kind(bundle, BundleKind::HeadOnly)?;
    let manifest = &bundle.manifest;
    if manifest.bundle.backbone_id != backbone_id {
        return Err(LoadError::WrongBackbone {
            bundle: bundle.dir.clone(),
            needed: manifest.bundle.backbone_id.clone(),
            loaded: backbone_id.to_string(),
        });
    }
    if manifest.head.input_shape != features {
        return Err(LoadError::FeatureShape {
            bundle: bundle.dir.clone(),
            head: manifest.head.input_shape.clone(),
            features: features.to_vec(),
        });
    }
    let how = (threads, convolutions);
    let head = network(bundle, &manifest.head, &bundle.head, how, HEAD_PROMISE)?;
    Ok(LoadedHead {
        dir: bundle.dir.clone(),
        manifest: manifest.clone(),
        head,
    })
}

/// Why [`open_full`] refused a bundle.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The directory, manifest or file hashes are wrong.
    #[error(transparent)]
    Verify(#[from] verify::BundleError),
    /// The networks do not load or disagree with the manifest.
    #[error(transparent)]
    Load(#[from] LoadError),
}

/// Verifies the full bundle at `dir` and loads its networks for `threads` threads.
pub fn open_full(dir: &Path, threads: usize) -> Result<LoadedBundle, OpenError> {
    let verified = verify::verify(dir)?;
    Ok(load_full(&verified, threads)?)
}
