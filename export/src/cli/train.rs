//! `lidarseg-export train-base`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use lidarseg_export::fewshot::base::{BaseModel, BaseSource};
use lidarseg_export::model::ModelConfig;
use lidarseg_export::run::config::TrainConfig;
use lidarseg_export::run::device::{inference_device, training_device};
use lidarseg_export::run::dir::EpochRecord;
use lidarseg_export::train::base::{Init, Start, train_base};
use lidarseg_export::train::steps::TrainObserver;

/// Arguments of `train-base`.
#[derive(Debug, clap::Args)]
pub struct TrainBaseArgs {
    /// The training config.
    #[arg(long, default_value = "configs/train/base.toml")]
    config: PathBuf,
    /// The dataset root (SemanticKITTI layout).
    #[arg(long)]
    data: PathBuf,
    /// The run directory: config, statistics, checkpoints, metrics, final scores.
    #[arg(long)]
    out: PathBuf,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long, conflicts_with = "init")]
    resume: bool,
    /// Start from the weights and input normalisation of this full base bundle (as `finetune
    /// --base` reads it back, checked against tract) instead of a random initialisation: a
    /// change of the recipe continued from the shipped model.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Override the config's number of epochs.
    #[arg(long)]
    epochs: Option<usize>,
}

/// Progress bars for training and validation.
pub struct Progress {
    bar: ProgressBar,
    epochs: usize,
    loss: f64,
    steps: usize,
}

impl Progress {
    /// Progress of a run of `epochs` epochs (0: passes of unknown number).
    pub fn new(epochs: usize) -> Self {
        Self {
            bar: ProgressBar::hidden(),
            epochs,
            loss: 0.0,
            steps: 0,
        }
    }

    fn restyle(&self, template: &str) {
        if let Ok(style) = ProgressStyle::with_template(template) {
            self.bar.set_style(style);
        }
    }
}

impl TrainObserver for Progress {
    fn epoch_started(&mut self, epoch: usize, steps: usize) {
        self.bar = ProgressBar::new(steps as u64);
        let of = if self.epochs > 0 {
            format!("epoch {}/{}", epoch + 1, self.epochs)
        } else {
            format!("pass {}", epoch + 1)
        };
        self.restyle(&format!(
            "{of} {{bar:30}} {{pos}}/{{len}} steps {{per_sec}} eta {{eta}} {{msg}}"
        ));
        self.loss = 0.0;
        self.steps = 0;
    }

    fn step(&mut self, _epoch: usize, _step: usize, loss: f32, lr: f64) {
        self.loss += f64::from(loss);
        self.steps += 1;
        self.bar.set_message(format!(
            "loss {:.4} (mean {:.4}) lr {lr:.2e}",
            loss,
            self.loss / self.steps as f64
        ));
        self.bar.inc(1);
    }

    fn epoch_finished(&mut self, record: &EpochRecord) {
        self.bar.finish_and_clear();
        let valid = record.valid.as_ref().map_or(String::new(), |s| {
            format!(
                ", valid mIoU_b {:.1} mIoU_n {:.1} mIoU {:.1}",
                s.miou_base, s.miou_novel, s.miou
            )
        });
        log::info!(
            "epoch {} loss {:.4} lr {:.2e} {:.2} samples/s {:.0} s{valid}",
            record.epoch,
            record.loss,
            record.lr,
            record.samples_per_second,
            record.seconds
        );
    }

    fn eval_progress(&mut self, done: usize, frames: usize) {
        if done == 0 {
            self.bar = ProgressBar::new(frames as u64);
            self.restyle("validate {bar:30} {pos}/{len} scans {per_sec} eta {eta}");
        } else {
            self.bar.inc(1);
        }
        if done == frames {
            self.bar.finish_and_clear();
        }
    }
}

/// The weights of the full base bundle at `bundle`, read back and checked against tract's
/// run of its files.
fn init_from(bundle: &Path, config: &Path, model: &ModelConfig) -> anyhow::Result<Init> {
    let source = BaseSource::Bundle {
        dir: bundle.to_path_buf(),
        config: config.to_path_buf(),
    };
    let read = |device| {
        BaseModel::open(&source, &device).with_context(|| format!("reading {}", bundle.display()))
    };
    // Checked on the inference device, where BatchNorm uses its running statistics as tract
    // does; trained from a copy on the training device.
    let probe = read(inference_device())?;
    let base = read(training_device())?;
    anyhow::ensure!(
        &base.model_config == model,
        "{} holds another network than {} names: {:?} against {:?}",
        bundle.display(),
        config.display(),
        base.model_config,
        model
    );
    if let Some(parity) = probe.check_bundle()? {
        println!(
            "starting from {}: features within {:.1e}, logits within {:.1e} of tract's (relative)",
            bundle.display(),
            parity.features,
            parity.logits
        );
    }
    Ok(Init {
        model: base.model,
        normalization: base.stats.normalization,
    })
}

/// Runs `train-base`.
pub fn run(args: &TrainBaseArgs) -> anyhow::Result<()> {
    let mut config = TrainConfig::load(&args.config)?;
    if let Some(epochs) = args.epochs {
        anyhow::ensure!(epochs > 0, "--epochs must be at least 1");
        config.optim.epochs = epochs;
    }
    let model = config
        .model
        .resolve()
        .map_err(|e| e.in_file(&args.config))?;
    let sensor = lidarseg_runtime::scan::sensor::SensorConfig::load(&config.data.sensor)?;
    let (h, w) = (sensor.image.height, sensor.image.width);
    let dataset_classes = lidarseg_runtime::classes::DatasetClasses::load(&config.data.classes)?;
    let classes = lidarseg_runtime::classes::table::ClassTable::base(&dataset_classes).len();
    println!(
        "model: {:.3} M parameters; {:.3} GFLOP per {h} x {w} scan with a {classes}-class head (backbone {:.3}); training crops {h} x {}, batch {}",
        model.num_params(classes) as f64 / 1e6,
        model.flops(h, w, classes) as f64 / 1e9,
        model.backbone_flops(h, w) as f64 / 1e9,
        config.data.crop_width,
        config.optim.batch_size
    );
    let start = match (&args.init, args.resume) {
        (Some(bundle), _) => Start::From(Box::new(init_from(bundle, &args.config, &model)?)),
        (None, true) => Start::Resume,
        (None, false) => Start::Fresh,
    };
    let mut progress = Progress::new(config.optim.epochs);
    let summary = train_base(&config, &args.data, &args.out, start, &mut progress)
        .with_context(|| format!("training into {}", args.out.display()))?;
    println!("{}", summary.scores.to_markdown());
    println!(
        "run {}: {} epochs trained; final scores in eval.json and eval.md",
        summary.run.display(),
        summary.epochs_run
    );
    Ok(())
}
