//! Base training (the paper's Section III-B): the base classes with weighted cross-entropy +
//! Lovasz-softmax, SGD with momentum and weight decay, a per-epoch learning-rate decay,
//! checkpoints each epoch, resumable, validated on the validation split.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::optim::decay::WeightDecayConfig;
use burn::optim::momentum::MomentumConfig;
use burn::optim::{ModuleOptimizer, SgdConfig};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use lidarseg_runtime::class_table::{ClassTable, TargetPolicy};
use lidarseg_runtime::classes::{DatasetClasses, SplitName};
use lidarseg_runtime::config::ConfigError;
use lidarseg_runtime::dataset::{Dataset, DatasetError, Frame};
use lidarseg_runtime::knn::{KnnConfig, KnnRefiner};
use lidarseg_runtime::projection::Normalization;
use lidarseg_runtime::sensor::SensorConfig;

use super::checkpoint::{CheckpointError, RunDir, load_model, load_optimizer, write_toml};
use super::config::TrainConfig;
use super::device::{inference_device, training_device};
use super::evaluate::RunEvaluation;
use super::predict::BurnClassifier;
use super::replicas::{ReplicaError, Replicas, StepGradients};
use super::tensors::{input_tensor, target};
use crate::dataset::loader::{Batch, EpochBatches, LoaderConfig, SampleSource};
use crate::dataset::normalization::{NormalizationError, channel_statistics};
use crate::dataset::sample::SampleError;
use crate::eval::metrics::{ConfusionMatrix, Scores};
use crate::eval::{EvalError, Evaluator};
use crate::loss::{LossError, base_loss, class_weights};
use crate::model::{ModelConfig, SegmentationModel};
use crate::stats::{StatsError, compute as dataset_stats};

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A config file was refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The dataset could not be walked.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A sample could not be made.
    #[error(transparent)]
    Sample(#[from] SampleError),
    /// Channel statistics could not be computed.
    #[error(transparent)]
    Normalization(#[from] NormalizationError),
    /// Class frequencies could not be counted.
    #[error(transparent)]
    Stats(#[from] StatsError),
    /// The loss could not be computed.
    #[error(transparent)]
    Loss(#[from] LossError),
    /// The run directory could not be used.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// Evaluation failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// A data-parallel step failed.
    #[error(transparent)]
    Replica(#[from] ReplicaError),
    /// The config does not fit the data or the sensor.
    #[error("{0}")]
    Mismatch(String),
    /// The loss became NaN or infinite.
    #[error("epoch {epoch}, step {step}: the loss is {loss}; lower optim.lr or check the data")]
    Diverged {
        /// Epoch.
        epoch: usize,
        /// Step within the run.
        step: usize,
        /// The loss value.
        loss: f32,
    },
}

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

/// One line of the metrics log (`metrics.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch (1-based: epochs done).
    pub epoch: usize,
    /// Mean loss over the epoch's steps.
    pub loss: f64,
    /// Learning rate at the epoch's end.
    pub lr: f64,
    /// Training samples per second.
    pub samples_per_second: f64,
    /// Seconds the epoch took.
    pub seconds: f64,
    /// Validation scores, where evaluated this epoch.
    pub valid: Option<Scores>,
}

/// The inputs every stage of training derives from a config and a dataset.
pub struct Prepared {
    /// Dataset classes.
    pub classes: DatasetClasses,
    /// The sensor.
    pub sensor: SensorConfig,
    /// The model config.
    pub model: ModelConfig,
    /// The dataset.
    pub dataset: Dataset,
}

impl Prepared {
    /// The samples of this dataset for a model with channels `table`, normalised with
    /// `norm`, labelled by `policy`.
    pub fn source(
        &self,
        norm: Normalization,
        table: &ClassTable,
        policy: TargetPolicy,
    ) -> SampleSource {
        SampleSource {
            sensor: self.sensor.clone(),
            norm,
            classes: self.classes.clone(),
            table: table.clone(),
            policy,
        }
    }

    /// An evaluator of models with output channels `table` on this dataset's classes.
    pub fn evaluator<'a>(
        &'a self,
        table: &'a ClassTable,
        knn: Option<&'a KnnRefiner>,
    ) -> Evaluator<'a> {
        Evaluator {
            table,
            num_train: self.classes.num_train(),
            ignore: self.classes.ignore_id(),
            knn,
        }
    }
}

/// The reference kNN refinement when `enabled`.
pub fn knn_refiner(enabled: bool) -> Result<Option<KnnRefiner>, TrainError> {
    enabled
        .then(|| KnnRefiner::new(KnnConfig::default()))
        .transpose()
        .map_err(|e| TrainError::Mismatch(e.to_string()))
}

/// Loads what `config` names and checks it fits together.
pub fn prepare(config: &TrainConfig, data: &Path) -> Result<Prepared, TrainError> {
    let classes = DatasetClasses::load(&config.data.classes)?;
    let sensor = SensorConfig::load(&config.data.sensor)?;
    let model = config
        .model
        .resolve()
        .map_err(|e| TrainError::Mismatch(e.to_string()))?;
    let factor = model.downsampling();
    sensor
        .check_downsampling(factor)
        .map_err(|e| e.in_file(&config.data.sensor))?;
    if !config.data.crop_width.is_multiple_of(factor[1])
        || config.data.crop_width > sensor.image.width
    {
        return Err(TrainError::Mismatch(format!(
            "data.crop_width {} must divide by the model's column downsampling {} and not exceed the image width {}",
            config.data.crop_width, factor[1], sensor.image.width
        )));
    }
    let dataset = Dataset::open(data)?;
    Ok(Prepared {
        classes,
        sensor,
        model,
        dataset,
    })
}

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

/// Data statistics of a run, computed once and kept in the run directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataStats {
    /// Input normalisation from the training scans.
    pub normalization: Normalization,
    /// Points per output channel in the training scans.
    pub channel_points: Vec<u64>,
    /// Cross-entropy weight per output channel, (1 / (f + 0.001))^p (`loss.class_weight_power`).
    pub class_weights: Vec<f32>,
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

/// Trains the base model of `config` on the dataset at `data` into run directory `out`,
/// continuing from its last checkpoint when `resume` is set.
pub fn train_base(
    config: &TrainConfig,
    data: &Path,
    out: &Path,
    resume: bool,
    observer: &mut dyn TrainObserver,
) -> Result<TrainSummary, TrainError> {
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
    let stats_path = run.path("data_stats.toml");
    let stats: DataStats = if resume && stats_path.is_file() {
        super::checkpoint::read_toml(&stats_path)?
    } else {
        let normalization =
            channel_statistics(&prepared.sensor, &train_frames, config.data.stats_stride)?;
        let counts = dataset_stats(&prepared.dataset, &prepared.classes)?;
        let train_counts = counts
            .split(SplitName::Train)
            .map(|s| s.classes.clone())
            .unwrap_or_default();
        let target_map = table.target_map(&prepared.classes, policy);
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
        stats
    };
    write_toml(&run.path("config.toml"), config)?;
    write_toml(&run.path("model.toml"), &prepared.model)?;
    write_toml(&run.path("classes.toml"), &table)?;

    let device = training_device();
    device.seed(config.seed);
    let (mut model, mut optim, start_epoch, mut steps) = if resume && run.has_state() {
        let state = run.state()?;
        let model = load_model(
            &run.path(&state.model),
            &prepared.model,
            &[table.len()],
            &device,
        )?;
        let optim = load_optimizer(&run.path(&state.optimizer), optimizer(config))?;
        (model, optim, state.epochs_done, state.steps)
    } else {
        let model = SegmentationModel::new(&prepared.model, table.len(), &device)
            .map_err(|e| TrainError::Mismatch(e.to_string()))?;
        (model, optimizer(config), 0, 0)
    };

    let source = prepared.source(stats.normalization, &table, policy);
    let loader = LoaderConfig {
        batch_size: config.optim.batch_size,
        crop_width: Some(config.data.crop_width),
        focus,
        augment: Some(config.augment),
        shuffle: true,
        seed: config.seed,
        workers: config.loader.workers,
        prefetch: config.loader.prefetch,
    };
    let frames: Arc<[Frame]> = train_frames.iter().map(|f| (*f).clone()).collect();
    let weights = Tensor::<1>::from_floats(stats.class_weights.as_slice(), &device);
    let replicas = Replicas::new(config.optim.replicas)?;
    let loss = part_loss::<TrainError>(device.clone(), weights);
    let knn = knn_refiner(config.eval.knn)?;
    let evaluator = prepared.evaluator(&table, knn.as_ref());
    let mut epochs_run = 0;
    for epoch in start_epoch..config.optim.epochs {
        let started = Instant::now();
        let batches = EpochBatches::start(&source, frames.clone(), epoch as u64, &loader);
        observer.epoch_started(epoch, batches.len());
        let (mut loss_sum, mut loss_steps, mut samples) = (0.0f64, 0usize, 0usize);
        let mut lr = config.learning_rate(epoch, steps);
        for (i, batch) in batches.enumerate() {
            let batch = batch?;
            lr = config.learning_rate(epoch, steps);
            let StepGradients { loss: value, grads } =
                replicas.gradients(&model, &batch, (config.seed, steps as u64), loss.clone())?;
            if !value.is_finite() {
                return Err(TrainError::Diverged {
                    epoch,
                    step: steps,
                    loss: value,
                });
            }
            model = optim.step(lr, model, grads);
            steps += 1;
            samples += batch.size;
            loss_sum += f64::from(value);
            loss_steps += 1;
            observer.step(epoch, i, value, lr);
        }
        let seconds = started.elapsed().as_secs_f64();
        let done = epoch + 1;
        let evaluate_now = config.eval.every_epochs > 0
            && done % config.eval.every_epochs == 0
            && done < config.optim.epochs;
        let valid = if evaluate_now {
            Some(score(
                &model,
                &source,
                &evaluator,
                &valid_frames,
                config.eval.frame_stride,
                observer,
            )?)
        } else {
            None
        };
        run.save(&model, &optim, done, steps)?;
        let record = EpochRecord {
            epoch: done,
            loss: loss_sum / loss_steps.max(1) as f64,
            lr,
            samples_per_second: samples as f64 / seconds.max(1e-9),
            seconds,
            valid,
        };
        append_metrics(&run.path("metrics.jsonl"), &record)?;
        observer.epoch_finished(&record);
        epochs_run += 1;
    }
    let matrix = confusion(&model, &source, &evaluator, &valid_frames, 1, observer)?;
    let evaluation = RunEvaluation::new(matrix, &source.classes);
    evaluation.write_into(run.root())?;
    Ok(TrainSummary {
        run: out.to_path_buf(),
        scores: evaluation.scores,
        epochs_run,
    })
}

/// The frames of the sequences of `split` that the dataset holds (a partial dataset trains
/// on what it has); an error if it holds none.
pub fn present_frames<'a>(
    prepared: &'a Prepared,
    split: SplitName,
    data: &Path,
) -> Result<Vec<&'a Frame>, TrainError> {
    let present: Vec<u32> = prepared
        .classes
        .split_sequences(split)
        .iter()
        .copied()
        .filter(|&s| prepared.dataset.sequence(s).is_some())
        .collect();
    let frames = prepared.dataset.frames_of(&present, split)?;
    if frames.is_empty() {
        return Err(TrainError::Mismatch(format!(
            "{}: no frames of the {split} split (sequences {:?})",
            data.display(),
            prepared.classes.split_sequences(split)
        )));
    }
    Ok(frames)
}

