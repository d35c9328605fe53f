//! `lidarseg replay`: the vehicle side for a dataset sequence — publishes its scans in real
//! time over iceoryx2, receives the runtime's labels, and prints live latency percentiles and
//! the running mIoU against the ground truth.

use std::path::PathBuf;
use std::time::Duration;

use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::scan::sensor::SensorConfig;

use super::drive::{DriveOptions, drive};
use super::report::print_drive;
use super::scans::ScanSource;

/// Arguments of `replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The dataset root (SemanticKITTI layout).
    #[arg(long)]
    data: PathBuf,
    /// The sequence to replay.
    #[arg(long, default_value_t = 8)]
    sequence: u32,
    /// Scans per second.
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
    /// Replay this many scans, cycling through the sequence if it is shorter (default: the
    /// sequence once).
    #[arg(long)]
    frames: Option<usize>,
    /// Service name prefix.
    #[arg(long, default_value = "lidarseg")]
    prefix: String,
    /// The sensor config (sizes the scan buffers).
    #[arg(long, default_value = "configs/sensors/hdl64.toml")]
    sensor: PathBuf,
    /// The dataset classes (label map, names).
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    classes: PathBuf,
    /// Seconds to wait for the runtime to come up.
    #[arg(long, default_value_t = 30.0)]
    wait: f64,
    /// Write the runtime's labels of every scan as SemanticKITTI predictions under this root
    /// (`sequences/NN/predictions/XXXXXX.label`, raw ids), for `lidarseg-export eval
    /// --predictions` or semantic-kitti-api. A dropped or flagged scan gets no file: replay
    /// at a rate the runtime keeps up with.
    #[arg(long)]
    save_predictions: Option<PathBuf>,
}

/// Runs `replay`.
pub fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    let sensor = SensorConfig::load(&args.sensor)?;
    let classes = DatasetClasses::load(&args.classes)?;
    let mut source = ScanSource::dataset(&args.data, args.sequence, None, &classes)?;
    let options = DriveOptions {
        names: ServiceNames::new(&args.prefix),
        rate: args.rate,
        scans: args.frames.unwrap_or(source.distinct()),
        max_points: sensor.max_points,
        wait_for_runtime: Duration::try_from_secs_f64(args.wait)
            .map_err(|e| anyhow::anyhow!("--wait {}: {e}", args.wait))?,
        keep: None,
        progress: true,
        save_predictions: args.save_predictions.clone(),
    };
    println!(
        "replaying {} scans of sequence {:02} at {} Hz on `{}/scans`",
        options.scans, args.sequence, args.rate, args.prefix
    );
    let report = drive(&mut source, &classes, &options)?;
    print_drive(&report, &classes);
    if let Some(root) = &args.save_predictions {
        println!(
            "{} predictions written under {}; {} of the {} scans sent have none (dropped, flagged or with a wrong label count)",
            report.saved,
            root.join("sequences").display(),
            report.sent - report.saved,
            report.sent
        );
    }
    Ok(())
}
