//! Predictions in the layout of the SemanticKITTI benchmark and its tools
//! (semantic-kitti-api's `evaluate_semantics.py`, the benchmark's submission):
//! `ROOT/sequences/NN/predictions/XXXXXX.label`, one little-endian `u32` raw label id per point
//! of the scan, in the scan's point order. Train ids go back to raw ids through the dataset's
//! inverse map (`raw_of_train`), so the files read like ground-truth label files.

use std::path::{Path, PathBuf};

use crate::classes::label_map::LabelMap;
use crate::classes::{DatasetClasses, TrainId};
use crate::scan::dataset::{frame_file, sequence_dir};
use crate::scan::file::{ScanFileError, write_labels};

/// The predictions directory of sequence `sequence` under `root`.
pub fn predictions_dir(root: &Path, sequence: u32) -> PathBuf {
    sequence_dir(root, sequence).join("predictions")
}

/// The prediction file of frame `index` of `sequence` under `root`.
pub fn prediction_file(root: &Path, sequence: u32, index: u32) -> PathBuf {
    predictions_dir(root, sequence).join(frame_file(index, "label"))
}

/// Why predictions could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PredictionError {
    /// A sequence's predictions directory could not be created.
    #[error("{path}: creating the predictions directory: {source}")]
    Directory {
        /// The directory.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A prediction holds a train id that the dataset's inverse map does not have.
    #[error(
        "{path}: train id {train} (point {index}) has no raw id in the dataset's `raw_of_train`"
    )]
    UnknownTrainId {
        /// The file that was to be written.
        path: PathBuf,
        /// The train id.
        train: TrainId,
        /// The point that carries it.
        index: usize,
    },
    /// The file could not be written.
    #[error(transparent)]
    File(#[from] ScanFileError),
}

/// Writes per-point train ids as raw-id prediction files under one root, each file
/// atomically, reusing one buffer.
#[derive(Debug)]
pub struct PredictionWriter {
    root: PathBuf,
    label_map: LabelMap,
    raw: Vec<u32>,
    created: Vec<u32>,
}

impl PredictionWriter {
    /// A writer of predictions under `root` with the raw ids of `classes`.
    pub fn new(root: &Path, classes: &DatasetClasses) -> Self {
        Self {
            root: root.to_path_buf(),
            label_map: classes.label_map(),
            raw: Vec::new(),
            created: Vec::new(),
        }
    }

    /// The root the predictions go to.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Writes `labels` (one train id per point) as the prediction of frame `index` of
    /// `sequence`, and returns the file written.
    pub fn write(
        &mut self,
        sequence: u32,
        index: u32,
        labels: &[TrainId],
    ) -> Result<PathBuf, PredictionError> {
        let path = prediction_file(&self.root, sequence, index);
        if !self.created.contains(&sequence) {
            let dir = predictions_dir(&self.root, sequence);
            std::fs::create_dir_all(&dir)
                .map_err(|source| PredictionError::Directory { path: dir, source })?;
            self.created.push(sequence);
        }
        self.raw.clear();
        for (index, &train) in labels.iter().enumerate() {
            let raw =
                self.label_map
                    .raw_of(train)
                    .ok_or_else(|| PredictionError::UnknownTrainId {
                        path: path.clone(),
                        train,
                        index,
                    })?;
            self.raw.push(raw);
        }
        write_labels(&path, &self.raw)?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scan::file::ScanReader;

    fn classes() -> DatasetClasses {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/semantic-kitti.toml");
        DatasetClasses::load(&path).unwrap()
    }

    #[test]
    fn predictions_read_back_as_the_train_ids_written() {
        let classes = classes();
        let dir = tempfile::tempdir().unwrap();
        let mut writer = PredictionWriter::new(dir.path(), &classes);
        let labels: Vec<TrainId> = (0..classes.num_train() as TrainId).collect();
        let path = writer.write(8, 12, &labels).unwrap();
        assert_eq!(
            path,
            dir.path().join("sequences/08/predictions/000012.label")
        );
        let mut raw = Vec::new();
        ScanReader::new().read_labels(&path, &mut raw).unwrap();
        let mut back = Vec::new();
        classes.label_map().map_into(&raw, &mut back).unwrap();
        assert_eq!(back, labels);
    }

    #[test]
    fn a_train_id_outside_the_table_is_refused_and_nothing_is_written() {
        let classes = classes();
        let dir = tempfile::tempdir().unwrap();
        let mut writer = PredictionWriter::new(dir.path(), &classes);
        let err = writer.write(0, 0, &[1, 200]).unwrap_err();
        assert!(
            matches!(
                err,
                PredictionError::UnknownTrainId {
                    train: 200,
                    index: 1,
                    ..
                }
            ),
            "{err}"
        );
        assert!(!prediction_file(dir.path(), 0, 0).exists());
    }
}
