//! Shot sampling: for each novel class, `n` scans drawn from the training scans that contain
//! it, with a fixed seed, so that every method of a comparison sees the same scans.
//!
//! A scan "contains" a class when at least `min_points` of its points carry it (a handful of
//! stray points is no example to learn from; the few-shot config sets it). Each class draws from its own stream seeded by
//! (seed, class), so the scans chosen for one class do not depend on the others; a scan
//! chosen for two classes is one scan of the union.
//!
//! Scans a user labelled are shots too ([`labelled_shots`]): every labelled scan of a
//! directory is learnt from, and each class lists the scans that contain it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use lidarseg_runtime::classes::{DatasetClasses, TrainId};
use lidarseg_runtime::scan::dataset::{Dataset, DatasetError, Frame};
use lidarseg_runtime::scan::file::{ScanFileError, ScanReader};

/// Why shots could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum ShotError {
    /// A label file could not be read.
    #[error(transparent)]
    Read(#[from] ScanFileError),
    /// A training frame has no labels.
    #[error("{0}: training frame without a label file")]
    Unlabelled(PathBuf),
    /// The directory of labelled scans could not be walked.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The directory of labelled scans holds none.
    #[error("{0}: no scans (expected sequences/NN/velodyne/*.bin with labels/*.label beside)")]
    NoScans(PathBuf),
    /// Fewer scans contain a class than shots were asked for.
    #[error(
        "novel class {name} (train id {train_id}) is in {available} training scans (with >= {min_points} points), fewer than the {shots} shots asked for"
    )]
    TooFewScans {
        /// The class's train id.
        train_id: TrainId,
        /// Its name.
        name: String,
        /// Scans that contain it.
        available: usize,
        /// Shots asked for.
        shots: usize,
        /// Points a scan needs to count.
        min_points: usize,
    },
}

/// A scan, by sequence and frame number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct FrameId {
    /// Sequence number.
    pub sequence: u32,
    /// Frame number within the sequence.
    pub index: u32,
}

/// The scans drawn for one novel class.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassShots {
    /// The class's train id.
    pub train_id: TrainId,
    /// Its name.
    pub name: String,
    /// Training scans that contain it.
    pub available: usize,
    /// The scans drawn, in increasing order.
    pub frames: Vec<FrameId>,
}

/// The shots of a few-shot run (`shots.toml` in the run directory).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShotSelection {
    /// Scans per novel class (for labelled scans: of the class in the fewest).
    pub shots: usize,
    /// The seed they were drawn with.
    pub seed: u64,
    /// Per novel class, in train-id order.
    pub classes: Vec<ClassShots>,
    /// The directory of labelled scans they are, when not drawn from the dataset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<PathBuf>,
}

impl ShotSelection {
    /// Every scan drawn, once, in order.
    pub fn frames(&self) -> Vec<FrameId> {
        let mut all: Vec<FrameId> = self
            .classes
            .iter()
            .flat_map(|c| c.frames.iter().copied())
            .collect();
        all.sort_unstable();
        all.dedup();
        all
    }
}

/// For each novel class of `classes`, the frames of `frames` holding at least `min_points`
/// of its points.
pub fn scans_containing(
    frames: &[&Frame],
    classes: &DatasetClasses,
    min_points: usize,
) -> Result<BTreeMap<TrainId, Vec<FrameId>>, ShotError> {
    let novel = classes.novel_ids();
    let map = classes.label_map();
    let per_frame: Vec<(FrameId, Vec<TrainId>)> = frames
        .par_iter()
        .map_init(
            || (ScanReader::new(), Vec::new()),
            |(reader, labels), f| {
                let path = f
                    .labels
                    .as_ref()
                    .ok_or_else(|| ShotError::Unlabelled(f.scan.clone()))?;
                reader.read_labels(path, labels)?;
                let mut counts = vec![0usize; novel.len()];
                for &l in labels.iter() {
                    if let Some(k) = map
                        .train_of(l)
                        .and_then(|t| novel.iter().position(|&n| n == t))
                    {
                        counts[k] += 1;
                    }
                }
                let present = novel
                    .iter()
                    .zip(&counts)
                    .filter(|&(_, &c)| c >= min_points.max(1))
                    .map(|(&t, _)| t)
                    .collect();
                Ok((
                    FrameId {
                        sequence: f.sequence,
                        index: f.index,
                    },
                    present,
                ))
            },
        )
        .collect::<Result<_, ShotError>>()?;
    let mut out: BTreeMap<TrainId, Vec<FrameId>> = novel.iter().map(|&t| (t, Vec::new())).collect();
    for (id, present) in per_frame {
        for t in present {
            out.entry(t).or_default().push(id);
        }
    }
    for list in out.values_mut() {
        list.sort_unstable();
    }
    Ok(out)
}

