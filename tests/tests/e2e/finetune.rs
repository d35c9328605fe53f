//! Few-shot adaptation end to end on a tiny base run: every method trains a few steps into a
//! run directory that exports and evaluates like a base run; the methods that freeze the
//! backbone leave it exactly the base model's, the others change it.

use std::path::Path;

use burn::tensor::{Device, Distribution, Tensor};

use lidarseg_export::bundle::run::{ExportOptions, export_run};
use lidarseg_export::fewshot::config::FewShotConfig;
use lidarseg_export::fewshot::finetune::{FineTune, FineTuneError, finetune};
use lidarseg_export::fewshot::method::{METHODS, Method};
use lidarseg_export::fewshot::shots::ShotSelection;
use lidarseg_export::run::checkpoint::SavedRun;
use lidarseg_export::run::dir::read_toml;
use lidarseg_export::train::base::train_base;
use lidarseg_runtime::bundle::manifest::BundleKind;

use super::train_base::{Recorder, config, tiny_dataset};

fn max_abs_diff(a: Tensor<4>, b: Tensor<4>) -> f32 {
    (a - b).abs().max().into_scalar()
}

fn export(
    run: &Path,
    out: &Path,
    kind: BundleKind,
) -> lidarseg_runtime::bundle::manifest::Manifest {
    let options = ExportOptions {
        id: None,
        version: 2,
        kind,
        sensor: None,
    };
    export_run(run, out, &options).unwrap()
}

#[test]
fn every_method_adapts_and_only_the_frozen_backbones_stay_the_base_models() {
    let dir = tempfile::tempdir().unwrap();
    // Seed 2 puts every novel class into sequence 00 (motorcyclists with a few points only).
    let (sensor, data) = tiny_dataset(dir.path(), 8, 2);
    let base = dir.path().join("base");
    train_base(
        &config(dir.path(), &sensor, 1),
        &data,
        &base,
        false,
        &mut Recorder::default(),
    )
    .unwrap();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut schedule = FewShotConfig::load(&repo.join("configs/train/fewshot.toml")).unwrap();
    schedule.optim.steps = 2;
    schedule.optim.passes = 0;
    schedule.optim.lr = 0.05;
    schedule.crop_width = 128;
    schedule.min_points = 1;

    let device = Device::flex();
    device.seed(11);
    let x = Tensor::<4>::random([1, 5, 16, 256], Distribution::Normal(0.0, 1.5), &device);
    let base_model = SavedRun::load(&base, &device).unwrap().model;
    let base_features = base_model.backbone_forward(x.clone());
    let base_logits = base_model.forward(x.clone());

    for method in METHODS {
        let out = dir.path().join(method.name);
        let job = FineTune {
            base: &base,
            data: &data,
            out: &out,
            method,
            shots: 1,
            seed: 3,
            config: &schedule,
        };
        let summary = finetune(&job, &mut Recorder::default()).unwrap();
        assert_eq!(summary.scores.classes.len(), 19, "{method}");
        let saved = SavedRun::load(&out, &device).unwrap();
        assert_eq!(saved.model.heads.len(), 2, "{method}");
        assert_eq!(saved.model.classes(), 20, "{method}");
        let moved = max_abs_diff(
            saved.model.backbone_forward(x.clone()),
            base_features.clone(),
        );
        if method.freeze_backbone {
            assert_eq!(moved, 0.0, "{method} changed the frozen backbone");
        } else {
            assert!(moved > 0.0, "{method} left the backbone untouched");
        }
        // Base classes (channels 1..16; the background bias moved by the MiB initialisation).
        let base_classes = |l: Tensor<4>| l.narrow(1, 1, 15);
        let moved = max_abs_diff(
            base_classes(saved.model.forward(x.clone())),
            base_classes(base_logits.clone()),
        );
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
    let job = FineTune {
        base: &base,
        data: &data,
        out: &dir.path().join("ours"),
        method: Method::named("ours").unwrap(),
        shots: 1,
        seed: 3,
        config: &schedule,
    };
    let err = finetune(&job, &mut Recorder::default()).unwrap_err();
    assert!(matches!(err, FineTuneError::Exists(_)), "{err}");

    // `ours-head` exports as a head for the base bundle's backbone.
    let base_bundle = export(&base, &dir.path().join("base-bundle"), BundleKind::Full);
    let head = export(
        &dir.path().join("ours-head"),
        &dir.path().join("ours-head-bundle"),
        BundleKind::HeadOnly,
    );
    assert_eq!(head.bundle.backbone_id, base_bundle.bundle.backbone_id);
    assert_eq!(head.classes.len(), 20);
    assert_eq!(head.training.method, "ours-head");
    assert_eq!(head.training.shots, 1);
    let tuned = export(
        &dir.path().join("ours"),
        &dir.path().join("ours-bundle"),
        BundleKind::Full,
    );
    assert_ne!(tuned.bundle.backbone_id, base_bundle.bundle.backbone_id);
}
