//! The few-shot training configuration (`configs/train/fewshot.toml`): schedule, crops,
//! augmentation, loader and evaluation of an adaptation run. The data, sensor and model come
//! from the base run being adapted.

use std::path::Path;

use serde::{Deserialize, Serialize};

use lidarseg_runtime::bundle::manifest::ShotLabels;
use lidarseg_runtime::config::{ConfigError, InvalidValue, read_toml};

use crate::dataset::augment::AugmentConfig;
use crate::run::config::{
    LoaderSettings, check_counts, check_fraction, check_positive, check_power, check_replicas,
    one_replica,
};

/// A whole few-shot configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FewShotConfig {
    /// Points of a novel class a training scan must hold to be drawn as one of its shots.
    pub min_points: usize,
    /// Width of the random horizontal training crop (columns).
    pub crop_width: usize,
    /// Exponent of the cross-entropy class weights `(1 / (f + 0.001))^p`, with `f` the
    /// frequencies of the target classes in the shot scans (Eq. 9's `alpha_k`).
    pub class_weight_power: f64,
    /// Which labels of the shot scans the run learns from: only the novel classes (every
    /// other point background) or all. Runs written before this key existed read as `novel`.
    #[serde(default)]
    pub shot_labels: ShotLabels,
    /// Whether a trained backbone's BatchNorms normalise with each batch's statistics and
    /// update their running ones (`update`, as in base training), or keep the base model's
    /// (`keep`): a batch of 2 crops of few-shot scans is a poor estimate of them. Runs written
    /// before this key existed read as `update`.
    #[serde(default)]
    pub batch_norm_statistics: BatchNormStatistics,
    /// Synthetic training scans of the run's dataset learnt beside the shots (0, the default
    /// and for runs written before the key: none). Drawn with the run's seed; the shot scans
    /// are repeated so that they make half of each pass. A real scan learnt with the
    /// simulator's scans beside it keeps the classes and the variety it lacks.
    #[serde(default)]
    pub mix_synthetic: usize,
    /// Optimiser and schedule.
    pub optim: FewShotOptim,
    /// Augmentations of the shot scans.
    pub augment: AugmentConfig,
    /// Background loading.
    pub loader: LoaderSettings,
    /// The final validation.
    pub eval: FewShotEval,
}

/// What a trained backbone's BatchNorms do with their statistics during adaptation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BatchNormStatistics {
    /// Normalise with the batch's statistics and move the running ones towards them.
    #[default]
    Update,
    /// Normalise with the base model's running statistics and leave them as they are.
    Keep,
}

/// The validation at the end of an adaptation run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FewShotEval {
    /// Use every this many validation frames.
    pub frame_stride: usize,
    /// Refine with kNN as the runtime does.
    pub knn: bool,
}

/// SGD and its schedule for adaptation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FewShotOptim {
    /// Learning rate at step 0, decayed as `lr * (1 - t / T)^0.9` over the run's `T` steps
    /// (MiB's poly schedule; `T` from [`FewShotConfig::total_steps`]).
    pub lr: f64,
    /// SGD momentum.
    pub momentum: f64,
    /// L2 weight decay.
    pub weight_decay: f64,
    /// Samples per step.
    pub batch_size: usize,
    /// Optimiser steps of the run at least, over as many passes of the shot scans as they
    /// take.
    pub steps: usize,
    /// Passes over the shot scans the run makes at least: more shots bring more distinct
    /// scans, and a fixed number of steps would see each of them fewer times (100 shots at
    /// 400 steps scored no better than 10). Runs written before this key existed read as 0.
    #[serde(default)]
    pub passes: usize,
    /// Threads sharing each step (data parallel, as `optim.replicas` of base training); at
    /// most `batch_size`. Runs written before this key existed read as 1.
    #[serde(default = "one_replica")]
    pub replicas: usize,
    /// Weight of the distillation term.
    pub kd_weight: f64,
    /// The backbone's learning rate as a fraction of `lr`, where a method trains it (the
    /// heads train at `lr`): a backbone that moves less forgets less of the base classes.
    /// Runs written before this key existed read as 1.
    #[serde(default = "whole_rate")]
    pub backbone_lr_factor: f64,
}

