//! A trained [`SegmentationModel`] as the files of a bundle: the two ONNX graphs and the
//! manifest describing them (`../shared/DESIGN.md`, "Model bundle").

use std::collections::BTreeMap;

use lidarseg_runtime::bundle::hash::sha256_hex;
use lidarseg_runtime::bundle::manifest::{
    BACKBONE_FILE, BundleInfo, BundleKind, FORMAT_VERSION, HEAD_FILE, InputSpec, MANIFEST_FILE,
    Manifest, NetworkSpec, TrainingInfo,
};
use lidarseg_runtime::bundle::verify::parse_manifest;
use lidarseg_runtime::classes::table::ClassTable;
use lidarseg_runtime::projection::{CHANNELS, Normalization};
use lidarseg_runtime::scan::sensor::SensorConfig;

use crate::model::{ModelConfig, SegmentationModel};
use crate::onnx::graph::encode;
use crate::onnx::model::{
    FEATURES, INPUT, LOGITS, OnnxExportError, TailLayout, backbone_graph, head_graph,
};

/// Why a model could not be made into a bundle.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The ONNX writer refused a layer.
    #[error(transparent)]
    Onnx(#[from] OnnxExportError),
    /// The model, its config, the class table and the sensor do not fit together.
    #[error("{0}")]
    Mismatch(String),
    /// The manifest export would write is one the runtime refuses (a bug in export).
    #[error("the manifest would be refused by the runtime: {0}")]
    Manifest(String),
}

/// What the manifest says besides the networks.
#[derive(Debug, Clone)]
pub struct BundleMeta {
    /// Unique bundle name.
    pub id: String,
    /// Bundle version, carried in every labels message.
    pub version: u32,
    /// The sensor (and so the image size) the model was trained for.
    pub sensor: SensorConfig,
    /// Input normalisation of the training data.
    pub normalization: Normalization,
    /// The model's output channels.
    pub classes: ClassTable,
    /// The run that made the weights.
    pub training: TrainingInfo,
    /// How the backbone's tail is written (which decides the backbone's id).
    pub layout: TailLayout,
}

/// A bundle ready to be written: the manifest and every file, manifest included.
#[derive(Debug, Clone)]
pub struct BuiltBundle {
    /// The manifest.
    pub manifest: Manifest,
    /// `(file name, bytes)` of the networks and `manifest.toml`.
    pub files: Vec<(String, Vec<u8>)>,
}

/// Builds the bundle of `model` (shaped by `config`) with `meta`; a head-only bundle when
/// `kind` is [`BundleKind::HeadOnly`], naming the backbone it runs on by the sha256 of that
/// backbone's ONNX file (the encoding is deterministic, so the same weights give the same id).
pub fn build_bundle(
    model: &SegmentationModel,
    config: &ModelConfig,
    meta: BundleMeta,
    kind: BundleKind,
) -> Result<BuiltBundle, BuildError> {
    let (h, w) = (meta.sensor.image.height, meta.sensor.image.width);
    config
        .check_input(h, w)
        .map_err(|e| BuildError::Mismatch(format!("sensor `{}`: {e}", meta.sensor.name)))?;
    let k = model.classes();
    if k != meta.classes.len() {
        return Err(BuildError::Mismatch(format!(
            "the model outputs {k} channels but the class table lists {}",
            meta.classes.len()
        )));
    }
    let c = config.feature_channels();
    let backbone = encode(&backbone_graph(&model.backbone, h, w, meta.layout)?);
    let head = encode(&head_graph(&model.heads, h, w)?);
    let backbone_id = sha256_hex(&backbone);
    let mut files = BTreeMap::new();
    let mut sizes = BTreeMap::new();
    files.insert(HEAD_FILE.to_string(), sha256_hex(&head));
    sizes.insert(HEAD_FILE.to_string(), head.len() as u64);
    let backbone_spec = (kind == BundleKind::Full).then(|| {
        files.insert(BACKBONE_FILE.to_string(), backbone_id.clone());
        sizes.insert(BACKBONE_FILE.to_string(), backbone.len() as u64);
        NetworkSpec {
            file: BACKBONE_FILE.to_string(),
            input_name: INPUT.to_string(),
            input_shape: vec![1, CHANNELS, h, w],
            output_name: FEATURES.to_string(),
            output_shape: vec![1, c, h, w],
            flops: config.backbone_flops(h, w),
        }
    });
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        bundle: BundleInfo {
            id: meta.id,
            version: meta.version,
            backbone_id,
            kind,
        },
        sensor: meta.sensor,
        input: InputSpec::of(meta.normalization),
        backbone: backbone_spec,
        head: NetworkSpec {
            file: HEAD_FILE.to_string(),
            input_name: FEATURES.to_string(),
            input_shape: vec![1, c, h, w],
            output_name: LOGITS.to_string(),
            output_shape: vec![1, k, h, w],
            flops: config.head_flops(h, w, k),
        },
        classes: meta.classes,
        files,
        sizes,
        training: meta.training,
    };
    let text =
        toml::to_string_pretty(&manifest).map_err(|e| BuildError::Manifest(e.to_string()))?;
    // What export writes, the runtime must read back to the same manifest.
    let parsed = parse_manifest(std::path::Path::new("."), &text)
        .map_err(|e| BuildError::Manifest(e.to_string()))?;
    if parsed != manifest {
        return Err(BuildError::Manifest(
            "the manifest does not read back to itself".to_string(),
        ));
    }
    let mut out = vec![(HEAD_FILE.to_string(), head)];
    if kind == BundleKind::Full {
        out.insert(0, (BACKBONE_FILE.to_string(), backbone));
    }
    out.push((MANIFEST_FILE.to_string(), text.into_bytes()));
    Ok(BuiltBundle {
        manifest,
        files: out,
    })
}
