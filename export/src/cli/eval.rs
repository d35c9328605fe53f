//! `lidarseg-export eval`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::eval::run::evaluate_run;
use lidarseg_export::train::steps::TrainObserver;
use lidarseg_runtime::classes::SplitName;

use super::train::Progress;

/// Arguments of `eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The run directory whose latest checkpoint is evaluated.
    #[arg(long)]
    checkpoint: PathBuf,
    /// The dataset root.
    #[arg(long)]
    data: PathBuf,
    /// The split: train, valid (or val), test.
    #[arg(long, default_value = "valid")]
    split: SplitName,
    /// Label points by unprojection alone, without the kNN refinement.
    #[arg(long)]
    no_knn: bool,
    /// Where to write the scores as JSON (default: RUN/eval-SPLIT.json).
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Runs `eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let mut progress = Progress::new(0);
    let evaluation = evaluate_run(
        &args.checkpoint,
        &args.data,
        args.split,
        !args.no_knn,
        &mut |frame, frames| progress.eval_progress(frame, frames),
    )
    .with_context(|| format!("evaluating {}", args.checkpoint.display()))?;
    let scores = &evaluation.scores;
    print!("{}", evaluation.to_markdown());
    let json = args
        .json
        .clone()
        .unwrap_or_else(|| args.checkpoint.join(format!("eval-{}.json", args.split)));
    let text = serde_json::to_string_pretty(scores)?;
    lidarseg_runtime::fs::write_atomic(&json, text.as_bytes())?;
    println!("scores written to {}", json.display());
    Ok(())
}
