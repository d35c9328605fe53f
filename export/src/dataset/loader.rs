//! Batches of samples made in background threads, so the trainer never waits on disk or
//! projection. Each epoch's order and every sample's augmentation derive from the seed, the
//! epoch and the sample's position alone, so a run repeats exactly whatever the thread
//! timing.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::classes::table::{ClassTable, TargetPolicy};
use lidarseg_runtime::projection::Normalization;
use lidarseg_runtime::scan::dataset::Frame;
use lidarseg_runtime::scan::sensor::SensorConfig;

use super::augment::AugmentConfig;
use super::focus::CropFocus;
use super::sample::{Crop, SampleBuilder, SampleError};
use crate::seed::finalize;

/// Everything needed to make a sample, shared by the worker threads.
#[derive(Debug, Clone)]
pub struct SampleSource {
    /// The sensor (image size, limits).
    pub sensor: SensorConfig,
    /// Input normalisation.
    pub norm: Normalization,
    /// Dataset classes.
    pub classes: DatasetClasses,
    /// The model's output channels.
    pub table: ClassTable,
    /// How labels become targets in this stage.
    pub policy: TargetPolicy,
}

impl SampleSource {
    /// A sample builder for this source.
    pub fn builder(&self) -> SampleBuilder {
        SampleBuilder::new(
            &self.sensor,
            self.norm,
            &self.classes,
            &self.table,
            self.policy,
        )
    }
}

/// How an epoch is cut into batches.
#[derive(Debug, Clone, PartialEq)]
pub struct LoaderConfig {
    /// Samples per batch (the last batch of an epoch may be smaller).
    pub batch_size: usize,
    /// Width of the random horizontal crop; `None` for the full image.
    pub crop_width: Option<usize>,
    /// Rare-class crops: how often a crop is centred on a pixel of which channels; `None`
    /// for uniform crops only.
    pub focus: Option<CropFocus>,
    /// Augmentations; `None` for none.
    pub augment: Option<AugmentConfig>,
    /// Shuffle the frames each epoch.
    pub shuffle: bool,
    /// Seed of the order and the augmentations.
    pub seed: u64,
    /// Background threads making batches.
    pub workers: usize,
    /// Batches each worker may have ready ahead of the trainer.
    pub prefetch: usize,
}

/// Samples stacked along a leading batch axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// Inputs `[size, CHANNELS, height, width]`.
    pub inputs: Vec<f32>,
    /// Targets `[size, height, width]`.
    pub targets: Vec<u8>,
    /// Samples in the batch.
    pub size: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `(sequence, frame)` of each sample.
    pub frames: Vec<(u32, u32)>,
}

impl Batch {
    /// The batch cut into `parts` consecutive batches of near-equal size (the first ones one
    /// sample larger), or fewer when it holds fewer samples; every part holds at least one.
    pub fn split(&self, parts: usize) -> Vec<Batch> {
        let parts = parts.clamp(1, self.size.max(1));
        let input_len = self.inputs.len() / self.size.max(1);
        let target_len = self.targets.len() / self.size.max(1);
        let (base, extra) = (self.size / parts, self.size % parts);
        let mut start = 0;
        (0..parts)
            .map(|i| {
                let size = base + usize::from(i < extra);
                let range = start..start + size;
                start += size;
                Batch {
                    inputs: self.inputs[range.start * input_len..range.end * input_len].to_vec(),
                    targets: self.targets[range.start * target_len..range.end * target_len]
                        .to_vec(),
                    size,
                    height: self.height,
                    width: self.width,
                    frames: self.frames[range].to_vec(),
                }
            })
            .collect()
    }
}

/// A value drawn from the seed, the epoch and a position, independent of any other draw.
fn stream_seed(seed: u64, epoch: u64, position: u64) -> u64 {
    // SplitMix64's output function over the three, so neighbouring positions give unrelated
    // streams.
    finalize(
        seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ position.wrapping_mul(0xD1B5_4A32_D192_ED03),
    )
}

/// The frame order of `epoch`: a permutation of `0..n` (identity without shuffling).
pub fn epoch_order(n: usize, seed: u64, epoch: u64, shuffle: bool) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    if shuffle {
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(stream_seed(
            seed,
            epoch,
            u64::MAX,
        )));
    }
    order
}

