//! Evaluation of a finished (or interrupted) run's latest checkpoint on any split, the way
//! the runtime labels points: projection, per-pixel argmax, unprojection, optional kNN.

use std::path::Path;

use lidarseg_runtime::class_table::ClassTable;
use lidarseg_runtime::classes::SplitName;
use lidarseg_runtime::dataset::Frame;

use super::base::{
    DataStats, TrainError, TrainObserver, knn_refiner, prepare, present_frames, score,
};
use super::checkpoint::{RunDir, load_model, read_toml};
use super::config::TrainConfig;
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
    let dir = RunDir::open(run)?;
    let config: TrainConfig = read_toml(&dir.path("config.toml"))?;
    let stats: DataStats = read_toml(&dir.path("data_stats.toml"))?;
    let table: ClassTable = read_toml(&dir.path("classes.toml"))?;
    let prepared = prepare(&config, data)?;
    let state = dir.state()?;
    let model = load_model(
        &dir.path(&state.model),
        &prepared.model,
        &[table.len()],
        &inference_device(),
    )?;
    let frames: Vec<&Frame> = present_frames(&prepared, split, data)?;
    let refiner = knn_refiner(knn)?;
    let evaluator = prepared.evaluator(&table, refiner.as_ref());
    let source = prepared.source(stats.normalization, &table, config.data.novel_as.policy());
    score(&model, &source, &evaluator, &frames, 1, observer)
}
