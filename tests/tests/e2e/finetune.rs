//! Few-shot adaptation end to end. From the committed tiny bundle (`tests/fixtures/tiny-base`,
//! as a deployed bundle is adapted): every method reads it back, checks the result against
//! tract's run of the bundle and trains a few steps into a run directory that exports and
//! evaluates like a base run; the methods that freeze the backbone leave it exactly the
//! bundle's, and `ours-head` exports a head for the bundle's own backbone. From a base run:
//! the same export contract. From scans a user labelled: every one of them is learnt from.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Distribution, Tensor};

use lidarseg_export::bundle::run::{ExportOptions, export_run};
use lidarseg_export::fewshot::base::{BaseError, BaseModel, BaseSource, PARITY_LIMIT};
use lidarseg_export::fewshot::config::{BatchNormStatistics, FewShotConfig};
use lidarseg_export::fewshot::finetune::{FewShotRecord, FineTune, FineTuneError, Shots, finetune};
use lidarseg_export::fewshot::method::{METHODS, Method};
use lidarseg_export::fewshot::reproduce::{Grid, MissingCells, ReproduceError, reproduce};
use lidarseg_export::fewshot::shots::ShotSelection;
use lidarseg_export::model::SegmentationModel;
use lidarseg_export::run::checkpoint::SavedRun;
use lidarseg_export::run::dir::read_toml;
use lidarseg_runtime::bundle::manifest::{BundleKind, Manifest, ShotLabels};
use lidarseg_runtime::bundle::verify::verify;

use super::train_base::{Recorder, config_file, tiny_base_run, tiny_dataset};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The committed tiny base bundle.
fn tiny_bundle() -> PathBuf {
    repo().join("tests/fixtures/tiny-base")
}

fn max_abs_diff(a: Tensor<4>, b: Tensor<4>) -> f32 {
    (a - b).abs().max().into_scalar()
}

fn export(run: &Path, out: &Path, kind: BundleKind) -> Manifest {
    let options = ExportOptions {
        id: None,
        version: 2,
        kind,
        sensor: None,
    };
    export_run(run, out, &options).unwrap()
}

/// The largest change of the base classes' weights and biases (channels 1..) of `tuned`'s
/// base head from `base`'s.
fn base_head_moved(tuned: &SegmentationModel, base: &SegmentationModel) -> f32 {
    let (t, b) = (&tuned.heads[0].conv, &base.heads[0].conv);
    let k = b.weight.dims()[0] - 1;
    let weights: f32 = (t.weight.val().narrow(0, 1, k) - b.weight.val().narrow(0, 1, k))
        .abs()
        .max()
        .into_scalar();
    let bias = |c: &burn::nn::conv::Conv2d| c.bias.as_ref().map(|b| b.val().narrow(0, 1, k));
    let biases = match (bias(t), bias(b)) {
        (Some(t), Some(b)) => (t - b).abs().max().into_scalar::<f32>(),
        _ => 0.0,
    };
    weights.max(biases)
}

/// The committed tiny bundle as a base, with a tiny dataset under `dir` (seed 2 puts every
/// novel class into sequence 00) and a base config naming its class file.
fn bundle_base(dir: &Path) -> (BaseSource, PathBuf) {
    let (sensor, data) = tiny_dataset(dir, 8, 2);
    let source = BaseSource::Bundle {
        dir: tiny_bundle(),
        config: config_file(dir, &sensor, 1),
    };
    (source, data)
}

/// The adaptation of `source` by `method` from one drawn shot per class (seed 3) into `out`.
fn one_shot<'a>(
    source: &'a BaseSource,
    data: &'a Path,
    out: &'a Path,
    method: Method,
    schedule: &'a FewShotConfig,
) -> FineTune<'a> {
    FineTune {
        base: source,
        data,
        out,
        method,
        shots: Shots::Drawn(1),
        seed: 3,
        config: schedule,
    }
}

/// A few steps of the repository's few-shot schedule.
fn schedule() -> FewShotConfig {
    let mut schedule = FewShotConfig::load(&repo().join("configs/train/fewshot.toml")).unwrap();
    schedule.optim.steps = 2;
    schedule.optim.passes = 0;
    schedule.optim.lr = 0.05;
    schedule.crop_width = 128;
    schedule.min_points = 1;
    schedule
}

