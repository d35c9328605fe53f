//! One training or evaluation sample: a scan read from disk, its labels mapped to the
//! stage's target channels, optionally augmented, projected with the runtime's own
//! projector (the one serving uses), and optionally cropped to a horizontal window.

use std::path::PathBuf;

use lidarseg_runtime::Point;
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::classes::label_map::{LabelMap, UnknownRawIds};
use lidarseg_runtime::classes::table::{ClassTable, IGNORE_TARGET, TargetPolicy};
use lidarseg_runtime::projection::{CHANNELS, Normalization, ProjectionError, RangeProjector};
use lidarseg_runtime::scan::dataset::Frame;
use lidarseg_runtime::scan::file::{ScanFileError, ScanReader};
use lidarseg_runtime::scan::sensor::SensorConfig;

use super::augment::AugmentConfig;
use super::perturb::Perturbation;

/// Why a sample could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SampleError {
    /// The scan or label file could not be read.
    #[error(transparent)]
    File(#[from] ScanFileError),
    /// The frame has no label file, but a labelled sample was asked for.
    #[error("{scan}: no labels; training and evaluation need labelled sequences")]
    Unlabelled {
        /// The scan.
        scan: PathBuf,
    },
    /// A label carries a raw id the dataset config does not know.
    #[error("{path}: {source}")]
    UnknownLabel {
        /// The label file.
        path: PathBuf,
        /// Which ids.
        source: UnknownRawIds,
    },
    /// The scan cannot be projected.
    #[error("{scan}: {source}")]
    Projection {
        /// The scan.
        scan: PathBuf,
        /// Why.
        source: ProjectionError,
    },
}

/// A projected, labelled range image `[CHANNELS, height, width]` with targets `[height, width]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Normalised input, channel-major, zero at empty pixels.
    pub input: Vec<f32>,
    /// Target channel per pixel, [`IGNORE_TARGET`] where no loss counts.
    pub target: Vec<u8>,
    /// Rows.
    pub height: usize,
    /// Columns (the crop width when cropped).
    pub width: usize,
}

/// Where to take a horizontal crop: `width` columns starting at column `start` (wrapping
/// around the 360-degree seam).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Crop {
    /// First column.
    pub start: usize,
    /// Columns.
    pub width: usize,
}

/// Makes samples, reusing its buffers from frame to frame.
#[derive(Debug)]
pub struct SampleBuilder {
    sensor: SensorConfig,
    projector: RangeProjector,
    reader: ScanReader,
    label_map: LabelMap,
    target_map: [u8; 256],
    max_points: usize,
    points: Vec<Point>,
    raw: Vec<u32>,
    train: Vec<u8>,
    pixel_target: Vec<u8>,
}

impl SampleBuilder {
    /// A builder for `sensor`'s images, normalised with `norm`, with targets for `table`
    /// under `policy`.
    pub fn new(
        sensor: &SensorConfig,
        norm: Normalization,
        classes: &DatasetClasses,
        table: &ClassTable,
        policy: TargetPolicy,
    ) -> Self {
        Self {
            sensor: sensor.clone(),
            projector: RangeProjector::new(sensor, norm),
            reader: ScanReader::new(),
            label_map: classes.label_map(),
            target_map: table.target_map(classes, policy),
            max_points: sensor.max_points,
            points: Vec::new(),
            raw: Vec::new(),
            train: Vec::new(),
            pixel_target: vec![IGNORE_TARGET; sensor.image.pixels()],
        }
    }

    /// The projector, holding the last scan's projection.
    pub fn projector(&self) -> &RangeProjector {
        &self.projector
    }

    /// Reads `frame` and its labels, mapping raw ids to train ids; returns the points and
    /// their train ids.
    pub fn read(&mut self, frame: &Frame) -> Result<(&[Point], &[u8]), SampleError> {
        let labels = frame
            .labels
            .as_ref()
            .ok_or_else(|| SampleError::Unlabelled {
                scan: frame.scan.clone(),
            })?;
        self.reader.read_labelled(
            &frame.scan,
            labels,
            self.max_points,
            &mut self.points,
            &mut self.raw,
        )?;
        self.label_map
            .map_into(&self.raw, &mut self.train)
            .map_err(|source| SampleError::UnknownLabel {
                path: labels.clone(),
                source,
            })?;
        Ok((&self.points, &self.train))
    }

    /// Reads the points of `frame` alone (for a frame without labels, e.g. of a test split);
    /// [`Self::train_ids`] is then empty.
    pub fn read_points(&mut self, frame: &Frame) -> Result<&[Point], SampleError> {
        self.reader
            .read_points(&frame.scan, self.max_points, &mut self.points)?;
        self.train.clear();
        Ok(&self.points)
    }

    /// The train ids of the points last read (empty after [`Self::read_points`]).
    pub fn train_ids(&self) -> &[u8] {
        &self.train
    }

    /// Applies `perturbation` (drawn from `key`) to the points last read, and to their train
    /// ids where it removes points.
    pub fn perturb(&mut self, perturbation: &Perturbation, key: u64) {
        perturbation.apply(&self.sensor, key, &mut self.points, &mut self.train);
    }

    /// Projects the points last returned by [`Self::read`] (unaugmented), for evaluation;
    /// the projector then holds the scan's input image and point-pixel map.
    pub fn project_read(&mut self, frame: &Frame) -> Result<&RangeProjector, SampleError> {
        self.projector
            .project(&self.points)
            .map_err(|source| SampleError::Projection {
                scan: frame.scan.clone(),
                source,
            })?;
        Ok(&self.projector)
    }

    /// Reads `frame`, augments it (if `augment` is given, with its random source), maps its
    /// labels to targets and projects it; [`Self::targets`] and [`Self::cut`] then give its
    /// target image and its sample.
    pub fn project_augmented<R: rand::Rng>(
        &mut self,
        frame: &Frame,
        augment: Option<(&AugmentConfig, &mut R)>,
    ) -> Result<(), SampleError> {
        self.read(frame)?;
        if let Some((config, rng)) = augment {
            config.apply(rng, &mut self.points, &mut self.train);
        }
        for t in &mut self.train {
            *t = self.target_map[usize::from(*t)];
        }
        self.projector
            .project(&self.points)
            .map_err(|source| SampleError::Projection {
                scan: frame.scan.clone(),
                source,
            })?;
        self.projector
            .pixel_values(&self.train, IGNORE_TARGET, &mut self.pixel_target);
        Ok(())
    }

    /// The target channel of every pixel of the last [`Self::project_augmented`] scan,
    /// row-major over the whole image.
    pub fn targets(&self) -> &[u8] {
        &self.pixel_target
    }

    /// The sample of the last [`Self::project_augmented`] scan, cut to `crop` (the whole
    /// image for `None`).
    pub fn cut(&self, crop: Option<Crop>) -> Sample {
        let image = self.projector.image();
        let (h, w) = (image.height, image.width);
        let crop = crop.unwrap_or(Crop { start: 0, width: w });
        let cw = crop.width.min(w);
        let mut input = vec![0.0f32; CHANNELS * h * cw];
        let mut target = vec![IGNORE_TARGET; h * cw];
        let full = self.projector.input();
        for v in 0..h {
            for (j, u) in (crop.start..crop.start + cw).map(|u| u % w).enumerate() {
                for c in 0..CHANNELS {
                    input[(c * h + v) * cw + j] = full[(c * h + v) * w + u];
                }
                target[v * cw + j] = self.pixel_target[v * w + u];
            }
        }
        Sample {
            input,
            target,
            height: h,
            width: cw,
        }
    }
}
