//! The model an adaptation starts from: a base training run, or a deployed bundle.
//!
//! A bundle is what a vehicle serves, and what a user who never trained a base model has. Its
//! ONNX files are read back into the burn model they were written from ([`crate::onnx::read`]),
//! and before any training the rebuilt model is run against the bundle's own networks as the
//! runtime loads them with tract ([`BaseModel::check_bundle`]): an adaptation never starts
//! from a model that is not the one being served.
//!
//! What a bundle does not hold comes from a base training config (`configs/train/base.toml`
//! by default): the dataset class file (checked against the bundle's class table) and the
//! training-time dropout. The bundle's sensor, normalisation and network are its own.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use tract_onnx::prelude::{TValue, Tensor as TractTensor};

use lidarseg_runtime::bundle::verify::{BundleError, VerifiedBundle, verify};
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::classes::table::{ChannelRole, ClassTable};
use lidarseg_runtime::config::ConfigError;
use lidarseg_runtime::engine::load::{LoadError, load_full};
use lidarseg_runtime::engine::network::{Network, NetworkError, relative_difference};

use crate::model::{ModelConfig, SegmentationModel};
use crate::onnx::model::TailLayout;
use crate::onnx::read::{GraphLayers, ReadError, read_model};
use crate::run::checkpoint::SavedRun;
use crate::run::config::{ModelChoice, TrainConfig};
use crate::run::dir::{CheckpointError, DataStats, RunDir, write_toml};
use crate::synth::rng::{SynthRng, normal};

/// Largest relative difference (max |burn - tract| / max |tract|) between the rebuilt model
/// and the bundle's networks, the ONNX writer's own parity bound.
pub const PARITY_LIMIT: f32 = 1e-4;

/// The file in an adapted run that holds a bundle base's sensor (its config names it).
pub const SENSOR_FILE: &str = "sensor.toml";

/// Seed of the parity check's input.
const PROBE_SEED: u64 = 0x5eed_ba5e;

/// Where an adaptation starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BaseSource {
    /// A base training run directory.
    Run(PathBuf),
    /// A full bundle, with the base training config that supplies its class file and dropout.
    Bundle {
        /// The bundle directory.
        dir: PathBuf,
        /// A base training config (`configs/train/base.toml`).
        config: PathBuf,
    },
}

impl BaseSource {
    /// `path` as a bundle when it holds a `manifest.toml`, else as a run directory.
    pub fn detect(path: &Path, base_config: &Path) -> Self {
        if path.join("manifest.toml").is_file() {
            Self::Bundle {
                dir: path.to_path_buf(),
                config: base_config.to_path_buf(),
            }
        } else {
            Self::Run(path.to_path_buf())
        }
    }

    /// The run or bundle directory.
    pub fn path(&self) -> &Path {
        match self {
            Self::Run(dir) | Self::Bundle { dir, .. } => dir,
        }
    }
}

/// Why a base model could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum BaseError {
    /// The base run could not be read.
    #[error(transparent)]
    Run(#[from] CheckpointError),
    /// The bundle's manifest or file hashes are wrong.
    #[error(transparent)]
    Bundle(#[from] BundleError),
    /// tract could not load the bundle's networks.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// A config file was refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The ONNX files do not read back into a model.
    #[error("bundle {bundle}: {source}")]
    Read {
        /// The bundle directory.
        bundle: PathBuf,
        /// Why.
        source: ReadError,
    },
    /// The bundle is not a base model: head-only, or already adapted.
    #[error("bundle {bundle}: {reason}")]
    NotABase {
        /// The bundle directory.
        bundle: PathBuf,
        /// What it is instead.
        reason: String,
    },
    /// The class file's base classes are not the bundle's.
    #[error(
        "bundle {bundle}: its class table is not the background and base classes of {classes} (named by {config}): {reason}"
    )]
    Classes {
        /// The bundle directory.
        bundle: PathBuf,
        /// The class file.
        classes: PathBuf,
        /// The config that names it.
        config: PathBuf,
        /// The first difference.
        reason: String,
    },
    /// The rebuilt model does not compute what the bundle's networks compute.
    #[error(
        "bundle {bundle}: the model read back from {file} differs from tract's run of it by {relative:.2e} (relative; at most {PARITY_LIMIT:.0e} allowed)"
    )]
    Parity {
        /// The bundle directory.
        bundle: PathBuf,
        /// The network compared.
        file: String,
        /// max |burn - tract| / max |tract|.
        relative: f32,
    },
    /// tract failed to run a network, or returned something that is not float.
    #[error("bundle {bundle}: running {file} with tract: {reason}")]
    Tract {
        /// The bundle directory.
        bundle: PathBuf,
        /// The network.
        file: String,
        /// Why.
        reason: String,
    },
}

