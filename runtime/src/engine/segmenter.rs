//! [`Segmenter`]: one scan in, one train id per point out — projection, backbone, head,
//! argmax, unprojection (or kNN), class lookup — with every buffer sized once from the
//! bundle's sensor.
//!
//! Hot-path contract: [`Segmenter::process`] is the only time-critical call. It allocates
//! nothing in our code (the input tensor, the label image and the per-point buffers are
//! reused; tract allocates its own intermediate tensors inside each run), takes no lock,
//! does no I/O and no logging. Construction and [`Segmenter::warm`] are set-up.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tract_onnx::prelude::*;

use crate::bundle::load::LoadedBundle;
use crate::bundle::manifest::Manifest;
use crate::class_table::IGNORE_TARGET;
use crate::classes::TrainId;
use crate::knn::KnnRefiner;
use crate::point::Point;
use crate::projection::{CHANNELS, ProjectionError, ProjectionStats, RangeProjector};
use crate::unprojection::label_points;

use super::network::{Network, NetworkError};

/// Why a scan could not be segmented. The segmenter stays usable after any of them.
#[derive(Debug, thiserror::Error)]
pub enum SegmentError {
    /// The scan does not fit the buffers (more points than the sensor's maximum).
    #[error(transparent)]
    Projection(#[from] ProjectionError),
    /// A network run failed.
    #[error(transparent)]
    Network(#[from] NetworkError),
    /// The caller's label buffer is shorter than the scan.
    #[error("label buffer holds {capacity} labels, the scan has {points} points")]
    LabelBuffer {
        /// Labels the buffer holds.
        capacity: usize,
        /// Points in the scan.
        points: usize,
    },
    /// A tensor is not the `f32` tensor of the manifest's shape (input or logits).
    #[error("tensor: {0}")]
    Tensor(String),
}

/// Time spent in each stage of one [`Segmenter::process`] call.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StageTimes {
    /// Projection into the normalised range image (and the copy into the input tensor).
    pub project: Duration,
    /// The backbone network.
    pub backbone: Duration,
    /// The head network.
    pub head: Duration,
    /// Argmax, unprojection / kNN and the class lookup.
    pub post: Duration,
}

impl StageTimes {
    /// The sum of the stages.
    pub fn total(&self) -> Duration {
        self.project + self.backbone + self.head + self.post
    }
}

/// The result of one scan besides its labels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanOutcome {
    /// Where the scan's points went.
    pub projection: ProjectionStats,
    /// Stage times.
    pub times: StageTimes,
}

/// A loaded bundle ready to label scans.
#[derive(Debug)]
pub struct Segmenter {
    manifest: Manifest,
    projector: RangeProjector,
    backbone: Network,
    head: Network,
    knn: Option<KnnRefiner>,
    input: Arc<Tensor>,
    channel_to_train: Vec<TrainId>,
    ignore: TrainId,
    best: Vec<f32>,
    pixel_channels: Vec<u8>,
    point_channels: Vec<u8>,
}

impl Segmenter {
    /// A segmenter over `bundle`'s networks, refining labels with `knn` when given.
    /// `ignore` is the train id published for background and for skipped points.
    pub fn new(
        bundle: LoadedBundle,
        knn: Option<KnnRefiner>,
        ignore: TrainId,
    ) -> Result<Self, SegmentError> {
        let manifest = bundle.manifest;
        let sensor = &manifest.sensor;
        let projector = RangeProjector::new(sensor, manifest.input.normalization);
        let image = sensor.image;
        let pixels = image.pixels();
        let input = Tensor::zero::<f32>(&[1, CHANNELS, image.height, image.width])
            .map_err(|e| SegmentError::Tensor(format!("input: {e}")))?;
        Ok(Self {
            channel_to_train: manifest.classes.channel_to_train(),
            projector,
            backbone: bundle.backbone,
            head: bundle.head,
            knn,
            input: Arc::new(input),
            ignore,
            best: vec![f32::NEG_INFINITY; pixels],
            pixel_channels: vec![0; pixels],
            point_channels: vec![IGNORE_TARGET; sensor.max_points],
            manifest,
        })
    }

