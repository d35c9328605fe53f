//! Times a bundle's two networks in tract exactly as the engine runs them (plans built once,
//! warmed, one reused input tensor), on a projected street scan: the tract half of
//! `compare_onnxruntime.sh`, which times the same ONNX files in onnxruntime right after.
//!
//! `cargo bench --workspace --bench networks -- [BUNDLE] [THREADS] [RUNS]`; prints the medians,
//! then where one profiled run's time went per tract operator, and its slowest nodes with the
//! kernels tract chose for them.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use tract_onnx::prelude::*;

use lidarseg_runtime::engine::load::open_full;
use lidarseg_runtime::engine::network::{by_operator, profile_pair};
use lidarseg_runtime::projection::{CHANNELS, RangeProjector};
use lidarseg_runtime::tools::street::street_scan;

fn median_ms(mut times: Vec<Duration>) -> f64 {
    times.sort();
    times[times.len() / 2].as_secs_f64() * 1e3
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // `cargo bench` passes `--bench`; the positional arguments are ours.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let bundle = args
        .first()
        .map_or_else(|| root.join("configs/bundles/synth-base"), PathBuf::from);
    let threads: usize = args.get(1).map_or(Ok(1), |s| s.parse())?;
    let runs: usize = args.get(2).map_or(Ok(30), |s| s.parse())?;
    let mut loaded = open_full(&bundle, threads)?;
    let sensor = loaded.manifest.sensor.clone();
    let mut points = Vec::new();
    street_scan(&sensor, 0, sensor.max_points, &mut points);
    let mut projector = RangeProjector::new(&sensor, loaded.manifest.input.normalization);
    projector.project(&points)?;
    let (h, w) = (sensor.image.height, sensor.image.width);
    let input = Arc::new(
        tract_ndarray::Array4::from_shape_vec((1, CHANNELS, h, w), projector.input().to_vec())?
            .into_tensor(),
    );
    let (mut backbone, mut head) = (Vec::new(), Vec::new());
    for i in 0..runs + 2 {
        let t0 = Instant::now();
        let features = loaded.backbone.run(TValue::from_const(input.clone()))?;
        let t1 = Instant::now();
        loaded.head.run(features)?;
        let t2 = Instant::now();
        if i >= 2 {
            backbone.push(t1 - t0);
            head.push(t2 - t1);
        }
    }
    let total: Vec<Duration> = backbone.iter().zip(&head).map(|(a, b)| *a + *b).collect();
    println!(
        "tract        {} threads, {runs} runs on {h}x{w}: backbone median {:.2} ms, head {:.2} ms, both {:.2} ms",
        threads,
        median_ms(backbone),
        median_ms(head),
        median_ms(total)
    );
    let mut nodes = profile_pair(
        &mut loaded.backbone,
        &mut loaded.head,
        TValue::from_const(input),
    )?;
    let line: Vec<String> = by_operator(&nodes)
        .iter()
        .take(10)
        .map(ToString::to_string)
        .collect();
    println!(
        "tract        per op (ms, one profiled run): {}",
        line.join(", ")
    );
    nodes.sort_by_key(|n| std::cmp::Reverse(n.time));
    println!("tract        slowest nodes (same run):");
    for n in nodes.iter().take(8) {
        println!("  {n}");
    }
    Ok(())
}
