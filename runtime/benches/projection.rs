//! Times range projection, unprojection and kNN refinement of a 120k-point HDL-64 scan.
//!
//! `cargo bench -p lidarseg-runtime --bench projection` prints median, p90 and max per stage.
//! The scan is the library's street canyon traced with the sensor's own beams, so the bench
//! needs no dataset.

use std::path::Path;
use std::time::{Duration, Instant};

use lidarseg_runtime::knn::{KnnConfig, KnnRefiner};
use lidarseg_runtime::projection::{Normalization, RangeProjector};
use lidarseg_runtime::sensor::SensorConfig;
use lidarseg_runtime::street::street_scan;
use lidarseg_runtime::unprojection::unproject;

const POINTS: usize = 120_000;
const RUNS: usize = 60;

fn report(name: &str, mut times: Vec<Duration>) {
    times.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "{name:<22} median {:>7.3} ms   p90 {:>7.3} ms   max {:>7.3} ms",
        ms(times[times.len() / 2]),
        ms(times[times.len() * 9 / 10]),
        ms(times[times.len() - 1]),
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sensors/hdl64.toml");
    let sensor = SensorConfig::load(&path)?;
    let mut points = Vec::new();
    street_scan(&sensor, 0, POINTS, &mut points);
    let mut projector = RangeProjector::new(&sensor, Normalization::semantic_kitti());
    let knn = KnnRefiner::new(KnnConfig::default())?;
    let pixels = sensor.image.pixels();
    // A prediction is piecewise constant: regions of 16 rows x 64 columns.
    let width = sensor.image.width;
    let pixel_labels: Vec<u8> = (0..pixels)
        .map(|p| ((p % width / 64 + p / width / 16) % 19 + 1) as u8)
        .collect();
    let mut labels = vec![0u8; sensor.max_points];
    let (mut t_proj, mut t_unproj, mut t_knn) = (Vec::new(), Vec::new(), Vec::new());
    let mut stats = None;
    for _ in 0..RUNS {
        let t0 = Instant::now();
        stats = Some(projector.project(&points)?);
        let t1 = Instant::now();
        unproject(&projector, &pixel_labels, 0, &mut labels);
        let t2 = Instant::now();
        knn.refine(&projector, &pixel_labels, 0, &mut labels);
        let t3 = Instant::now();
        t_proj.push(t1 - t0);
        t_unproj.push(t2 - t1);
        t_knn.push(t3 - t2);
    }
    let both: Vec<Duration> = t_proj.iter().zip(&t_unproj).map(|(a, b)| *a + *b).collect();
    println!(
        "scan: {} points on {}x{} ({:?}), {RUNS} runs",
        points.len(),
        sensor.image.height,
        sensor.image.width,
        stats.ok_or("no run")?,
    );
    report("project", t_proj);
    report("unproject", t_unproj);
    report("project + unproject", both);
    report("knn refine (S=5,k=5)", t_knn);
    Ok(())
}
