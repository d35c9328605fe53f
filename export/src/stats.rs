//! `lidarseg-export stats`: per split and per train class, how many points a dataset holds
//! and how many scans contain the class. Works on the synthetic set and on the real
//! SemanticKITTI alike; frames are read in parallel.

use std::fmt::Write as _;
use std::path::PathBuf;

use lidarseg_runtime::classes::{DatasetClasses, SplitName};
use lidarseg_runtime::scan::dataset::{Dataset, DatasetError, Frame};
use lidarseg_runtime::scan::file::{ScanFileError, ScanReader};
use rayon::prelude::*;

/// Why statistics could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum StatsError {
    /// The dataset could not be walked.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A label file could not be read.
    #[error(transparent)]
    Read(#[from] ScanFileError),
    /// A scan file's size could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The scan file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A label file does not have one entry per point.
    #[error("{labels} has {label_count} labels but {scan} has {points} points")]
    CountMismatch {
        /// The scan file.
        scan: PathBuf,
        /// Its points.
        points: u64,
        /// The label file.
        labels: PathBuf,
        /// Its entries.
        label_count: u64,
    },
}

/// Counts of one train class.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClassCount {
    /// Points labelled with the class.
    pub points: u64,
    /// Scans with at least one such point.
    pub scans: u64,
}

/// Counts of one split.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitStats {
    /// The split.
    pub split: SplitName,
    /// Sequences of the split present in the dataset.
    pub sequences: Vec<u32>,
    /// Labelled scans.
    pub scans: u64,
    /// Points in labelled scans.
    pub points: u64,
    /// Per train id.
    pub classes: Vec<ClassCount>,
    /// Points whose raw id the label map does not know.
    pub unknown: u64,
}

/// Counts of every split that has labelled scans.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatasetStats {
    /// Splits in the order train, valid, test.
    pub splits: Vec<SplitStats>,
}

#[derive(Default)]
struct Acc {
    scans: u64,
    points: u64,
    classes: Vec<ClassCount>,
    unknown: u64,
}

impl Acc {
    fn merge(mut self, o: Acc) -> Acc {
        if self.classes.len() < o.classes.len() {
            self.classes.resize(o.classes.len(), ClassCount::default());
        }
        for (a, b) in self.classes.iter_mut().zip(&o.classes) {
            a.points += b.points;
            a.scans += b.scans;
        }
        self.scans += o.scans;
        self.points += o.points;
        self.unknown += o.unknown;
        self
    }
}

fn count_frame(
    frame: &Frame,
    classes: &DatasetClasses,
    map: &lidarseg_runtime::classes::label_map::LabelMap,
    reader: &mut ScanReader,
    labels: &mut Vec<u32>,
) -> Result<Acc, StatsError> {
    let Some(label_path) = &frame.labels else {
        return Ok(Acc::default());
    };
    reader.read_labels(label_path, labels)?;
    let bytes = std::fs::metadata(&frame.scan)
        .map_err(|source| StatsError::Io {
            path: frame.scan.clone(),
            source,
        })?
        .len();
    let points = bytes / lidarseg_runtime::Point::BYTES as u64;
    if points != labels.len() as u64 {
        return Err(StatsError::CountMismatch {
            scan: frame.scan.clone(),
            points,
            labels: label_path.clone(),
            label_count: labels.len() as u64,
        });
    }
    let n = classes.num_train();
    let mut acc = Acc {
        scans: 1,
        points,
        classes: vec![ClassCount::default(); n],
        unknown: 0,
    };
    for &l in labels.iter() {
        match map.train_of(l) {
            Some(t) if usize::from(t) < n => acc.classes[usize::from(t)].points += 1,
            _ => acc.unknown += 1,
        }
    }
    for c in &mut acc.classes {
        c.scans = u64::from(c.points > 0);
    }
    Ok(acc)
}

/// Counts every split of `classes` present in `dataset`.
pub fn compute(dataset: &Dataset, classes: &DatasetClasses) -> Result<DatasetStats, StatsError> {
    let map = classes.label_map();
    let mut splits = Vec::new();
    for split in SplitName::ALL {
        let sequences: Vec<u32> = classes
            .split_sequences(split)
            .iter()
            .copied()
            .filter(|&s| dataset.sequence(s).is_some())
            .collect();
        if sequences.is_empty() {
            continue;
        }
        let frames = dataset.frames_of(&sequences, split)?;
        let acc = frames
            .par_iter()
            .map_init(
                || (ScanReader::new(), Vec::new()),
                |(reader, labels), f| count_frame(f, classes, &map, reader, labels),
            )
            .try_reduce(Acc::default, |a, b| Ok(a.merge(b)))?;
        if acc.scans == 0 {
            continue;
        }
        let mut per_class = acc.classes;
        per_class.resize(classes.num_train(), ClassCount::default());
        splits.push(SplitStats {
            split,
            sequences,
            scans: acc.scans,
            points: acc.points,
            classes: per_class,
            unknown: acc.unknown,
        });
    }
    Ok(DatasetStats { splits })
}

impl DatasetStats {
    /// The statistics as a Markdown table per split: train id, name, role, points, share of
    /// the split's points, reference share on real SemanticKITTI, scans containing it.
    pub fn table(&self, classes: &DatasetClasses) -> String {
        let mut out = String::new();
        for s in &self.splits {
            let seqs: Vec<String> = s.sequences.iter().map(|q| format!("{q:02}")).collect();
            let _ = writeln!(
                out,
                "\n## {} (sequences {}): {} scans, {} points, {:.0} points/scan\n",
                s.split,
                seqs.join(" "),
                s.scans,
                s.points,
                s.points as f64 / s.scans.max(1) as f64
            );
            let _ = writeln!(
                out,
                "| id | class | role | points | share % | real % | scans | scans % |"
            );
            let _ = writeln!(out, "|---:|---|---|---:|---:|---:|---:|---:|");
            for (id, c) in s.classes.iter().enumerate() {
                let Ok(tid) = u8::try_from(id) else { continue };
                let role = if classes.ignore_id() == tid {
                    "ignored"
                } else if classes.novel_ids().contains(&tid) {
                    "novel"
                } else {
                    "base"
                };
                let real = classes.train.get(id).map_or(0.0, |t| t.frequency);
                let _ = writeln!(
                    out,
                    "| {id} | {} | {role} | {} | {:.3} | {:.3} | {} | {:.1} |",
                    classes.name(tid),
                    c.points,
                    100.0 * c.points as f64 / s.points.max(1) as f64,
                    100.0 * real,
                    c.scans,
                    100.0 * c.scans as f64 / s.scans.max(1) as f64
                );
            }
            if s.unknown > 0 {
                let _ = writeln!(
                    out,
                    "\n{} points have raw ids outside the label map",
                    s.unknown
                );
            }
        }
        out
    }

    /// The split's statistics, if the dataset has it.
    pub fn split(&self, split: SplitName) -> Option<&SplitStats> {
        self.splits.iter().find(|s| s.split == split)
    }
}
