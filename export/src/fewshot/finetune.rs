//! `finetune`: adapts a base model (a training run or a deployed bundle, see [`super::base`])
//! to the novel classes from a few scans per class with one of the [methods](super::method),
//! into a run directory that `export` and `eval` read like a base run (its class table has the
//! novel channels, its model a second head).
//!
//! The run directory holds the base's `config.toml`, `model.toml` and `data_stats.toml` (the
//! data, sensor, network and normalisation it adapts; a bundle's sensor in `sensor.toml`),
//! `classes.toml` (background, base, novel), `fewshot.toml` (method, shots, seed, base,
//! schedule), `shots.toml` (the scans drawn, or the labelled scans given), the final
//! checkpoint, `metrics.jsonl`, and `eval.json` / `eval.md` once finished.
//!
//! The frozen base model (the distillation teacher) runs once per augmented batch, in
//! inference mode; a frozen backbone (`gfss`, `ours-head`) runs in inference mode too, so its
//! weights and BatchNorm statistics stay the base model's exactly, and only the heads train
//! (`gfss`: only the novel head).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::module::{Module, ParamGroup};
use burn::optim::ModuleOptimizer;
use burn::tensor::Tensor;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use lidarseg_runtime::bundle::manifest::ShotLabels;
use lidarseg_runtime::classes::table::{ChannelRole, ClassTable, TargetPolicy};
use lidarseg_runtime::classes::{DatasetClasses, SplitName};
use lidarseg_runtime::scan::dataset::Frame;
use lidarseg_runtime::scan::file::ScanReader;

use super::base::{BaseError, BaseModel, BaseSource, Parity};
use super::config::{BatchNormStatistics, FewShotConfig};
use super::init::with_mib_novel_head;
use super::method::Method;
use super::shots::{
    FrameId, ShotError, ShotSelection, draw_shots, labelled_shots, scans_containing,
};
use crate::dataset::loader::Batch;
use crate::eval::Evaluator;
use crate::eval::metrics::Scores;
use crate::eval::run::RunEvaluation;
use crate::eval::score::confusion;
use crate::loss::fewshot::teacher_probabilities;
use crate::loss::{LossError, class_weights};
use crate::model::{Backbone, ModelError, SegmentationModel};
use crate::onnx::model::TailLayout;
use crate::run::device::{inference_device, training_device};
use crate::run::dir::{CheckpointError, RunDir, write_toml};
use crate::run::prepare::{Prepared, knn_refiner, prepare, present_frames};
use crate::train::base::sgd;
use crate::train::error::TrainError;
use crate::train::replicas::{ReplicaError, Replicas};
use crate::train::steps::{Pass, PassData, SlowerGroup, Stepper, TrainObserver, finish_pass};
use crate::train::tensors::{input_tensor, target};

