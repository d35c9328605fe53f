//! Data-parallel training steps on the CPU.
//!
//! burn-flex runs most of a small network's training step (copies, element-wise operations,
//! the im2col gathers) on the calling thread; only its matrix products fan out. One step keeps
//! about one core busy: two training runs side by side on the 2-core machine each kept the
//! samples/s of one run alone. [`Replicas`] cuts a step's batch into parts and runs the forward
//! and backward pass of each part on its own thread, over a fork of the model (the same
//! parameters as new autodiff leaves, so every part has a graph of its own), then sums the
//! parts' gradients for one optimiser step. Each part's loss is weighted by its share of the
//! batch, so the sum is the gradient of the batch's sample-weighted mean loss.
//!
//! What differs from one thread: losses that pool over a batch (Lovasz-softmax, the mean over
//! valid pixels) pool over each part instead, and BatchNorm normalises each part by its own
//! statistics. Its running statistics are kept per thread and averaged when a thread updates
//! them again, which is why the threads live as long as the [`Replicas`] instead of being
//! spawned per step.

use std::sync::mpsc;
use std::thread::JoinHandle;

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::Tensor;

use crate::dataset::loader::Batch;
use crate::model::SegmentationModel;
use crate::model::dropout::restart_masks;

/// Why a data-parallel step could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplicaError {
    /// A replica thread could not be started.
    #[error("cannot start training thread {index}: {source}")]
    Spawn {
        /// The replica's index (1-based; the calling thread is replica 0).
        index: usize,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A replica thread ended without returning its part's gradients (it panicked).
    #[error("training thread {index} stopped without returning the gradients of its part")]
    Lost {
        /// The replica's index.
        index: usize,
    },
}

/// The loss and summed gradients of one step.
pub struct StepGradients {
    /// The batch's loss: the parts' losses weighted by their share of the batch.
    pub loss: f32,
    /// Gradients of that loss for every trainable parameter.
    pub grads: GradientsParams,
}

/// Work handed to a replica thread.
type Job = Box<dyn FnOnce() + Send>;

/// One long-lived replica thread and the channel that feeds it.
struct Worker {
    jobs: Option<mpsc::Sender<Job>>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for Worker {
    fn drop(&mut self) {
        // Closing the channel ends the thread's loop.
        self.jobs.take();
        if let Some(thread) = self.thread.take() {
            // A panic there was already reported as `ReplicaError::Lost` by the step it broke.
            let _ = thread.join();
        }
    }
}

/// The calling thread plus `count - 1` replica threads that share every training step.
pub struct Replicas {
    workers: Vec<Worker>,
}

impl Replicas {
    /// `count` replicas (at least 1): the calling thread and `count - 1` threads started now.
    pub fn new(count: usize) -> Result<Self, ReplicaError> {
        let workers = (1..count.max(1))
            .map(|index| {
                let (jobs, inbox) = mpsc::channel::<Job>();
                let thread = std::thread::Builder::new()
                    .name(format!("replica-{index}"))
                    .spawn(move || {
                        for job in inbox {
                            job();
                        }
                    })
                    .map_err(|source| ReplicaError::Spawn { index, source })?;
                Ok(Worker {
                    jobs: Some(jobs),
                    thread: Some(thread),
                })
            })
            .collect::<Result<_, ReplicaError>>()?;
        Ok(Self { workers })
    }

    /// Number of replicas, the calling thread included.
    pub fn count(&self) -> usize {
        self.workers.len() + 1
    }

