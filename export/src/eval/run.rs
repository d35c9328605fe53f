//! A run's evaluation: its scores with the confusion they come from, the report a person
//! reads and the files `reproduce` and the tables read back ([`RunEvaluation`]).

use std::path::Path;

use lidarseg_runtime::classes::DatasetClasses;

use super::metrics::{ConfusionMatrix, Scores};
use crate::run::dir::{CheckpointError, file_error, write_file};

/// A run's scores on a split, with the confusion matrix they come from and the classes that
/// name its rows (those of the class file the run's config names, the ones it was scored on).
#[derive(Debug, Clone)]
pub struct RunEvaluation {
    /// Per-class IoU and the means.
    pub scores: Scores,
    /// Point-wise confusion (where each class's points went).
    pub matrix: ConfusionMatrix,
    /// The classes the run was trained and scored on.
    pub classes: DatasetClasses,
}

impl RunEvaluation {
    /// The scores of `matrix` over the classes of `classes`.
    pub fn new(matrix: ConfusionMatrix, classes: &DatasetClasses) -> Self {
        Self {
            scores: Scores::of(&matrix, classes),
            matrix,
            classes: classes.clone(),
        }
    }

    /// The report a person reads after a run: the score table, then for every class where
    /// its points went and where its predictions came from (the confusion that explains a
    /// low IoU), then the point count and accuracy.
    pub fn to_markdown(&self) -> String {
        format!(
            "{}\n\n{}\n{} points, accuracy {:.1}%\n",
            self.scores.to_markdown().trim_end(),
            self.matrix
                .weak_classes_markdown(&self.classes, f64::INFINITY),
            self.scores.points,
            self.scores.accuracy
        )
    }

    /// Writes the scores as `eval.json` (what `reproduce` and the tables read back) and the
    /// report of [`RunEvaluation::to_markdown`] as `eval.md` into the run directory `dir`,
    /// each file replaced atomically.
    pub fn write_into(&self, dir: &Path) -> Result<(), CheckpointError> {
        let json_path = dir.join("eval.json");
        let json =
            serde_json::to_string_pretty(&self.scores).map_err(|e| file_error(&json_path, e))?;
        write_file(&dir.join("eval.md"), self.to_markdown().as_bytes())?;
        write_file(&json_path, json.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_support::semantic_kitti_classes as classes;

    #[test]
    fn the_report_says_where_every_class_went_and_is_written_with_the_scores() {
        let classes = classes();
        let mut matrix = ConfusionMatrix::new(20, 0);
        // truck (4): 3 of its 4 points predicted as car (1); road (9) all right.
        matrix.add(&[4, 4, 4, 4, 9, 9], &[4, 1, 1, 1, 9, 9]);
        let evaluation = RunEvaluation::new(matrix, &classes);
        let report = evaluation.to_markdown();
        assert!(
            report.contains("| truck | 25.0 | car 75.0%, truck 25.0% |"),
            "{report}"
        );
        // A class at 100% IoU is listed too: the file is the full confusion, not a warning.
        assert!(
            report.contains("| road | 100.0 | road 100.0% |"),
            "{report}"
        );
        assert!(report.ends_with("6 points, accuracy 50.0%\n"), "{report}");

        let dir = tempfile::tempdir().unwrap();
        evaluation.write_into(dir.path()).unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.path().join("eval.md")).unwrap(),
            report
        );
        let json: Scores =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("eval.json")).unwrap())
                .unwrap();
        assert_eq!(json.points, 6);
    }
}
