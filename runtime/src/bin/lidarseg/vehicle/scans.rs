//! Where `replay`, `bench` and `demo` get their scans: a dataset sequence, cycled when more
//! scans are asked for than it holds, or without a dataset the library's street canyon
//! traced with the sensor's own beams (unlabelled: good for timing, not for scores).

use std::path::Path;

use anyhow::Context;

use lidarseg_runtime::Point;
use lidarseg_runtime::classes::label_map::LabelMap;
use lidarseg_runtime::classes::{DatasetClasses, TrainId};
use lidarseg_runtime::scan::dataset::{Dataset, Frame};
use lidarseg_runtime::scan::file::ScanReader;
use lidarseg_runtime::scan::sensor::SensorConfig;
use lidarseg_runtime::tools::street::street_scan;

/// A source of scans with their ground truth.
pub enum ScanSource {
    /// The frames of one dataset sequence.
    Dataset {
        frames: Vec<Frame>,
        reader: ScanReader,
        raw: Vec<u32>,
        label_map: LabelMap,
        ignore: TrainId,
    },
    /// The traced street of a sensor.
    Street {
        sensor: Box<SensorConfig>,
        ignore: TrainId,
    },
}

impl ScanSource {
    /// The frames of `sequence` of the dataset at `root`, the first `limit` of them if given.
    pub fn dataset(
        root: &Path,
        sequence: u32,
        limit: Option<usize>,
        classes: &DatasetClasses,
    ) -> anyhow::Result<Self> {
        let dataset = Dataset::open(root)?;
        let frames: Vec<Frame> = dataset
            .sequence(sequence)
            .with_context(|| format!("{}: no sequence {sequence:02}", root.display()))?
            .frames
            .iter()
            .take(limit.unwrap_or(usize::MAX))
            .cloned()
            .collect();
        anyhow::ensure!(
            !frames.is_empty(),
            "{}: sequence {sequence:02} has no scans",
            root.display()
        );
        Ok(Self::Dataset {
            frames,
            reader: ScanReader::new(),
            raw: Vec::new(),
            label_map: classes.label_map(),
            ignore: classes.ignore_id(),
        })
    }

    /// The traced street for `sensor`.
    pub fn street(sensor: &SensorConfig, classes: &DatasetClasses) -> Self {
        Self::Street {
            sensor: Box::new(sensor.clone()),
            ignore: classes.ignore_id(),
        }
    }

    /// Distinct scans before the source repeats.
    pub fn distinct(&self) -> usize {
        match self {
            Self::Dataset { frames, .. } => frames.len(),
            Self::Street { .. } => usize::MAX,
        }
    }

    /// The dataset frame (sequence, index) of scan `i`, cycling as [`Self::read`] does;
    /// `None` for the traced street.
    pub fn frame_id(&self, i: usize) -> Option<(u32, u32)> {
        match self {
            Self::Dataset { frames, .. } => {
                let frame = &frames[i % frames.len()];
                Some((frame.sequence, frame.index))
            }
            Self::Street { .. } => None,
        }
    }

    /// Reads scan `i` (cycling through the source) into `points`, and its ground truth
    /// (the ignore id where unlabelled) into `truth`.
    pub fn read(
        &mut self,
        i: usize,
        max_points: usize,
        points: &mut Vec<Point>,
        truth: &mut Vec<TrainId>,
    ) -> anyhow::Result<()> {
        match self {
            Self::Dataset {
                frames,
                reader,
                raw,
                label_map,
                ignore,
            } => {
                let frame = &frames[i % frames.len()];
                match &frame.labels {
                    Some(l) => {
                        reader.read_labelled(&frame.scan, l, max_points, points, raw)?;
                        label_map
                            .map_into(raw, truth)
                            .with_context(|| l.display().to_string())?;
                    }
                    None => {
                        reader.read_points(&frame.scan, max_points, points)?;
                        truth.clear();
                        truth.resize(points.len(), *ignore);
                    }
                }
            }
            Self::Street { sensor, ignore } => {
                street_scan(sensor, i, max_points, points);
                truth.clear();
                truth.resize(points.len(), *ignore);
            }
        }
        Ok(())
    }
}
