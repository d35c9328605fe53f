//! `lidarseg-export render`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::scan::dataset::{frame_file, sequence_dir};
use lidarseg_runtime::scan::file::ScanReader;
use lidarseg_runtime::scan::sensor::SensorConfig;
use lidarseg_runtime::tools::render::{RenderOptions, render_scan};

/// Arguments of `render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Dataset root (holding `sequences/`).
    #[arg(long)]
    data: PathBuf,
    /// Sequence number.
    #[arg(long, default_value_t = 0)]
    sequence: u32,
    /// Frame number.
    #[arg(long, default_value_t = 0)]
    frame: u32,
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
    /// The sensor the scan was taken with (its projection).
    #[arg(long, default_value = "configs/sensors/hdl64.toml")]
    sensor: PathBuf,
    /// Dataset classes (label map and colours).
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    classes: PathBuf,
}

/// Draws frame `frame` of sequence `sequence` under `data`, taken with `sensor`, into `png`
/// in the colours of `classes`.
pub fn render_frame(
    data: &Path,
    sequence: u32,
    frame: u32,
    sensor: &SensorConfig,
    classes: &DatasetClasses,
    png: &Path,
) -> anyhow::Result<()> {
    let dir = sequence_dir(data, sequence);
    let scan = dir.join("velodyne").join(frame_file(frame, "bin"));
    let labels_path = dir.join("labels").join(frame_file(frame, "label"));
    let (mut points, mut labels) = (Vec::new(), Vec::new());
    ScanReader::new().read_labelled(
        &scan,
        &labels_path,
        sensor.max_points,
        &mut points,
        &mut labels,
    )?;
    let img = render_scan(sensor, classes, &points, &labels, &RenderOptions::default())
        .with_context(|| format!("rendering {}", scan.display()))?;
    img.write_png(png)?;
    Ok(())
}

/// Runs `render`.
pub fn run(args: &RenderArgs) -> anyhow::Result<()> {
    render_frame(
        &args.data,
        args.sequence,
        args.frame,
        &SensorConfig::load(&args.sensor)?,
        &DatasetClasses::load(&args.classes)?,
        &args.out,
    )?;
    log::info!("wrote {}", args.out.display());
    Ok(())
}
