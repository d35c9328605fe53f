//! `upgrade` end to end: a bundle written in the joined tail layout (the committed tiny base,
//! as bundles up to the default bundle's version 6 were written) is written again in the
//! split layout; the runtime serves the new bundle with the old one's outputs, under a new
//! backbone id and the next version. A head-only bundle, an existing output and a tampered
//! bundle are refused and nothing is written.

use std::path::{Path, PathBuf};

use lidarseg_export::bundle::upgrade::{UpgradeError, upgrade};
use lidarseg_export::onnx::model::TailLayout;
use lidarseg_export::onnx::read::GraphLayers;
use lidarseg_runtime::bundle::manifest::BundleKind;
use lidarseg_runtime::bundle::verify::verify;
use lidarseg_runtime::classes::table::ClassTable;
use lidarseg_runtime::engine::load::open_full;
use lidarseg_runtime::engine::network::relative_difference;
use lidarseg_tests::{dataset_classes, tiny_meta, trained_tiny, write_tiny_bundle};
use tract_onnx::prelude::*;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/tiny-base")
}

/// The logits tract computes from the bundle at `dir` on a fixed input.
fn logits(dir: &Path) -> Vec<f32> {
    let mut loaded = open_full(dir, 1).unwrap();
    let shape = loaded.backbone.input_shape().to_vec();
    let n: usize = shape.iter().product();
    let x: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 / 250.0 - 2.0)
        .collect();
    let input = Tensor::from_shape(&shape, &x).unwrap();
    let features = loaded
        .backbone
        .run(TValue::from_const(Arc::new(input)))
        .unwrap();
    let logits = loaded.head.run(features).unwrap();
    logits
        .try_as_plain_ram()
        .unwrap()
        .as_slice::<f32>()
        .unwrap()
        .to_vec()
}

#[test]
fn a_joined_bundle_is_written_again_split_and_served_alike() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("upgraded");
    let old = verify(&fixture()).unwrap();
    let layout = |bundle: &Path| {
        let bytes = std::fs::read(bundle.join("backbone.onnx")).unwrap();
        GraphLayers::decode("backbone.onnx", &bytes)
            .unwrap()
            .tail_layout()
    };
    assert_eq!(layout(&fixture()), TailLayout::Joined);

    let upgraded = upgrade(&fixture(), &out, None).unwrap();
    assert_eq!(upgraded.old_layout, TailLayout::Joined);
    assert!(
        upgraded.features < 1e-5 && upgraded.logits < 1e-5,
        "{upgraded:?}"
    );
    let new = verify(&out).unwrap();
    assert_eq!(layout(&out), TailLayout::Split);
    assert_eq!(new.manifest, upgraded.manifest);
    assert_eq!(new.manifest.bundle.version, old.manifest.bundle.version + 1);
    assert_ne!(
        new.manifest.bundle.backbone_id,
        old.manifest.bundle.backbone_id
    );
    assert_eq!(new.head, old.head, "the head file is unchanged");
    assert_eq!(new.manifest.classes, old.manifest.classes);
    assert_eq!(new.manifest.sensor, old.manifest.sensor);
    assert_eq!(new.manifest.training, old.manifest.training);

    let relative = relative_difference(&logits(&out), &logits(&fixture()));
    assert!(
        relative <= 1e-5,
        "served logits differ by {relative:e} (relative)"
    );

    // Upgrading the upgraded bundle again (already split) keeps its backbone.
    let again = upgrade(&out, &dir.path().join("again"), Some(9)).unwrap();
    assert_eq!(again.old_layout, TailLayout::Split);
    assert_eq!(again.manifest.bundle.version, 9);
    assert_eq!(
        again.manifest.bundle.backbone_id,
        new.manifest.bundle.backbone_id
    );

    // An existing output is not overwritten.
    let before = std::fs::read(out.join("manifest.toml")).unwrap();
    let err = upgrade(&fixture(), &out, None).unwrap_err();
    assert!(matches!(err, UpgradeError::Write(_)), "{err}");
    assert_eq!(std::fs::read(out.join("manifest.toml")).unwrap(), before);
}

#[test]
fn head_only_and_tampered_bundles_are_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let head_only = dir.path().join("head");
    write_tiny_bundle(
        &trained_tiny(16, 2),
        tiny_meta("head", ClassTable::base(&dataset_classes())),
        BundleKind::HeadOnly,
        &head_only,
    );
    let out = dir.path().join("out");
    let err = upgrade(&head_only, &out, None).unwrap_err();
    assert!(matches!(err, UpgradeError::HeadOnly(_)), "{err}");
    assert!(err.to_string().contains("head-only"), "{err}");
    assert!(!out.exists());

    let tampered = dir.path().join("tampered");
    std::fs::create_dir(&tampered).unwrap();
    for f in ["manifest.toml", "backbone.onnx", "head.onnx"] {
        std::fs::copy(fixture().join(f), tampered.join(f)).unwrap();
    }
    let mut bytes = std::fs::read(tampered.join("backbone.onnx")).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    std::fs::write(tampered.join("backbone.onnx"), bytes).unwrap();
    let err = upgrade(&tampered, &out, None).unwrap_err();
    assert!(matches!(err, UpgradeError::Bundle(_)), "{err}");
    assert!(!out.exists());
}
