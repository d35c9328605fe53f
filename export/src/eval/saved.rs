//! The scores of predictions saved in the benchmark's layout
//! (`PRED/sequences/NN/predictions/XXXXXX.label`, raw ids), against a dataset's labels: what
//! `lidarseg-export predict` or `lidarseg replay --save-predictions` wrote, or any other
//! model's submission, scored by the same matrix as an in-memory evaluation.

use std::path::Path;

use lidarseg_runtime::classes::label_map::LabelMap;
use lidarseg_runtime::classes::{DatasetClasses, TrainId};
use lidarseg_runtime::scan::dataset::Frame;
use lidarseg_runtime::scan::file::ScanReader;
use lidarseg_runtime::scan::predictions::prediction_file;

use super::EvalError;
use super::metrics::ConfusionMatrix;
use super::run::RunEvaluation;
use crate::dataset::sample::SampleError;

/// Scores the predictions under `predictions` of every frame of `frames` (each must be
/// labelled and have a prediction with one label per point), telling `progress` (frames done,
/// frames in all) as it goes.
pub fn score_saved(
    predictions: &Path,
    classes: &DatasetClasses,
    frames: &[&Frame],
    progress: &mut dyn FnMut(usize, usize),
) -> Result<RunEvaluation, EvalError> {
    let label_map = classes.label_map();
    let mut reader = ScanReader::new();
    let mut matrix = ConfusionMatrix::new(classes.num_train(), classes.ignore_id());
    let (mut raw, mut truth, mut predicted) = (Vec::new(), Vec::new(), Vec::new());
    progress(0, frames.len());
    for (done, frame) in frames.iter().enumerate() {
        let labels = frame
            .labels
            .as_ref()
            .ok_or_else(|| SampleError::Unlabelled {
                scan: frame.scan.clone(),
            })?;
        read_train_ids(&mut reader, &label_map, labels, &mut raw, &mut truth)?;
        let file = prediction_file(predictions, frame.sequence, frame.index);
        if !file.is_file() {
            return Err(EvalError::Saved {
                path: file,
                reason: format!(
                    "no prediction for the labelled scan {}",
                    frame.scan.display()
                ),
            });
        }
        read_train_ids(&mut reader, &label_map, &file, &mut raw, &mut predicted)?;
        if predicted.len() != truth.len() {
            return Err(EvalError::Saved {
                path: file,
                reason: format!(
                    "{} predictions for the {} labelled points of {}",
                    predicted.len(),
                    truth.len(),
                    labels.display()
                ),
            });
        }
        matrix.add(&truth, &predicted);
        progress(done + 1, frames.len());
    }
    Ok(RunEvaluation::new(matrix, classes))
}

fn read_train_ids(
    reader: &mut ScanReader,
    label_map: &LabelMap,
    path: &Path,
    raw: &mut Vec<u32>,
    out: &mut Vec<TrainId>,
) -> Result<(), EvalError> {
    reader.read_labels(path, raw).map_err(SampleError::from)?;
    label_map
        .map_into(raw, out)
        .map_err(|source| SampleError::UnknownLabel {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(())
}
