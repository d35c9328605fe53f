//! Times a model preset, randomly initialised and exported to ONNX, in tract through the
//! runtime's own `Network`, at the sensor's full image size: the figure that decides whether
//! a model fits the runtime's latency budget (backbone + head <= 60 ms median at 64 x 2048).
//!
//! `cargo bench -p lidarseg-export --bench tract_latency -- [MODEL ...] [RUNS]` (default
//! `small 20`), where each MODEL is a preset name or the path of a TOML file holding a whole
//! `ModelConfig`; prints parameters, GFLOP, load time and median / p90 / max per network and
//! thread count for each model in turn.

use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::Device;
use lidarseg_export::model::{ModelConfig, SegmentationModel, stage_costs};
use lidarseg_export::onnx::graph::encode;
use lidarseg_export::onnx::model::{TailLayout, backbone_graph, head_graph};
use lidarseg_runtime::engine::network::{Network, by_operator, profile_pair};
use tract_onnx::prelude::*;

const HEIGHT: usize = 64;
const WIDTH: usize = 2048;
const CLASSES: usize = 20;

fn stats(mut t: Vec<Duration>) -> (f64, f64, f64) {
    t.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    (
        ms(t[t.len() / 2]),
        ms(t[t.len() * 9 / 10]),
        ms(t[t.len() - 1]),
    )
}

fn model_config(name: &str) -> Result<ModelConfig, Box<dyn std::error::Error>> {
    if name.ends_with(".toml") {
        let text = std::fs::read_to_string(name).map_err(|e| format!("{name}: {e}"))?;
        Ok(ModelConfig::from_toml_str(&text).map_err(|e| format!("{name}: {e}"))?)
    } else {
        Ok(ModelConfig::preset(name)?)
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let (numbers, mut models): (Vec<&String>, Vec<&String>) =
        args.iter().partition(|a| a.parse::<usize>().is_ok());
    let runs: usize = numbers.first().map_or(Ok(20), |r| r.parse())?;
    let small = "small".to_string();
    if models.is_empty() {
        models.push(&small);
    }
    for name in models {
        time_model(name, &model_config(name)?, runs)?;
    }
    Ok(())
}

fn time_model(
    preset: &str,
    config: &ModelConfig,
    runs: usize,
) -> Result<(), Box<dyn std::error::Error>> {
    let config = config.clone();
    let device = Device::flex();
    let model = SegmentationModel::new(&config, CLASSES, &device)?.valid();
    // FLOP = 2 x multiply-adds of the convolutions.
    let gflop: f64 = stage_costs(&config, HEIGHT, WIDTH, CLASSES)
        .iter()
        .map(|s| 2.0 * s.macs as f64)
        .sum::<f64>()
        / 1e9;
    let backbone = encode(&backbone_graph(
        &model.backbone,
        HEIGHT,
        WIDTH,
        TailLayout::CURRENT,
    )?);
    let head = encode(&head_graph(&model.heads, HEIGHT, WIDTH)?);
    println!(
        "model `{preset}` with a {CLASSES}-class head at {HEIGHT}x{WIDTH}: {:.3} M parameters, {gflop:.2} GFLOP, ONNX {} + {} bytes, {runs} runs",
        config.num_params(CLASSES) as f64 / 1e6,
        backbone.len(),
        head.len()
    );
    let features = config.feature_channels();
    for threads in [1, 2] {
        let t0 = Instant::now();
        let mut b =
            Network::from_bytes("backbone.onnx", &backbone, &[1, 5, HEIGHT, WIDTH], threads)?;
        let mut h =
            Network::from_bytes("head.onnx", &head, &[1, features, HEIGHT, WIDTH], threads)?;
        let load = t0.elapsed();
        let input = Tensor::zero::<f32>(&[1, 5, HEIGHT, WIDTH])?;
        let (mut tb, mut th, mut tt) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..runs + 2 {
            let t0 = Instant::now();
            let f = b.run(input.clone().into())?;
            let t1 = Instant::now();
            let _logits = h.run(f)?;
            let t2 = Instant::now();
            if i >= 2 {
                tb.push(t1 - t0);
                th.push(t2 - t1);
                tt.push(t2 - t0);
            }
        }
        let (b50, b90, bmax) = stats(tb);
        let (h50, h90, hmax) = stats(th);
        let (t50, t90, tmax) = stats(tt);
        println!(
            "{threads} thread(s): load + optimise {:.0} ms",
            load.as_secs_f64() * 1e3
        );
        println!("  backbone        median {b50:7.1} ms  p90 {b90:7.1}  max {bmax:7.1}");
        println!("  head            median {h50:7.1} ms  p90 {h90:7.1}  max {hmax:7.1}");
        println!(
            "  backbone + head median {t50:7.1} ms  p90 {t90:7.1}  max {tmax:7.1}  ({:.1} GFLOP/s)",
            gflop / (t50 / 1e3)
        );
        let ops = by_operator(&profile_pair(&mut b, &mut h, input.clone().into())?);
        let line: Vec<String> = ops.iter().take(8).map(ToString::to_string).collect();
        println!("  per op (ms): {}", line.join(", "));
    }
    Ok(())
}
