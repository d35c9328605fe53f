//! Model bundles end to end: export writes a tiny trained model as a bundle, the runtime
//! verifies and loads it with tract and computes what burn computes; every kind of broken
//! bundle is refused with an error that names the problem, and none panics.

use std::path::Path;

use burn::tensor::{Device, Distribution, Tensor};
use tract_onnx::prelude::Tensor as TractTensor;

use lidarseg_export::model::{Head, ModelConfig, SegmentationModel};
use lidarseg_runtime::bundle::hash::sha256_hex;
use lidarseg_runtime::bundle::manifest::BundleKind;
use lidarseg_runtime::bundle::verify::verify;
use lidarseg_runtime::classes::table::ClassTable;
use lidarseg_runtime::engine::load::{OpenError, open_full};
use lidarseg_runtime::engine::load::{load_full, load_head};
use lidarseg_tests::{
    H, W, dataset_classes, tiny_base_bundle, tiny_meta, trained_tiny, write_tiny_bundle,
};

/// Max absolute difference, and that difference relative to the largest magnitude of `want`.
fn compare(got: &[f32], want: &[f32]) -> (f32, f32) {
    assert_eq!(got.len(), want.len());
    let max_abs = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    (max_abs, max_abs / scale.max(f32::MIN_POSITIVE))
}

/// tract's logits of the bundle at `dir` equal burn's unsplit forward of `model`.
fn assert_parity(model: &SegmentationModel, dir: &Path, what: &str) {
    let mut loaded = open_full(dir, 1).unwrap();
    let device = Device::flex();
    let x = Tensor::<4>::random([1, 5, H, W], Distribution::Normal(0.0, 2.0), &device);
    let input: Vec<f32> = x.clone().try_into_vec_as::<f32>().unwrap();
    let want: Vec<f32> = model.forward(x).try_into_vec_as::<f32>().unwrap();
    let t = TractTensor::from_shape(&[1, 5, H, W], &input).unwrap();
    let features = loaded.backbone.run(t.into()).unwrap();
    let logits = loaded.head.run(features).unwrap();
    let got: Vec<f32> = logits
        .to_plain_array_view::<f32>()
        .unwrap()
        .iter()
        .copied()
        .collect();
    let (max_abs, rel) = compare(&got, &want);
    println!("{what}: tract vs burn max abs difference {max_abs:e} (relative {rel:e})");
    assert!(rel <= 1e-4, "{what}: relative difference {rel} > 1e-4");
}

#[test]
fn base_and_fine_tuned_bundles_compute_what_burn_computes() {
    let dir = tempfile::tempdir().unwrap();
    let (base, out) = tiny_base_bundle(dir.path());
    assert_parity(&base, &out, "base (16 classes)");
    let manifest = verify(&out).unwrap().manifest;
    assert_eq!(
        manifest.input.normalization.means,
        [10.0, 0.5, -0.2, -1.0, 0.3]
    );
    assert_eq!(manifest.bundle.kind, BundleKind::Full);

    // A fine-tuned model: the base head plus a 4-class novel head, served as one head.
    let mut tuned = trained_tiny(16, 2);
    tuned
        .push_head(Head::new(ModelConfig::tiny().feature_channels(), 4, &Device::flex()).unwrap())
        .unwrap();
    let out = dir.path().join("tuned");
    write_tiny_bundle(
        &tuned,
        tiny_meta("tuned", ClassTable::with_novel(&dataset_classes())),
        BundleKind::Full,
        &out,
    );
    assert_parity(&tuned, &out, "fine-tuned (16 + 4 classes)");
    let manifest = verify(&out).unwrap().manifest;
    assert_eq!(manifest.head.output_shape, vec![1, 20, H, W]);
}

#[test]
fn head_only_bundle_swaps_onto_its_backbone_only() {
    let dir = tempfile::tempdir().unwrap();
    let (base, base_dir) = tiny_base_bundle(dir.path());
    let loaded = open_full(&base_dir, 1).unwrap();
    let features = loaded.backbone.output_shape().to_vec();

    // The same backbone with a new head: its head-only bundle names the loaded backbone.
    let mut tuned = base.clone();
    tuned
        .push_head(Head::new(ModelConfig::tiny().feature_channels(), 4, &Device::flex()).unwrap())
        .unwrap();
    let head_dir = dir.path().join("head");
    write_tiny_bundle(
        &tuned,
        tiny_meta("head", ClassTable::with_novel(&dataset_classes())),
        BundleKind::HeadOnly,
        &head_dir,
    );
    let verified = verify(&head_dir).unwrap();
    assert!(!head_dir.join("backbone.onnx").exists());
    let backbone_id = &loaded.manifest.bundle.backbone_id;
    let head = load_head(&verified, backbone_id, &features, 1).unwrap();
    assert_eq!(head.head.output_shape(), &[1, 20, H, W]);

    // A head-only bundle trained on another backbone is refused.
    let other = trained_tiny(16, 9);
    let other_dir = dir.path().join("other-head");
    write_tiny_bundle(
        &other,
        tiny_meta("other", ClassTable::base(&dataset_classes())),
        BundleKind::HeadOnly,
        &other_dir,
    );
    let verified = verify(&other_dir).unwrap();
    let err = load_head(&verified, backbone_id, &features, 1).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("its head needs backbone") && msg.contains(backbone_id.as_str()),
        "{msg}"
    );
    // ... and a head-only bundle is not a full bundle.
    let err = load_full(&verified, 1).unwrap_err();
    assert!(err.to_string().contains("HeadOnly"), "{err}");
}

