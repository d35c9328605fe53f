//! `finetune`: adapts a base run to the novel classes from a few scans per class with one of
//! the [methods](super::method), into a run directory that `export` and `eval` read like a base
//! run (its class table has the novel channels, its model a second head).
//!
//! The run directory holds the base run's `config.toml`, `model.toml` and `data_stats.toml`
//! (the data, sensor, network and normalisation it adapts), `classes.toml` (background, base,
//! novel), `fewshot.toml` (method, shots, seed, base run, schedule), `shots.toml` (the scans
//! drawn), the final checkpoint, `metrics.jsonl`, and `eval.json` / `eval.md` once finished.
//!
//! The frozen base model (the distillation teacher) runs once per augmented batch, in
//! inference mode; a frozen backbone (`gfss`, `ours-head`) runs in inference mode too, so its
//! weights and BatchNorm statistics stay the base model's exactly, and only the heads train
//! (`gfss`: only the novel head).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::module::Module;
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use lidarseg_runtime::class_table::{ChannelRole, ClassTable, TargetPolicy};
use lidarseg_runtime::classes::SplitName;
use lidarseg_runtime::dataset::Frame;
use lidarseg_runtime::scanfile::ScanReader;

use super::config::FewShotConfig;
use super::init::with_mib_novel_head;
use super::method::Method;
use super::shots::{ShotError, ShotSelection, draw_shots, scans_containing};
use crate::dataset::loader::{Batch, EpochBatches, LoaderConfig};
use crate::eval::metrics::Scores;
use crate::loss::fewshot::teacher_probabilities;
use crate::loss::{LossError, class_weights};
use crate::model::{ModelError, SegmentationModel};
use crate::train::base::{
    EpochRecord, TrainError, TrainObserver, append_metrics, confusion, knn_refiner, prepare,
    present_frames, sgd,
};
use crate::train::checkpoint::{CheckpointError, RunDir, SavedRun, write_toml};
use crate::train::device::{inference_device, training_device};
use crate::train::evaluate::RunEvaluation;
use crate::train::replicas::{ReplicaError, Replicas, StepGradients};
use crate::train::tensors::{input_tensor, target};

