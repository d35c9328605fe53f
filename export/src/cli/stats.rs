//! `lidarseg-export stats`.

use std::path::PathBuf;

use lidarseg_export::stats;
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::scan::dataset::Dataset;

/// Arguments of `stats`.
#[derive(Debug, clap::Args)]
pub struct StatsArgs {
    /// Dataset root (holding `sequences/`).
    data: PathBuf,
    /// Dataset classes: splits and label map.
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    classes: PathBuf,
}

/// Runs `stats`.
pub fn run(args: &StatsArgs) -> anyhow::Result<()> {
    let classes = DatasetClasses::load(&args.classes)?;
    let dataset = Dataset::open(&args.data)?;
    let s = stats::compute(&dataset, &classes)?;
    print!("{}", s.table(&classes));
    Ok(())
}