#[test]
fn every_method_adapts_the_committed_bundle_and_only_the_frozen_backbones_stay_its_own() {
    let dir = tempfile::tempdir().unwrap();
    // Seed 2 puts every novel class into sequence 00 (motorcyclists with a few points only).
    let (sensor, data) = tiny_dataset(dir.path(), 8, 2);
    // The base config names the class file (by absolute path) and the dropout.
    let base_config = config_file(dir.path(), &sensor, 1);
    let source = BaseSource::Bundle {
        dir: tiny_bundle(),
        config: base_config.clone(),
    };
    let schedule = schedule();

    let device = Device::flex();
    device.seed(11);
    let x = Tensor::<4>::random([1, 5, 16, 256], Distribution::Normal(0.0, 1.5), &device);
    let base = BaseModel::open(&source, &device).unwrap();
    let parity = base.check_bundle().unwrap().unwrap();
    assert!(
        parity.features <= PARITY_LIMIT && parity.logits <= PARITY_LIMIT,
        "{parity:?}"
    );
    let base_features = base.model.backbone_forward(x.clone());

    for method in METHODS {
        let out = dir.path().join(method.name);
        let job = one_shot(&source, &data, &out, method, &schedule);
        let summary = finetune(&job, &mut Recorder::default()).unwrap();
        assert_eq!(summary.parity, Some(parity), "{method}");
        assert_eq!(summary.scores.classes.len(), 19, "{method}");
        let saved = SavedRun::load(&out, &device).unwrap();
        assert_eq!(saved.model.heads.len(), 2, "{method}");
        assert_eq!(saved.model.classes(), 20, "{method}");
        assert_eq!(saved.model_config, base.model_config, "{method}");
        let moved = max_abs_diff(
            saved.model.backbone_forward(x.clone()),
            base_features.clone(),
        );
        if method.freeze_backbone {
            assert_eq!(moved, 0.0, "{method} changed the frozen backbone");
        } else {
            assert!(moved > 0.0, "{method} left the backbone untouched");
        }
        // The base head's classes (channels 1..16; MiB's initialisation moves the background
        // bias), by its weights: a trained backbone moves the base logits either way.
        let moved = base_head_moved(&saved.model, &base.model);
        if method.freeze_base_head {
            assert_eq!(moved, 0.0, "{method} changed the frozen base head");
        } else {
            assert!(moved > 0.0, "{method} left the base head untouched");
        }
        let shots: ShotSelection = read_toml(&out.join("shots.toml")).unwrap();
        assert_eq!(shots.classes.len(), 4);
        assert!(out.join("eval.json").is_file() && out.join("fewshot.toml").is_file());
    }

    // A finished run is not redone.
    let again = dir.path().join("ours");
    let job = one_shot(
        &source,
        &data,
        &again,
        Method::named("ours").unwrap(),
        &schedule,
    );
    let err = finetune(&job, &mut Recorder::default()).unwrap_err();
    assert!(matches!(err, FineTuneError::Exists(_)), "{err}");

    // `ours-head` exports as a head for the served bundle's own backbone; `ours` does not.
    let served = verify(&tiny_bundle()).unwrap().manifest;
    let head = export(
        &dir.path().join("ours-head"),
        &dir.path().join("ours-head-bundle"),
        BundleKind::HeadOnly,
    );
    assert_eq!(head.bundle.backbone_id, served.bundle.backbone_id);
    assert_eq!(head.sensor, served.sensor);
    assert_eq!(head.classes.len(), 20);
    assert_eq!(head.training.method, "ours-head");
    assert_eq!(head.training.shots, 1);
    let tuned = export(
        &dir.path().join("ours"),
        &dir.path().join("ours-bundle"),
        BundleKind::Full,
    );
    assert_ne!(tuned.bundle.backbone_id, served.bundle.backbone_id);

    // Neither of them is a base to adapt, nor is a bundle whose files were changed.
    let open = |bundle: &Path| {
        let source = BaseSource::Bundle {
            dir: bundle.to_path_buf(),
            config: base_config.clone(),
        };
        match BaseModel::open(&source, &device) {
            Ok(_) => panic!("{} opened as a base", bundle.display()),
            Err(e) => e,
        }
    };
    let err = open(&dir.path().join("ours-head-bundle"));
    assert!(
        matches!(err, BaseError::NotABase { .. }) && err.to_string().contains("head-only"),
        "{err}"
    );
    let err = open(&dir.path().join("ours-bundle"));
    assert!(
        matches!(err, BaseError::NotABase { .. }) && err.to_string().contains("novel"),
        "{err}"
    );
    let tampered = dir.path().join("tampered");
    std::fs::create_dir(&tampered).unwrap();
    for file in ["manifest.toml", "backbone.onnx", "head.onnx"] {
        std::fs::copy(tiny_bundle().join(file), tampered.join(file)).unwrap();
    }
    let mut bytes = std::fs::read(tampered.join("head.onnx")).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(tampered.join("head.onnx"), bytes).unwrap();
    let err = open(&tampered);
    assert!(
        matches!(err, BaseError::Bundle(_)) && err.to_string().contains("head.onnx"),
        "{err}"
    );
}

