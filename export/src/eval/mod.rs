//! Evaluation, all of it, in one place:
//!
//! - [`Evaluator`] (here): per-point predictions of any per-pixel classifier over frames,
//!   through the same unprojection (and optional kNN) the runtime uses, optionally of
//!   scans perturbed by [`crate::dataset::perturb`], into a point-wise confusion matrix or to a caller (who may write them);
//! - [`predict`]: a burn model as such a classifier; [`bundle`]: a bundle's networks in tract;
//! - [`subject`]: what is scored (a run's checkpoint or a bundle) with the samples it needs;
//! - [`saved`]: the scores of predictions written to disk in the benchmark's layout;
//! - [`score`]: the confusion of a burn model on every n-th frame, what training validates
//!   and a run's final evaluation scores;
//! - [`run`]: a run's evaluation (scores, report, files) and the evaluation of a saved run's
//!   latest checkpoint on any split.

pub mod bundle;
pub mod predict;
pub mod run;
pub mod saved;
pub mod score;
pub mod subject;

pub use lidarseg_runtime::tools::metrics;

use lidarseg_runtime::classes::table::ClassTable;
use lidarseg_runtime::classes::{DatasetClasses, TrainId};
use lidarseg_runtime::engine::load::OpenError;
use lidarseg_runtime::projection::knn::KnnRefiner;
use lidarseg_runtime::projection::unprojection::{LabelScratch, label_points};
use lidarseg_runtime::scan::dataset::Frame;
use lidarseg_runtime::scan::predictions::PredictionError;
use lidarseg_runtime::threads::fork::Serial;

use crate::dataset::perturb::Perturbation;
use crate::dataset::sample::{SampleBuilder, SampleError};
use crate::run::dir::CheckpointError;
use crate::run::prepare::PrepareError;
use metrics::ConfusionMatrix;

/// Anything that labels every pixel of a normalised range image with an output channel.
pub trait PixelClassifier {
    /// Writes into `out` (one per pixel) the predicted channel of each pixel of `input`
    /// (`[5, height, width]`).
    fn classify(
        &mut self,
        input: &[f32],
        height: usize,
        width: usize,
        out: &mut [u8],
    ) -> Result<(), String>;
}

/// What [`Evaluator::label`] hands each frame to: the frame, its ground truth (`None` for an
/// unlabelled frame) and the predicted train id of every point.
pub type FrameSink<'s> =
    dyn FnMut(&Frame, Option<&[TrainId]>, &[TrainId]) -> Result<(), EvalError> + 's;

/// Why an evaluation stopped.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A frame could not be read.
    #[error(transparent)]
    Sample(#[from] SampleError),
    /// The model failed on a frame.
    #[error("{scan}: prediction failed: {reason}")]
    Predict {
        /// The frame's scan.
        scan: std::path::PathBuf,
        /// Why.
        reason: String,
    },
    /// The run directory, its checkpoint or its report could not be read or written.
    #[error(transparent)]
    Run(#[from] CheckpointError),
    /// The run's config does not fit the dataset it is evaluated on.
    #[error(transparent)]
    Prepare(#[from] PrepareError),
    /// The bundle could not be verified or loaded.
    #[error(transparent)]
    Bundle(#[from] OpenError),
    /// A prediction could not be written.
    #[error(transparent)]
    Write(#[from] PredictionError),
    /// Saved predictions do not fit the scans they are scored against.
    #[error("{path}: {reason}")]
    Saved {
        /// The prediction file (or directory).
        path: std::path::PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// What an evaluation needs besides the model and the frames.
#[derive(Debug, Clone, Copy)]
pub struct Evaluator<'a> {
    /// The model's output channels.
    pub table: &'a ClassTable,
    /// Train ids of the dataset.
    pub num_train: usize,
    /// The train id left out of the ground truth.
    pub ignore: TrainId,
    /// kNN refinement, as the runtime may apply it.
    pub knn: Option<&'a KnnRefiner>,
    /// A perturbation applied to every scan before it is projected.
    pub perturbation: Option<Perturbation>,
}

impl<'a> Evaluator<'a> {
    /// An evaluator of models with output channels `table` on the dataset classes
    /// `classes`, refining with `knn` where given.
    pub fn new(
        classes: &DatasetClasses,
        table: &'a ClassTable,
        knn: Option<&'a KnnRefiner>,
    ) -> Self {
        Self {
            table,
            num_train: classes.num_train(),
            ignore: classes.ignore_id(),
            knn,
            perturbation: None,
        }
    }

    /// This evaluator, perturbing every scan by `perturbation` first.
    pub fn perturbed(self, perturbation: Option<Perturbation>) -> Self {
        Self {
            perturbation,
            ..self
        }
    }

    /// Evaluates `classifier` on `frames`: each scan is projected, classified per pixel, and
    /// its points labelled by unprojection (refined by kNN if configured), then counted
    /// against the ground truth. `on_frame` is called after each frame (for progress).
    pub fn run(
        &self,
        classifier: &mut dyn PixelClassifier,
        builder: &mut SampleBuilder,
        frames: &[&Frame],
        on_frame: &mut dyn FnMut(),
    ) -> Result<ConfusionMatrix, EvalError> {
        let mut matrix = ConfusionMatrix::new(self.num_train, self.ignore);
        self.label(
            classifier,
            builder,
            frames,
            &mut |frame, truth, predicted| {
                let truth = truth.ok_or_else(|| SampleError::Unlabelled {
                    scan: frame.scan.clone(),
                })?;
                matrix.add(truth, predicted);
                on_frame();
                Ok(())
            },
        )?;
        Ok(matrix)
    }

    /// Labels every scan of `frames` as [`Self::run`] does and hands each frame, its ground
    /// truth (`None` for an unlabelled frame) and the predicted train id of every point (of
    /// the perturbed scan, if perturbed) to `sink`, in frame order.
    pub fn label(
        &self,
        classifier: &mut dyn PixelClassifier,
        builder: &mut SampleBuilder,
        frames: &[&Frame],
        sink: &mut FrameSink<'_>,
    ) -> Result<(), EvalError> {
        let channel_to_train = self.table.channel_to_train();
        let mut pixel_channels: Vec<u8> = Vec::new();
        let mut scratch: Option<LabelScratch> = None;
        let mut predicted: Vec<TrainId> = Vec::new();
        for frame in frames {
            let labelled = frame.labels.is_some();
            if labelled {
                builder.read(frame)?;
            } else {
                builder.read_points(frame)?;
            }
            if let Some(p) = &self.perturbation {
                builder.perturb(p, Perturbation::frame_key(frame.sequence, frame.index));
            }
            let projector = builder.project_read(frame)?;
            let image = projector.image();
            pixel_channels.resize(image.pixels(), 0);
            classifier
                .classify(
                    projector.input(),
                    image.height,
                    image.width,
                    &mut pixel_channels,
                )
                .map_err(|reason| EvalError::Predict {
                    scan: frame.scan.clone(),
                    reason,
                })?;
            let scratch =
                scratch.get_or_insert_with(|| LabelScratch::new(projector.max_points(), image));
            predicted.resize(projector.num_points(), self.ignore);
            label_points(
                projector,
                &pixel_channels,
                self.knn,
                &channel_to_train,
                self.ignore,
                scratch,
                &mut predicted,
                &mut Serial,
            );
            sink(frame, labelled.then(|| builder.train_ids()), &predicted)?;
        }
        Ok(())
    }
}
