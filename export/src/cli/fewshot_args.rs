//! The arguments `finetune` and `reproduce` share: the base model and the schedule.

use std::path::PathBuf;

use lidarseg_export::fewshot::base::BaseSource;
use lidarseg_export::fewshot::config::FewShotConfig;
use lidarseg_runtime::bundle::manifest::ShotLabels;

/// The model to adapt and the few-shot schedule.
#[derive(Debug, clap::Args)]
pub struct AdaptArgs {
    /// The base model: a base training run directory, or a full bundle (a directory with a
    /// `manifest.toml`, e.g. the deployed `configs/bundles/synth-base`).
    #[arg(long)]
    pub base: PathBuf,
    /// For a bundle base: the base training config that names the dataset class file
    /// (checked against the bundle's classes) and the training-time dropout.
    #[arg(long, default_value = "configs/train/base.toml")]
    pub base_config: PathBuf,
    /// The few-shot schedule.
    #[arg(long, default_value = "configs/train/fewshot.toml")]
    pub config: PathBuf,
    /// Run exactly this many steps (the config's `steps` and `passes` give way).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Learn from only the shot scans' novel labels (`novel`, every other point background)
    /// or from all of them (`all`); overrides the config's `shot_labels`.
    #[arg(long, value_parser = ["novel", "all"])]
    pub shot_labels: Option<String>,
    /// Score every this many validation frames (1: the whole sequence, as the committed
    /// grids are scored); overrides the config's `eval.frame_stride`.
    #[arg(long)]
    pub eval_stride: Option<usize>,
}

impl AdaptArgs {
    /// The base model named.
    pub fn base(&self) -> BaseSource {
        BaseSource::detect(&self.base, &self.base_config)
    }

    /// The schedule, with `--steps`, `--shot-labels` and `--eval-stride` applied.
    pub fn schedule(&self) -> anyhow::Result<FewShotConfig> {
        let mut config = FewShotConfig::load(&self.config)?;
        match self.shot_labels.as_deref() {
            Some("all") => config.shot_labels = ShotLabels::All,
            Some("novel") => config.shot_labels = ShotLabels::Novel,
            Some(other) => anyhow::bail!("--shot-labels {other}: expected `novel` or `all`"),
            None => {}
        }
        if let Some(steps) = self.steps {
            anyhow::ensure!(steps > 0, "--steps must be at least 1");
            config.optim.steps = steps;
            config.optim.passes = 0;
        }
        if let Some(stride) = self.eval_stride {
            anyhow::ensure!(stride > 0, "--eval-stride must be at least 1");
            config.eval.frame_stride = stride;
        }
        Ok(config)
    }
}
