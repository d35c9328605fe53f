//! What an evaluation or a prediction runs: a training run's latest checkpoint (burn) or a
//! full model bundle (tract, as the runtime serves it), each with the dataset classes, sensor,
//! normalisation and class table it was made for, and the frames of a dataset to run it on;
//! and running it: scores ([`Subject::evaluate`], [`evaluate_run`]) or per-point labels to a
//! caller ([`Subject::label`]), the way the runtime labels points: projection, per-pixel
//! argmax, unprojection, optional kNN, optionally of perturbed scans.

use std::path::{Path, PathBuf};

use lidarseg_runtime::classes::table::TargetPolicy;
use lidarseg_runtime::classes::{DatasetClasses, SplitName};
use lidarseg_runtime::scan::dataset::{Dataset, Frame};
use lidarseg_runtime::scan::sensor::SensorConfig;

use super::bundle::BundleClassifier;
use super::predict::BurnClassifier;
use super::run::RunEvaluation;
use super::{EvalError, Evaluator, FrameSink, PixelClassifier};
use crate::dataset::loader::SampleSource;
use crate::dataset::perturb::Perturbation;
use crate::run::checkpoint::SavedRun;
use crate::run::device::inference_device;
use crate::run::prepare::{PrepareError, knn_refiner, prepare, split_frames_present};

/// The model to run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelSource {
    /// The latest checkpoint of the training run in this directory.
    Checkpoint(PathBuf),
    /// The full bundle in this directory, scored with the dataset classes of `classes`.
    Bundle {
        /// The bundle directory.
        dir: PathBuf,
        /// The dataset classes file (label map, splits); SemanticKITTI's built-in classes
        /// where none is given.
        classes: Option<PathBuf>,
        /// A sensor config the scans are projected with instead of the bundle's own: the
        /// same weights on another sensor whose range image has the same size (an Ouster
        /// OS1-64's field of view for a bundle of the HDL-64E's 64 x 2048).
        sensor: Option<PathBuf>,
    },
}

/// Which frames of a dataset to run on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameSelection {
    /// The sequences of a split that the dataset holds.
    Split(SplitName),
    /// These sequences, each of which must be present.
    Sequences(Vec<u32>),
}

/// A model and the frames of a dataset it labels.
pub struct Subject {
    classifier: Box<dyn PixelClassifier>,
    source: SampleSource,
    frames: Vec<Frame>,
}

impl Subject {
    /// Loads `model` to run on the frames `selection` names of the dataset at `data`.
    pub fn open(
        model: &ModelSource,
        data: &Path,
        selection: &FrameSelection,
    ) -> Result<Self, EvalError> {
        let (classifier, source, dataset): (Box<dyn PixelClassifier>, _, _) = match model {
            ModelSource::Checkpoint(run) => {
                let saved = SavedRun::load(run, &inference_device())?;
                let prepared = prepare(&saved.config, data)?;
                let policy = saved.config.data.novel_as.policy();
                let source = prepared.source(saved.stats.normalization, &saved.classes, policy);
                let classifier = BurnClassifier::new(saved.model, inference_device());
                (Box::new(classifier), source, prepared.dataset)
            }
            ModelSource::Bundle {
                dir,
                classes,
                sensor,
            } => {
                let classes = DatasetClasses::load_or_built_in(classes.as_deref())
                    .map_err(PrepareError::from)?;
                let (classifier, manifest) = BundleClassifier::open(dir)?;
                let sensor = match sensor {
                    Some(path) => projected_as(path, &manifest.sensor)?,
                    None => manifest.sensor,
                };
                let dataset = Dataset::open(data).map_err(PrepareError::from)?;
                let source = SampleSource {
                    sensor,
                    norm: manifest.input.normalization,
                    classes,
                    table: manifest.classes,
                    policy: TargetPolicy::AllClasses,
                };
                (Box::new(classifier), source, dataset)
            }
        };
        let frames = select_frames(&source.classes, &dataset, data, selection)?
            .into_iter()
            .cloned()
            .collect();
        Ok(Self {
            classifier,
            source,
            frames,
        })
    }

    /// The dataset classes.
    pub fn classes(&self) -> &DatasetClasses {
        &self.source.classes
    }

    /// The frames it runs on.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// Scores the model on its frames, every scan perturbed by `perturbation` if given,
    /// telling `progress` (frames done, frames in all) as it goes.
    pub fn evaluate(
        &mut self,
        knn: bool,
        perturbation: Option<Perturbation>,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<RunEvaluation, EvalError> {
        let refiner = knn_refiner(knn)?;
        let evaluator = Evaluator::new(&self.source.classes, &self.source.table, refiner.as_ref())
            .perturbed(perturbation);
        let frames: Vec<&Frame> = self.frames.iter().collect();
        let mut builder = self.source.builder();
        let mut done = 0;
        progress(0, frames.len());
        let matrix = evaluator.run(self.classifier.as_mut(), &mut builder, &frames, &mut || {
            done += 1;
            progress(done, frames.len());
        })?;
        Ok(RunEvaluation::new(matrix, &self.source.classes))
    }

    /// Labels every frame, labelled or not, and hands each to `sink` with its ground truth
    /// (if any) and the predicted train id of every point.
    pub fn label(&mut self, knn: bool, sink: &mut FrameSink<'_>) -> Result<(), EvalError> {
        let refiner = knn_refiner(knn)?;
        let evaluator = Evaluator::new(&self.source.classes, &self.source.table, refiner.as_ref());
        let frames: Vec<&Frame> = self.frames.iter().collect();
        let mut builder = self.source.builder();
        evaluator.label(self.classifier.as_mut(), &mut builder, &frames, sink)
    }
}

/// Scores the latest checkpoint of the run at `run` on `split` of the dataset at `data`,
/// telling `progress` (frames done, frames in all) as it goes.
pub fn evaluate_run(
    run: &Path,
    data: &Path,
    split: SplitName,
    knn: bool,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<RunEvaluation, EvalError> {
    Subject::open(
        &ModelSource::Checkpoint(run.to_path_buf()),
        data,
        &FrameSelection::Split(split),
    )?
    .evaluate(knn, None, progress)
}

/// The sensor config at `path`, which must give the range image `bundle`'s networks take.
fn projected_as(path: &Path, bundle: &SensorConfig) -> Result<SensorConfig, PrepareError> {
    let sensor = SensorConfig::load(path)?;
    if sensor.image != bundle.image {
        return Err(PrepareError::Mismatch(format!(
            "{}: a {} x {} range image; the bundle's networks take {} x {} ({})",
            path.display(),
            sensor.image.height,
            sensor.image.width,
            bundle.image.height,
            bundle.image.width,
            bundle.name
        )));
    }
    Ok(sensor)
}

/// The frames of `dataset` (at `data`) that `selection` names, splits as `classes` defines
/// them.
pub fn select_frames<'a>(
    classes: &DatasetClasses,
    dataset: &'a Dataset,
    data: &Path,
    selection: &FrameSelection,
) -> Result<Vec<&'a Frame>, EvalError> {
    Ok(match selection {
        FrameSelection::Split(split) => split_frames_present(classes, dataset, *split, data)?,
        FrameSelection::Sequences(ids) => {
            let mut frames = Vec::new();
            for &id in ids {
                let sequence = dataset.sequence(id).ok_or_else(|| {
                    PrepareError::Mismatch(format!(
                        "{}: no sequence {id:02} (asked for by --sequences)",
                        data.display()
                    ))
                })?;
                frames.extend(sequence.frames.iter());
            }
            frames
        }
    })
}
