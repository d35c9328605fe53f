//! Training throughput of a training config's model: full SGD steps (forward, weighted CE +
//! Lovasz-softmax, backward, optimiser update: the trainer's own step) on crops of the
//! config's size and batch, with inputs prepared beforehand, the way the trainer sees them
//! from its background loader.
//!
//! Steps run on the config's `optim.replicas` threads, as in the trainer; `--replicas N`
//! overrides it (compare 1 and 2 to see what data parallelism buys on this machine).
//!
//! `cargo bench -p lidarseg-export --bench train_throughput -- [CONFIG] [STEPS] [--replicas N]`
//! (default `configs/train/base.toml 30`); prints the model, the batch shape, and samples/s.
//! The per-epoch figure of a real run (loader included) is in its `metrics.jsonl`.

use std::path::Path;
use std::time::Instant;

use burn::tensor::Tensor;
use lidarseg_export::dataset::loader::Batch;
use lidarseg_export::model::SegmentationModel;
use lidarseg_export::run::config::TrainConfig;
use lidarseg_export::run::device::training_device;
use lidarseg_export::train::base::{optimizer, part_loss};
use lidarseg_export::train::replicas::Replicas;
use lidarseg_export::train::steps::Stepper;
use lidarseg_runtime::classes::table::IGNORE_TARGET;
use lidarseg_runtime::projection::CHANNELS;
use lidarseg_runtime::scan::sensor::SensorConfig;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const CLASSES: usize = 16;

/// Any error of the bench; `Send` so the replicas' parts can return it from their threads.
type BenchError = Box<dyn std::error::Error + Send + Sync>;

fn main() -> Result<(), BenchError> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let replicas = match args.iter().position(|a| a == "--replicas") {
        Some(i) => {
            let value = args
                .get(i + 1)
                .ok_or("--replicas needs a number")?
                .parse()?;
            args.drain(i..i + 2);
            Some(value)
        }
        None => None,
    };
    args.retain(|a| !a.starts_with("--"));
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let config_path = args
        .iter()
        .find(|a| a.ends_with(".toml"))
        .map_or_else(|| root.join("configs/train/base.toml"), |a| a.into());
    let steps: usize = args.iter().find_map(|a| a.parse().ok()).unwrap_or(30);
    std::env::set_current_dir(&root)?;
    let mut config = TrainConfig::load(&config_path)?;
    if let Some(replicas) = replicas {
        config.optim.replicas = replicas;
        config.validate()?;
    }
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
    let replicas = Replicas::new(config.optim.replicas)?;
    let weights = Tensor::<1>::ones([CLASSES], &device);
    let stepper = Stepper {
        replicas: &replicas,
        loss: part_loss::<BenchError>(device.clone(), weights),
        seed: config.seed,
        slower: None,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let batches: Vec<Batch> = (0..4)
        .map(|_| Batch {
            inputs: (0..b * CHANNELS * h * w)
                .map(|_| rng.random::<f32>() * 2.0 - 1.0)
                .collect(),
            // A tenth of the pixels ignored, as empty pixels are in a scan.
            targets: (0..b * h * w)
                .map(|_| {
                    if rng.random::<f32>() < 0.1 {
                        IGNORE_TARGET
                    } else {
                        rng.random_range(0..CLASSES as u8)
                    }
                })
                .collect(),
            size: b,
            height: h,
            width: w,
            frames: vec![(0, 0); b],
        })
        .collect();
    println!(
        "{}: {:.3} M parameters, batch {b} x 5 x {h} x {w} on {} replica(s), {steps} steps after 3 warm-up",
        config_path.display(),
        model_config.num_params(CLASSES) as f64 / 1e6,
        replicas.count()
    );
    let mut started = Instant::now();
    for i in 0..steps + 3 {
        if i == 3 {
            started = Instant::now();
        }
        let batch = &batches[i % batches.len()];
        model = stepper
            .step::<BenchError>(model, &mut optim, batch, (0, i), config.optim.lr)?
            .0;
    }
    let seconds = started.elapsed().as_secs_f64();
    println!(
        "{:.2} samples/s ({:.3} s per step of {b})",
        (steps * b) as f64 / seconds,
        seconds / steps as f64
    );
    Ok(())
}