/// With `shot_labels = "all"` the base points of the shot scans keep their classes: the
/// base channels get cross-entropy weights (0 with `novel`), the plain-CE baselines train on
/// them, and the setting is recorded in the run and in the exported bundle's manifest.
#[test]
fn both_shot_label_settings_train_and_are_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let (source, data) = bundle_base(dir.path());
    let device = Device::flex();
    let base = BaseModel::open(&source, &device).unwrap();
    for (labels, name) in [(ShotLabels::Novel, "novel"), (ShotLabels::All, "all")] {
        let mut schedule = schedule();
        schedule.shot_labels = labels;
        for method in ["gfss-dyn", "lwf", "ours"] {
            let method = Method::named(method).unwrap();
            let out = dir.path().join(format!("{method}-{name}"));
            let job = one_shot(&source, &data, &out, method, &schedule);
            finetune(&job, &mut Recorder::default()).unwrap();
            let record: FewShotRecord = read_toml(&out.join("fewshot.toml")).unwrap();
            assert_eq!(record.config.shot_labels, labels, "{method} {name}");
            let base_weights = &record.class_weights[1..16];
            match labels {
                ShotLabels::Novel => assert!(base_weights.iter().all(|&w| w == 0.0)),
                ShotLabels::All => assert!(
                    base_weights.iter().any(|&w| w > 0.0),
                    "{method}: {base_weights:?}"
                ),
            }
            let saved = SavedRun::load(&out, &device).unwrap();
            let moved = base_head_moved(&saved.model, &base.model);
            if method.freeze_base_head {
                assert_eq!(moved, 0.0, "{method} {name} changed the frozen base head");
            } else {
                assert!(moved > 0.0, "{method} {name} left the base head untouched");
            }
            let manifest = export(
                &out,
                &dir.path().join(format!("{method}-{name}-bundle")),
                BundleKind::Full,
            );
            assert_eq!(
                manifest.training.shot_labels,
                Some(labels),
                "{method} {name}"
            );
        }
    }
}

/// The largest change of the backbone's BatchNorm running means from `base`'s.
fn running_means_moved(tuned: &mut SegmentationModel, base: &mut SegmentationModel) -> f32 {
    let means = |m: &mut SegmentationModel| -> Vec<Tensor<1>> {
        m.backbone
            .units_mut()
            .into_iter()
            .filter_map(|(_, u)| u.bn.as_ref().map(|bn| bn.running_mean.value()))
            .collect()
    };
    means(tuned)
        .into_iter()
        .zip(means(base))
        .map(|(a, b)| (a - b).abs().max().into_scalar::<f32>())
        .fold(0.0, f32::max)
}