    /// The loss and gradients of `batch` under `loss`, its parts computed in parallel.
    ///
    /// `loss(model, part)` gives the mean loss of one part. Before each part's forward pass
    /// the dropout masks of its thread restart at the key (`seed`, `step`, part index), so a
    /// step draws the same masks however its parts were scheduled.
    ///
    /// With more than one replica, every trainable parameter of `model` must take part in
    /// `loss`: a fork's unused trainable parameter is an autodiff leaf that no backward pass
    /// frees, and one per step accumulates until the run slows down. Parameters a method
    /// does not train belong out of autodiff (`Module::no_grad`).
    pub fn gradients<E, F>(
        &self,
        model: &SegmentationModel,
        batch: &Batch,
        (seed, step): (u64, u64),
        loss: F,
    ) -> Result<StepGradients, E>
    where
        E: From<ReplicaError> + Send + 'static,
        F: Fn(&SegmentationModel, &Batch) -> Result<Tensor<1>, E> + Clone + Send + 'static,
    {
        let parts = batch.split(self.count());
        let total = batch.size.max(1) as f64;
        // One replica works on the model itself; several need forks, whose parameters are
        // new autodiff leaves (so the parts' graphs stay apart).
        let device = (self.count() > 1)
            .then(|| model.devices().into_iter().next())
            .flatten();
        let fork = |model: &SegmentationModel| match &device {
            Some(device) => model.clone().fork(device),
            None => model.clone(),
        };
        let mut pending = Vec::with_capacity(parts.len());
        let mut parts = parts.into_iter().enumerate();
        let first = parts.next();
        for (index, part) in parts {
            let (reply, answer) = mpsc::channel();
            let replica = fork(model);
            let loss = loss.clone();
            let job: Job = Box::new(move || {
                // The step waits on `answer`; when it has gone, nobody needs the result.
                let _ = reply.send(part_gradients(
                    &replica,
                    &part,
                    total,
                    (seed, step, index),
                    &loss,
                ));
            });
            let sent = self.workers[index - 1]
                .jobs
                .as_ref()
                .is_some_and(|jobs| jobs.send(job).is_ok());
            if !sent {
                return Err(ReplicaError::Lost { index }.into());
            }
            pending.push((index, answer));
        }
        let mut sum = GradientsAccumulator::<SegmentationModel>::new();
        let mut value = 0.0f32;
        if let Some((index, part)) = first {
            let replica = fork(model);
            let (v, grads) = part_gradients(&replica, &part, total, (seed, step, index), &loss)?;
            value += v;
            sum.accumulate(model, grads);
        }
        for (index, answer) in pending {
            let (v, grads) = answer
                .recv()
                .map_err(|_| E::from(ReplicaError::Lost { index }))??;
            value += v;
            sum.accumulate(model, grads);
        }
        Ok(StepGradients {
            loss: value,
            grads: sum.grads(),
        })
    }
}

/// Forward and backward of one part on `replica`, its loss scaled by its share of the
/// batch's `total` samples.
fn part_gradients<E, F>(
    replica: &SegmentationModel,
    part: &Batch,
    total: f64,
    (seed, step, index): (u64, u64, usize),
    loss: &F,
) -> Result<(f32, GradientsParams), E>
where
    F: Fn(&SegmentationModel, &Batch) -> Result<Tensor<1>, E>,
{
    restart_masks(seed, step, index as u64);
    let weighted = loss(replica, part)?.mul_scalar(part.size as f64 / total);
    let value: f32 = weighted.clone().into_scalar();
    let grads = GradientsParams::from_grads(weighted.backward(), replica);
    Ok((value, grads))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Module;
    use burn::tensor::{Device, TensorData};

    use crate::model::ModelConfig;

    /// The head's mean squared logit over a part whose inputs are the head's features: a
    /// loss that averages over samples, so its batch-weighted parts sum to the batch's.
    fn head_loss(model: &SegmentationModel, part: &Batch) -> Result<Tensor<1>, ReplicaError> {
        let device = Device::flex().autodiff();
        let channels = part.inputs.len() / (part.size * part.height * part.width);
        let features = Tensor::<4>::from_data(
            TensorData::new(
                part.inputs.clone(),
                [part.size, channels, part.height, part.width],
            ),
            &device,
        );
        Ok(model.head_forward(features).powf_scalar(2.0).mean())
    }

    #[test]
    fn parts_on_threads_give_the_gradients_of_the_whole_batch() {
        let device = Device::flex().autodiff();
        let config = ModelConfig::tiny();
        let model = SegmentationModel::new(&config, 3, &device).unwrap();
        let (size, height, width) = (3, 2, 4);
        let channels = config.feature_channels();
        let batch = Batch {
            inputs: (0..size * channels * height * width)
                .map(|v| ((v * 37 % 11) as f32 - 5.0) / 5.0)
                .collect(),
            targets: vec![0; size * height * width],
            size,
            height,
            width,
            frames: vec![(0, 0), (0, 1), (0, 2)],
        };
        let weight = model.heads[0].conv.weight.id;
        let one = Replicas::new(1).unwrap();
        let two = Replicas::new(2).unwrap();
        assert_eq!((one.count(), two.count()), (1, 2));
        let whole = one.gradients(&model, &batch, (1, 0), head_loss).unwrap();
        let split = two.gradients(&model, &batch, (1, 0), head_loss).unwrap();
        assert!((whole.loss - split.loss).abs() < 1e-5 * whole.loss.abs().max(1.0));
        let a = whole.grads.get::<4>(weight).unwrap();
        let b = split.grads.get::<4>(weight).unwrap();
        let (a, b) = (
            a.try_into_vec_as::<f32>().unwrap(),
            b.try_into_vec_as::<f32>().unwrap(),
        );
        assert!(a.iter().any(|&g| g != 0.0));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
        // The model the parts were forked from is left untouched and can step again.
        let again = two.gradients(&model, &batch, (1, 1), head_loss).unwrap();
        assert!((again.loss - split.loss).abs() < 1e-6);
        assert!(model.devices().contains(&device));
    }

    #[test]
    fn a_failing_part_is_an_error_not_a_hang() {
        let device = Device::flex().autodiff();
        let model = SegmentationModel::new(&ModelConfig::tiny(), 3, &device).unwrap();
        let batch = Batch {
            inputs: vec![0.0; 2 * 6],
            targets: vec![0; 2],
            size: 2,
            height: 1,
            width: 1,
            frames: vec![(0, 0), (0, 1)],
        };
        let two = Replicas::new(2).unwrap();
        let failing = |_: &SegmentationModel, part: &Batch| -> Result<Tensor<1>, ReplicaError> {
            Err(ReplicaError::Lost {
                index: part.frames[0].1 as usize,
            })
        };
        let err = two
            .gradients(&model, &batch, (0, 0), failing)
            .err()
            .unwrap();
        assert!(matches!(err, ReplicaError::Lost { index: 0 }), "{err}");
        // The threads survive an error of their part.
        let ok = two.gradients(&model, &batch, (0, 1), head_loss);
        assert!(ok.is_ok());
    }
}