/// Why an adaptation run stopped.
#[derive(Debug, thiserror::Error)]
pub enum FineTuneError {
    /// The base run, the data or the evaluation failed as base training would.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The new run directory could not be used.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The base model could not be opened, or is not the bundle's networks.
    #[error(transparent)]
    Base(#[from] BaseError),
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
    #[error("base {run}: {source}")]
    Model {
        /// The base run or bundle.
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
    /// The base run or bundle adapted.
    pub base_run: PathBuf,
    /// The schedule used.
    pub config: FewShotConfig,
    /// Cross-entropy weight per output channel, from the shot scans (0 for base channels,
    /// which no few-shot point targets).
    pub class_weights: Vec<f32>,
    /// For a bundle base, the layout its backbone was written in: the adapted run's bundles
    /// are written in it, so that a head adapted on a frozen backbone names the served one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backbone_layout: Option<TailLayout>,
    /// For a bundle base, its backbone id (the sha256 of its backbone file): a grid reads a
    /// cell back only while its base bundle still holds this backbone, also when a new
    /// bundle was written at the same path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_backbone: Option<String>,
}

/// The scans an adaptation learns from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shots<'a> {
    /// This many per novel class, drawn with the job's seed from the dataset's training scans.
    Drawn(usize),
    /// Every labelled scan of this directory (SemanticKITTI layout): the scans a user labelled.
    Labelled(&'a Path),
}

/// One adaptation run to make.
#[derive(Debug, Clone)]
pub struct FineTune<'a> {
    /// The base model.
    pub base: &'a BaseSource,
    /// The dataset (the base run's, or another in the same layout): its validation sequence,
    /// and its training scans where shots are drawn.
    pub data: &'a Path,
    /// The new run directory.
    pub out: &'a Path,
    /// The method.
    pub method: Method,
    /// The scans to learn from.
    pub shots: Shots<'a>,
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
    /// For a bundle base: how closely the model read from it reproduced its networks.
    pub parity: Option<Parity>,
}

/// How the shot scans' labels become target channels.
fn shot_policy(labels: ShotLabels) -> TargetPolicy {
    match labels {
        ShotLabels::Novel => TargetPolicy::NovelForeground,
        ShotLabels::All => TargetPolicy::AllClasses,
    }
}

/// Cross-entropy weights per channel of `table` from the few-shot targets of `frames` under
/// `shot_labels`: every target channel by its frequency; base channels 0 where their points
/// are background (`novel`).
fn shot_class_weights(
    frames: &[Frame],
    classes: &DatasetClasses,
    table: &ClassTable,
    shot_labels: ShotLabels,
    power: f64,
) -> Result<Vec<f32>, FineTuneError> {
    let map = classes.label_map();
    let targets = table.target_map(classes, shot_policy(shot_labels));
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
    let untargeted = match shot_labels {
        ShotLabels::Novel => table.channels_with(ChannelRole::Base),
        ShotLabels::All => Vec::new(),
    };
    Ok(class_weights(&counts, &untargeted, power)?)
}

/// The shot scans of `job` and what they are: drawn from `prepared`'s training scans, or
/// every labelled scan of the job's directory.
fn select_shots(
    job: &FineTune<'_>,
    prepared: &Prepared,
) -> Result<(Arc<[Frame]>, ShotSelection), FineTuneError> {
    let (classes, min_points) = (&prepared.classes, job.config.min_points);
    match job.shots {
        Shots::Drawn(n) => {
            let train_frames =
                present_frames(prepared, SplitName::Train, job.data).map_err(TrainError::from)?;
            let containing = scans_containing(&train_frames, classes, min_points)?;
            let shots = draw_shots(&containing, classes, n, job.seed, min_points)?;
            Ok((shot_frames(&train_frames, &shots), shots))
        }
        Shots::Labelled(dir) => {
            let (frames, shots) = labelled_shots(dir, classes, job.seed, min_points)?;
            Ok((Arc::from(frames), shots))
        }
    }
}

/// Runs one adaptation (see the module docs), reporting to `observer`.
pub fn finetune(
    job: &FineTune<'_>,
    observer: &mut dyn TrainObserver,
) -> Result<FineTuneSummary, FineTuneError> {
    let mut base = BaseModel::open(job.base, &training_device())?;
    let teacher_base = BaseModel::open(job.base, &inference_device())?;
    let parity = teacher_base.check_bundle()?;
    let teacher = teacher_base.model.valid();
    let run = RunDir::create(job.out)?;
    if run.has_state() {
        return Err(FineTuneError::Exists(job.out.to_path_buf()));
    }
    base.place_sensor(&run)?;
    let prepared = prepare(&base.config, job.data).map_err(TrainError::from)?;
    let classes = &prepared.classes;
    let valid_frames =
        present_frames(&prepared, SplitName::Valid, job.data).map_err(TrainError::from)?;
    let (frames, shots) = select_shots(job, &prepared)?;
    let frames = with_synthetic(frames, job, &prepared)?;

    let table = ClassTable::with_novel(classes);
    let old = table.len() - table.channels_with(ChannelRole::Novel).len();
    let class_weights = shot_class_weights(
        &frames,
        classes,
        &table,
        job.config.shot_labels,
        job.config.class_weight_power,
    )?;
    write_run_files(&run, job, &base, &table, &shots, &class_weights)?;
    let weights = Tensor::<1>::from_floats(class_weights.as_slice(), &training_device());
    let model_error = |source| FineTuneError::Model {
        run: job.base.path().to_path_buf(),
        source,
    };
    let mut model = with_mib_novel_head(base.model, table.len() - old).map_err(model_error)?;
    if job.config.batch_norm_statistics == BatchNormStatistics::Keep {
        model.backbone.keep_batch_norm_statistics();
    }
    let (model, frozen_backbone) = trainable(model, &teacher, job.method);
    let mut optim = sgd(job.config.optim.momentum, job.config.optim.weight_decay);
    let source = prepared.source(
        base.stats.normalization,
        &table,
        shot_policy(job.config.shot_labels),
    );
    let loader = job.config.loader.shuffled(
        job.config.optim.batch_size,
        job.config.crop_width,
        job.config.augment,
        job.seed,
    );
    let data = PassData {
        source: &source,
        frames,
        loader,
    };
    let replicas = Replicas::new(job.config.optim.replicas).map_err(TrainError::from)?;
    let stepper = Stepper {
        replicas: &replicas,
        slower: slower_backbone(&model, job),
        loss: method_loss(job, teacher, frozen_backbone, weights, old),
        seed: job.seed,
    };
    let started = Instant::now();
    let (model, passes, steps) =
        train_steps(job, &stepper, model, &mut optim, &data, &run, observer)?;
    let train_seconds = started.elapsed().as_secs_f64();
    run.save(&model, &optim, passes, steps)?;
    let knn = knn_refiner(job.config.eval.knn).map_err(TrainError::from)?;
    let evaluator = Evaluator::new(classes, &table, knn.as_ref());
    let matrix = confusion(
        &model,
        &source,
        &evaluator,
        &valid_frames,
        job.config.eval.frame_stride,
        &mut |frame, frames| observer.eval_progress(frame, frames),
    )
    .map_err(TrainError::from)?;
    let evaluation = RunEvaluation::new(matrix, &source.classes);
    evaluation.write_into(run.root())?;
    Ok(FineTuneSummary {
        scores: evaluation.scores,
        shots,
        train_seconds,
        parity,
    })
}

/// `shots` with `job`'s `mix_synthetic` training scans of its dataset beside them (all of them
/// where it has fewer), drawn with its seed, and each shot repeated so that the shots make
/// half of the frames.
fn with_synthetic(
    shots: Arc<[Frame]>,
    job: &FineTune<'_>,
    prepared: &Prepared,
) -> Result<Arc<[Frame]>, FineTuneError> {
    let mix = job.config.mix_synthetic;
    if mix == 0 || shots.is_empty() {
        return Ok(shots);
    }
    let train_frames =
        present_frames(prepared, SplitName::Train, job.data).map_err(TrainError::from)?;
    let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(job.seed));
    let drawn = rand::seq::index::sample(&mut rng, train_frames.len(), mix.min(train_frames.len()));
    let repeats = drawn.len().div_ceil(shots.len()).max(1);
    let mut frames: Vec<Frame> = Vec::with_capacity(repeats * shots.len() + drawn.len());
    for _ in 0..repeats {
        frames.extend(shots.iter().cloned());
    }
    frames.extend(drawn.into_iter().map(|i| train_frames[i].clone()));
    Ok(Arc::from(frames))
}

