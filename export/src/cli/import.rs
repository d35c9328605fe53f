//! `lidarseg-export import`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::import::{ScanFormat, import_scans};

/// Arguments of `import`.
#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// The scan files, in frame order.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Their layout: `kitti` (x, y, z, remission) or `nuscenes` (x, y, z, intensity, ring).
    #[arg(long)]
    format: ScanFormat,
    /// The dataset root to write into (`OUT/sequences/NN/velodyne/XXXXXX.bin`).
    #[arg(long)]
    out: PathBuf,
    /// The sequence the files become.
    #[arg(long, default_value_t = 0)]
    sequence: u32,
}

/// Runs `import`.
pub fn run(args: &ImportArgs) -> anyhow::Result<()> {
    let written = import_scans(&args.files, args.format, &args.out, args.sequence)
        .with_context(|| format!("importing into {}", args.out.display()))?;
    for (path, points) in &written {
        println!("{} ({points} points)", path.display());
    }
    Ok(())
}