/// Scores `model` on every `stride`-th frame of `frames`, reporting progress to `observer`.
pub fn score(
    model: &SegmentationModel,
    source: &SampleSource,
    evaluator: &Evaluator<'_>,
    frames: &[&Frame],
    stride: usize,
    observer: &mut dyn TrainObserver,
) -> Result<Scores, TrainError> {
    let matrix = confusion(model, source, evaluator, frames, stride, observer)?;
    Ok(Scores::of(&matrix, &source.classes))
}

/// The point-wise confusion matrix of `model` on every `stride`-th frame of `frames`.
pub fn confusion(
    model: &SegmentationModel,
    source: &SampleSource,
    evaluator: &Evaluator<'_>,
    frames: &[&Frame],
    stride: usize,
    observer: &mut dyn TrainObserver,
) -> Result<ConfusionMatrix, TrainError> {
    let chosen: Vec<&Frame> = frames.iter().step_by(stride.max(1)).copied().collect();
    let mut classifier = BurnClassifier::new(model.clone(), inference_device());
    let mut builder = source.builder();
    let total = chosen.len();
    let mut done = 0;
    observer.eval_progress(0, total);
    Ok(
        evaluator.run(&mut classifier, &mut builder, &chosen, &mut || {
            done += 1;
            observer.eval_progress(done, total);
        })?,
    )
}

/// Writes `bytes` to `path` atomically.
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    lidarseg_runtime::scanfile::write_atomic(path, bytes).map_err(|e| CheckpointError::File {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Appends `record` as one JSON line to the metrics log at `path`.
pub(crate) fn append_metrics(path: &Path, record: &EpochRecord) -> Result<(), CheckpointError> {
    use std::io::Write;
    let line = serde_json::to_string(record).map_err(|e| CheckpointError::File {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .and_then(|mut f| writeln!(f, "{line}"))
        .map_err(|e| CheckpointError::File {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
}
