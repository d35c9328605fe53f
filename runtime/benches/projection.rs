//! Times the engine's own per-scan stages on a 120k-point HDL-64 scan: range projection,
//! unprojection and kNN refinement, each on one thread and split with the helper thread as
//! the serving path runs them.
//!
//! `cargo bench --workspace --bench projection [-- /abs/path/SCAN.bin]` prints median, p90
//! and max per stage (cargo runs benches in `runtime/`, hence the absolute path). Without a
//! scan file the scan is the library's street canyon traced with the sensor's own beams, so
//! the bench needs no dataset.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use lidarseg_runtime::projection::knn::{KnnConfig, KnnRefiner, KnnScope, KnnScratch};
use lidarseg_runtime::projection::unprojection::unproject;
use lidarseg_runtime::projection::{Normalization, RangeProjector};
use lidarseg_runtime::scan::file::ScanReader;
use lidarseg_runtime::scan::point::Point;
use lidarseg_runtime::scan::sensor::SensorConfig;
use lidarseg_runtime::threads::fork::{Fork, Helper, Serial};
use lidarseg_runtime::tools::street::street_scan;

const POINTS: usize = 120_000;
const RUNS: usize = 60;

fn report(name: &str, mut times: Vec<Duration>) {
    times.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "{name:<30} median {:>7.3} ms   p90 {:>7.3} ms   max {:>7.3} ms",
        ms(times[times.len() / 2]),
        ms(times[times.len() * 9 / 10]),
        ms(times[times.len() - 1]),
    );
}

/// Times `f` over [`RUNS`] runs.
fn time(mut f: impl FnMut()) -> Vec<Duration> {
    (0..RUNS)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .collect()
}

/// Times projection and kNN refinement with `fork`, labelled `how`.
fn stages(
    how: &str,
    fork: &mut impl Fork,
    projector: &mut RangeProjector,
    points: &[Point],
    pixel_labels: &[u8],
    labels: &mut [u8],
) -> Result<(), Box<dyn std::error::Error>> {
    let mut failed = None;
    report(
        &format!("project ({how})"),
        time(|| {
            if let Err(e) = projector.project_on(points, fork) {
                failed = Some(e);
            }
        }),
    );
    if let Some(e) = failed {
        return Err(e.into());
    }
    let mut scratch = KnnScratch::new(projector.image());
    for scope in [KnnScope::Occluded, KnnScope::All] {
        let knn = KnnRefiner::new(KnnConfig {
            scope,
            ..KnnConfig::default()
        })?;
        report(
            &format!("knn {scope:?} ({how})"),
            time(|| knn.refine_on(projector, pixel_labels, 0, labels, &mut scratch, fork)),
        );
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sensors/hdl64.toml");
    let sensor = SensorConfig::load(&path)?;
    let mut points = Vec::new();
    let scan = std::env::args().skip(1).find(|a| a.ends_with(".bin"));
    match &scan {
        Some(file) => {
            ScanReader::new().read_points(&PathBuf::from(file), sensor.max_points, &mut points)?
        }
        None => street_scan(&sensor, 0, POINTS, &mut points),
    }
    let mut projector = RangeProjector::new(&sensor, Normalization::semantic_kitti());
    let pixels = sensor.image.pixels();
    // A prediction is piecewise constant: regions of 16 rows x 64 columns.
    let width = sensor.image.width;
    let pixel_labels: Vec<u8> = (0..pixels)
        .map(|p| ((p % width / 64 + p / width / 16) % 19 + 1) as u8)
        .collect();
    let mut labels = vec![0u8; sensor.max_points];
    let stats = projector.project(&points)?;
    println!(
        "scan: {} ({} points on {}x{}, {stats:?}), {RUNS} runs",
        scan.as_deref().unwrap_or("street canyon"),
        points.len(),
        sensor.image.height,
        sensor.image.width,
    );
    report(
        "unproject",
        time(|| unproject(&projector, &pixel_labels, 0, &mut labels)),
    );
    stages(
        "1 thread",
        &mut Serial,
        &mut projector,
        &points,
        &pixel_labels,
        &mut labels,
    )?;
    let mut helper = Helper::spawn("bench-helper")?;
    stages(
        "helper",
        &mut helper,
        &mut projector,
        &points,
        &pixel_labels,
        &mut labels,
    )?;
    Ok(())
}
