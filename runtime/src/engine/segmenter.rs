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

use crate::bundle::manifest::{Manifest, NetworkSpec};
use crate::classes::TrainId;
use crate::engine::load::{LoadedBundle, LoadedHead};
use crate::projection::knn::KnnRefiner;
use crate::projection::unprojection::{LabelScratch, label_points};
use crate::projection::{CHANNELS, ProjectionError, ProjectionStats, RangeProjector};
use crate::scan::point::Point;
use crate::threads::fork::{Fork, Helper};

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
    /// The helper thread could not be started.
    #[error("starting the helper thread: {0}")]
    Helper(std::io::Error),
}

/// Time spent in each stage of one [`Segmenter::process`] call.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StageTimes {
    /// Projection into the normalised range image (written straight into the input tensor).
    pub project: Duration,
    /// The backbone network.
    pub backbone: Duration,
    /// The head network.
    pub head: Duration,
    /// Argmax over the logits into the label image.
    pub argmax: Duration,
    /// Per-point labels: kNN refinement (or plain unprojection) and the class lookup.
    pub points: Duration,
}

impl StageTimes {
    /// The sum of the stages.
    pub fn total(&self) -> Duration {
        self.project + self.backbone + self.head + self.argmax + self.points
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

/// A head-only bundle's head, ready to replace a segmenter's head: warmed, with its class
/// lookup built, so that [`Segmenter::swap_head`] only moves values.
#[derive(Debug)]
pub struct ReadyHead {
    /// The manifest the segmenter reports after the swap: the head bundle's, with the
    /// backbone spec of the backbone it runs on.
    pub manifest: Manifest,
    head: Network,
    channel_to_train: Vec<TrainId>,
}

impl ReadyHead {
    /// The head of a head-only bundle, its manifest completed with `backbone` (the spec of
    /// the loaded backbone), warmed on zero features.
    pub fn new(bundle: LoadedHead, backbone: Option<NetworkSpec>) -> Result<Self, SegmentError> {
        let mut manifest = bundle.manifest;
        manifest.backbone = backbone;
        let mut head = bundle.head;
        let features = Tensor::zero::<f32>(head.input_shape())
            .map_err(|e| SegmentError::Tensor(format!("features: {e}")))?;
        let features = Arc::new(features);
        for _ in 0..2 {
            head.run(TValue::from_const(features.clone()))?;
        }
        Ok(Self {
            channel_to_train: manifest.classes.channel_to_train(),
            manifest,
            head,
        })
    }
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
    pixel_channels: Vec<u8>,
    scratch: LabelScratch,
    helper: Option<Helper>,
}

impl Segmenter {
    /// A segmenter over `bundle`'s networks, refining labels with `knn` when given.
    /// `ignore` is the train id published for background and for skipped points. With
    /// `helper`, a second thread takes half of projection, argmax and kNN (the networks run
    /// as tract's thread setting says).
    pub fn new(
        bundle: LoadedBundle,
        knn: Option<KnnRefiner>,
        ignore: TrainId,
        helper: bool,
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
            pixel_channels: vec![0; pixels],
            scratch: LabelScratch::new(sensor.max_points, image),
            helper: if helper {
                Some(Helper::spawn("lidarseg-helper").map_err(SegmentError::Helper)?)
            } else {
                None
            },
            manifest,
        })
    }

    /// The manifest of the bundle being served.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The shape of the backbone's features (a new head's input).
    pub fn features_shape(&self) -> &[usize] {
        self.backbone.output_shape()
    }