/// Draws `shots` scans per class from `containing` (found with `min_points`) with `seed`
/// (see the module docs).
pub fn draw_shots(
    containing: &BTreeMap<TrainId, Vec<FrameId>>,
    classes: &DatasetClasses,
    shots: usize,
    seed: u64,
    min_points: usize,
) -> Result<ShotSelection, ShotError> {
    let mut out = Vec::with_capacity(containing.len());
    for (&train_id, candidates) in containing {
        let name = classes.name(train_id).to_string();
        if candidates.len() < shots {
            return Err(ShotError::TooFewScans {
                train_id,
                name,
                available: candidates.len(),
                shots,
                min_points,
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (u64::from(train_id) << 56));
        let mut frames: Vec<FrameId> = rand::seq::index::sample(&mut rng, candidates.len(), shots)
            .into_iter()
            .map(|i| candidates[i])
            .collect();
        frames.sort_unstable();
        out.push(ClassShots {
            train_id,
            name,
            available: candidates.len(),
            frames,
        });
    }
    Ok(ShotSelection {
        shots,
        seed,
        classes: out,
        source: None,
    })
}

/// Every scan of the dataset at `dir` (all its sequences, each scan labelled) as shots: the
/// frames to learn from, and per novel class the scans holding at least `min_points` of it.
/// A class that no scan holds has no shots; the adaptation still gives it a channel.
pub fn labelled_shots(
    dir: &Path,
    classes: &DatasetClasses,
    seed: u64,
    min_points: usize,
) -> Result<(Vec<Frame>, ShotSelection), ShotError> {
    let dataset = Dataset::open(dir)?;
    let frames: Vec<Frame> = dataset
        .sequences()
        .iter()
        .flat_map(|s| s.frames.iter().cloned())
        .collect();
    if frames.is_empty() {
        return Err(ShotError::NoScans(dir.to_path_buf()));
    }
    let refs: Vec<&Frame> = frames.iter().collect();
    let containing = scans_containing(&refs, classes, min_points)?;
    let per_class: Vec<ClassShots> = containing
        .into_iter()
        .map(|(train_id, frames)| ClassShots {
            train_id,
            name: classes.name(train_id).to_string(),
            available: frames.len(),
            frames,
        })
        .collect();
    let shots = per_class.iter().map(|c| c.frames.len()).min().unwrap_or(0);
    Ok((
        frames,
        ShotSelection {
            shots,
            seed,
            classes: per_class,
            source: Some(dir.to_path_buf()),
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_support::semantic_kitti_classes as classes;

    fn containing(n: u32) -> BTreeMap<TrainId, Vec<FrameId>> {
        classes()
            .novel_ids()
            .into_iter()
            .map(|t| {
                let frames = (0..n)
                    .filter(|i| (i + u32::from(t)) % 3 != 0)
                    .map(|index| FrameId {
                        sequence: u32::from(t),
                        index,
                    })
                    .collect();
                (t, frames)
            })
            .collect()
    }

    #[test]
    fn the_same_seed_draws_the_same_scans_and_another_seed_others() {
        let classes = classes();
        let c = containing(60);
        let a = draw_shots(&c, &classes, 10, 7, 20).unwrap();
        assert_eq!(a, draw_shots(&c, &classes, 10, 7, 20).unwrap());
        assert_ne!(a, draw_shots(&c, &classes, 10, 8, 20).unwrap());
        for (class, drawn) in a.classes.iter().zip(c.values()) {
            assert_eq!(class.frames.len(), 10);
            assert!(class.frames.iter().all(|f| drawn.contains(f)));
            assert!(
                class.frames.windows(2).all(|w| w[0] < w[1]),
                "distinct and sorted"
            );
        }
        assert_eq!(a.classes.len(), 4);
        assert!(a.frames().len() <= 40);
    }

    #[test]
    fn too_few_scans_for_a_class_is_refused_naming_it() {
        let err = draw_shots(&containing(6), &classes(), 10, 1, 20).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("novel class car") && msg.contains("10 shots"),
            "{msg}"
        );
    }
}