/// The seed of the synthetic scans drawn beside the shots of seed `seed`: a stream of its own,
/// so that the shots drawn with the seed are the same with or without them.
fn mix_seed(seed: u64) -> u64 {
    crate::seed::combine(&[seed, 0x006d_6978])
}

/// The training frames that are among the `shots` drawn: the frames the run learns from.
fn shot_frames(train_frames: &[&Frame], shots: &ShotSelection) -> Arc<[Frame]> {
    let chosen = shots.frames();
    train_frames
        .iter()
        .filter(|f| {
            chosen
                .binary_search(&FrameId {
                    sequence: f.sequence,
                    index: f.index,
                })
                .is_ok()
        })
        .map(|f| (*f).clone())
        .collect()
}

/// Writes what the run is made of into its directory: the base's config, model shape and
/// data statistics (the data, sensor, network and normalisation it adapts), the class table
/// with the novel channels, the shots and the adaptation's own record.
fn write_run_files(
    run: &RunDir,
    job: &FineTune<'_>,
    base: &BaseModel,
    table: &ClassTable,
    shots: &ShotSelection,
    class_weights: &[f32],
) -> Result<(), CheckpointError> {
    run.write_setup(&base.config, &base.model_config, table)?;
    write_toml(&run.path("data_stats.toml"), &base.stats)?;
    write_toml(&run.path("shots.toml"), shots)?;
    write_toml(
        &run.path("fewshot.toml"),
        &FewShotRecord {
            method: job.method.name.to_string(),
            shots: shots.shots,
            seed: job.seed,
            base_run: job.base.path().to_path_buf(),
            config: job.config.clone(),
            class_weights: class_weights.to_vec(),
            backbone_layout: base.bundle.as_ref().map(|_| base.tail_layout),
            base_backbone: base
                .bundle
                .as_ref()
                .map(|b| b.manifest.bundle.backbone_id.clone()),
        },
    )
}

