//! Base training end to end on a tiny synthetic dataset and a tiny model: the loss falls,
//! checkpoints reload to the same model, resume continues where the run stopped, and
//! evaluation of the saved run reproduces the trainer's own final scores.

use std::path::{Path, PathBuf};

use lidarseg_export::bundle::run::{ExportOptions, export_run};
use lidarseg_export::eval::subject::evaluate_run;
use lidarseg_export::run::checkpoint::SavedRun;
use lidarseg_export::run::config::TrainConfig;
use lidarseg_export::run::device::training_device;
use lidarseg_export::run::dir::{DataStats, EpochRecord, read_toml};
use lidarseg_export::synth::{SynthConfig, generate};
use lidarseg_export::train::base::{Init, Start, train_base};
use lidarseg_export::train::steps::TrainObserver;
use lidarseg_runtime::bundle::manifest::BundleKind;
use lidarseg_runtime::classes::SplitName;
use lidarseg_runtime::scan::sensor::SensorConfig;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[derive(Default)]
pub(super) struct Recorder {
    losses: Vec<f32>,
    epochs: Vec<EpochRecord>,
}

impl TrainObserver for Recorder {
    fn epoch_started(&mut self, _epoch: usize, _steps: usize) {}
    fn step(&mut self, _epoch: usize, _step: usize, loss: f32, _lr: f64) {
        self.losses.push(loss);
    }
    fn epoch_finished(&mut self, record: &EpochRecord) {
        self.epochs.push(record.clone());
    }
    fn eval_progress(&mut self, _done: usize, _frames: usize) {}
}

/// A 16 x 256 VLP-16 and a two-sequence dataset (train 00, valid 08) of `frames` frames each,
/// simulated with `seed`.
pub(super) fn tiny_dataset(dir: &Path, frames: u32, seed: u64) -> (PathBuf, PathBuf) {
    let text = std::fs::read_to_string(repo().join("configs/sensors/vlp16.toml"))
        .unwrap()
        .replace("width = 2048", "width = 256");
    let sensor_path = dir.join("vlp16-256.toml");
    std::fs::write(&sensor_path, text).unwrap();
    let data = dir.join("data");
    let cfg = SynthConfig {
        out: data.clone(),
        sequences: vec![0, 8],
        frames,
        valid: Vec::new(),
        valid_frames: 0,
        seed,
        stride: 5,
        sensor: SensorConfig::load(&sensor_path).unwrap(),
        force: false,
    };
    generate(&cfg, &|| {}).unwrap();
    (sensor_path, data)
}

