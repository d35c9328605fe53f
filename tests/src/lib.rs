//! Fixtures shared by the end-to-end tests in `tests/`: a tiny trained model, its bundle in
//! a scratch directory, the repository's configs, and generators of hostile scans for
//! property tests. Test support only; nothing here ships.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::{GradientsParams, SgdConfig};
use burn::tensor::{Device, Distribution, Tensor};
use proptest::prelude::*;
use tempfile::TempDir;

use lidarseg_export::bundle::build::{BundleMeta, build_bundle};
use lidarseg_export::bundle::write::write_bundle_dir;
use lidarseg_export::model::{ModelConfig, SegmentationModel};
use lidarseg_export::onnx::model::TailLayout;
use lidarseg_runtime::Point;
use lidarseg_runtime::bundle::manifest::{BundleKind, TrainingInfo};
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::classes::table::ClassTable;
use lidarseg_runtime::projection::Normalization;
use lidarseg_runtime::scan::sensor::SensorConfig;

/// Rows of the tiny sensor's image (the VLP-16's 16 beams).
pub const H: usize = 16;
/// Columns of the tiny sensor's image.
pub const W: usize = 256;

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The VLP-16 config with a 16 x 256 image, small enough for tests.
pub fn tiny_sensor() -> SensorConfig {
    let mut s = SensorConfig::load(&repo().join("configs/sensors/vlp16.toml"))
        .expect("configs/sensors/vlp16.toml loads");
    s.image.width = W;
    s
}

/// The repository's SemanticKITTI classes.
pub fn dataset_classes() -> DatasetClasses {
    DatasetClasses::semantic_kitti().expect("configs/semantic-kitti.toml loads")
}

/// The `tiny` model trained a few SGD steps on an autodiff device, so that weights and
/// BatchNorm running statistics are far from their initial values; in inference mode.
pub fn trained_tiny(classes: usize, seed: u64) -> SegmentationModel {
    let device = Device::flex().autodiff();
    device.seed(seed);
    let mut model =
        SegmentationModel::new(&ModelConfig::tiny(), classes, &device).expect("tiny model");
    let mut optim = SgdConfig::new().init();
    for _ in 0..3 {
        let x = Tensor::<4>::random([2, 5, H, W], Distribution::Normal(0.3, 1.5), &device);
        let loss = model.forward(x).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(0.05, model, grads);
    }
    model.valid()
}

/// Manifest contents for a tiny bundle with class table `table`.
pub fn tiny_meta(id: &str, table: ClassTable) -> BundleMeta {
    BundleMeta {
        id: id.to_string(),
        version: 3,
        sensor: tiny_sensor(),
        normalization: Normalization {
            means: [10.0, 0.5, -0.2, -1.0, 0.3],
            stds: [8.0, 11.0, 9.0, 1.1, 0.2],
            remission_reference: None,
        },
        classes: table,
        training: TrainingInfo {
            method: "base".to_string(),
            shots: 0,
            seed: 7,
            run: "tests".to_string(),
            metrics: Default::default(),
            shot_labels: None,
        },
        layout: TailLayout::CURRENT,
    }
}

/// Writes `model` (of the `tiny` config) as a bundle of `kind` at `out`.
pub fn write_tiny_bundle(
    model: &SegmentationModel,
    meta: BundleMeta,
    kind: BundleKind,
    out: &Path,
) {
    let built = build_bundle(model, &ModelConfig::tiny(), meta, kind).expect("bundle builds");
    write_bundle_dir(out, &built.files).expect("bundle writes");
}

/// A trained tiny base model (16 channels) and its full bundle at `dir/base`.
pub fn tiny_base_bundle(dir: &Path) -> (SegmentationModel, PathBuf) {
    let model = trained_tiny(16, 1);
    let out = dir.join("base");
    write_tiny_bundle(
        &model,
        tiny_meta("base", ClassTable::base(&dataset_classes())),
        BundleKind::Full,
        &out,
    );
    (model, out)
}

/// [`tiny_base_bundle`] in a fresh scratch directory, which is removed when the returned
/// [`TempDir`] is dropped.
pub fn scratch_base_bundle() -> (TempDir, SegmentationModel, PathBuf) {
    let dir = tempfile::tempdir().expect("a scratch directory");
    let (model, bundle) = tiny_base_bundle(dir.path());
    (dir, model, bundle)
}

/// One coordinate as a sensor driver might hand it over, hostile values included: ordinary
/// ranges mostly, and now and then zero, a huge value or a non-finite one.
fn coordinate() -> impl Strategy<Value = f32> {
    prop_oneof![
        8 => -80.0f32..80.0,
        1 => Just(0.0f32),
        1 => prop_oneof![Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY), Just(1e30f32)],
    ]
}

/// Scans of up to `max_points` points with hostile coordinates and remissions (see
/// [`coordinate`]): points behind, above and below the field of view, at the origin, at
/// infinity and NaN among ordinary ones.
pub fn hostile_scan(max_points: usize) -> impl Strategy<Value = Vec<Point>> {
    let point =
        (coordinate(), coordinate(), coordinate(), coordinate()).prop_map(|(x, y, z, r)| Point {
            x,
            y,
            z,
            remission: r.abs(),
        });
    proptest::collection::vec(point, 0..=max_points)
}
