//! `lidarseg-export finetune`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::fewshot::finetune::{FineTune, Shots, finetune};
use lidarseg_export::fewshot::method::Method;

use super::fewshot_args::AdaptArgs;
use super::train::Progress;

/// Arguments of `finetune`.
#[derive(Debug, clap::Args)]
pub struct FineTuneArgs {
    /// The base model and the schedule.
    #[command(flatten)]
    adapt: AdaptArgs,
    /// The method: ours, ours-head, lwf, gfss, gfss-dyn, or a Table III loss combination
    /// (ce, ce+kd, ce+ukd, uce+kd, uce, uce+ukd), or ce-all (base training's loss on every label,
    /// everything trained: for a real scan labelled in full, `configs/train/real-scan.toml`).
    #[arg(long)]
    method: String,
    /// Scans per novel class, drawn from the dataset's training scans.
    #[arg(
        long,
        required_unless_present = "shots_from",
        conflicts_with = "shots_from"
    )]
    shots: Option<usize>,
    /// Learn from every scan of this directory instead (SemanticKITTI layout, each scan with
    /// its labels): the scans a user labelled.
    #[arg(long)]
    shots_from: Option<PathBuf>,
    /// Seed of the shots and of the training order.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The dataset root (SemanticKITTI layout): its validation sequence scores the result.
    #[arg(long)]
    data: PathBuf,
    /// The new run directory.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `finetune`.
pub fn run(args: &FineTuneArgs) -> anyhow::Result<()> {
    let config = args.adapt.schedule()?;
    let shots = match (&args.shots_from, args.shots) {
        (Some(dir), _) => Shots::Labelled(dir),
        (None, Some(n)) => {
            anyhow::ensure!(n > 0, "--shots must be at least 1");
            Shots::Drawn(n)
        }
        (None, None) => anyhow::bail!("give --shots N or --shots-from DIR"),
    };
    let method = Method::named(&args.method)?;
    let base = args.adapt.base();
    let job = FineTune {
        base: &base,
        data: &args.data,
        out: &args.out,
        method,
        shots,
        seed: args.seed,
        config: &config,
    };
    let mut progress = Progress::new(0);
    let summary = finetune(&job, &mut progress).with_context(|| {
        format!(
            "adapting {} into {}",
            args.adapt.base.display(),
            args.out.display()
        )
    })?;
    if let Some(parity) = summary.parity {
        println!(
            "read back from {}: features within {:.1e}, logits within {:.1e} of tract's (relative)",
            args.adapt.base.display(),
            parity.features,
            parity.logits
        );
    }
    for class in &summary.shots.classes {
        if class.frames.is_empty() {
            log::warn!(
                "no scan holds {} (>= {} points): its channel learns from no example",
                class.name,
                config.min_points
            );
        }
    }
    println!(
        "{method}, {} shots (seed {}): {} scans, trained in {:.0} s",
        summary.shots.shots,
        args.seed,
        summary.shots.frames().len(),
        summary.train_seconds
    );
    println!("{}", summary.scores.to_markdown());
    Ok(())
}
