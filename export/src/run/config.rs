//! The training configuration (`configs/train/*.toml`): data, model, optimiser, schedule,
//! augmentation, loader and evaluation settings, all in one file that is copied into the run
//! directory so a run can be repeated exactly.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use lidarseg_runtime::classes::table::TargetPolicy;
use lidarseg_runtime::config::{ConfigError, InvalidValue, read_toml};

use crate::dataset::augment::AugmentConfig;
use crate::dataset::focus::FocusConfig;
use crate::dataset::loader::LoaderConfig;
use crate::model::ModelConfig;

/// A whole training configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of initialisation, data order and augmentation.
    pub seed: u64,
    /// What data to train on and how to label it.
    pub data: DataConfig,
    /// The network.
    pub model: ModelChoice,
    /// Optimiser and schedule.
    pub optim: OptimConfig,
    /// Augmentations of training scans.
    pub augment: AugmentConfig,
    /// Background loading.
    pub loader: LoaderSettings,
    /// Validation during training.
    pub eval: EvalSettings,
    /// Loss settings; absent in configs written before the table existed (SalsaNext's).
    #[serde(default)]
    pub loss: LossSettings,
}

/// How the base loss weighs classes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossSettings {
    /// Exponent of the cross-entropy class weights `(1 / (f + 0.001))^p`: 1 is SalsaNext's
    /// weighting, 0.5 its square root.
    pub class_weight_power: f64,
}

impl Default for LossSettings {
    fn default() -> Self {
        Self {
            class_weight_power: 1.0,
        }
    }
}

/// The data side of training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Dataset classes config, relative to the working directory.
    pub classes: PathBuf,
    /// Sensor config.
    pub sensor: PathBuf,
    /// How novel classes are labelled in the base stage.
    pub novel_as: NovelAs,
    /// Width of the random horizontal training crop (columns).
    pub crop_width: usize,
    /// Every how many training frames one is read to compute channel statistics.
    pub stats_stride: usize,
    /// Where set, each scan's remission is scaled so that its median is this value before
    /// anything else ([`lidarseg_runtime::projection::remission`]); stored in the bundle,
    /// which serves it the same way. Absent: remission as it comes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remission_reference: Option<f32>,
    /// Rare-class crops (`[data.focus]`); absent: every crop starts at a uniform column.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus: Option<FocusConfig>,
}

/// The base stage's treatment of novel-class points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NovelAs {
    /// As background, as the paper's text says.
    Background,
    /// Ignored, as the authors' later code does.
    Ignore,
}

impl NovelAs {
    /// The target policy of the base stage.
    pub fn policy(self) -> TargetPolicy {
        match self {
            NovelAs::Background => TargetPolicy::BaseNovelAsBackground,
            NovelAs::Ignore => TargetPolicy::BaseNovelIgnored,
        }
    }
}

/// The network: a named preset or a full model config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelChoice {
    /// A preset name (`small`, `paper`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// A full model config instead of a preset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub custom: Option<ModelConfig>,
}

impl ModelChoice {
    /// The model config chosen.
    pub fn resolve(&self) -> Result<ModelConfig, InvalidValue> {
        match (&self.preset, &self.custom) {
            (Some(name), None) => ModelConfig::preset(name)
                .map_err(|e| InvalidValue::new("model.preset", e.to_string())),
            (None, Some(custom)) => {
                custom
                    .validate()
                    .map_err(|e| InvalidValue::new("model.custom", e.to_string()))?;
                Ok(custom.clone())
            }
            _ => Err(InvalidValue::new(
                "model",
                "give exactly one of `preset` and `[model.custom]`",
            )),
        }
    }
}

/// SGD and its schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimConfig {
    /// Learning rate at the end of warm-up.
    pub lr: f64,
    /// SGD momentum.
    pub momentum: f64,
    /// L2 weight decay.
    pub weight_decay: f64,
    /// Multiplicative learning-rate decay per epoch.
    pub lr_decay: f64,
    /// Steps of linear warm-up from 0 to `lr`.
    pub warmup_steps: usize,
    /// Samples per step.
    pub batch_size: usize,
    /// Passes over the training frames.
    pub epochs: usize,
    /// Threads that share each step, each computing the gradients of its part of the batch
    /// on a fork of the model (see [`Replicas`](crate::train::replicas::Replicas)); at most
    /// `batch_size`. Runs written before this key existed read as 1.
    #[serde(default = "one_replica")]
    pub replicas: usize,
}

/// The value of an absent `optim.replicas`: one thread, as before the key existed.
pub(crate) fn one_replica() -> usize {
    1
}

/// `optim.replicas` must not exceed `optim.batch_size`: every replica computes one part of
/// the batch, of at least one sample (its being at least 1 is a count check).
pub(crate) fn check_replicas(replicas: usize, batch_size: usize) -> Result<(), InvalidValue> {
    if replicas > batch_size {
        return Err(InvalidValue::new(
            "optim.replicas",
            format!(
                "{replicas} exceeds optim.batch_size {batch_size}: every replica needs a sample of the batch"
            ),
        ));
    }
    Ok(())
}

/// Background loading of batches.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoaderSettings {
    /// Threads making batches.
    pub workers: usize,
    /// Batches each may have ready ahead.
    pub prefetch: usize,
}

