//! `upgrade`: a bundle's networks written again by today's ONNX writer, from the bundle alone
//! (no training run), for a graph the runtime runs faster with the same weights: the new
//! backbone must compute what the old one computes, in tract, or nothing is written.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use lidarseg_runtime::bundle::manifest::{BACKBONE_FILE, BundleKind, HEAD_FILE, Manifest};
use lidarseg_runtime::bundle::verify::{BundleError, verify};
use lidarseg_runtime::engine::network::{Network, NetworkError};

use crate::fewshot::base::{PARITY_LIMIT, TractProbe, parity_of, tract_probe};
use crate::onnx::model::TailLayout;
use crate::onnx::read::{GraphLayers, ReadError, read_model};

use super::build::{BuildError, BundleMeta, build_bundle};
use super::write::{WriteError, write_bundle_dir};

/// Why a bundle could not be upgraded.
#[derive(Debug, thiserror::Error)]
pub enum UpgradeError {
    /// The bundle does not verify.
    #[error(transparent)]
    Bundle(#[from] BundleError),
    /// A head-only bundle has no backbone to write again.
    #[error(
        "{0}: a head-only bundle names its backbone by the backbone's file; upgrade the full \
         bundle and export the head again from its adapted run"
    )]
    HeadOnly(PathBuf),
    /// The networks are not ones this writer's reader understands.
    #[error("{bundle}: {source}")]
    Read {
        /// The bundle.
        bundle: PathBuf,
        /// The reader's complaint.
        source: ReadError,
    },
    /// The bundle could not be built again.
    #[error(transparent)]
    Build(#[from] BuildError),
    /// tract could not load or run one of the networks.
    #[error("{bundle}: {source}")]
    Tract {
        /// The bundle whose network failed (the old or the new).
        bundle: PathBuf,
        /// tract's error.
        source: NetworkError,
    },
    /// The written networks do not compute what the bundle's do.
    #[error(
        "{bundle}: the rewritten {file} differs from the bundle's by {relative:.2e} (relative; at \
         most {PARITY_LIMIT:.0e} allowed); nothing was written"
    )]
    Parity {
        /// The bundle.
        bundle: PathBuf,
        /// The network.
        file: String,
        /// max |new - old| / max |old| (NaN when the outputs differ in size).
        relative: f32,
    },
    /// The new bundle could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// What [`upgrade`] wrote.
#[derive(Debug, Clone)]
pub struct Upgraded {
    /// The new bundle's manifest.
    pub manifest: Manifest,
    /// The layout the old bundle's backbone was written in.
    pub old_layout: TailLayout,
    /// Relative difference between the old and new features on the probe input (tract).
    pub features: f32,
    /// The same for the logits.
    pub logits: f32,
}

/// Reads the full bundle `dir`, writes its model again in [`TailLayout::CURRENT`] as a bundle
/// at `out` (which must not exist) with `version` (default: the bundle's version + 1) and
/// everything else of its manifest, after checking in tract that the new networks compute
/// the old ones' features and logits on a seeded input.
pub fn upgrade(dir: &Path, out: &Path, version: Option<u32>) -> Result<Upgraded, UpgradeError> {
    let bundle = verify(dir)?;
    let manifest = &bundle.manifest;
    let (Some(spec), Some(backbone)) = (&manifest.backbone, &bundle.backbone) else {
        return Err(UpgradeError::HeadOnly(dir.to_path_buf()));
    };
    let read_error = |source| UpgradeError::Read {
        bundle: dir.to_path_buf(),
        source,
    };
    let layers = GraphLayers::decode(&spec.file, backbone).map_err(read_error)?;
    let head = GraphLayers::decode(&manifest.head.file, &bundle.head).map_err(read_error)?;
    let device = Device::flex();
    let (model, config) =
        read_model(&layers, &head, &[manifest.classes.len()], 0.0, &device).map_err(read_error)?;
    let meta = BundleMeta {
        id: manifest.bundle.id.clone(),
        version: version.unwrap_or(manifest.bundle.version.saturating_add(1)),
        sensor: manifest.sensor.clone(),
        normalization: manifest.input.normalization,
        classes: manifest.classes.clone(),
        training: manifest.training.clone(),
        layout: TailLayout::CURRENT,
    };
    let built = build_bundle(&model, &config, meta, BundleKind::Full)?;
    let file = |name: &str| {
        built
            .files
            .iter()
            .find(|(n, _)| n == name)
            .map_or(&[][..], |(_, bytes)| bytes.as_slice())
    };
    let (new_backbone, new_head) = (file(BACKBONE_FILE), file(HEAD_FILE));
    let old = probe(dir, &spec.input_shape, backbone, &bundle.head)?;
    let new = probe(out, &spec.input_shape, new_backbone, new_head)?;
    let parity = parity_of([
        (spec.file.as_str(), &new.features, &old.features),
        (manifest.head.file.as_str(), &new.logits, &old.logits),
    ])
    .map_err(|breach| UpgradeError::Parity {
        bundle: dir.to_path_buf(),
        file: breach.file,
        relative: breach.relative,
    })?;
    write_bundle_dir(out, &built.files)?;
    Ok(Upgraded {
        manifest: built.manifest,
        old_layout: layers.tail_layout(),
        features: parity[0],
        logits: parity[1],
    })
}

/// What tract computes from a backbone and a head (ONNX bytes, loaded as the runtime loads
/// them) on the probe input of `shape`; `bundle` names them in errors.
fn probe(
    bundle: &Path,
    shape: &[usize],
    backbone: &[u8],
    head: &[u8],
) -> Result<TractProbe, UpgradeError> {
    let tract = |source| UpgradeError::Tract {
        bundle: bundle.to_path_buf(),
        source,
    };
    let mut backbone = Network::from_bytes(BACKBONE_FILE, backbone, shape, 1).map_err(tract)?;
    let mut head =
        Network::from_bytes(HEAD_FILE, head, backbone.output_shape(), 1).map_err(tract)?;
    tract_probe(&mut backbone, &mut head).map_err(tract)
}
