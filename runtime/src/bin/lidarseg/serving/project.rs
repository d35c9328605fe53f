//! `lidarseg project`: one scan through the projection, with the point accounting.

use std::path::PathBuf;

use anyhow::Context;

use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::projection::{Normalization, RangeProjector};
use lidarseg_runtime::scan::file::ScanReader;
use lidarseg_runtime::scan::sensor::SensorConfig;

/// Arguments of `project`.
#[derive(Debug, clap::Args)]
pub struct ProjectArgs {
    /// The `.bin` scan.
    #[arg(long)]
    scan: PathBuf,
    /// The sensor config.
    #[arg(long, default_value = "configs/sensors/hdl64.toml")]
    sensor: PathBuf,
    /// The scan's `.label` file: also checks every raw id against the dataset config.
    #[arg(long)]
    labels: Option<PathBuf>,
    /// The dataset config holding the label map.
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    classes: PathBuf,
}

/// Runs `project`.
pub fn run(args: &ProjectArgs) -> anyhow::Result<()> {
    let sensor = SensorConfig::load(&args.sensor)?;
    let mut reader = ScanReader::new();
    let mut points = Vec::new();
    let mut labels = Vec::new();
    match &args.labels {
        Some(label_path) => reader.read_labelled(
            &args.scan,
            label_path,
            sensor.max_points,
            &mut points,
            &mut labels,
        )?,
        None => reader.read_points(&args.scan, sensor.max_points, &mut points)?,
    }
    let mut projector = RangeProjector::new(&sensor, Normalization::identity());
    let stats = projector
        .project(&points)
        .with_context(|| format!("projecting {}", args.scan.display()))?;
    let image = sensor.image;
    let pct = |n: usize| 100.0 * n as f64 / stats.points.max(1) as f64;
    println!(
        "{}: {} points on a {}x{} image of sensor `{}`",
        args.scan.display(),
        stats.points,
        image.height,
        image.width,
        sensor.name
    );
    println!(
        "  visible      {:>8}  {:5.1}%",
        stats.visible,
        pct(stats.visible)
    );
    println!(
        "  occluded     {:>8}  {:5.1}%",
        stats.occluded,
        pct(stats.occluded)
    );
    println!(
        "  non-finite   {:>8}  {:5.1}%",
        stats.non_finite,
        pct(stats.non_finite)
    );
    println!(
        "  zero range   {:>8}  {:5.1}%",
        stats.zero_range,
        pct(stats.zero_range)
    );
    println!(
        "  outside fov  {:>8}  {:5.1}%",
        stats.outside_fov,
        pct(stats.outside_fov)
    );
    println!(
        "  pixels filled {:.1}%",
        100.0 * stats.visible as f64 / image.pixels() as f64
    );
    if let Some(label_path) = &args.labels {
        let classes = DatasetClasses::load(&args.classes)?;
        let mut train = Vec::with_capacity(labels.len());
        classes
            .label_map()
            .map_into(&labels, &mut train)
            .with_context(|| format!("{}", label_path.display()))?;
        println!("  labels: every raw id is in {}", args.classes.display());
    }
    Ok(())
}