    /// Replaces the head, class table and manifest by `head`'s, between two scans; returns
    /// the replaced ones as a [`ReadyHead`] (for a rollback, or to be dropped off the
    /// serving thread). Moves values only: no allocation, no tract work.
    pub fn swap_head(&mut self, mut head: ReadyHead) -> ReadyHead {
        std::mem::swap(&mut self.head, &mut head.head);
        std::mem::swap(&mut self.channel_to_train, &mut head.channel_to_train);
        std::mem::swap(&mut self.manifest, &mut head.manifest);
        head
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
        warm_pair(&mut self.backbone, &mut self.head, self.input.clone())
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
        let input = Arc::get_mut(&mut self.input).ok_or_else(|| {
            SegmentError::Tensor("the input tensor is still held by tract".to_string())
        })?;
        let mut view = input
            .try_as_plain_ram_mut()
            .map_err(|e| SegmentError::Tensor(format!("input: {e}")))?;
        let slice = view
            .as_slice_mut::<f32>()
            .map_err(|e| SegmentError::Tensor(format!("input: {e}")))?;
        let projection = self
            .projector
            .project_into(points, &mut self.helper, slice)?;
        let t1 = Instant::now();
        let features = self.backbone.run(TValue::from_const(self.input.clone()))?;
        let t2 = Instant::now();
        let logits = self.head.run(features)?;
        let t3 = Instant::now();
        self.argmax(&logits)?;
        drop(logits);
        let t4 = Instant::now();
        label_points(
            &self.projector,
            &self.pixel_channels,
            self.knn.as_ref(),
            &self.channel_to_train,
            self.ignore,
            &mut self.scratch,
            labels,
            &mut self.helper,
        );
        let t5 = Instant::now();
        Ok(ScanOutcome {
            projection,
            times: StageTimes {
                project: t1 - t0,
                backbone: t2 - t1,
                head: t3 - t2,
                argmax: t4 - t3,
                points: t5 - t4,
            },
        })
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
        let mid = pixels / 2;
        let (channels_a, channels_b) = self.pixel_channels.split_at_mut(mid);
        self.helper.join(
            || argmax_run(values, pixels, 0, channels_a),
            || argmax_run(values, pixels, mid, channels_b),
        );
        Ok(())
    }
}

/// Runs `backbone` then `head` twice on `input`.
fn warm_pair(
    backbone: &mut Network,
    head: &mut Network,
    input: Arc<Tensor>,
) -> Result<(), SegmentError> {
    for _ in 0..2 {
        let features = backbone.run(TValue::from_const(input.clone()))?;
        head.run(features)?;
    }
    Ok(())
}

/// Runs a loaded bundle's networks twice on an empty image, as [`Segmenter::warm`] does,
/// before a segmenter is made of them (the loader warms off the serving thread).
pub fn warm_networks(bundle: &mut LoadedBundle) -> Result<(), SegmentError> {
    let input = Tensor::zero::<f32>(bundle.backbone.input_shape())
        .map_err(|e| SegmentError::Tensor(format!("input: {e}")))?;
    warm_pair(&mut bundle.backbone, &mut bundle.head, Arc::new(input))
}

/// Per pixel of `pixels`-pixel planes of logits `values` (channel-major, as the head writes
/// them), the channel of the largest logit (the first on ties), into `channels` (one per
/// pixel): the serving path's argmax, for callers that run the networks themselves (offline
/// evaluation of a bundle).
pub fn argmax_channels(values: &[f32], pixels: usize, channels: &mut [u8]) {
    let n = pixels.min(channels.len());
    argmax_run(values, pixels, 0, &mut channels[..n]);
}

/// Pixels per tile of [`argmax_run`]: its running maxima and channels stay in the first-level
/// cache while every channel's plane streams past once.
const ARGMAX_TILE: usize = 1024;

/// Per pixel `offset..offset + channels.len()` of `pixels`-pixel planes of logits `values`:
/// the channel of the largest logit (the first on ties).
fn argmax_run(values: &[f32], pixels: usize, offset: usize, channels: &mut [u8]) {
    let mut best = [f32::NEG_INFINITY; ARGMAX_TILE];
    for (t, channels) in channels.chunks_mut(ARGMAX_TILE).enumerate() {
        let start = offset + t * ARGMAX_TILE;
        let best = &mut best[..channels.len()];
        best.fill(f32::NEG_INFINITY);
        channels.fill(0);
        for (c, plane) in values.chunks_exact(pixels).enumerate() {
            let c = c as u8;
            let plane = &plane[start..start + best.len()];
            // Branch-free, so that the compiler vectorises it.
            for ((best, channel), &v) in best.iter_mut().zip(channels.iter_mut()).zip(plane) {
                let better = v > *best;
                *best = if better { v } else { *best };
                *channel = if better { c } else { *channel };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_takes_the_first_largest_channel_across_tiles_and_halves() {
        let (k, pixels) = (5usize, 3 * ARGMAX_TILE + 17);
        // Logits with many ties: small integers from a fixed pseudo-random sequence.
        let mut state = 12345u32;
        let values: Vec<f32> = (0..k * pixels)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (state >> 28) as f32
            })
            .collect();
        let expected: Vec<u8> = (0..pixels)
            .map(|p| {
                let mut best = 0;
                for c in 1..k {
                    if values[c * pixels + p] > values[best * pixels + p] {
                        best = c;
                    }
                }
                best as u8
            })
            .collect();
        let mid = pixels / 2;
        let mut channels = vec![99u8; pixels];
        let (a, b) = channels.split_at_mut(mid);
        argmax_run(&values, pixels, 0, a);
        argmax_run(&values, pixels, mid, b);
        assert_eq!(channels, expected);
    }
}
