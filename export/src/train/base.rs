//! Base training (the paper's Section III-B): the base classes with weighted cross-entropy +
//! Lovasz-softmax, SGD with momentum and weight decay, a per-epoch learning-rate decay,
//! checkpoints each epoch, resumable, validated on the validation split. The steps are those
//! of [`super::steps`]; this module decides the schedule around them.

use std::path::{Path, PathBuf};

use burn::optim::decay::WeightDecayConfig;
use burn::optim::momentum::MomentumConfig;
use burn::optim::{ModuleOptimizer, SgdConfig};
use burn::tensor::{Device, Tensor};

use lidarseg_runtime::classes::SplitName;
use lidarseg_runtime::classes::table::ClassTable;
use lidarseg_runtime::projection::Normalization;
use lidarseg_runtime::scan::dataset::Frame;

use super::error::TrainError;
use super::replicas::Replicas;
use super::steps::{Pass, PassData, Stepper, TrainObserver, finish_pass};
use super::tensors::{input_tensor, target};
use crate::dataset::loader::{Batch, LoaderConfig};
use crate::dataset::normalization::channel_statistics;
use crate::eval::Evaluator;
use crate::eval::metrics::Scores;
use crate::eval::run::RunEvaluation;
use crate::eval::score::confusion;
use crate::loss::{LossError, base_loss, class_weights};
use crate::model::SegmentationModel;
use crate::run::checkpoint::{load_model, load_optimizer};
use crate::run::config::TrainConfig;
use crate::run::device::training_device;
use crate::run::dir::{DataStats, RunDir, read_toml, write_toml};
use crate::run::prepare::{Prepared, knn_refiner, prepare, present_frames};
use crate::stats::compute as dataset_stats;

/// The run directory's file of data statistics (normalisation, class weights).
const DATA_STATS: &str = "data_stats.toml";

/// The base stage's loss of one part of a batch on `device` (weighted CE + Lovasz-softmax,
/// class weights `weights`), in the form [`Replicas::gradients`] takes: the trainer and the
/// throughput bench step through it alike.
pub fn part_loss<E: From<LossError>>(
    device: Device,
    weights: Tensor<1>,
) -> impl Fn(&SegmentationModel, &Batch) -> Result<Tensor<1>, E> + Clone + Send + 'static {
    move |model, part| {
        let logits = model.forward(input_tensor(part, &device));
        Ok(base_loss(logits, &target(part, &device), Some(&weights))?)
    }
}

/// The SGD optimiser of `config`.
pub fn optimizer(config: &TrainConfig) -> ModuleOptimizer {
    sgd(config.optim.momentum, config.optim.weight_decay)
}

/// SGD with `momentum` (no dampening, as PyTorch) and L2 `weight_decay`.
pub fn sgd(momentum: f64, weight_decay: f64) -> ModuleOptimizer {
    SgdConfig::new()
        .with_momentum(Some(
            MomentumConfig::new()
                .with_momentum(momentum)
                .with_dampening(0.0),
        ))
        .with_weight_decay(Some(WeightDecayConfig::new(weight_decay as f32)))
        .init()
}

/// The result of a base training run.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// The run directory.
    pub run: PathBuf,
    /// Final validation scores.
    pub scores: Scores,
    /// Epochs trained by this invocation.
    pub epochs_run: usize,
}

/// Weights a base run starts from instead of a random initialisation, on the training device:
/// a deployed bundle's (read back by the caller), so that a change of the training recipe
/// continues from the shipped model instead of repeating its whole schedule.
#[derive(Debug, Clone)]
pub struct Init {
    /// The model, its head over the base classes.
    pub model: SegmentationModel,
    /// The input normalisation the model was trained with, kept for the run.
    pub normalization: Normalization,
}

/// Where a base run starts.
#[derive(Debug, Clone)]
pub enum Start {
    /// A new model, initialised from the config's seed.
    Fresh,
    /// The run directory's last checkpoint.
    Resume,
    /// These weights (the run directory must not hold a run yet).
    From(Box<Init>),
}

