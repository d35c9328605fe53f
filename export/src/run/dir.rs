//! A run directory and its plain files: the state naming the latest checkpoint
//! (`state.toml`), the data statistics (`data_stats.toml`), the TOML records a run is
//! described by, and the metrics log (`metrics.jsonl`). Everything is written atomically, so
//! an interrupted run leaves its last complete checkpoint to resume from.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use serde::{Deserialize, Serialize};

use lidarseg_runtime::classes::table::ClassTable;
use lidarseg_runtime::fs::write_atomic;
use lidarseg_runtime::projection::Normalization;
use lidarseg_runtime::tools::metrics::Scores;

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

/// The error of file `path` failing for `reason`.
pub(crate) fn file_error(path: &Path, reason: impl ToString) -> CheckpointError {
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

/// Data statistics of a run, computed once and kept in the run directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataStats {
    /// Input normalisation from the training scans.
    pub normalization: Normalization,
    /// Points per output channel in the training scans.
    pub channel_points: Vec<u64>,
    /// Cross-entropy weight per output channel, (1 / (f + 0.001))^p (`loss.class_weight_power`).
    pub class_weights: Vec<f32>,
}

/// One line of the metrics log (`metrics.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch (1-based: epochs done).
    pub epoch: usize,
    /// Mean loss over the epoch's steps.
    pub loss: f64,
    /// Learning rate at the epoch's end.
    pub lr: f64,
    /// Training samples per second.
    pub samples_per_second: f64,
    /// Seconds the epoch took.
    pub seconds: f64,
    /// Validation scores, where evaluated this epoch.
    pub valid: Option<Scores>,
}

/// Writes `value` as TOML to `path`, atomically.
pub fn write_toml<T: Serialize>(path: &Path, value: &T) -> Result<(), CheckpointError> {
    let text = toml::to_string_pretty(value).map_err(|e| file_error(path, e))?;
    write_file(path, text.as_bytes())
}

/// Reads the TOML file at `path`.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_error(path, e))?;
    toml::from_str(&text).map_err(|e| file_error(path, e))
}

/// Writes `bytes` to `path` atomically.
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    write_atomic(path, bytes).map_err(|e| file_error(path, e))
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

    /// Writes what the run trains, as `export` and `eval` read it back: the training config
    /// (`config.toml`), the network's shape (`model.toml`) and the output channels
    /// (`classes.toml`).
    pub fn write_setup(
        &self,
        config: &TrainConfig,
        model: &ModelConfig,
        classes: &ClassTable,
    ) -> Result<(), CheckpointError> {
        write_toml(&self.path("config.toml"), config)?;
        write_toml(&self.path("model.toml"), model)?;
        write_toml(&self.path("classes.toml"), classes)
    }

    /// Appends `record` as one JSON line to the run's metrics log (`metrics.jsonl`).
    pub fn append_metrics(&self, record: &EpochRecord) -> Result<(), CheckpointError> {
        use std::io::Write;
        let path = self.path("metrics.jsonl");
        let line = serde_json::to_string(record).map_err(|e| file_error(&path, e))?;
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .and_then(|mut f| writeln!(f, "{line}"))
            .map_err(|e| file_error(&path, e))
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
        write_file(&path, &bytes)?;
        let path = self.path(&optim_file);
        let bytes = optim
            .into_bytes()
            .map_err(|e| file_error(&path, format!("{e:?}")))?;
        write_file(&path, &bytes)?;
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