/// Rewrites the manifest of the bundle at `dir` through `edit` on its TOML text.
fn edit_manifest(dir: &Path, edit: impl FnOnce(String) -> String) {
    let path = dir.join("manifest.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let edited = edit(text.clone());
    assert_ne!(edited, text, "the edit changed nothing");
    std::fs::write(&path, edited).unwrap();
}

/// Rewrites the manifest of the bundle at `dir` through `edit` on its parsed TOML.
fn edit_manifest_value(dir: &Path, edit: impl FnOnce(&mut toml::Table)) {
    edit_manifest(dir, |text| {
        let mut table: toml::Table = text.parse().unwrap();
        edit(&mut table);
        toml::to_string(&table).unwrap()
    });
}

fn at<'a>(table: &'a mut toml::Table, path: &[&str]) -> &'a mut toml::Value {
    let (last, parents) = path.split_last().unwrap();
    let mut t = table;
    for p in parents {
        t = t[*p].as_table_mut().unwrap();
    }
    &mut t[*last]
}

/// Replaces file `name` of the bundle with `bytes` and lists their hash (everywhere the old
/// hash stood) and size in the manifest, so that only the content, not the hash, is wrong.
fn replace_with_hash(dir: &Path, name: &str, bytes: &[u8]) {
    let old = sha256_hex(&std::fs::read(dir.join(name)).unwrap());
    std::fs::write(dir.join(name), bytes).unwrap();
    edit_manifest(dir, |t| t.replace(&old, &sha256_hex(bytes)));
    edit_manifest_value(dir, |m| {
        *at(m, &["sizes", name]) = (bytes.len() as i64).into()
    });
}

fn refusal(dir: &Path) -> String {
    match open_full(dir, 1) {
        Ok(_) => panic!("{} was accepted", dir.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn broken_bundles_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let (_, good) = tiny_base_bundle(dir.path());
    let fresh = |name: &str| {
        let to = dir.path().join(name);
        std::fs::create_dir(&to).unwrap();
        for e in std::fs::read_dir(&good).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
        to
    };

    let b = fresh("missing");
    std::fs::remove_file(b.join("head.onnx")).unwrap();
    let msg = refusal(&b);
    assert!(
        msg.contains("head.onnx is listed in the manifest but missing"),
        "{msg}"
    );

    let b = fresh("changed-byte");
    let mut bytes = std::fs::read(b.join("backbone.onnx")).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    std::fs::write(b.join("backbone.onnx"), bytes).unwrap();
    let msg = refusal(&b);
    assert!(
        msg.contains("backbone.onnx has sha256") && msg.contains("the manifest lists"),
        "{msg}"
    );

    // A head with 20 outputs where the manifest's class table and shapes say 16.
    let b = fresh("class-count");
    let wide = trained_tiny(20, 1);
    let head = lidarseg_export::onnx::graph::encode(
        &lidarseg_export::onnx::model::head_graph(&wide.heads, H, W).unwrap(),
    );
    replace_with_hash(&b, "head.onnx", &head);
    let msg = refusal(&b);
    assert!(
        msg.contains("head.onnx outputs [1, 20, 16, 256], but the manifest says [1, 16, 16, 256]"),
        "{msg}"
    );
    // The manifest's own class count disagreeing with its head shape is refused too.
    let b = fresh("class-table");
    edit_manifest_value(&b, |m| {
        *at(m, &["head", "output_shape"]).get_mut(1).unwrap() = 12.into()
    });
    let msg = refusal(&b);
    assert!(
        msg.contains("has 12 channels but the class table lists 16 classes"),
        "{msg}"
    );

    let b = fresh("format");
    edit_manifest_value(&b, |m| *at(m, &["format_version"]) = 2.into());
    let msg = refusal(&b);
    assert!(
        msg.contains("format_version 2 is not supported (this runtime reads 1)"),
        "{msg}"
    );

    let b = fresh("input-shape");
    edit_manifest_value(&b, |m| {
        *at(m, &["backbone", "input_shape"]).get_mut(3).unwrap() = 512.into();
    });
    let msg = refusal(&b);
    assert!(
        msg.contains("backbone.input_shape") && msg.contains("disagrees with the sensor `vlp16`"),
        "{msg}"
    );

    let b = fresh("unknown-key");
    edit_manifest_value(&b, |m| {
        m["bundle"]
            .as_table_mut()
            .unwrap()
            .insert("priority".to_string(), 3.into());
    });
    let msg = refusal(&b);
    assert!(msg.contains("unknown field `priority`"), "{msg}");

    let b = fresh("truncated");
    let bytes = std::fs::read(b.join("backbone.onnx")).unwrap();
    replace_with_hash(&b, "backbone.onnx", &bytes[..bytes.len() / 2]);
    let err = open_full(&b, 1).unwrap_err();
    assert!(matches!(err, OpenError::Load(_)), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("backbone.onnx: not a loadable ONNX model"),
        "{msg}"
    );

    // The good bundle is still good: no check touched it.
    assert!(open_full(&good, 1).is_ok());
}
