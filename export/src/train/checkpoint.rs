//! A run directory: the config used, the data statistics, per-epoch checkpoints (model and
//! optimiser state), the metrics log. Everything is written atomically, so an interrupted
//! run leaves its last complete checkpoint to resume from.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device};
use serde::{Deserialize, Serialize};

use lidarseg_runtime::class_table::{ChannelRole, ClassTable};
use lidarseg_runtime::scanfile::write_atomic;

use super::base::DataStats;
use super::config::TrainConfig;
use crate::model::{ModelConfig, SegmentationModel};

/// Why a run directory could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file could not be read or written.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A record could not be decoded or does not fit the model.
    #[error("{path}: not a checkpoint of this model: {reason}")]
    Record {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

fn file_error(path: &Path, reason: impl ToString) -> CheckpointError {
    CheckpointError::File {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// Where a run stands: written with each checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunState {
    /// Epochs completed.
    pub epochs_done: usize,
    /// Optimiser steps taken.
    pub steps: usize,
    /// The checkpoint file of the model, relative to the run directory.
    pub model: String,
    /// The checkpoint file of the optimiser state, relative to the run directory.
    pub optimizer: String,
}

/// Writes `value` as TOML to `path`, atomically.
pub fn write_toml<T: Serialize>(path: &Path, value: &T) -> Result<(), CheckpointError> {
    let text = toml::to_string_pretty(value).map_err(|e| file_error(path, e))?;
    write_atomic(path, text.as_bytes()).map_err(|e| file_error(path, e))
}

/// Reads the TOML file at `path`.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_error(path, e))?;
    toml::from_str(&text).map_err(|e| file_error(path, e))
}

/// The files of a run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The run directory at `root` (created if missing).
    pub fn create(root: &Path) -> Result<Self, CheckpointError> {
        std::fs::create_dir_all(root.join("checkpoints")).map_err(|e| file_error(root, e))?;
        Ok(Self {
            root: root.to_path_buf(),
        })
    }

    /// An existing run directory.
    pub fn open(root: &Path) -> Result<Self, CheckpointError> {
        if !root.join(Self::STATE).is_file() {
            return Err(file_error(
                &root.join(Self::STATE),
                "no run state: not a run directory, or no epoch has finished yet",
            ));
        }
        Ok(Self {
            root: root.to_path_buf(),
        })
    }

    /// The run's state file.
    pub const STATE: &str = "state.toml";

    /// The directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `name` inside the run directory.
    pub fn path(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// True if a checkpoint has been written.
    pub fn has_state(&self) -> bool {
        self.path(Self::STATE).is_file()
    }

    /// The run's state.
    pub fn state(&self) -> Result<RunState, CheckpointError> {
        read_toml(&self.path(Self::STATE))
    }

    /// Writes the checkpoint of epoch `epochs_done` and then the state naming it.
    pub fn save(
        &self,
        model: &SegmentationModel,
        optim: &ModuleOptimizer,
        epochs_done: usize,
        steps: usize,
    ) -> Result<RunState, CheckpointError> {
        let model_file = format!("checkpoints/epoch-{epochs_done:04}.model.bpk");
        let optim_file = format!("checkpoints/epoch-{epochs_done:04}.optim.bpk");
        let path = self.path(&model_file);
        // `valid()` first: it folds the running-statistics update of the last forward pass
        // into the BatchNorm state, which `into_record` alone would leave out (burn keeps
        // per-thread pending updates), so the checkpoint scores what the trained model does.
        let bytes = model
            .valid()
            .into_record()
            .into_bytes()
            .map_err(|e| file_error(&path, format!("{e:?}")))?;
        write_atomic(&path, &bytes).map_err(|e| file_error(&path, e))?;
        let path = self.path(&optim_file);
        let bytes = optim
            .into_bytes()
            .map_err(|e| file_error(&path, format!("{e:?}")))?;
        write_atomic(&path, &bytes).map_err(|e| file_error(&path, e))?;
        let state = RunState {
            epochs_done,
            steps,
            model: model_file,
            optimizer: optim_file,
        };
        write_toml(&self.path(Self::STATE), &state)?;
        Ok(state)
    }
}

/// Loads model weights from the checkpoint file `path` into a fresh model of `config` with
/// `classes` outputs per head in `heads`.
pub fn load_model(
    path: &Path,
    config: &ModelConfig,
    heads: &[usize],
    device: &Device,
) -> Result<SegmentationModel, CheckpointError> {
    let record_error = |reason: String| CheckpointError::Record {
        path: path.to_path_buf(),
        reason,
    };
    let (&first, rest) = heads
        .split_first()
        .ok_or_else(|| record_error("a model needs at least one head".to_string()))?;
    let mut model =
        SegmentationModel::new(config, first, device).map_err(|e| record_error(e.to_string()))?;
    for &classes in rest {
        let head = crate::model::Head::new(config.feature_channels(), classes, device)
            .map_err(|e| record_error(e.to_string()))?;
        model
            .push_head(head)
            .map_err(|e| record_error(e.to_string()))?;
    }
    let bytes = std::fs::read(path).map_err(|e| file_error(path, e))?;
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| record_error(format!("{e:?}")))?;
    model
        .try_load_record(record)
        .map_err(|e| record_error(format!("{e:?}")))
}