/// `batch_norm_statistics = "keep"` leaves a trained backbone's running statistics the base
/// model's while its weights train; `update` moves them.
#[test]
fn batch_norm_statistics_are_kept_or_updated_as_configured() {
    let dir = tempfile::tempdir().unwrap();
    let (source, data) = bundle_base(dir.path());
    let device = Device::flex();
    let mut base = BaseModel::open(&source, &device).unwrap().model;
    let ours = Method::named("ours").unwrap();
    for (statistics, name) in [
        (BatchNormStatistics::Keep, "keep"),
        (BatchNormStatistics::Update, "update"),
    ] {
        let mut config = schedule();
        config.batch_norm_statistics = statistics;
        let out = dir.path().join(name);
        finetune(
            &one_shot(&source, &data, &out, ours, &config),
            &mut Recorder::default(),
        )
        .unwrap();
        let mut tuned = SavedRun::load(&out, &device).unwrap().model;
        let moved = running_means_moved(&mut tuned, &mut base);
        match statistics {
            BatchNormStatistics::Keep => assert_eq!(moved, 0.0, "{name}"),
            BatchNormStatistics::Update => assert!(moved > 0.0, "{name}"),
        }
        let features =
            |m: &SegmentationModel| m.backbone_forward(Tensor::<4>::ones([1, 5, 16, 256], &device));
        assert!(
            max_abs_diff(features(&tuned), features(&base)) > 0.0,
            "{name}: the backbone did not train"
        );
    }
}

/// The change of every backbone convolution weight of `tuned` from `base`, unit by unit.
fn backbone_steps(tuned: &mut SegmentationModel, base: &mut SegmentationModel) -> Vec<Tensor<4>> {
    let weights = |m: &mut SegmentationModel| -> Vec<Tensor<4>> {
        m.backbone
            .units_mut()
            .into_iter()
            .map(|(_, u)| u.conv.weight.val())
            .collect()
    };
    weights(tuned)
        .into_iter()
        .zip(weights(base))
        .map(|(t, b)| t - b)
        .collect()
}

/// `optim.backbone_lr_factor` scales the backbone's step and leaves the heads': one step of
/// `ours` at factor 0.25 moves every backbone weight a quarter as far as at factor 1, and the
/// novel head as far.
#[test]
fn the_backbone_trains_at_its_fraction_of_the_rate() {
    let dir = tempfile::tempdir().unwrap();
    let (source, data) = bundle_base(dir.path());
    let device = Device::flex();
    let mut base = BaseModel::open(&source, &device).unwrap().model;
    let ours = Method::named("ours").unwrap();
    let mut tuned = [1.0, 0.25].map(|factor| {
        let mut config = schedule();
        config.optim.steps = 1;
        config.optim.backbone_lr_factor = factor;
        let out = dir.path().join(format!("factor-{factor}"));
        finetune(
            &one_shot(&source, &data, &out, ours, &config),
            &mut Recorder::default(),
        )
        .unwrap();
        SavedRun::load(&out, &device).unwrap().model
    });
    let [whole, quarter] = &mut tuned;
    let (full, slow) = (
        backbone_steps(whole, &mut base),
        backbone_steps(quarter, &mut base),
    );
    let largest = full
        .iter()
        .map(|d| d.clone().abs().max().into_scalar::<f32>())
        .fold(0.0, f32::max);
    assert!(largest > 0.0, "the backbone did not train");
    for (k, (f, s)) in full.into_iter().zip(slow).enumerate() {
        let off = (s - f * 0.25).abs().max().into_scalar::<f32>();
        assert!(off <= 1e-4 * largest, "unit {k}: {off} off a quarter step");
    }
    let novel = |m: &SegmentationModel| m.heads[1].conv.weight.val();
    let head = (novel(whole) - novel(quarter))
        .abs()
        .max()
        .into_scalar::<f32>();
    assert!(head <= 1e-6, "the novel head's step changed by {head}");
}