/// Why an adaptation run stopped.
#[derive(Debug, thiserror::Error)]
pub enum FineTuneError {
    /// The base run, the data or the evaluation failed as base training would.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The base run or the new run directory could not be used.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// Shots could not be drawn.
    #[error(transparent)]
    Shots(#[from] ShotError),
    /// A loss could not be computed.
    #[error(transparent)]
    Loss(#[from] LossError),
    /// A data-parallel step failed.
    #[error(transparent)]
    Replica(#[from] ReplicaError),
    /// The base model cannot take a novel head.
    #[error("base run {run}: {source}")]
    Model {
        /// The base run.
        run: PathBuf,
        /// Why.
        source: ModelError,
    },
    /// The output directory already holds a run.
    #[error("{0} already holds a run; choose another --out (finished runs are not redone)")]
    Exists(PathBuf),
}

/// What a few-shot run was made from (`fewshot.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FewShotRecord {
    /// The method's name.
    pub method: String,
    /// Scans per novel class.
    pub shots: usize,
    /// The seed of the shots and the training order.
    pub seed: u64,
    /// The base run adapted.
    pub base_run: PathBuf,
    /// The schedule used.
    pub config: FewShotConfig,
    /// Cross-entropy weight per output channel, from the shot scans (0 for base channels,
    /// which no few-shot point targets).
    pub class_weights: Vec<f32>,
}

/// One adaptation run to make.
#[derive(Debug, Clone)]
pub struct FineTune<'a> {
    /// The base run directory.
    pub base: &'a Path,
    /// The dataset (the base run's, or another in the same layout).
    pub data: &'a Path,
    /// The new run directory.
    pub out: &'a Path,
    /// The method.
    pub method: Method,
    /// Scans per novel class.
    pub shots: usize,
    /// Seed of the shots and of the training order and augmentation.
    pub seed: u64,
    /// The schedule.
    pub config: &'a FewShotConfig,
}

/// The outcome of an adaptation run.
#[derive(Debug, Clone)]
pub struct FineTuneSummary {
    /// Validation scores of the adapted model.
    pub scores: Scores,
    /// The scans it learned from.
    pub shots: ShotSelection,
    /// Seconds of training (without the final validation).
    pub train_seconds: f64,
}

/// Cross-entropy weights per channel of `table` from the few-shot targets of `frames`:
/// background and novel channels by their frequency, base channels 0.
fn shot_class_weights(
    frames: &[Frame],
    classes: &lidarseg_runtime::classes::DatasetClasses,
    table: &ClassTable,
    power: f64,
) -> Result<Vec<f32>, FineTuneError> {
    let map = classes.label_map();
    let targets = table.target_map(classes, TargetPolicy::NovelForeground);
    let mut counts = vec![0f64; table.len()];
    let mut reader = ScanReader::new();
    let mut labels = Vec::new();
    for f in frames {
        let path = f
            .labels
            .as_ref()
            .ok_or_else(|| ShotError::Unlabelled(f.scan.clone()))?;
        reader
            .read_labels(path, &mut labels)
            .map_err(ShotError::from)?;
        for &l in &labels {
            if let Some(slot) = map
                .train_of(l)
                .and_then(|t| counts.get_mut(usize::from(targets[usize::from(t)])))
            {
                *slot += 1.0;
            }
        }
    }
    let base = table.channels_with(ChannelRole::Base);
    Ok(class_weights(&counts, &base, power)?)
}

/// Runs one adaptation (see the module docs), reporting to `observer`.
pub fn finetune(
    job: &FineTune<'_>,
    observer: &mut dyn TrainObserver,
) -> Result<FineTuneSummary, FineTuneError> {
    let base = SavedRun::load(job.base, &training_device())?;
    let teacher = SavedRun::load(job.base, &inference_device())?.model.valid();
    let prepared = prepare(&base.config, job.data)?;
    let run = RunDir::create(job.out)?;
    if run.has_state() {
        return Err(FineTuneError::Exists(job.out.to_path_buf()));
    }
    let classes = &prepared.classes;
    let train_frames = present_frames(&prepared, SplitName::Train, job.data)?;
    let valid_frames = present_frames(&prepared, SplitName::Valid, job.data)?;
    let min_points = job.config.min_points;
    let containing = scans_containing(&train_frames, classes, min_points)?;
    let shots = draw_shots(&containing, classes, job.shots, job.seed, min_points)?;
    let chosen = shots.frames();
    let frames: Arc<[Frame]> = train_frames
        .iter()
        .filter(|f| {
            chosen
                .binary_search(&super::shots::FrameId {
                    sequence: f.sequence,
                    index: f.index,
                })
                .is_ok()
        })
        .map(|f| (*f).clone())
        .collect();

    let table = ClassTable::with_novel(classes);
    let old = table.len() - table.channels_with(ChannelRole::Novel).len();
    let class_weights = shot_class_weights(
        &frames,
        &prepared.classes,
        &table,
        job.config.class_weight_power,
    )?;
    write_toml(&run.path("config.toml"), &base.config)?;
    write_toml(&run.path("model.toml"), &base.model_config)?;
    write_toml(&run.path("data_stats.toml"), &base.stats)?;
    write_toml(&run.path("classes.toml"), &table)?;
    write_toml(&run.path("shots.toml"), &shots)?;
    write_toml(
        &run.path("fewshot.toml"),
        &FewShotRecord {
            method: job.method.name.to_string(),
            shots: job.shots,
            seed: job.seed,
            base_run: job.base.to_path_buf(),
            config: job.config.clone(),
            class_weights: class_weights.clone(),
        },
    )?;
    let weights =
        burn::tensor::Tensor::<1>::from_floats(class_weights.as_slice(), &training_device());

    let model_error = |source| FineTuneError::Model {
        run: job.base.to_path_buf(),
        source,
    };
    let mut model = with_mib_novel_head(base.model, table.len() - old).map_err(model_error)?;
    if job.method.freeze_base_head {
        model.heads[0] = model.heads[0].clone().no_grad();
    }
    let frozen_backbone = job.method.freeze_backbone.then(|| teacher.backbone.clone());
    if frozen_backbone.is_some() {
        // The features come from the teacher's copy; the model's own backbone (the same
        // weights) stays out of the autodiff graph, or every step's fork of it would leave a
        // tracked leaf per parameter behind that no backward pass ever frees.
        model.backbone = model.backbone.clone().no_grad();
    }
    let mut optim = sgd(job.config.optim.momentum, job.config.optim.weight_decay);
    let source = prepared.source(
        base.stats.normalization,
        &table,
        TargetPolicy::NovelForeground,
    );
    let loader = LoaderConfig {
        batch_size: job.config.optim.batch_size,
        crop_width: Some(job.config.crop_width),
        focus: None,
        augment: Some(job.config.augment),
        shuffle: true,
        seed: job.seed,
        workers: job.config.loader.workers,
        prefetch: job.config.loader.prefetch,
    };
    let replicas = Replicas::new(job.config.optim.replicas).map_err(TrainError::from)?;
    let loss = {
        let (train_device, infer_device) = (training_device(), inference_device());
        let (method, kd_weight) = (job.method, job.config.optim.kd_weight);
        let teacher = method.needs_teacher().then_some(teacher);
        move |model: &SegmentationModel, part: &Batch| -> Result<Tensor<1>, FineTuneError> {
            let logits = match &frozen_backbone {
                Some(backbone) => {
                    let features = backbone.forward(input_tensor(part, &infer_device));
                    model.head_forward(features.to_device(&train_device))
                }
                None => model.forward(input_tensor(part, &train_device)),
            };
            let teacher_probs = teacher.as_ref().map(|teacher| {
                teacher_probabilities(teacher.forward(input_tensor(part, &infer_device)))
                    .to_device(&train_device)
            });
            Ok(method.loss(
                logits,
                &target(part, &train_device),
                Some(&weights),
                teacher_probs,
                old,
                kd_weight,
            )?)
        }
    };
    let started = Instant::now();
    let (mut step, mut pass) = (0usize, 0usize);
    let total_steps = job.config.total_steps(frames.len());
    while step < total_steps {
        let pass_started = Instant::now();
        let batches = EpochBatches::start(&source, frames.clone(), pass as u64, &loader);
        let in_pass = batches.len().min(total_steps - step);
        observer.epoch_started(pass, in_pass);
        let (mut loss_sum, mut samples, mut lr) = (0.0f64, 0usize, 0.0);
        for (i, batch) in batches.take(in_pass).enumerate() {
            let batch = batch.map_err(TrainError::from)?;
            lr = job.config.learning_rate(step, total_steps);
            let StepGradients { loss: value, grads } =
                replicas.gradients(&model, &batch, (job.seed, step as u64), loss.clone())?;
            if !value.is_finite() {
                return Err(TrainError::Diverged {
                    epoch: pass,
                    step,
                    loss: value,
                }
                .into());
            }
            model = optim.step(lr, model, grads);
            observer.step(pass, i, value, lr);
            loss_sum += f64::from(value);
            samples += batch.size;
            step += 1;
        }
        let seconds = pass_started.elapsed().as_secs_f64();
        pass += 1;
        let record = EpochRecord {
            epoch: pass,
            loss: loss_sum / in_pass.max(1) as f64,
            lr,
            samples_per_second: samples as f64 / seconds.max(1e-9),
            seconds,
            valid: None,
        };
        append_metrics(&run.path("metrics.jsonl"), &record)?;
        observer.epoch_finished(&record);
    }
    let train_seconds = started.elapsed().as_secs_f64();
    run.save(&model, &optim, pass, step)?;
    let knn = knn_refiner(job.config.eval.knn)?;
    let evaluator = prepared.evaluator(&table, knn.as_ref());
    let matrix = confusion(
        &model,
        &source,
        &evaluator,
        &valid_frames,
        job.config.eval.frame_stride,
        observer,
    )?;
    let evaluation = RunEvaluation::new(matrix, &source.classes);
    evaluation.write_into(run.root())?;
    Ok(FineTuneSummary {
        scores: evaluation.scores,
        shots,
        train_seconds,
    })
}
