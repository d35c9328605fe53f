//! Point-wise confusion matrix and IoU over train ids, as semantic-kitti-api's
//! `evaluate_semantics.py` computes them: points whose ground truth is the `ignore` id are
//! left out (that tool zeroes the ground-truth-ignore column of its matrix, and only that);
//! a point predicted as the ignore id (our models' "background") stays in, a false negative
//! of its true class; IoU_c = TP / (TP + FP + FN) over all points of the split.
//!
//! Two summaries differ from that tool's, on purpose: the means here average over the classes
//! present in the ground truth or the predictions (that tool counts an absent class as IoU 0
//! in a mean over all 19), and accuracy here is TP over every counted point (that tool leaves
//! the points predicted as ignore out of its denominator).

use serde::{Deserialize, Serialize};

use crate::classes::{DatasetClasses, Role, TrainId};

/// Counts of (ground truth, prediction) pairs over train ids.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConfusionMatrix {
    classes: usize,
    ignore: TrainId,
    counts: Vec<u64>,
}

impl ConfusionMatrix {
    /// An empty matrix over `classes` train ids, `ignore` left out of the ground truth.
    pub fn new(classes: usize, ignore: TrainId) -> Self {
        Self {
            classes,
            ignore,
            counts: vec![0; classes * classes],
        }
    }

    /// An empty matrix of the same classes and ignore id (e.g. to tally a part of the scans).
    pub fn empty_like(&self) -> Self {
        Self::new(self.classes, self.ignore)
    }

    /// Adds one scan's per-point ground truth and predictions (equal lengths; ids outside
    /// the table are counted as the ignore id).
    pub fn add(&mut self, truth: &[TrainId], predicted: &[TrainId]) {
        let n = self.classes;
        let clamp = |t: TrainId| {
            if usize::from(t) < n {
                usize::from(t)
            } else {
                usize::from(self.ignore)
            }
        };
        for (&t, &p) in truth.iter().zip(predicted) {
            if t == self.ignore {
                continue;
            }
            self.counts[clamp(t) * n + clamp(p)] += 1;
        }
    }

