//! Evaluation of a finished (or interrupted) run's latest checkpoint on any split, the way
//! the runtime labels points: projection, per-pixel argmax, unprojection, optional kNN.

use std::path::Path;

use lidarseg_runtime::classes::SplitName;
use lidarseg_runtime::dataset::Frame;

use super::base::{TrainError, TrainObserver, confusion, knn_refiner, prepare, present_frames};
use super::checkpoint::SavedRun;
use super::device::inference_device;
use crate::eval::metrics::{ConfusionMatrix, Scores};

/// A run's scores on a split, with the confusion matrix they come from.
#[derive(Debug, Clone)]
pub struct RunEvaluation {
    /// Per-class IoU and the means.
    pub scores: Scores,
    /// Point-wise confusion (where each class's points went).
    pub matrix: ConfusionMatrix,
}

/// Scores the latest checkpoint of the run at `run` on `split` of the dataset at `data`.
pub fn evaluate_run(
    run: &Path,
    data: &Path,
    split: SplitName,
    knn: bool,
    observer: &mut dyn TrainObserver,
) -> Result<RunEvaluation, TrainError> {
    let saved = SavedRun::load(run, &inference_device())?;
    let prepared = prepare(&saved.config, data)?;
    let frames: Vec<&Frame> = present_frames(&prepared, split, data)?;
    let refiner = knn_refiner(knn)?;
    let evaluator = prepared.evaluator(&saved.classes, refiner.as_ref());
    let policy = saved.config.data.novel_as.policy();
    let source = prepared.source(saved.stats.normalization, &saved.classes, policy);
    let matrix = confusion(&saved.model, &source, &evaluator, &frames, 1, observer)?;
    Ok(RunEvaluation {
        scores: Scores::of(&matrix, &prepared.classes),
        matrix,
    })
}