/// The tiny model's training config for `epochs` epochs, written into `dir`: its path.
pub(super) fn config_file(dir: &Path, sensor: &Path, epochs: usize) -> PathBuf {
    let text = format!(
        r#"
seed = 3
[data]
classes = "{classes}"
sensor = "{sensor}"
novel_as = "background"
crop_width = 128
stats_stride = 1
[model.custom]
in_channels = 5
context_width = 4
context_blocks = 1
encoder_widths = [4, 8, 8]
decoder_widths = [8, 4]
stem_stride = [1, 2]
tail_width = 6
dropout = 0.0
[optim]
lr = 0.02
momentum = 0.9
weight_decay = 0.0001
lr_decay = 0.95
warmup_steps = 0
batch_size = 2
epochs = {epochs}
replicas = 2
[augment]
flip_probability = 0.0
translate_probability = 0.0
translate_max_m = [0.0, 0.0, 0.0]
drop_probability = 0.0
drop_max_fraction = 0.0
[loader]
workers = 2
prefetch = 2
[eval]
every_epochs = 0
frame_stride = 1
knn = true
"#,
        classes = repo().join("configs/semantic-kitti.toml").display(),
        sensor = sensor.display(),
    );
    let path = dir.join(format!("train-{epochs}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// A base run of the tiny model trained `epochs` epochs on `data` into `dir/name`.
pub(super) fn tiny_base_run(
    dir: &Path,
    sensor: &Path,
    data: &Path,
    epochs: usize,
    name: &str,
) -> PathBuf {
    let run = dir.join(name);
    train_base(
        &config(dir, sensor, epochs),
        data,
        &run,
        Start::Fresh,
        &mut Recorder::default(),
    )
    .unwrap();
    run
}

/// The tiny model's training config for `epochs` epochs (see [`config_file`]).
pub(super) fn config(dir: &Path, sensor: &Path, epochs: usize) -> TrainConfig {
    TrainConfig::load(&config_file(dir, sensor, epochs)).unwrap()
}

#[test]
fn tiny_base_training_learns_checkpoints_resumes_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let (sensor, data) = tiny_dataset(dir.path(), 4, 5);
    let run = dir.path().join("run");

    let mut first = Recorder::default();
    let short = config(dir.path(), &sensor, 2);
    train_base(&short, &data, &run, Start::Fresh, &mut first).unwrap();
    assert_eq!(first.epochs.len(), 2);

    let err = train_base(&short, &data, &run, Start::Fresh, &mut Recorder::default()).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");

    let mut second = Recorder::default();
    let long = config(dir.path(), &sensor, 8);
    let summary = train_base(&long, &data, &run, Start::Resume, &mut second).unwrap();
    assert_eq!(
        summary.epochs_run, 6,
        "resume continues after the 2 epochs done"
    );
    assert_eq!(second.epochs.first().map(|e| e.epoch), Some(3));

    let losses: Vec<f32> = first.losses.iter().chain(&second.losses).copied().collect();
    let early = (losses[0] + losses[1]) / 2.0;
    let late = (losses[losses.len() - 1] + losses[losses.len() - 2]) / 2.0;
    assert!(
        late < 0.92 * early,
        "loss should fall: first steps {early}, last steps {late}, all {losses:?}"
    );

    // Evaluating the saved run works end to end.
    let reloaded = evaluate_run(&run, &data, SplitName::Valid, true, &mut |_, _| {})
        .unwrap()
        .scores;
    assert_eq!(reloaded.points, summary.scores.points);
    for file in [
        "config.toml",
        "model.toml",
        "classes.toml",
        "data_stats.toml",
        "metrics.jsonl",
        "eval.json",
        "eval.md",
    ] {
        assert!(run.join(file).is_file(), "{file} missing from the run");
    }
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 8);
}

/// A run started from another model's weights (`train-base --init`) keeps that model's input
/// normalisation, starts where it stood (a lower first loss than a random initialisation) and
/// refuses a model whose head does not fit the base classes.
#[test]
fn a_run_from_given_weights_starts_from_them() {
    let dir = tempfile::tempdir().unwrap();
    let (sensor, data) = tiny_dataset(dir.path(), 4, 5);
    let (first_run, second_run) = (dir.path().join("first"), dir.path().join("second"));
    let cfg = config(dir.path(), &sensor, 2);
    let mut fresh = Recorder::default();
    train_base(&cfg, &data, &first_run, Start::Fresh, &mut fresh).unwrap();
    let saved = SavedRun::load(&first_run, &training_device()).unwrap();
    let mut normalization = saved.stats.normalization;
    normalization.means[0] += 0.5;
    let init = Init {
        model: saved.model,
        normalization,
    };
    let mut continued = Recorder::default();
    let one = config(dir.path(), &sensor, 1);
    let start = Start::From(Box::new(init));
    train_base(&one, &data, &second_run, start, &mut continued).unwrap();
    let stats: DataStats = read_toml(&second_run.join("data_stats.toml")).unwrap();
    assert_eq!(stats.normalization, normalization);
    assert!(
        continued.losses[0] < fresh.losses[0],
        "first loss {} from the trained weights, {} from a random start",
        continued.losses[0],
        fresh.losses[0]
    );

    let wrong = Init {
        model: lidarseg_tests::trained_tiny(20, 1),
        normalization,
    };
    let err = train_base(
        &one,
        &data,
        &dir.path().join("third"),
        Start::From(Box::new(wrong)),
        &mut Recorder::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("[20]"), "{err}");
}

/// The last checkpoint, reloaded by `eval`, scores exactly what the trainer scored in memory
/// (BatchNorm running statistics included).
#[test]
fn reloaded_checkpoint_reproduces_the_trained_model() {
    let dir = tempfile::tempdir().unwrap();
    let (sensor, data) = tiny_dataset(dir.path(), 4, 5);
    let run = dir.path().join("run");
    let summary = train_base(
        &config(dir.path(), &sensor, 2),
        &data,
        &run,
        Start::Fresh,
        &mut Recorder::default(),
    )
    .unwrap();
    let reloaded = evaluate_run(&run, &data, SplitName::Valid, true, &mut |_, _| {})
        .unwrap()
        .scores;
    assert_eq!(reloaded, summary.scores);

    // The run exports as a bundle the runtime serves, carrying the run's scores.
    let bundle = dir.path().join("bundle");
    let options = ExportOptions {
        id: None,
        version: 1,
        kind: BundleKind::Full,
        sensor: None,
    };
    let manifest = export_run(&run, &bundle, &options).unwrap();
    assert_eq!(manifest.bundle.id, "run");
    // Through eval.json (serde_json parses floats to within an ulp) into the manifest.
    assert!((manifest.training.metrics["miou_base"] - summary.scores.miou_base).abs() < 1e-9);
    let loaded = lidarseg_runtime::engine::load::open_full(&bundle, 1).unwrap();
    assert_eq!(loaded.head.output_shape(), &[1, 16, 16, 256]);
    let err = export_run(&run, &bundle, &options).unwrap_err();
    assert!(err.to_string().contains("already exists"), "{err}");

    // Exported for another sensor, the same weights serve that sensor's projection.
    let other = dir.path().join("bundle-hdl32");
    let retarget = ExportOptions {
        sensor: Some(repo().join("configs/sensors/hdl32.toml")),
        ..options
    };
    let manifest = export_run(&run, &other, &retarget).unwrap();
    assert_eq!(manifest.sensor.name, "hdl32");
    assert_eq!(manifest.sensor.remission_scale, 255.0);
    let loaded = lidarseg_runtime::engine::load::open_full(&other, 1).unwrap();
    assert_eq!(loaded.head.output_shape(), &[1, 16, 32, 1024]);
}
