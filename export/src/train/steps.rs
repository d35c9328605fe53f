//! The training step loop, one implementation for base training and few-shot adaptation
//! (and the throughput bench): a step ([`Stepper::step`]: the batch's gradients on the
//! replicas, a check that the loss is finite, the optimiser update), a pass of at most a
//! number of steps over the training frames ([`Stepper::pass`]), and the metrics line that
//! closes a pass ([`finish_pass`]). What the two stages do around it (the learning-rate
//! schedule, how many steps a pass may take, validation, checkpoints) their callers decide.
//!
//! The dropout masks of a step are keyed by (seed, step in the run) and a pass's order and
//! augmentations by (loader seed, pass index), so a run repeats exactly.

use std::sync::Arc;
use std::time::Instant;

use burn::module::ParamGroup;
use burn::optim::ModuleOptimizer;
use burn::optim::lr_scheduler::module_lr_scheduler::{ModuleLearningRate, ModuleLrScheduler};
use burn::tensor::Tensor;

use lidarseg_runtime::scan::dataset::Frame;

use super::error::TrainError;
use super::replicas::{ReplicaError, Replicas, StepGradients};
use crate::dataset::loader::{Batch, EpochBatches, LoaderConfig, SampleSource};
use crate::eval::metrics::Scores;
use crate::model::SegmentationModel;
use crate::run::dir::{CheckpointError, EpochRecord, RunDir};

/// What the trainer reports while it runs (a progress bar, a log, a test).
pub trait TrainObserver {
    /// An epoch of `steps` steps begins.
    fn epoch_started(&mut self, epoch: usize, steps: usize);
    /// A step finished with `loss` at learning rate `lr`.
    fn step(&mut self, epoch: usize, step: usize, loss: f32, lr: f64);
    /// An epoch finished.
    fn epoch_finished(&mut self, record: &EpochRecord);
    /// An evaluation of `frames` frames begins / advanced by one frame.
    fn eval_progress(&mut self, done: usize, frames: usize);
}

/// How every step of a run is taken: on which threads, with which loss, under which seed.
pub struct Stepper<'a, L> {
    /// The threads that share each step.
    pub replicas: &'a Replicas,
    /// The loss of one part of a batch, in the form [`Replicas::gradients`] takes.
    pub loss: L,
    /// The run's seed: with the step's index, the key of the step's dropout masks.
    pub seed: u64,
    /// Parameters that train at a fraction of each step's learning rate, if any.
    pub slower: Option<SlowerGroup>,
}

/// Parameters that train at `factor` times the run's learning rate (a fine-tuned backbone
/// under its heads).
pub struct SlowerGroup {
    /// The parameters.
    pub params: ParamGroup,
    /// Their rate as a fraction of the run's.
    pub factor: f64,
}

/// The data the passes of a run go over.
pub struct PassData<'a> {
    /// How a frame becomes a sample.
    pub source: &'a SampleSource,
    /// The frames trained on.
    pub frames: Arc<[Frame]>,
    /// How a pass is cut into batches (its seed: that of the order and the augmentations).
    pub loader: LoaderConfig,
}

/// Where a pass stands in its run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pass {
    /// The pass's index in the run (0-based): the loader's epoch (its order and
    /// augmentations), and the epoch the observer and a divergence report name.
    pub index: usize,
    /// Steps the run took before this pass: the index of the pass's first step.
    pub first_step: usize,
    /// At most this many steps (the rest of a schedule that ends within the pass).
    pub max_steps: usize,
}

/// What a pass did, for its metrics line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassTotals {
    /// Steps taken.
    pub steps: usize,
    /// The sum of their losses.
    pub loss_sum: f64,
    /// Samples trained on.
    pub samples: usize,
    /// The learning rate of the last step; `None` if the pass took none.
    pub lr: Option<f64>,
    /// Seconds of the steps (loading included, any validation that follows not).
    pub seconds: f64,
}