/// A grid resumes from its finished cells, but not into the other shot-label setting, another
/// seed, another base or another bundle at the base's path; a method that trains as another
/// reads that method's cell.
#[test]
fn a_grid_resumes_only_in_its_own_shot_label_setting_and_seed_and_shares_twin_cells() {
    let dir = tempfile::tempdir().unwrap();
    let (source, data) = bundle_base(dir.path());
    let out = dir.path().join("grid");
    let novel = schedule();
    let mut all = schedule();
    all.shot_labels = ShotLabels::All;
    let grid = |config| Grid {
        base: &source,
        data: &data,
        out: &out,
        methods: vec![Method::named("gfss").unwrap()],
        shots: vec![1],
        seeds: vec![3],
        config,
        missing: MissingCells::Train,
    };
    let first = reproduce(&grid(&novel), &mut Recorder::default(), &mut |_| {}).unwrap();
    assert!(first[0].seconds > 0.0);
    let again = reproduce(&grid(&novel), &mut Recorder::default(), &mut |_| {}).unwrap();
    assert_eq!(again[0].seconds, 0.0, "a finished cell is read back");
    let (a, b) = (&again[0].scores, &first[0].scores);
    assert_eq!(a.points, b.points);
    assert!(
        (a.miou - b.miou).abs() < 1e-9,
        "{} against {}",
        a.miou,
        b.miou
    );
    let ablation = Grid {
        methods: vec![Method::named("ce").unwrap()],
        ..grid(&novel)
    };
    let twin = reproduce(&ablation, &mut Recorder::default(), &mut |_| {}).unwrap();
    assert_eq!(
        (twin[0].method.as_str(), twin[0].seconds),
        ("ce", 0.0),
        "the plain-CE row reads GFSS's finished cell"
    );
    assert_eq!(twin[0].run, out.join("cells/gfss-1-seed3"));
    assert_eq!(twin[0].scores.points, first[0].scores.points);
    assert!(!out.join("cells/ce-1-seed3").exists());
    let finished = Grid {
        shots: vec![1, 2],
        missing: MissingCells::Skip,
        ..grid(&novel)
    };
    let tables = reproduce(&finished, &mut Recorder::default(), &mut |_| {}).unwrap();
    assert_eq!(
        tables.len(),
        1,
        "the unfinished 2-shot cell is left out, not trained"
    );
    assert!(!out.join("cells/gfss-2-seed3").exists());
    let err = reproduce(&grid(&all), &mut Recorder::default(), &mut |_| {}).unwrap_err();
    assert!(
        matches!(
            err,
            ReproduceError::ShotLabels {
                found: ShotLabels::Novel,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("gfss-1-seed3"), "{err}");
    let other_base = BaseSource::Run(dir.path().join("another-base"));
    let err = reproduce(
        &Grid {
            base: &other_base,
            ..grid(&novel)
        },
        &mut Recorder::default(),
        &mut |_| {},
    )
    .unwrap_err();
    assert!(matches!(err, ReproduceError::Base { .. }), "{err}");
    assert!(err.to_string().contains("another-base"), "{err}");
    // A cell of another bundle once written at the base's path, and one whose record predates
    // the backbone id, are not read back as the bundle there now.
    let record = out.join("cells/gfss-1-seed3/fewshot.toml");
    let text = std::fs::read_to_string(&record).unwrap();
    let line = text
        .lines()
        .find(|l| l.starts_with("base_backbone = "))
        .expect("the record names the base's backbone")
        .to_string();
    let older = format!("base_backbone = \"{}\"", "0".repeat(64));
    for (replacement, found) in [(older.as_str(), Some("0".repeat(64))), ("", None)] {
        std::fs::write(&record, text.replace(&line, replacement)).unwrap();
        let err = reproduce(&grid(&novel), &mut Recorder::default(), &mut |_| {}).unwrap_err();
        match &err {
            ReproduceError::Backbone {
                found: f, expected, ..
            } => {
                assert_eq!(f, &found, "{err}");
                assert!(line.contains(expected.as_str()), "{err}");
            }
            other => panic!("expected a backbone refusal, got {other}"),
        }
    }
    std::fs::write(&record, &text).unwrap();
    let cells = out.join("cells");
    std::fs::rename(cells.join("gfss-1-seed3"), cells.join("gfss-1-seed4")).unwrap();
    let other_seed = Grid {
        seeds: vec![4],
        ..grid(&novel)
    };
    let err = reproduce(&other_seed, &mut Recorder::default(), &mut |_| {}).unwrap_err();
    assert!(
        matches!(
            err,
            ReproduceError::Seed {
                found: 3,
                expected: 4,
                ..
            }
        ),
        "{err}"
    );
}

/// The scans a user labelled: sequence 00 of the dataset at `data`, copied into `dir/labelled`.
fn labelled_copy(data: &Path, dir: &Path) -> PathBuf {
    let labelled = dir.join("labelled");
    let from = data.join("sequences/00");
    let to = labelled.join("sequences/00");
    for sub in ["velodyne", "labels"] {
        std::fs::create_dir_all(to.join(sub)).unwrap();
        for entry in std::fs::read_dir(from.join(sub)).unwrap() {
            let path = entry.unwrap().path();
            std::fs::copy(&path, to.join(sub).join(path.file_name().unwrap())).unwrap();
        }
    }
    labelled
}

/// `mix_synthetic` learns that many of the dataset's training scans beside the labelled ones
/// (all 8 where it asks for more), which are repeated to half of each pass: one pass over 8
/// labelled scans and 8 synthetic ones is 8 steps of batch 2, where the labelled alone are 4.
#[test]
fn synthetic_scans_are_learnt_beside_labelled_ones() {
    let dir = tempfile::tempdir().unwrap();
    let (sensor, data) = tiny_dataset(dir.path(), 8, 2);
    let base = tiny_base_run(dir.path(), &sensor, &data, 1, "base");
    let source = BaseSource::Run(base);
    let labelled = labelled_copy(&data, dir.path());
    let steps_with = |mix: usize, name: &str| {
        let mut config = schedule();
        config.optim.steps = 1;
        config.optim.passes = 1;
        config.mix_synthetic = mix;
        let out = dir.path().join(name);
        let job = FineTune {
            base: &source,
            data: &data,
            out: &out,
            method: Method::named("ce-all").unwrap(),
            shots: Shots::Labelled(&labelled),
            seed: 3,
            config: &config,
        };
        finetune(&job, &mut Recorder::default()).unwrap();
        lidarseg_export::run::dir::RunDir::open(&out)
            .unwrap()
            .state()
            .unwrap()
            .steps
    };
    assert_eq!(steps_with(0, "alone"), 4);
    assert_eq!(steps_with(8, "mixed"), 8);
    assert_eq!(steps_with(100, "capped"), 8);
}

#[test]
fn a_base_run_and_labelled_scans_adapt_too() {
    let dir = tempfile::tempdir().unwrap();
    let (sensor, data) = tiny_dataset(dir.path(), 8, 2);
    let base = tiny_base_run(dir.path(), &sensor, &data, 1, "base");
    let source = BaseSource::Run(base.clone());
    let labelled = labelled_copy(&data, dir.path());
    let out = dir.path().join("ours-head");
    let job = FineTune {
        base: &source,
        data: &data,
        out: &out,
        method: Method::named("ours-head").unwrap(),
        shots: Shots::Labelled(&labelled),
        seed: 3,
        config: &schedule(),
    };
    let summary = finetune(&job, &mut Recorder::default()).unwrap();
    assert_eq!(summary.parity, None);
    assert_eq!(summary.shots.frames().len(), 8, "every labelled scan");
    assert_eq!(summary.shots.source.as_deref(), Some(labelled.as_path()));
    assert!(summary.shots.classes.iter().all(|c| !c.frames.is_empty()));
    let recorded: ShotSelection = read_toml(&out.join("shots.toml")).unwrap();
    assert_eq!(recorded, summary.shots);

    let base_bundle = export(&base, &dir.path().join("base-bundle"), BundleKind::Full);
    let head = export(&out, &dir.path().join("head-bundle"), BundleKind::HeadOnly);
    assert_eq!(head.bundle.backbone_id, base_bundle.bundle.backbone_id);
    assert_eq!(head.training.shots as usize, summary.shots.shots);
}

/// Writes `tests/fixtures/tiny-base` anew (run it after a change of the ONNX writer or of the
/// bundle format): `cargo test --release -p lidarseg-tests --test e2e -- --ignored
/// write_the_committed_tiny_bundle`.
#[test]
#[ignore = "writes the committed fixture"]
fn write_the_committed_tiny_bundle() {
    let dir = tempfile::tempdir().unwrap();
    let (sensor, data) = tiny_dataset(dir.path(), 8, 2);
    let base = tiny_base_run(dir.path(), &sensor, &data, 2, "tiny-base");
    let fixture = tiny_bundle();
    if fixture.exists() {
        std::fs::remove_dir_all(&fixture).unwrap();
    }
    let options = ExportOptions {
        id: Some("tiny-base".to_string()),
        version: 1,
        kind: BundleKind::Full,
        sensor: None,
    };
    export_run(&base, &fixture, &options).unwrap();
}