/// Trains the base model of `config` on the dataset at `data` into run directory `out`,
/// from where `start` says.
pub fn train_base(
    config: &TrainConfig,
    data: &Path,
    out: &Path,
    start: Start,
    observer: &mut dyn TrainObserver,
) -> Result<TrainSummary, TrainError> {
    let resume = matches!(start, Start::Resume);
    let prepared = prepare(config, data)?;
    let table = ClassTable::base(&prepared.classes);
    let focus = config
        .data
        .focus
        .as_ref()
        .map(|f| f.resolve(&table))
        .transpose()
        .map_err(|e| TrainError::Mismatch(e.to_string()))?;
    let run = RunDir::create(out)?;
    if run.has_state() && !resume {
        return Err(TrainError::Mismatch(format!(
            "{} already holds a run; pass --resume to continue it or choose another --out",
            out.display()
        )));
    }
    let policy = config.data.novel_as.policy();
    let train_frames = present_frames(&prepared, SplitName::Train, data)?;
    let valid_frames = present_frames(&prepared, SplitName::Valid, data)?;
    let given = match &start {
        Start::From(init) => Some(init.normalization),
        Start::Fresh | Start::Resume => None,
    };
    let stats = data_stats(
        config,
        &prepared,
        &table,
        &train_frames,
        &run,
        resume,
        given,
    )?;
    run.write_setup(config, &prepared.model, &table)?;

    let device = training_device();
    device.seed(config.seed);
    let (mut state, start_epoch) = starting_point(config, &prepared, &table, &run, start, &device)?;
    let source = prepared.source(stats.normalization, &table, policy);
    let loader = LoaderConfig {
        focus,
        ..config.loader.shuffled(
            config.optim.batch_size,
            config.data.crop_width,
            config.augment,
            config.seed,
        )
    };
    let weights = Tensor::<1>::from_floats(stats.class_weights.as_slice(), &device);
    let replicas = Replicas::new(config.optim.replicas)?;
    let stepper = Stepper {
        replicas: &replicas,
        loss: part_loss::<TrainError>(device.clone(), weights),
        seed: config.seed,
        slower: None,
    };
    let knn = knn_refiner(config.eval.knn)?;
    let epochs = Epochs {
        config,
        run: &run,
        stepper,
        data: PassData {
            source: &source,
            frames: train_frames.iter().map(|f| (*f).clone()).collect(),
            loader,
        },
        evaluator: Evaluator::new(&prepared.classes, &table, knn.as_ref()),
        valid_frames: &valid_frames,
    };
    let epochs_run = (start_epoch..config.optim.epochs).len();
    for epoch in start_epoch..config.optim.epochs {
        state = epochs.train(state, epoch, observer)?;
    }
    let matrix = confusion(
        &state.model,
        &source,
        &epochs.evaluator,
        &valid_frames,
        1,
        &mut |frame, frames| observer.eval_progress(frame, frames),
    )?;
    let evaluation = RunEvaluation::new(matrix, &source.classes);
    evaluation.write_into(run.root())?;
    Ok(TrainSummary {
        run: out.to_path_buf(),
        scores: evaluation.scores,
        epochs_run,
    })
}

/// What training has reached: the model, the optimiser and the steps taken.
struct TrainState {
    /// The model.
    model: SegmentationModel,
    /// The optimiser's state.
    optim: ModuleOptimizer,
    /// Optimiser steps taken in the run.
    steps: usize,
}

/// What every epoch of a base run trains and validates with.
struct Epochs<'a, L> {
    /// The run's config.
    config: &'a TrainConfig,
    /// Its directory.
    run: &'a RunDir,
    /// How its steps are taken.
    stepper: Stepper<'a, L>,
    /// The training frames and their loader.
    data: PassData<'a>,
    /// How the model is scored.
    evaluator: Evaluator<'a>,
    /// The validation frames.
    valid_frames: &'a [&'a Frame],
}

impl<L> Epochs<'_, L>
where
    L: Fn(&SegmentationModel, &Batch) -> Result<Tensor<1>, TrainError> + Clone + Send + 'static,
{
    /// Trains epoch `epoch` (0-based) from `state`: a pass over every training frame at the
    /// epoch's learning rate, a validation where due, the checkpoint, and the metrics line.
    fn train(
        &self,
        state: TrainState,
        epoch: usize,
        observer: &mut dyn TrainObserver,
    ) -> Result<TrainState, TrainError> {
        let config = self.config;
        let TrainState {
            model,
            mut optim,
            steps,
        } = state;
        let pass = Pass {
            index: epoch,
            first_step: steps,
            max_steps: usize::MAX,
        };
        let schedule = |step| config.learning_rate(epoch, step);
        let (model, totals) = self
            .stepper
            .pass(model, &mut optim, &self.data, &pass, schedule, observer)?;
        let steps = steps + totals.steps;
        let done = epoch + 1;
        let valid = if validates_after(config, done) {
            let matrix = confusion(
                &model,
                self.data.source,
                &self.evaluator,
                self.valid_frames,
                config.eval.frame_stride,
                &mut |frame, frames| observer.eval_progress(frame, frames),
            )?;
            Some(Scores::of(&matrix, &self.data.source.classes))
        } else {
            None
        };
        self.run.save(&model, &optim, done, steps)?;
        let lr = totals.lr.unwrap_or_else(|| schedule(pass.first_step));
        finish_pass(self.run, &totals, done, lr, valid, observer)?;
        Ok(TrainState {
            model,
            optim,
            steps,
        })
    }
}