/// The heads of a model with output channels `classes`: one head for background + base, and
/// a second one for the novel classes where the table has them (a few-shot run's model).
pub fn head_sizes(classes: &ClassTable) -> Vec<usize> {
    let novel = classes.channels_with(ChannelRole::Novel).len();
    if novel == 0 {
        vec![classes.len()]
    } else {
        vec![classes.len() - novel, novel]
    }
}

/// A finished (or interrupted) run as its directory holds it: the config, model shape,
/// class table and data statistics it was trained with, and its latest checkpoint loaded.
pub struct SavedRun {
    /// The run directory.
    pub dir: RunDir,
    /// The training config.
    pub config: TrainConfig,
    /// The network's shape.
    pub model_config: ModelConfig,
    /// The model's output channels.
    pub classes: ClassTable,
    /// Normalisation and class weights of the training data.
    pub stats: DataStats,
    /// Where the run stands.
    pub state: RunState,
    /// The latest checkpoint's weights.
    pub model: SegmentationModel,
}

impl SavedRun {
    /// Reads the run at `root` and loads its latest checkpoint onto `device`.
    pub fn load(root: &Path, device: &Device) -> Result<Self, CheckpointError> {
        let dir = RunDir::open(root)?;
        let config: TrainConfig = read_toml(&dir.path("config.toml"))?;
        let model_config: ModelConfig = read_toml(&dir.path("model.toml"))?;
        let classes: ClassTable = read_toml(&dir.path("classes.toml"))?;
        let stats: DataStats = read_toml(&dir.path("data_stats.toml"))?;
        let state = dir.state()?;
        let model = load_model(
            &dir.path(&state.model),
            &model_config,
            &head_sizes(&classes),
            device,
        )?;
        Ok(Self {
            dir,
            config,
            model_config,
            classes,
            stats,
            state,
            model,
        })
    }
}

/// Loads optimiser state from `path` into `optim`.
pub fn load_optimizer(
    path: &Path,
    optim: ModuleOptimizer,
) -> Result<ModuleOptimizer, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| file_error(path, e))?;
    optim
        .from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| CheckpointError::Record {
            path: path.to_path_buf(),
            reason: format!("{e:?}"),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::optim::{GradientsParams, SgdConfig};
    use burn::tensor::{Distribution, Tensor, Tolerance};

    /// A model trained on an autodiff device (so BatchNorm running statistics move), saved and
    /// reloaded on the inference device, computes what the trained model computes in
    /// inference mode.
    #[test]
    fn saved_checkpoint_reproduces_the_trained_model() {
        let train = Device::flex().autodiff();
        let mut model = SegmentationModel::new(&ModelConfig::tiny(), 16, &train).unwrap();
        let mut optim = SgdConfig::new().init();
        for _ in 0..3 {
            let x = Tensor::<4>::random([2, 5, 16, 64], Distribution::Normal(0.5, 2.0), &train);
            let loss = model.forward(x).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(0.05, model, grads);
        }
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::create(dir.path()).unwrap();
        let state = run.save(&model, &optim, 1, 3).unwrap();
        let infer = Device::flex();
        let loaded =
            load_model(&run.path(&state.model), &ModelConfig::tiny(), &[16], &infer).unwrap();
        let x = Tensor::<4>::random([1, 5, 16, 64], Distribution::Normal(0.5, 2.0), &infer);
        let want = model.valid().forward(x.clone()).into_data();
        loaded
            .forward(x)
            .into_data()
            .assert_approx_eq::<f32>(&want, Tolerance::absolute(1e-6));
    }
}