/// The default `optim.backbone_lr_factor`: the backbone at the heads' rate.
fn whole_rate() -> f64 {
    1.0
}

impl FewShotConfig {
    /// Reads and validates the config at `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let config: Self = read_toml(path)?;
        config.validate().map_err(|e| e.in_file(path))?;
        Ok(config)
    }

    /// Checks every value the types alone cannot.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        self.augment.validate()?;
        let o = &self.optim;
        check_positive("optim.lr", o.lr)?;
        check_power("class_weight_power", self.class_weight_power)?;
        if !(o.kd_weight.is_finite() && o.kd_weight >= 0.0) {
            return Err(InvalidValue::new(
                "optim.kd_weight",
                format!("{} must be a number >= 0", o.kd_weight),
            ));
        }
        check_positive("optim.backbone_lr_factor", o.backbone_lr_factor)?;
        check_fraction("optim.momentum", o.momentum)?;
        check_fraction("optim.weight_decay", o.weight_decay)?;
        check_counts(&[
            ("optim.batch_size", o.batch_size),
            ("optim.steps", o.steps),
            ("optim.replicas", o.replicas),
            ("crop_width", self.crop_width),
            ("min_points", self.min_points),
            ("loader.workers", self.loader.workers),
            ("loader.prefetch", self.loader.prefetch),
            ("eval.frame_stride", self.eval.frame_stride),
        ])?;
        check_replicas(o.replicas, o.batch_size)
    }

    /// Steps of a run over `scans` shot scans: `optim.steps`, or more where `optim.passes`
    /// passes of `ceil(scans / batch_size)` batches need more.
    pub fn total_steps(&self, scans: usize) -> usize {
        let per_pass = scans.div_ceil(self.optim.batch_size);
        self.optim
            .steps
            .max(self.optim.passes.saturating_mul(per_pass))
    }

    /// The learning rate of step `step` (0-based) of a run of `total` steps.
    pub fn learning_rate(&self, step: usize, total: usize) -> f64 {
        let left = 1.0 - step as f64 / total.max(1) as f64;
        self.optim.lr * left.max(0.0).powf(0.9)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_repository_config_loads_and_bad_values_name_their_key() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/train/fewshot.toml");
        let config = FewShotConfig::load(&path).unwrap();
        let total = config.total_steps(40);
        assert!(config.learning_rate(0, total) > config.learning_rate(total / 2, total));
        assert_eq!(config.learning_rate(total, total), 0.0);
        let mut bad = config.clone();
        bad.optim.steps = 0;
        assert_eq!(bad.validate().unwrap_err().key, "optim.steps");
        let mut bad = config.clone();
        bad.optim.kd_weight = -1.0;
        assert_eq!(bad.validate().unwrap_err().key, "optim.kd_weight");
        let mut bad = config.clone();
        bad.optim.backbone_lr_factor = 0.0;
        assert_eq!(bad.validate().unwrap_err().key, "optim.backbone_lr_factor");
        let mut bad = config;
        bad.optim.replicas = bad.optim.batch_size + 1;
        let err = bad.validate().unwrap_err();
        assert_eq!(err.key, "optim.replicas");
        assert!(
            err.to_string().contains("exceeds optim.batch_size"),
            "{err}"
        );
    }

    #[test]
    fn the_schedule_grows_with_the_shot_scans_past_its_floor() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/train/fewshot.toml");
        let mut config = FewShotConfig::load(&path).unwrap();
        config.optim.steps = 400;
        config.optim.passes = 8;
        config.optim.batch_size = 2;
        // 10 shots of 4 classes: 40 scans, 20 batches a pass; the floor holds.
        assert_eq!(config.total_steps(40), 400);
        // 100 shots: 371 distinct scans, 186 batches a pass.
        assert_eq!(config.total_steps(371), 8 * 186);
        config.optim.passes = 0;
        assert_eq!(config.total_steps(371), 400);
        let older = std::fs::read_to_string(&path)
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with("passes"))
            .collect::<Vec<_>>()
            .join("\n");
        let older: FewShotConfig = toml::from_str(&older).unwrap();
        assert_eq!(older.optim.passes, 0);
    }
}
