//! Times a bundle's two networks in tract exactly as the engine runs them (plans built once,
//! warmed, one reused input tensor), on a projected street scan: the tract half of
//! `compare_onnxruntime.sh`, which times the same ONNX files in onnxruntime right after.
//!
//! `cargo bench --workspace --bench networks -- [BUNDLE] [THREADS] [RUNS]`; times the plan
//! with tract's convolutions and with the engine's direct ones in turn (and, on a CPU with
//! AVX-512, with the direct AVX2 kernel, what a CPU with AVX2 only would run), three rounds,
//! and prints the medians and how far each plan's logits are from tract's; then where one
//! profiled run of the engine's plan went per tract operator, and its slowest nodes with their
//! kernels.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use tract_onnx::prelude::*;

use lidarseg_runtime::bundle::verify::verify;
use lidarseg_runtime::engine::direct_conv::Kernel;
use lidarseg_runtime::engine::load::{LoadedBundle, load_full_with};
use lidarseg_runtime::engine::network::{
    Convolutions, by_operator, profile_pair, relative_difference,
};
use lidarseg_runtime::projection::{CHANNELS, RangeProjector};
use lidarseg_runtime::tools::street::street_scan;

const ROUNDS: usize = 3;

fn median_ms(mut times: Vec<Duration>) -> f64 {
    times.sort();
    times[times.len() / 2].as_secs_f64() * 1e3
}

/// Backbone, head and both medians of `runs` runs after two warm-up runs, and the logits.
fn time(
    loaded: &mut LoadedBundle,
    input: &Arc<Tensor>,
    runs: usize,
) -> TractResult<([f64; 3], TValue)> {
    let (mut backbone, mut head) = (Vec::new(), Vec::new());
    let mut logits = None;
    for i in 0..runs + 2 {
        let t0 = Instant::now();
        let features = loaded.backbone.run(TValue::from_const(input.clone()))?;
        let t1 = Instant::now();
        logits = Some(loaded.head.run(features)?);
        let t2 = Instant::now();
        if i >= 2 {
            backbone.push(t1 - t0);
            head.push(t2 - t1);
        }
    }
    let total: Vec<Duration> = backbone.iter().zip(&head).map(|(a, b)| *a + *b).collect();
    let logits = logits.ok_or_else(|| TractError::msg("no run"))?;
    Ok((
        [median_ms(backbone), median_ms(head), median_ms(total)],
        logits,
    ))
}

/// The values of an f32 tensor.
fn values(t: &Tensor) -> TractResult<&[f32]> {
    t.try_as_plain_ram()?.as_slice::<f32>()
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
    // As the binaries run it: what one run frees stays for the next.
    lidarseg_runtime::heap::retain_freed_memory()?;
    let verified = verify(&bundle)?;
    let mut variants = vec![("tract", Convolutions::Tract)];
    if Kernel::detect() == Some(Kernel::Avx512) && Kernel::Avx2.available() {
        variants.push(("avx2", Convolutions::Avx2));
    }
    // The engine's plan last: it is the one profiled below.
    variants.push(("direct", Convolutions::Direct));
    let mut loaded = variants
        .iter()
        .map(|(_, how)| load_full_with(&verified, threads, *how))
        .collect::<Result<Vec<_>, _>>()?;
    let sensor = verified.manifest.sensor.clone();
    let mut points = Vec::new();
    street_scan(&sensor, 0, sensor.max_points, &mut points);
    let mut projector = RangeProjector::new(&sensor, verified.manifest.input.normalization);
    projector.project(&points)?;
    let (h, w) = (sensor.image.height, sensor.image.width);
    let input = Arc::new(
        tract_ndarray::Array4::from_shape_vec((1, CHANNELS, h, w), projector.input().to_vec())?
            .into_tensor(),
    );
    let mut logits = Vec::new();
    for round in 0..ROUNDS {
        logits.clear();
        for ((name, _), loaded) in variants.iter().zip(&mut loaded) {
            let ([backbone, head, both], out) = time(loaded, &input, runs)?;
            println!(
                "tract        {name:<6} convolutions, round {round}, {threads} threads, {runs} runs on {h}x{w}: backbone median {backbone:.2} ms, head {head:.2} ms, both {both:.2} ms"
            );
            logits.push(out);
        }
    }
    for ((name, _), out) in variants.iter().zip(&logits).skip(1) {
        println!(
            "tract        logits of the {name} plan against tract's: {:.2e} apart (relative to the largest)",
            relative_difference(values(out)?, values(&logits[0])?)
        );
    }
    let Some(engine) = loaded.last_mut() else {
        return Ok(());
    };
    let mut nodes = profile_pair(
        &mut engine.backbone,
        &mut engine.head,
        TValue::from_const(input),
    )?;
    let line: Vec<String> = by_operator(&nodes)
        .iter()
        .take(10)
        .map(ToString::to_string)
        .collect();
    println!(
        "tract        per op (ms, one profiled run of the direct plan): {}",
        line.join(", ")
    );
    nodes.sort_by_key(|n| std::cmp::Reverse(n.time));
    println!("tract        slowest nodes (same run):");
    for n in nodes.iter().take(8) {
        println!("  {n}");
    }
    Ok(())
}