fn make_batch(
    builder: &mut SampleBuilder,
    frames: &[Frame],
    positions: &[usize],
    order: &[usize],
    epoch: u64,
    config: &LoaderConfig,
) -> Result<Batch, SampleError> {
    let mut batch: Option<Batch> = None;
    for &pos in positions {
        let frame = &frames[order[pos]];
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(config.seed, epoch, pos as u64));
        let width = builder.projector().image().width;
        let crop = config.crop_width.filter(|&c| c < width).map(|c| Crop {
            start: rng.random_range(0..width),
            width: c,
        });
        builder.project_augmented(frame, config.augment.as_ref().map(|a| (a, &mut rng)))?;
        // The focus draws come after the augmentation's, so runs without a focus keep the
        // random streams (and the samples) they had before it existed.
        let crop = crop.map(|crop| {
            match config
                .focus
                .as_ref()
                .and_then(|f| f.column(builder.targets(), width, &mut rng))
            {
                Some(u) => Crop {
                    start: (u + width - crop.width / 2) % width,
                    ..crop
                },
                None => crop,
            }
        });
        let sample = builder.cut(crop);
        let b = batch.get_or_insert_with(|| Batch {
            inputs: Vec::with_capacity(sample.input.len() * positions.len()),
            targets: Vec::with_capacity(sample.target.len() * positions.len()),
            size: 0,
            height: sample.height,
            width: sample.width,
            frames: Vec::with_capacity(positions.len()),
        });
        b.inputs.extend_from_slice(&sample.input);
        b.targets.extend_from_slice(&sample.target);
        b.size += 1;
        b.frames.push((frame.sequence, frame.index));
    }
    Ok(batch.unwrap_or(Batch {
        inputs: Vec::new(),
        targets: Vec::new(),
        size: 0,
        height: 0,
        width: 0,
        frames: Vec::new(),
    }))
}

/// The batches of one epoch, in order, made ahead by background workers.
pub struct EpochBatches {
    receivers: Vec<Receiver<Result<Batch, SampleError>>>,
    workers: Vec<JoinHandle<()>>,
    next: usize,
    batches: usize,
}

impl EpochBatches {
    /// Starts making the batches of `epoch` over `frames`.
    pub fn start(
        source: &SampleSource,
        frames: Arc<[Frame]>,
        epoch: u64,
        config: &LoaderConfig,
    ) -> Self {
        let batch_size = config.batch_size.max(1);
        let order: Arc<[usize]> =
            epoch_order(frames.len(), config.seed, epoch, config.shuffle).into();
        let batches = frames.len().div_ceil(batch_size);
        let n_workers = config.workers.clamp(1, batches.max(1));
        let mut receivers = Vec::with_capacity(n_workers);
        let mut workers = Vec::with_capacity(n_workers);
        for w in 0..n_workers {
            let (tx, rx): (SyncSender<_>, _) = sync_channel(config.prefetch.max(1));
            receivers.push(rx);
            let (source, frames, order, config) = (
                source.clone(),
                frames.clone(),
                order.clone(),
                config.clone(),
            );
            workers.push(std::thread::spawn(move || {
                let mut builder = source.builder();
                for b in (w..batches).step_by(n_workers) {
                    let positions: Vec<usize> =
                        (b * batch_size..((b + 1) * batch_size).min(frames.len())).collect();
                    let result =
                        make_batch(&mut builder, &frames, &positions, &order, epoch, &config);
                    let failed = result.is_err();
                    // A closed channel means the trainer stopped early: nothing more to do.
                    if tx.send(result).is_err() || failed {
                        return;
                    }
                }
            }));
        }
        Self {
            receivers,
            workers,
            next: 0,
            batches,
        }
    }

    /// Batches in the epoch.
    pub fn len(&self) -> usize {
        self.batches
    }

    /// True for an epoch without frames.
    pub fn is_empty(&self) -> bool {
        self.batches == 0
    }
}

impl Iterator for EpochBatches {
    type Item = Result<Batch, SampleError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.batches {
            return None;
        }
        let rx = &self.receivers[self.next % self.receivers.len()];
        self.next += 1;
        match rx.recv() {
            Ok(item) => {
                if item.is_err() {
                    self.next = self.batches;
                }
                Some(item)
            }
            // The worker stopped after sending an error that was already returned.
            Err(_) => None,
        }
    }
}

impl Drop for EpochBatches {
    fn drop(&mut self) {
        self.receivers.clear();
        for w in self.workers.drain(..) {
            // A worker that panicked has nothing left to clean up.
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_keeps_every_sample_in_order() {
        let (c, h, w) = (5, 2, 3);
        let size = 5;
        let batch = Batch {
            inputs: (0..size * c * h * w).map(|v| v as f32).collect(),
            targets: (0..size * h * w).map(|v| v as u8).collect(),
            size,
            height: h,
            width: w,
            frames: (0..size as u32).map(|f| (8, f)).collect(),
        };
        let parts = batch.split(2);
        assert_eq!(parts.iter().map(|p| p.size).collect::<Vec<_>>(), [3, 2]);
        assert_eq!(parts[1].frames, [(8, 3), (8, 4)]);
        assert_eq!(parts[1].inputs[0], (3 * c * h * w) as f32);
        let joined: Vec<f32> = parts.iter().flat_map(|p| p.inputs.clone()).collect();
        assert_eq!(joined, batch.inputs);
        let joined: Vec<u8> = parts.iter().flat_map(|p| p.targets.clone()).collect();
        assert_eq!(joined, batch.targets);
        assert_eq!(batch.split(9).len(), size);
        assert_eq!(batch.split(0), vec![batch.clone()]);
    }
}
