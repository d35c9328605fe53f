//! Training throughput of a training config's model: full SGD steps (forward, weighted CE +
//! Lovasz-softmax, backward, optimiser update) on crops of the config's size and batch, with
//! inputs prepared beforehand, the way the trainer sees them from its background loader.
//!
//! `cargo bench -p lidarseg-export --bench train_throughput -- [CONFIG] [STEPS]` (default
//! `configs/train/base.toml 30`); prints the model, the batch shape, and samples/s. The
//! per-epoch figure of a real run (loader included) is in its `metrics.jsonl`.

use std::path::Path;
use std::time::Instant;

use burn::optim::GradientsParams;
use burn::tensor::{Distribution, Int, Tensor};
use lidarseg_export::loss::{Target, base_loss};
use lidarseg_export::model::SegmentationModel;
use lidarseg_export::train::base::optimizer;
use lidarseg_export::train::config::TrainConfig;
use lidarseg_export::train::device::training_device;
use lidarseg_runtime::sensor::SensorConfig;

const CLASSES: usize = 16;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let config_path = args
        .iter()
        .find(|a| a.ends_with(".toml"))
        .map_or_else(|| root.join("configs/train/base.toml"), |a| a.into());
    let steps: usize = args.iter().find_map(|a| a.parse().ok()).unwrap_or(30);
    std::env::set_current_dir(&root)?;
    let config = TrainConfig::load(&config_path)?;
    let model_config = config.model.resolve()?;
    let sensor = SensorConfig::load(&config.data.sensor)?;
    let (b, h, w) = (
        config.optim.batch_size,
        sensor.image.height,
        config.data.crop_width,
    );
    let device = training_device();
    device.seed(config.seed);
    let mut model = SegmentationModel::new(&model_config, CLASSES, &device)?;
    let mut optim = optimizer(&config);
    let weights = Tensor::<1>::ones([CLASSES], &device);
    let batches: Vec<(Tensor<4>, Target)> = (0..4)
        .map(|_| {
            let x = Tensor::<4>::random([b, 5, h, w], Distribution::Normal(0.0, 1.0), &device);
            let labels = Tensor::<3, Int>::random(
                [b, h, w],
                Distribution::Uniform(0.0, CLASSES as f64 + 1.0),
                &device,
            );
            (x, Target::from_labels(labels, CLASSES as i64))
        })
        .collect();
    println!(
        "{}: {:.3} M parameters, batch {b} x 5 x {h} x {w}, {steps} steps after 3 warm-up",
        config_path.display(),
        model_config.num_params(CLASSES) as f64 / 1e6
    );
    let mut started = Instant::now();
    for i in 0..steps + 3 {
        if i == 3 {
            started = Instant::now();
        }
        let (x, target) = &batches[i % batches.len()];
        let loss = base_loss(model.forward(x.clone()), target, Some(&weights))?;
        let _value: f32 = loss.clone().into_scalar();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(config.optim.lr, model, grads);
    }
    let seconds = started.elapsed().as_secs_f64();
    println!(
        "{:.2} samples/s ({:.3} s per step of {b})",
        (steps * b) as f64 / seconds,
        seconds / steps as f64
    );
    Ok(())
}
