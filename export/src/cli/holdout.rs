//! `lidarseg-export holdout`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::holdout::{AzimuthSector, write_holdout};

/// Arguments of `holdout`.
#[derive(Debug, clap::Args)]
pub struct HoldoutArgs {
    /// The labelled scans to split (SemanticKITTI layout).
    #[arg(long)]
    data: PathBuf,
    /// The azimuth sector to learn from, `START:END` in degrees counter-clockwise from the
    /// sensor's forward axis (`0:180` is the left half; `270:90` wraps through forward).
    #[arg(long, default_value = "0:180")]
    learn_sector: AzimuthSector,
    /// Where the points inside the sector are written with their labels (for
    /// `finetune --shots-from`).
    #[arg(long)]
    learn: PathBuf,
    /// Where every point is written, with the sector's labels set to 0 (unlabeled), so that
    /// `eval --data` on it scores only the points outside the sector.
    #[arg(long)]
    score: PathBuf,
}

/// Runs `holdout`.
pub fn run(args: &HoldoutArgs) -> anyhow::Result<()> {
    let counts = write_holdout(&args.data, args.learn_sector, &args.learn, &args.score)
        .with_context(|| format!("splitting {}", args.data.display()))?;
    for c in &counts {
        println!(
            "sequence {:02} frame {:06}: {} points to learn from (azimuth {}), {} to score",
            c.sequence, c.index, c.learn, args.learn_sector, c.score
        );
    }
    println!(
        "learn: {}\nscore: {}",
        args.learn.display(),
        args.score.display()
    );
    Ok(())
}
