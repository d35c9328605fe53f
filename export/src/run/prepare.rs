//! What every stage of a run derives from a training config and a dataset before it trains or
//! evaluates: the classes, the sensor, the network's shape and the dataset checked to fit
//! together ([`prepare`]), the frames of a split the dataset holds ([`present_frames`]), and
//! the kNN refinement the runtime may apply ([`knn_refiner`]).

use std::path::Path;

use lidarseg_runtime::classes::table::{ClassTable, TargetPolicy};
use lidarseg_runtime::classes::{DatasetClasses, SplitName};
use lidarseg_runtime::config::ConfigError;
use lidarseg_runtime::projection::Normalization;
use lidarseg_runtime::projection::knn::{KnnConfig, KnnRefiner};
use lidarseg_runtime::scan::dataset::{Dataset, DatasetError, Frame};
use lidarseg_runtime::scan::sensor::SensorConfig;

use super::config::TrainConfig;
use crate::dataset::loader::SampleSource;
use crate::model::ModelConfig;

/// Why the inputs of a run could not be prepared.
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    /// A config file was refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The dataset could not be walked.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The config does not fit the data or the sensor.
    #[error("{0}")]
    Mismatch(String),
}

/// The inputs every stage of training derives from a config and a dataset.
pub struct Prepared {
    /// Dataset classes.
    pub classes: DatasetClasses,
    /// The sensor.
    pub sensor: SensorConfig,
    /// The model config.
    pub model: ModelConfig,
    /// The dataset.
    pub dataset: Dataset,
}

impl Prepared {
    /// The samples of this dataset for a model with channels `table`, normalised with
    /// `norm`, labelled by `policy`.
    pub fn source(
        &self,
        norm: Normalization,
        table: &ClassTable,
        policy: TargetPolicy,
    ) -> SampleSource {
        SampleSource {
            sensor: self.sensor.clone(),
            norm,
            classes: self.classes.clone(),
            table: table.clone(),
            policy,
        }
    }
}

/// The reference kNN refinement when `enabled`.
pub fn knn_refiner(enabled: bool) -> Result<Option<KnnRefiner>, PrepareError> {
    enabled
        .then(|| KnnRefiner::new(KnnConfig::default()))
        .transpose()
        .map_err(|e| PrepareError::Mismatch(e.to_string()))
}

/// Loads what `config` names and checks it fits together.
pub fn prepare(config: &TrainConfig, data: &Path) -> Result<Prepared, PrepareError> {
    let classes = DatasetClasses::load(&config.data.classes)?;
    let sensor = SensorConfig::load(&config.data.sensor)?;
    let model = config
        .model
        .resolve()
        .map_err(|e| PrepareError::Mismatch(e.to_string()))?;
    let factor = model.downsampling();
    sensor
        .check_downsampling(factor)
        .map_err(|e| e.in_file(&config.data.sensor))?;
    if !config.data.crop_width.is_multiple_of(factor[1])
        || config.data.crop_width > sensor.image.width
    {
        return Err(PrepareError::Mismatch(format!(
            "data.crop_width {} must divide by the model's column downsampling {} and not exceed the image width {}",
            config.data.crop_width, factor[1], sensor.image.width
        )));
    }
    let dataset = Dataset::open(data)?;
    Ok(Prepared {
        classes,
        sensor,
        model,
        dataset,
    })
}

/// The frames of the sequences of `split` that the dataset holds (a partial dataset trains
/// on what it has); an error if it holds none.
pub fn present_frames<'a>(
    prepared: &'a Prepared,
    split: SplitName,
    data: &Path,
) -> Result<Vec<&'a Frame>, PrepareError> {
    split_frames_present(&prepared.classes, &prepared.dataset, split, data)
}

/// The frames of the sequences of `split` (of `classes`) that `dataset` (at `data`) holds; an
/// error if it holds none.
pub fn split_frames_present<'a>(
    classes: &DatasetClasses,
    dataset: &'a Dataset,
    split: SplitName,
    data: &Path,
) -> Result<Vec<&'a Frame>, PrepareError> {
    let present: Vec<u32> = classes
        .split_sequences(split)
        .iter()
        .copied()
        .filter(|&s| dataset.sequence(s).is_some())
        .collect();
    let frames = dataset.frames_of(&present, split)?;
    if frames.is_empty() {
        return Err(PrepareError::Mismatch(format!(
            "{}: no frames of the {split} split (sequences {:?})",
            data.display(),
            classes.split_sequences(split)
        )));
    }
    Ok(frames)
}
