//! Input channel statistics of a dataset: the mean and standard deviation of each of the
//! five channels over the filled pixels of the projected scans, as the network sees them.
//! Computed from the training data actually used and stored in the model bundle.

use rayon::prelude::*;

use lidarseg_runtime::Point;
use lidarseg_runtime::projection::{
    CHANNELS, EMPTY, Normalization, ProjectionError, RangeProjector,
};
use lidarseg_runtime::scan::dataset::Frame;
use lidarseg_runtime::scan::file::{ScanFileError, ScanReader};
use lidarseg_runtime::scan::sensor::SensorConfig;

/// Running sums of the channels over filled pixels.
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    pixels: u64,
    sum: [f64; CHANNELS],
    sum_sq: [f64; CHANNELS],
}

impl Moments {
    fn merge(mut self, other: Self) -> Self {
        self.pixels += other.pixels;
        for c in 0..CHANNELS {
            self.sum[c] += other.sum[c];
            self.sum_sq[c] += other.sum_sq[c];
        }
        self
    }
}

/// Why channel statistics could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum NormalizationError {
    /// A scan could not be read.
    #[error(transparent)]
    File(#[from] ScanFileError),
    /// A scan could not be projected.
    #[error("{scan}: {source}")]
    Projection {
        /// The scan.
        scan: std::path::PathBuf,
        /// Why.
        source: ProjectionError,
    },
    /// No frame had a filled pixel.
    #[error("no filled pixel in the {frames} frames given: cannot compute channel statistics")]
    Empty {
        /// Frames given.
        frames: usize,
    },
}

/// The channel statistics of `frames` projected with `sensor`, using every `stride`-th
/// frame (1 = all), of remission scaled per scan to `remission_reference` where that is set
/// (which the result keeps).
pub fn channel_statistics(
    sensor: &SensorConfig,
    frames: &[&Frame],
    stride: usize,
    remission_reference: Option<f32>,
) -> Result<Normalization, NormalizationError> {
    let raw = Normalization {
        remission_reference,
        ..Normalization::identity()
    };
    let chosen: Vec<&Frame> = frames.iter().step_by(stride.max(1)).copied().collect();
    let moments = chosen
        .par_iter()
        .map_init(
            || {
                (
                    RangeProjector::new(sensor, raw),
                    ScanReader::new(),
                    Vec::<Point>::new(),
                )
            },
            |(projector, reader, points), frame| {
                reader.read_points(&frame.scan, sensor.max_points, points)?;
                projector
                    .project(points)
                    .map_err(|source| NormalizationError::Projection {
                        scan: frame.scan.clone(),
                        source,
                    })?;
                let pixels = projector.image().pixels();
                let input = projector.input();
                let mut m = Moments::default();
                for (p, &idx) in projector.pixel_point().iter().enumerate() {
                    if idx == EMPTY {
                        continue;
                    }
                    m.pixels += 1;
                    for c in 0..CHANNELS {
                        let v = f64::from(input[c * pixels + p]);
                        m.sum[c] += v;
                        m.sum_sq[c] += v * v;
                    }
                }
                Ok::<_, NormalizationError>(m)
            },
        )
        .try_reduce(Moments::default, |a, b| Ok(a.merge(b)))?;
    if moments.pixels == 0 {
        return Err(NormalizationError::Empty {
            frames: chosen.len(),
        });
    }
    let n = moments.pixels as f64;
    let mut norm = raw;
    for c in 0..CHANNELS {
        let mean = moments.sum[c] / n;
        let var = (moments.sum_sq[c] / n - mean * mean).max(0.0);
        norm.means[c] = mean as f32;
        // A constant channel keeps std 1 so normalisation stays finite.
        norm.stds[c] = if var > 1e-12 { var.sqrt() as f32 } else { 1.0 };
    }
    Ok(norm)
}
