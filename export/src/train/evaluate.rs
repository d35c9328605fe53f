//! Evaluation of a finished (or interrupted) run's latest checkpoint on any split, the way
//! the runtime labels points: projection, per-pixel argmax, unprojection, optional kNN.

use std::path::Path;

use lidarseg_runtime::classes::SplitName;
use lidarseg_runtime::dataset::Frame;

use super::base::{TrainError, TrainObserver, knn_refiner, prepare, present_frames, score};
use super::checkpoint::SavedRun;
use super::device::inference_device;
use crate::eval::metrics::Scores;

/// Scores the latest checkpoint of the run at `run` on `split` of the dataset at `data`.
pub fn evaluate_run(
    run: &Path,
    data: &Path,
    split: SplitName,
    knn: bool,
    observer: &mut dyn TrainObserver,
) -> Result<Scores, TrainError> {
    let saved = SavedRun::load(run, &inference_device())?;
    let prepared = prepare(&saved.config, data)?;
    let frames: Vec<&Frame> = present_frames(&prepared, split, data)?;
    let refiner = knn_refiner(knn)?;
    let evaluator = prepared.evaluator(&saved.classes, refiner.as_ref());
    let policy = saved.config.data.novel_as.policy();
    let source = prepared.source(saved.stats.normalization, &saved.classes, policy);
    score(&saved.model, &source, &evaluator, &frames, 1, observer)
}