impl PassTotals {
    /// The metrics line of this pass, after which `epoch` passes are done, with the
    /// learning rate `lr` at its end and the validation scores `valid` where evaluated.
    pub fn record(&self, epoch: usize, lr: f64, valid: Option<Scores>) -> EpochRecord {
        EpochRecord {
            epoch,
            loss: self.loss_sum / self.steps.max(1) as f64,
            lr,
            samples_per_second: self.samples as f64 / self.seconds.max(1e-9),
            seconds: self.seconds,
            valid,
        }
    }
}

impl<L> Stepper<'_, L> {
    /// One optimiser step of `model` on `batch` at learning rate `lr` (the slower group's
    /// parameters at their fraction of it): the batch's gradients on the replicas (dropout
    /// keyed by the seed and `step`, the step's index in the run), a check that its loss is
    /// finite (else [`TrainError::Diverged`] naming `pass` and `step`), and the update.
    /// Returns the updated model and the batch's loss.
    pub fn step<E>(
        &self,
        model: SegmentationModel,
        optim: &mut ModuleOptimizer,
        batch: &Batch,
        (pass, step): (usize, usize),
        lr: f64,
    ) -> Result<(SegmentationModel, f32), E>
    where
        E: From<TrainError> + From<ReplicaError> + Send + 'static,
        L: Fn(&SegmentationModel, &Batch) -> Result<Tensor<1>, E> + Clone + Send + 'static,
    {
        let StepGradients { loss, grads } =
            self.replicas
                .gradients(&model, batch, (self.seed, step as u64), self.loss.clone())?;
        if !loss.is_finite() {
            return Err(TrainError::Diverged {
                epoch: pass,
                step,
                loss,
            }
            .into());
        }
        let rates: ModuleLearningRate = match &self.slower {
            None => lr.into(),
            Some(slower) => ModuleLrScheduler::new(lr)
                .with_group(slower.params.clone(), lr * slower.factor)
                .step(),
        };
        Ok((optim.step(rates, model, grads), loss))
    }

    /// One pass over `data`: its batches, at most `pass.max_steps` of them, each a
    /// [`Stepper::step`] at the learning rate `lr(step)` of its step in the run, each
    /// reported to `observer`. Returns the updated model and what the pass did.
    pub fn pass<E>(
        &self,
        mut model: SegmentationModel,
        optim: &mut ModuleOptimizer,
        data: &PassData<'_>,
        pass: &Pass,
        lr: impl Fn(usize) -> f64,
        observer: &mut dyn TrainObserver,
    ) -> Result<(SegmentationModel, PassTotals), E>
    where
        E: From<TrainError> + From<ReplicaError> + Send + 'static,
        L: Fn(&SegmentationModel, &Batch) -> Result<Tensor<1>, E> + Clone + Send + 'static,
    {
        let started = Instant::now();
        let batches = EpochBatches::start(
            data.source,
            data.frames.clone(),
            pass.index as u64,
            &data.loader,
        );
        let planned = batches.len().min(pass.max_steps);
        observer.epoch_started(pass.index, planned);
        let mut totals = PassTotals {
            steps: 0,
            loss_sum: 0.0,
            samples: 0,
            lr: None,
            seconds: 0.0,
        };
        for (i, batch) in batches.take(planned).enumerate() {
            let batch = batch.map_err(TrainError::from)?;
            let step = pass.first_step + i;
            let rate = lr(step);
            let (trained, loss) = self.step(model, optim, &batch, (pass.index, step), rate)?;
            model = trained;
            totals.steps += 1;
            totals.loss_sum += f64::from(loss);
            totals.samples += batch.size;
            totals.lr = Some(rate);
            observer.step(pass.index, i, loss, rate);
        }
        totals.seconds = started.elapsed().as_secs_f64();
        Ok((model, totals))
    }
}

/// Closes a pass: its metrics line ([`PassTotals::record`] of `epoch`, `lr` and `valid`)
/// appended to the run's log, then shown to `observer`.
pub fn finish_pass(
    run: &RunDir,
    totals: &PassTotals,
    epoch: usize,
    lr: f64,
    valid: Option<Scores>,
    observer: &mut dyn TrainObserver,
) -> Result<(), CheckpointError> {
    let record = totals.record(epoch, lr, valid);
    run.append_metrics(&record)?;
    observer.epoch_finished(&record);
    Ok(())
}
