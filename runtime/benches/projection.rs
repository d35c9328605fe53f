//! Times range projection, unprojection and kNN refinement of a 120k-point HDL-64 scan.
//!
//! `cargo bench -p lidarseg-runtime --bench projection` prints median, p90 and max per stage.
//! The scan is made here from the sensor's own beam layout (a street canyon: ground, two
//! walls and posts in between), so the bench needs no dataset.

use std::path::Path;
use std::time::{Duration, Instant};

use lidarseg_runtime::Point;
use lidarseg_runtime::knn::{KnnConfig, KnnRefiner};
use lidarseg_runtime::projection::{Normalization, RangeProjector};
use lidarseg_runtime::sensor::SensorConfig;
use lidarseg_runtime::unprojection::unproject;

const POINTS: usize = 120_000;
const RUNS: usize = 60;

/// A deterministic street-canyon scan: each ray hits the ground, a wall at |y| = 12 m or a
/// post, whichever is nearest, with a little range jitter.
fn street_scan(sensor: &SensorConfig) -> Vec<Point> {
    let phys = &sensor.physics;
    let mut points = Vec::with_capacity(POINTS);
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut jitter = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    'outer: for step in 0..phys.azimuth_steps {
        let yaw = step as f32 / phys.azimuth_steps as f32 * std::f32::consts::TAU;
        for &elev in &phys.beam_elevations_deg {
            let pitch = elev.to_radians();
            let dir = [
                pitch.cos() * yaw.cos(),
                pitch.cos() * yaw.sin(),
                pitch.sin(),
            ];
            let mut t = phys.max_range_m;
            if dir[2] < 0.0 {
                t = t.min(-phys.mount_height_m / dir[2]);
            }
            if dir[1].abs() > 1e-6 {
                t = t.min(12.0 / dir[1].abs());
            }
            if (step / 40) % 3 == 0 {
                t = t.min(8.0 + 4.0 * (step % 7) as f32);
            }
            if t >= phys.max_range_m {
                continue;
            }
            let t = t + 0.02 * jitter();
            points.push(Point::new(
                t * dir[0],
                t * dir[1],
                t * dir[2],
                0.5 + jitter() * 0.5,
            ));
            if points.len() == POINTS {
                break 'outer;
            }
        }
    }
    points
}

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
    let points = street_scan(&sensor);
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
