//! The arguments `eval` and `predict` share: which model, which dataset, which frames.

use std::path::PathBuf;

use lidarseg_export::eval::subject::{FrameSelection, ModelSource};
use lidarseg_export::synth;
use lidarseg_runtime::classes::SplitName;

/// A model (a run's checkpoint or a bundle) and the frames of a dataset to run it on.
#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    /// A training run directory: its latest checkpoint is run (burn).
    #[arg(long, conflicts_with = "bundle")]
    pub checkpoint: Option<PathBuf>,
    /// A full model bundle: its networks are run by tract, as the runtime serves them.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// The dataset classes a bundle (or saved predictions) is scored with (default:
    /// SemanticKITTI's, built into the binary); a run uses the classes file its config names.
    #[arg(long)]
    pub classes: Option<PathBuf>,
    /// Project the scans with this sensor config instead of the bundle's own (the same
    /// weights on another sensor of the same range-image size).
    #[arg(long, requires = "bundle")]
    pub sensor: Option<PathBuf>,
    /// The dataset root (SemanticKITTI layout).
    #[arg(long)]
    pub data: PathBuf,
    /// The split: train, valid (or val), test.
    #[arg(long, default_value = "valid")]
    pub split: SplitName,
    /// Sequences to run instead of a split's (`08`, `0,3,8-10`).
    #[arg(long)]
    pub sequences: Option<String>,
    /// Label points by unprojection alone, without the kNN refinement.
    #[arg(long)]
    pub no_knn: bool,
}

impl ModelArgs {
    /// The model named, if any.
    pub fn model(&self) -> Option<ModelSource> {
        match (&self.checkpoint, &self.bundle) {
            (Some(run), _) => Some(ModelSource::Checkpoint(run.clone())),
            (None, Some(dir)) => Some(ModelSource::Bundle {
                dir: dir.clone(),
                classes: self.classes.clone(),
                sensor: self.sensor.clone(),
            }),
            (None, None) => None,
        }
    }

    /// The frames named: `--sequences` if given, else `--split`.
    pub fn selection(&self) -> anyhow::Result<FrameSelection> {
        Ok(match &self.sequences {
            Some(list) => FrameSelection::Sequences(synth::parse_sequences(list)?),
            None => FrameSelection::Split(self.split),
        })
    }

    /// What the scores or predictions are of, for messages.
    pub fn describe(&self) -> String {
        match (&self.checkpoint, &self.bundle) {
            (Some(run), _) => format!("run {}", run.display()),
            (None, Some(dir)) => format!("bundle {}", dir.display()),
            (None, None) => "saved predictions".to_string(),
        }
    }
}
