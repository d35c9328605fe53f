//! `lidarseg-export finetune`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::fewshot::config::FewShotConfig;
use lidarseg_export::fewshot::finetune::{FineTune, finetune};
use lidarseg_export::fewshot::method::Method;

use super::train::Progress;

/// Arguments of `finetune`.
#[derive(Debug, clap::Args)]
pub struct FineTuneArgs {
    /// The base run to adapt.
    #[arg(long)]
    base: PathBuf,
    /// The method: ours, ours-head, lwf, gfss, gfss-dyn, or a Table III loss combination
    /// (ce, ce+kd, ce+ukd, uce+kd, uce, uce+ukd).
    #[arg(long)]
    method: String,
    /// Scans per novel class.
    #[arg(long)]
    shots: usize,
    /// Seed of the shots and of the training order.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The dataset root (SemanticKITTI layout).
    #[arg(long)]
    data: PathBuf,
    /// The new run directory.
    #[arg(long)]
    out: PathBuf,
    /// The few-shot schedule.
    #[arg(long, default_value = "configs/train/fewshot.toml")]
    config: PathBuf,
    /// Run exactly this many steps (the config's `steps` and `passes` give way).
    #[arg(long)]
    steps: Option<usize>,
}

/// Runs `finetune`.
pub fn run(args: &FineTuneArgs) -> anyhow::Result<()> {
    let mut config = FewShotConfig::load(&args.config)?;
    if let Some(steps) = args.steps {
        anyhow::ensure!(steps > 0, "--steps must be at least 1");
        config.optim.steps = steps;
        config.optim.passes = 0;
    }
    anyhow::ensure!(args.shots > 0, "--shots must be at least 1");
    let method = Method::named(&args.method)?;
    let job = FineTune {
        base: &args.base,
        data: &args.data,
        out: &args.out,
        method,
        shots: args.shots,
        seed: args.seed,
        config: &config,
    };
    let mut progress = Progress::new(0);
    let summary = finetune(&job, &mut progress).with_context(|| {
        format!(
            "adapting {} into {}",
            args.base.display(),
            args.out.display()
        )
    })?;
    println!(
        "{method}, {} shots (seed {}): {} scans, trained in {:.0} s",
        args.shots,
        args.seed,
        summary.shots.frames().len(),
        summary.train_seconds
    );
    println!("{}", summary.scores.to_markdown());
    Ok(())
}
