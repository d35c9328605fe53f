//! The point-wise confusion of a burn model on frames of a dataset: what training validates
//! and a run's final evaluation scores.

use lidarseg_runtime::scan::dataset::Frame;

use super::metrics::ConfusionMatrix;
use super::predict::BurnClassifier;
use super::{EvalError, Evaluator};
use crate::dataset::loader::SampleSource;
use crate::model::SegmentationModel;
use crate::run::device::inference_device;

/// The point-wise confusion matrix of `model` on every `stride`-th frame of `frames`,
/// telling `progress` (frames done, frames in all) before the first frame and after each one.
pub fn confusion(
    model: &SegmentationModel,
    source: &SampleSource,
    evaluator: &Evaluator<'_>,
    frames: &[&Frame],
    stride: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ConfusionMatrix, EvalError> {
    let chosen: Vec<&Frame> = frames.iter().step_by(stride.max(1)).copied().collect();
    let mut classifier = BurnClassifier::new(model.clone(), inference_device());
    let mut builder = source.builder();
    let total = chosen.len();
    let mut done = 0;
    progress(0, total);
    evaluator.run(&mut classifier, &mut builder, &chosen, &mut || {
        done += 1;
        progress(done, total);
    })
}