/// The backbone as a slower group where the job trains it at `optim.backbone_lr_factor` of
/// the heads' rate.
fn slower_backbone(model: &SegmentationModel, job: &FineTune<'_>) -> Option<SlowerGroup> {
    let factor = job.config.optim.backbone_lr_factor;
    (!job.method.freeze_backbone && factor != 1.0).then(|| SlowerGroup {
        params: ParamGroup::ids_from_module(model.backbone.clone()),
        factor,
    })
}

/// `model` with what `method` does not train taken out of autodiff, and the frozen backbone
/// (the teacher's copy) that computes the features where `method` freezes the backbone.
fn trainable(
    mut model: SegmentationModel,
    teacher: &SegmentationModel,
    method: Method,
) -> (SegmentationModel, Option<Backbone>) {
    if method.freeze_base_head {
        model.heads[0] = model.heads[0].clone().no_grad();
    }
    let frozen_backbone = method.freeze_backbone.then(|| teacher.backbone.clone());
    if frozen_backbone.is_some() {
        // The features come from the teacher's copy; the model's own backbone (the same
        // weights) stays out of the autodiff graph, or every step's fork of it would leave a
        // tracked leaf per parameter behind that no backward pass ever frees.
        model.backbone = model.backbone.clone().no_grad();
    }
    (model, frozen_backbone)
}

/// The loss of one part of a batch under `job`'s method, in the form
/// [`Replicas::gradients`] takes: the logits through `frozen_backbone` (in inference mode)
/// where the method freezes it, the teacher's probabilities where it distils, and the
/// method's combination of losses with class weights `weights` over `old` old channels.
fn method_loss(
    job: &FineTune<'_>,
    teacher: SegmentationModel,
    frozen_backbone: Option<Backbone>,
    weights: Tensor<1>,
    old: usize,
) -> impl Fn(&SegmentationModel, &Batch) -> Result<Tensor<1>, FineTuneError> + Clone + Send + 'static
{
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
}

/// Trains `model` for `job`'s schedule: passes over the shot frames of `data`, the last one
/// cut short where the schedule's steps end, the learning rate falling over the whole run;
/// each pass logged in `run`. Returns the trained model, the passes and the steps done.
fn train_steps<L>(
    job: &FineTune<'_>,
    stepper: &Stepper<'_, L>,
    mut model: SegmentationModel,
    optim: &mut ModuleOptimizer,
    data: &PassData<'_>,
    run: &RunDir,
    observer: &mut dyn TrainObserver,
) -> Result<(SegmentationModel, usize, usize), FineTuneError>
where
    L: Fn(&SegmentationModel, &Batch) -> Result<Tensor<1>, FineTuneError> + Clone + Send + 'static,
{
    let (mut step, mut pass) = (0usize, 0usize);
    let total_steps = job.config.total_steps(data.frames.len());
    while step < total_steps {
        let this = Pass {
            index: pass,
            first_step: step,
            max_steps: total_steps - step,
        };
        let schedule = |step| job.config.learning_rate(step, total_steps);
        let (trained, totals) = stepper.pass(model, optim, data, &this, schedule, observer)?;
        model = trained;
        step += totals.steps;
        pass += 1;
        finish_pass(run, &totals, pass, totals.lr.unwrap_or(0.0), None, observer)?;
    }
    Ok((model, pass, step))
}