    /// Adds another matrix of the same shape.
    pub fn merge(&mut self, other: &Self) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
    }

    /// Points of ground truth `truth` predicted as `predicted`.
    pub fn get(&self, truth: TrainId, predicted: TrainId) -> u64 {
        self.counts[usize::from(truth) * self.classes + usize::from(predicted)]
    }

    /// Points counted.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// Points whose ground truth is train id `c`.
    pub fn truth_points(&self, c: TrainId) -> u64 {
        let n = self.classes;
        let row = usize::from(c) * n;
        self.counts[row..row + n].iter().sum()
    }

    /// IoU of train id `c`, `None` where the class is neither present nor predicted.
    pub fn iou(&self, c: TrainId) -> Option<f64> {
        let n = self.classes;
        let c = usize::from(c);
        let tp = self.counts[c * n + c];
        let fn_: u64 = (0..n)
            .filter(|&p| p != c)
            .map(|p| self.counts[c * n + p])
            .sum();
        let fp: u64 = (0..n)
            .filter(|&t| t != c)
            .map(|t| self.counts[t * n + c])
            .sum();
        let union = tp + fp + fn_;
        (union > 0).then(|| tp as f64 / union as f64)
    }

    /// The `n` predictions most often given to ground-truth `truth` points, with their
    /// counts, largest first (where a class's points go).
    pub fn predictions_of(&self, truth: TrainId, n: usize) -> Vec<(TrainId, u64)> {
        let row = usize::from(truth) * self.classes;
        Self::largest((0..self.classes).map(|p| (p, self.counts[row + p])), n)
    }

    /// The `n` ground-truth classes most often predicted as `predicted`, with their counts,
    /// largest first (where a class's false positives come from, and its true positives).
    pub fn truths_of(&self, predicted: TrainId, n: usize) -> Vec<(TrainId, u64)> {
        let col = usize::from(predicted);
        Self::largest(
            (0..self.classes).map(|t| (t, self.counts[t * self.classes + col])),
            n,
        )
    }

    fn largest(cells: impl Iterator<Item = (usize, u64)>, n: usize) -> Vec<(TrainId, u64)> {
        let mut cells: Vec<(TrainId, u64)> = cells
            .filter(|&(_, c)| c > 0)
            .filter_map(|(id, c)| TrainId::try_from(id).ok().map(|id| (id, c)))
            .collect();
        cells.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        cells.truncate(n);
        cells
    }

    /// For each class of `classes` whose IoU is below `below` (a fraction), where its points
    /// went and where its predictions came from, as Markdown: what to look at first when a
    /// class scores low.
    pub fn weak_classes_markdown(&self, classes: &DatasetClasses, below: f64) -> String {
        // A prediction of the ignore id is the model's "none of my classes".
        let name = |id: TrainId| {
            if id == self.ignore {
                "background".to_string()
            } else {
                classes.name(id).to_string()
            }
        };
        let share = |cells: Vec<(TrainId, u64)>, total: u64| {
            cells
                .iter()
                .map(|&(id, c)| {
                    format!(
                        "{} {:.1}%",
                        name(id),
                        100.0 * c as f64 / total.max(1) as f64
                    )
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        let mut s = String::from(
            "| class | IoU | its points were predicted as | predictions of it were truly |\n|---|---:|---|---|\n",
        );
        for id in 0..self.classes {
            let Ok(id) = TrainId::try_from(id) else {
                continue;
            };
            let Some(iou) = self.iou(id) else {
                continue;
            };
            if id == self.ignore || iou >= below {
                continue;
            }
            let n = self.classes;
            let row: u64 = (0..n).map(|p| self.counts[usize::from(id) * n + p]).sum();
            let col: u64 = (0..n).map(|t| self.counts[t * n + usize::from(id)]).sum();
            s.push_str(&format!(
                "| {} | {:.1} | {} | {} |\n",
                name(id),
                100.0 * iou,
                share(self.predictions_of(id, 3), row),
                share(self.truths_of(id, 3), col)
            ));
        }
        s
    }

    /// Share of counted points predicted correctly.
    pub fn accuracy(&self) -> f64 {
        let n = self.classes;
        let tp: u64 = (0..n).map(|c| self.counts[c * n + c]).sum();
        tp as f64 / self.total().max(1) as f64
    }
}

/// The scores the paper reports, in percent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Mean IoU over the base classes.
    pub miou_base: f64,
    /// Mean IoU over the base classes with ground-truth points: the measure of a single real
    /// scene, which holds only some classes (a class it lacks but the model predicts counts 0
    /// in `miou_base`, and not here). Absent in scores written before it was kept.
    #[serde(default)]
    pub miou_base_present: f64,
    /// Mean IoU over the novel classes.
    pub miou_novel: f64,
    /// Mean IoU over all classes.
    pub miou: f64,
    /// Point accuracy.
    pub accuracy: f64,
    /// Per class: train id, name, role, IoU (absent where neither present nor predicted).
    pub classes: Vec<ClassScore>,
    /// Points evaluated.
    pub points: u64,
}

/// One class's IoU.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassScore {
    /// Train id.
    pub id: TrainId,
    /// Name.
    pub name: String,
    /// Base or novel.
    pub role: Role,
    /// IoU in percent.
    pub iou: Option<f64>,
    /// Points of the class in the ground truth (0 in scores written before it was kept).
    #[serde(default)]
    pub points: u64,
}