/// How closely the rebuilt model reproduces a bundle's networks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Parity {
    /// Relative difference of the backbone's features.
    pub features: f32,
    /// Relative difference of the head's logits.
    pub logits: f32,
}

/// A base model with what an adapted run records of it.
pub struct BaseModel {
    /// The training config the adapted run records: the run's own, or for a bundle the base
    /// config with the bundle's network (and its sensor once [`place_sensor`](Self::place_sensor)
    /// has written it into the adapted run).
    pub config: TrainConfig,
    /// The network's shape.
    pub model_config: ModelConfig,
    /// The model's output channels (background and base).
    pub classes: ClassTable,
    /// Normalisation (and, for a run, class statistics) of the base training data.
    pub stats: DataStats,
    /// The weights.
    pub model: SegmentationModel,
    /// The bundle it was read from.
    pub bundle: Option<VerifiedBundle>,
    /// The layout the bundle's backbone is written in ([`TailLayout::CURRENT`] for a run).
    pub tail_layout: TailLayout,
}

fn not_a_base(dir: &Path, reason: &str) -> BaseError {
    BaseError::NotABase {
        bundle: dir.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// The first channel in which `got` differs from `want`, in words.
fn table_difference(want: &ClassTable, got: &ClassTable) -> String {
    if want.len() != got.len() {
        return format!(
            "{} channels in the bundle, {} in the class file",
            got.len(),
            want.len()
        );
    }
    want.channels
        .iter()
        .zip(&got.channels)
        .enumerate()
        .find(|(_, (w, g))| w != g)
        .map_or_else(String::new, |(i, (w, g))| {
            format!("channel {i} is {g:?} in the bundle, {w:?} by the class file")
        })
}

impl BaseModel {
    /// Opens `source` with its weights on `device`.
    pub fn open(source: &BaseSource, device: &Device) -> Result<Self, BaseError> {
        match source {
            BaseSource::Run(dir) => {
                let saved = SavedRun::load(dir, device)?;
                Ok(Self {
                    config: saved.config,
                    model_config: saved.model_config,
                    classes: saved.classes,
                    stats: saved.stats,
                    model: saved.model,
                    bundle: None,
                    tail_layout: TailLayout::CURRENT,
                })
            }
            BaseSource::Bundle { dir, config } => Self::from_bundle(dir, config, device),
        }
    }

    fn from_bundle(dir: &Path, config_path: &Path, device: &Device) -> Result<Self, BaseError> {
        let bundle = verify(dir)?;
        let manifest = &bundle.manifest;
        let (Some(spec), Some(backbone_bytes)) = (&manifest.backbone, &bundle.backbone) else {
            return Err(not_a_base(
                dir,
                "it is head-only; adapt the full bundle whose backbone it names",
            ));
        };
        if !manifest
            .classes
            .channels_with(ChannelRole::Novel)
            .is_empty()
        {
            return Err(not_a_base(
                dir,
                "it already has novel classes; adapt the base bundle it came from",
            ));
        }
        let mut config = TrainConfig::load(config_path)?;
        let classes = DatasetClasses::load(&config.data.classes)?;
        let want = ClassTable::base(&classes);
        if want != manifest.classes {
            return Err(BaseError::Classes {
                bundle: dir.to_path_buf(),
                classes: config.data.classes.clone(),
                config: config_path.to_path_buf(),
                reason: table_difference(&want, &manifest.classes),
            });
        }
        let dropout = config
            .model
            .resolve()
            .map_err(|e| e.in_file(config_path))?
            .dropout;
        let read_error = |source| BaseError::Read {
            bundle: dir.to_path_buf(),
            source,
        };
        let backbone = GraphLayers::decode(&spec.file, backbone_bytes).map_err(read_error)?;
        let head = GraphLayers::decode(&manifest.head.file, &bundle.head).map_err(read_error)?;
        let (model, model_config) =
            read_model(&backbone, &head, &[manifest.classes.len()], dropout, device)
                .map_err(read_error)?;
        config.model = ModelChoice {
            preset: None,
            custom: Some(model_config.clone()),
        };
        Ok(Self {
            config,
            model_config,
            classes: manifest.classes.clone(),
            stats: DataStats {
                normalization: manifest.input.normalization,
                channel_points: Vec::new(),
                class_weights: Vec::new(),
            },
            model,
            tail_layout: backbone.tail_layout(),
            bundle: Some(bundle),
        })
    }

    /// For a bundle base: writes the bundle's sensor into `run` and points the config at it,
    /// so the adapted run (and what is exported from it) projects scans as the bundle does.
    pub fn place_sensor(&mut self, run: &RunDir) -> Result<(), CheckpointError> {
        if let Some(bundle) = &self.bundle {
            let path = run.path(SENSOR_FILE);
            write_toml(&path, &bundle.manifest.sensor)?;
            self.config.data.sensor = path;
        }
        Ok(())
    }

    /// For a bundle base: runs the model and the bundle's networks (as the runtime loads them,
    /// with tract) on one seeded input of the bundle's size and returns how closely they
    /// agree, or an error beyond [`PARITY_LIMIT`]. `None` for a run base.
    pub fn check_bundle(&self) -> Result<Option<Parity>, BaseError> {
        let Some(bundle) = &self.bundle else {
            return Ok(None);
        };
        let loaded = load_full(bundle, 1)?;
        let (mut backbone, mut head) = (loaded.backbone, loaded.head);
        let shape = backbone.input_shape().to_vec();
        let device = self.model.heads[0].conv.weight.device();
        let run_error = |file: &str, reason: String| BaseError::Tract {
            bundle: bundle.dir.clone(),
            file: file.to_string(),
            reason,
        };
        let tract = tract_probe(&mut backbone, &mut head)
            .map_err(|e| run_error(e.file(), e.to_string()))?;
        let input = Tensor::<4>::from_data(TensorData::new(tract.input, shape), &device);
        let features = self.model.backbone_forward(input);
        let logits = self.model.head_forward(features.clone());
        let ours = [
            host_values(features, backbone.file()).map_err(|r| run_error(backbone.file(), r))?,
            host_values(logits, head.file()).map_err(|r| run_error(head.file(), r))?,
        ];
        let parity = parity_of([
            (backbone.file(), &ours[0], &tract.features),
            (head.file(), &ours[1], &tract.logits),
        ])
        .map_err(|breach| BaseError::Parity {
            bundle: bundle.dir.clone(),
            file: breach.file,
            relative: breach.relative,
        })?;
        Ok(Some(Parity {
            features: parity[0],
            logits: parity[1],
        }))
    }
}

/// What tract computes from a backbone and a head on the probe input.
pub(crate) struct TractProbe {
    /// The probe input, of the backbone's input shape.
    pub input: Vec<f32>,
    /// The backbone's output.
    pub features: Vec<f32>,
    /// The head's output on those features.
    pub logits: Vec<f32>,
}

/// Runs `backbone`, then `head` on its features, on the probe input of the backbone's shape.
pub(crate) fn tract_probe(
    backbone: &mut Network,
    head: &mut Network,
) -> Result<TractProbe, NetworkError> {
    let shape = backbone.input_shape().to_vec();
    let input = probe_input(shape.iter().product());
    let tensor =
        TractTensor::from_shape(&shape, &input).map_err(|e| not_run(backbone, e.to_string()))?;
    let features = backbone.run(TValue::from_const(Arc::new(tensor)))?;
    let logits = head.run(features.clone())?;
    Ok(TractProbe {
        input,
        features: plain_values(backbone, &features)?,
        logits: plain_values(head, &logits)?,
    })
}

fn not_run(network: &Network, reason: String) -> NetworkError {
    NetworkError::Run {
        file: network.file().to_string(),
        reason,
    }
}

/// `t`'s values, `network`'s output, as `f32` on the host.
fn plain_values(network: &Network, t: &TValue) -> Result<Vec<f32>, NetworkError> {
    t.try_as_plain_ram()
        .and_then(|v| v.as_slice::<f32>().map(<[f32]>::to_vec))
        .map_err(|e| not_run(network, e.to_string()))
}

/// A network's outputs further from the reference than [`PARITY_LIMIT`].
pub(crate) struct ParityBreach {
    /// The network.
    pub file: String,
    /// max |ours - reference| / max |reference| (NaN when the outputs differ in size).
    pub relative: f32,
}

/// The relative differences of the features and the logits, `(file, ours, reference)` each,
/// or the first beyond [`PARITY_LIMIT`].
pub(crate) fn parity_of(pairs: [(&str, &[f32], &[f32]); 2]) -> Result<[f32; 2], ParityBreach> {
    let mut parity = [0.0f32; 2];
    for (slot, (file, ours, reference)) in parity.iter_mut().zip(pairs) {
        let relative = relative_difference(ours, reference);
        if relative.is_nan() || relative > PARITY_LIMIT {
            return Err(ParityBreach {
                file: file.to_string(),
                relative,
            });
        }
        *slot = relative;
    }
    Ok(parity)
}

/// `n` standard normal values from a fixed seed: the input of the parity check, about the
/// scale of a normalised scan.
fn probe_input(n: usize) -> Vec<f32> {
    let mut rng = SynthRng::seed_from_u64(PROBE_SEED);
    (0..n).map(|_| normal(&mut rng)).collect()
}

fn host_values(t: Tensor<4>, file: &str) -> Result<Vec<f32>, String> {
    t.try_into_vec_as::<f32>()
        .map_err(|e| format!("reading back burn's values for {file}: {e:?}"))
}