/// True if the run validates after `done` epochs: every `eval.every_epochs` epochs, but not
/// after the last one, which the final evaluation (on every validation frame) scores.
fn validates_after(config: &TrainConfig, done: usize) -> bool {
    config.eval.every_epochs > 0
        && done.is_multiple_of(config.eval.every_epochs)
        && done < config.optim.epochs
}

/// The run's data statistics: read back from its `data_stats.toml` when resuming a run that
/// has one (a resumed run keeps its normalisation and weights), else computed from
/// `train_frames` (the normalisation only where none is `given`) and the dataset's class
/// counts and written there.
fn data_stats(
    config: &TrainConfig,
    prepared: &Prepared,
    table: &ClassTable,
    train_frames: &[&Frame],
    run: &RunDir,
    resume: bool,
    given: Option<Normalization>,
) -> Result<DataStats, TrainError> {
    let stats_path = run.path(DATA_STATS);
    if resume && stats_path.is_file() {
        return Ok(read_toml(&stats_path)?);
    }
    let normalization = match given {
        Some(normalization) => normalization,
        None => channel_statistics(
            &prepared.sensor,
            train_frames,
            config.data.stats_stride,
            config.data.remission_reference,
        )?,
    };
    let counts = dataset_stats(&prepared.dataset, &prepared.classes)?;
    let train_counts = counts
        .split(SplitName::Train)
        .map(|s| s.classes.clone())
        .unwrap_or_default();
    let target_map = table.target_map(&prepared.classes, config.data.novel_as.policy());
    let mut channel_points = vec![0u64; table.len()];
    for (id, count) in train_counts.iter().enumerate() {
        if let Some(slot) = channel_points.get_mut(usize::from(target_map[id])) {
            *slot += count.points;
        }
    }
    let freqs: Vec<f64> = channel_points.iter().map(|&n| n as f64).collect();
    let class_weights = class_weights(&freqs, &[], config.loss.class_weight_power)?;
    let stats = DataStats {
        normalization,
        channel_points,
        class_weights,
    };
    write_toml(&stats_path, &stats)?;
    Ok(stats)
}

/// Where training starts on `device`, and after how many epochs: the run's last checkpoint
/// when resuming a run that has one; else the given weights or a new model (initialised from
/// the device's seed), a new optimiser, and nothing done.
fn starting_point(
    config: &TrainConfig,
    prepared: &Prepared,
    table: &ClassTable,
    run: &RunDir,
    start: Start,
    device: &Device,
) -> Result<(TrainState, usize), TrainError> {
    if let Start::From(init) = start {
        let heads: Vec<usize> = init.model.heads.iter().map(|h| h.classes()).collect();
        if heads != [table.len()] {
            return Err(TrainError::Mismatch(format!(
                "the initial model's heads have {heads:?} channels; the base classes need one head of {}",
                table.len()
            )));
        }
        let state = TrainState {
            model: init.model,
            optim: optimizer(config),
            steps: 0,
        };
        return Ok((state, 0));
    }
    if matches!(start, Start::Resume) && run.has_state() {
        let state = run.state()?;
        let model = load_model(
            &run.path(&state.model),
            &prepared.model,
            &[table.len()],
            device,
        )?;
        let optim = load_optimizer(&run.path(&state.optimizer), optimizer(config))?;
        let steps = state.steps;
        Ok((
            TrainState {
                model,
                optim,
                steps,
            },
            state.epochs_done,
        ))
    } else {
        let model = SegmentationModel::new(&prepared.model, table.len(), device)
            .map_err(|e| TrainError::Mismatch(e.to_string()))?;
        let optim = optimizer(config);
        Ok((
            TrainState {
                model,
                optim,
                steps: 0,
            },
            0,
        ))
    }
}