impl Scores {
    /// The scores of `matrix` for the classes of `classes`. A mean is over the classes of
    /// its group whose IoU is defined; an absent class counts 0 only if it was predicted.
    pub fn of(matrix: &ConfusionMatrix, classes: &DatasetClasses) -> Self {
        let per_class: Vec<ClassScore> = classes
            .train
            .iter()
            .filter(|c| !c.ignore)
            .map(|c| ClassScore {
                id: c.id,
                name: c.name.clone(),
                role: classes.role(c.id),
                iou: matrix.iou(c.id).map(|v| 100.0 * v),
                points: matrix.truth_points(c.id),
            })
            .collect();
        let mean_of = |keep: &dyn Fn(&ClassScore) -> bool| {
            let v: Vec<f64> = per_class
                .iter()
                .filter(|c| keep(c))
                .filter_map(|c| c.iou)
                .collect();
            if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let mean = |keep: &dyn Fn(Role) -> bool| mean_of(&|c| keep(c.role));
        Self {
            miou_base: mean(&|r| r == Role::Base),
            miou_base_present: mean_of(&|c| c.role == Role::Base && c.points > 0),
            miou_novel: mean(&|r| r == Role::Novel),
            miou: mean(&|_| true),
            accuracy: 100.0 * matrix.accuracy(),
            classes: per_class,
            points: matrix.total(),
        }
    }

    /// A Markdown table of per-class IoU followed by the three means.
    pub fn to_markdown(&self) -> String {
        let mut s = String::from("| class | role | points | IoU |\n|---|---|---:|---:|\n");
        for c in &self.classes {
            let role = c.role.name();
            let iou = c.iou.map_or("-".to_string(), |v| format!("{v:.1}"));
            s.push_str(&format!("| {} | {role} | {} | {iou} |\n", c.name, c.points));
        }
        let present = self
            .classes
            .iter()
            .filter(|c| c.role == Role::Base && c.points > 0)
            .count();
        s.push_str(&format!(
            "| **mIoU_b** | | | **{:.1}** |\n| **mIoU_b, the {present} base classes present** | | | **{:.1}** |\n| **mIoU_n** | | | **{:.1}** |\n| **mIoU** | | | **{:.1}** |\n",
            self.miou_base, self.miou_base_present, self.miou_novel, self.miou
        ));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_iou() {
        // truth:     1 1 1 2 2 0 3
        // predicted: 1 1 2 2 0 1 3
        // class 1: TP 2, FN 1 (pred 2), FP 0 (the GT-0 point is left out) -> 2/3
        // class 2: TP 1, FN 1 (pred 0 = background miss), FP 1 -> 1/3
        // class 3: 1/1
        let mut m = ConfusionMatrix::new(4, 0);
        m.add(&[1, 1, 1, 2, 2, 0, 3], &[1, 1, 2, 2, 0, 1, 3]);
        assert_eq!(m.total(), 6);
        assert!((m.iou(1).unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert!((m.iou(2).unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(m.iou(3), Some(1.0));
        assert!((m.accuracy() - 4.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn confusions_are_ranked_both_ways() {
        let mut m = ConfusionMatrix::new(4, 0);
        m.add(&[1, 1, 1, 2, 2, 3], &[1, 2, 2, 2, 3, 2]);
        assert_eq!(m.predictions_of(1, 3), vec![(2, 2), (1, 1)]);
        assert_eq!(m.truths_of(2, 2), vec![(1, 2), (2, 1)]);
        assert!(m.predictions_of(0, 3).is_empty());
    }

    #[test]
    fn merge_equals_adding_both() {
        let mut a = ConfusionMatrix::new(3, 0);
        let mut b = ConfusionMatrix::new(3, 0);
        let mut both = ConfusionMatrix::new(3, 0);
        a.add(&[1, 2], &[1, 1]);
        b.add(&[2, 2], &[2, 0]);
        both.add(&[1, 2, 2, 2], &[1, 1, 2, 0]);
        a.merge(&b);
        assert_eq!(a, both);
    }

    #[test]
    fn scores_split_base_and_novel() {
        let classes = DatasetClasses::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../configs/semantic-kitti.toml"),
        )
        .unwrap();
        let mut m = ConfusionMatrix::new(classes.num_train(), 0);
        // Every base class perfect, car (novel) always missed, other novel classes absent.
        let base: Vec<u8> = classes.base_ids();
        m.add(&base, &base);
        m.add(&[1, 1], &[0, 0]);
        let s = Scores::of(&m, &classes);
        assert_eq!(s.miou_base, 100.0);
        assert_eq!(s.miou_novel, 0.0);
        assert_eq!(s.classes.iter().filter(|c| c.iou.is_none()).count(), 3);
        assert!((s.miou - 1500.0 / 16.0).abs() < 1e-9);
        assert!(s.to_markdown().contains("| car | novel | 2 | 0.0 |"));
    }

    #[test]
    fn a_base_class_the_scene_lacks_counts_only_in_the_mean_over_all_base_classes() {
        let classes = DatasetClasses::semantic_kitti().unwrap();
        let base = classes.base_ids();
        let (a, b) = (base[0], base[1]);
        let mut m = ConfusionMatrix::new(classes.num_train(), 0);
        // Class `a` is the scene's only class; a quarter of its points are called `b`.
        m.add(&[a, a, a, a], &[a, a, a, b]);
        let s = Scores::of(&m, &classes);
        assert_eq!(s.miou_base_present, 75.0);
        assert_eq!(s.miou_base, 37.5);
        assert_eq!(m.truth_points(a), 4);
        assert_eq!(m.truth_points(b), 0);
    }
}