    /// The manifest of the bundle being served.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The train id published for background and for skipped points.
    pub fn ignore(&self) -> TrainId {
        self.ignore
    }

    /// The most points a scan may have.
    pub fn max_points(&self) -> usize {
        self.manifest.sensor.max_points
    }

    /// Runs both networks twice on an empty image, so that the first real scan does not pay
    /// for tract's lazy set-up.
    pub fn warm(&mut self) -> Result<(), SegmentError> {
        for _ in 0..2 {
            let features = self.backbone.run(TValue::from_const(self.input.clone()))?;
            self.head.run(features)?;
        }
        Ok(())
    }

    /// Labels `points` into `labels[..points.len()]`: one train id per point, the ignore id
    /// for background and for points the projection skipped.
    pub fn process(
        &mut self,
        points: &[Point],
        labels: &mut [TrainId],
    ) -> Result<ScanOutcome, SegmentError> {
        if labels.len() < points.len() {
            return Err(SegmentError::LabelBuffer {
                capacity: labels.len(),
                points: points.len(),
            });
        }
        let t0 = Instant::now();
        let projection = self.projector.project(points)?;
        self.fill_input()?;
        let t1 = Instant::now();
        let features = self.backbone.run(TValue::from_const(self.input.clone()))?;
        let t2 = Instant::now();
        let logits = self.head.run(features)?;
        let t3 = Instant::now();
        self.argmax(&logits)?;
        drop(logits);
        label_points(
            &self.projector,
            &self.pixel_channels,
            self.knn.as_ref(),
            &self.channel_to_train,
            self.ignore,
            &mut self.point_channels,
            labels,
        );
        let t4 = Instant::now();
        Ok(ScanOutcome {
            projection,
            times: StageTimes {
                project: t1 - t0,
                backbone: t2 - t1,
                head: t3 - t2,
                post: t4 - t3,
            },
        })
    }

    /// Copies the projector's normalised image into the reused input tensor.
    fn fill_input(&mut self) -> Result<(), SegmentError> {
        let input = Arc::get_mut(&mut self.input).ok_or_else(|| {
            SegmentError::Tensor("the input tensor is still held by tract".to_string())
        })?;
        let mut view = input
            .try_as_plain_ram_mut()
            .map_err(|e| SegmentError::Tensor(format!("input: {e}")))?;
        let slice = view
            .as_slice_mut::<f32>()
            .map_err(|e| SegmentError::Tensor(format!("input: {e}")))?;
        slice.copy_from_slice(self.projector.input());
        Ok(())
    }

    /// Per pixel, the channel of the largest logit (the first on ties), into
    /// `pixel_channels`.
    fn argmax(&mut self, logits: &Tensor) -> Result<(), SegmentError> {
        let pixels = self.pixel_channels.len();
        let view = logits
            .try_as_plain_ram()
            .map_err(|e| SegmentError::Tensor(format!("logits: {e}")))?;
        let values = view
            .as_slice::<f32>()
            .map_err(|e| SegmentError::Tensor(format!("logits: {e}")))?;
        let k = self.channel_to_train.len();
        if values.len() != k * pixels {
            return Err(SegmentError::Tensor(format!(
                "logits have {} values, expected {k} x {pixels}",
                values.len()
            )));
        }
        self.best.fill(f32::NEG_INFINITY);
        self.pixel_channels.fill(0);
        for (c, plane) in values.chunks_exact(pixels).enumerate() {
            let c = c as u8;
            for ((best, channel), &v) in self
                .best
                .iter_mut()
                .zip(self.pixel_channels.iter_mut())
                .zip(plane)
            {
                if v > *best {
                    *best = v;
                    *channel = c;
                }
            }
        }
        Ok(())
    }
}