impl LoaderSettings {
    /// The loader of a training run on these threads: shuffled batches of `batch_size` crops
    /// `crop_width` wide, augmented by `augment`, in an order and with augmentations drawn
    /// from `seed`, without rare-class crops (a run that has them sets `focus`).
    pub fn shuffled(
        &self,
        batch_size: usize,
        crop_width: usize,
        augment: AugmentConfig,
        seed: u64,
    ) -> LoaderConfig {
        LoaderConfig {
            batch_size,
            crop_width: Some(crop_width),
            focus: None,
            augment: Some(augment),
            shuffle: true,
            seed,
            workers: self.workers,
            prefetch: self.prefetch,
        }
    }
}

/// Validation during training.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSettings {
    /// Evaluate on the validation split every this many epochs (0: only at the end).
    pub every_epochs: usize,
    /// Use every this many validation frames during training (the final evaluation uses all).
    pub frame_stride: usize,
    /// Refine with kNN as the runtime does.
    pub knn: bool,
}

/// `v` at `key` must be a finite number above 0.
pub(crate) fn check_positive(key: &str, v: f64) -> Result<(), InvalidValue> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(InvalidValue::new(
            key,
            format!("{v} must be a positive number"),
        ))
    }
}

/// `v` at `key` must lie in [0, 1) (momentum, weight decay).
pub(crate) fn check_fraction(key: &str, v: f64) -> Result<(), InvalidValue> {
    if v.is_finite() && (0.0..1.0).contains(&v) {
        Ok(())
    } else {
        Err(InvalidValue::new(key, format!("{v} must lie in [0, 1)")))
    }
}

/// `v` at `key` must lie in [0, 1] (a class-weight exponent).
pub(crate) fn check_power(key: &str, v: f64) -> Result<(), InvalidValue> {
    if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(InvalidValue::new(key, format!("{v} must lie in [0, 1]")))
    }
}

/// Every count of `counts` (key, value) must be at least 1.
pub(crate) fn check_counts(counts: &[(&str, usize)]) -> Result<(), InvalidValue> {
    match counts.iter().find(|&&(_, v)| v == 0) {
        Some(&(key, _)) => Err(InvalidValue::new(key, "must be at least 1")),
        None => Ok(()),
    }
}

impl TrainConfig {
    /// Reads and validates the config at `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let config: Self = read_toml(path)?;
        config.validate().map_err(|e| e.in_file(path))?;
        Ok(config)
    }

    /// Checks every value the types alone cannot.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        self.model.resolve()?;
        self.augment.validate()?;
        if let Some(focus) = &self.data.focus {
            focus.validate()?;
        }
        let o = &self.optim;
        if let Some(r) = self.data.remission_reference {
            check_positive("data.remission_reference", f64::from(r))?;
        }
        check_positive("optim.lr", o.lr)?;
        check_positive("optim.lr_decay", o.lr_decay)?;
        check_power("loss.class_weight_power", self.loss.class_weight_power)?;
        check_fraction("optim.momentum", o.momentum)?;
        check_fraction("optim.weight_decay", o.weight_decay)?;
        check_counts(&[
            ("optim.batch_size", o.batch_size),
            ("optim.epochs", o.epochs),
            ("optim.replicas", o.replicas),
            ("data.crop_width", self.data.crop_width),
            ("data.stats_stride", self.data.stats_stride),
            ("loader.workers", self.loader.workers),
            ("loader.prefetch", self.loader.prefetch),
            ("eval.frame_stride", self.eval.frame_stride),
        ])?;
        check_replicas(o.replicas, o.batch_size)
    }

    /// The learning rate of step `step` (0-based) in epoch `epoch` (0-based): linear warm-up
    /// over the first `warmup_steps` steps, then `lr * lr_decay^epoch`.
    pub fn learning_rate(&self, epoch: usize, step: usize) -> f64 {
        let o = &self.optim;
        let decayed = o.lr * o.lr_decay.powi(epoch as i32);
        if step < o.warmup_steps {
            decayed * (step + 1) as f64 / o.warmup_steps as f64
        } else {
            decayed
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replicas_default_to_one_and_may_not_exceed_the_batch() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/train/base.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let config: TrainConfig = toml::from_str(&text).unwrap();
        config.validate().unwrap();
        assert!(config.optim.replicas <= config.optim.batch_size);
        let older: TrainConfig = toml::from_str(&text.replace("replicas = 2", "")).unwrap();
        assert_eq!(older.optim.replicas, 1);
        let mut bad = config;
        bad.optim.replicas = bad.optim.batch_size + 1;
        let err = bad.validate().unwrap_err();
        assert_eq!(err.key, "optim.replicas");
        bad.optim.replicas = 0;
        assert_eq!(bad.validate().unwrap_err().key, "optim.replicas");
    }

    #[test]
    fn focus_is_optional_and_validated() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/train/base.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let config: TrainConfig = toml::from_str(&text).unwrap();
        assert_eq!(config.data.focus, None);
        let focused = text.replace(
            "stats_stride = 10\n",
            "stats_stride = 10\n[data.focus]\nclasses = [\"truck\", \"pole\"]\nprobability = 0.25\n",
        );
        let config: TrainConfig = toml::from_str(&focused).unwrap();
        config.validate().unwrap();
        let focus = config.data.focus.as_ref().unwrap();
        assert_eq!(focus.classes, ["truck", "pole"]);
        let written = toml::to_string(&config).unwrap();
        assert_eq!(toml::from_str::<TrainConfig>(&written).unwrap(), config);
        let bad: TrainConfig =
            toml::from_str(&focused.replace("\nprobability = 0.25", "\nprobability = 2.0"))
                .unwrap();
        assert_eq!(bad.validate().unwrap_err().key, "data.focus.probability");
    }
}
