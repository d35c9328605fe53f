//! `manifest.toml`, the description of a model bundle that export writes and the runtime
//! verifies before it serves anything from the bundle.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::classes::table::ClassTable;
use crate::projection::{CHANNEL_NAMES, Normalization};
use crate::scan::sensor::SensorConfig;

/// The manifest format this runtime reads and export writes.
pub const FORMAT_VERSION: u32 = 1;

/// Name of the manifest file inside a bundle directory.
pub const MANIFEST_FILE: &str = "manifest.toml";

/// Name of the backbone network file.
pub const BACKBONE_FILE: &str = "backbone.onnx";

/// Name of the head network file.
pub const HEAD_FILE: &str = "head.onnx";

/// A complete bundle manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Manifest format; the runtime refuses versions it does not know.
    pub format_version: u32,
    /// Identity of the bundle.
    pub bundle: BundleInfo,
    /// The sensor and projection the model was trained for.
    pub sensor: SensorConfig,
    /// Input channels and their normalisation.
    pub input: InputSpec,
    /// The backbone network; absent in a head-only bundle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backbone: Option<NetworkSpec>,
    /// The head network.
    pub head: NetworkSpec,
    /// The head's output channels.
    pub classes: ClassTable,
    /// sha256 (lower-case hex) of every file of the bundle but the manifest.
    pub files: BTreeMap<String, String>,
    /// Size in bytes of every file of `files` (bundles written before sizes were listed
    /// have none): a file of another size is refused before it is read.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sizes: BTreeMap<String, u64>,
    /// The training run that made the bundle.
    pub training: TrainingInfo,
}

/// Identity and kind of a bundle.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BundleInfo {
    /// Unique name of this bundle.
    pub id: String,
    /// Version, carried in every labels message computed with this bundle.
    pub version: u32,
    /// The backbone this bundle's head runs on: sha256 of the backbone file.
    pub backbone_id: String,
    /// Full bundle, or a head to swap onto an already loaded backbone.
    pub kind: BundleKind,
}

/// What a bundle carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BundleKind {
    /// Backbone and head.
    Full,
    /// A head only, for the backbone named by `backbone_id`.
    HeadOnly,
}

/// The network input: channel order and normalisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    /// Channel names in tensor order; must be [`CHANNEL_NAMES`].
    pub channels: Vec<String>,
    /// Per-channel normalisation.
    #[serde(flatten)]
    pub normalization: Normalization,
}

impl InputSpec {
    /// The input spec of our projection with normalisation `norm`.
    pub fn of(norm: Normalization) -> Self {
        Self {
            channels: CHANNEL_NAMES.iter().map(|s| s.to_string()).collect(),
            normalization: norm,
        }
    }
}

/// One ONNX network of the bundle.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkSpec {
    /// File name inside the bundle.
    pub file: String,
    /// Name of the input tensor.
    pub input_name: String,
    /// Shape of the input tensor.
    pub input_shape: Vec<usize>,
    /// Name of the output tensor.
    pub output_name: String,
    /// Shape of the output tensor.
    pub output_shape: Vec<usize>,
    /// Floating-point operations of one run (multiply-adds x 2).
    pub flops: u64,
}

/// Which labels of the shot scans a few-shot adaptation learned from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ShotLabels {
    /// Only the novel classes; every other labelled point is background (the paper's text:
    /// base classes are background in the novel data).
    #[default]
    Novel,
    /// Every class keeps its label, base classes included (the authors' later code).
    All,
}

/// How the bundle was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingInfo {
    /// Training method (`base`, `ours`, `lwf`, ...).
    pub method: String,
    /// Scans per novel class (0 for a base model).
    pub shots: u32,
    /// Seed of the run.
    pub seed: u64,
    /// The run directory or id that produced the weights.
    pub run: String,
    /// Validation scores of the run, in percent, by name (`miou_base`, `miou_novel`, `miou`).
    #[serde(default)]
    pub metrics: BTreeMap<String, f64>,
    /// For an adapted model, the shot scans' labels it learned from (absent for a base model).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shot_labels: Option<ShotLabels>,
}
