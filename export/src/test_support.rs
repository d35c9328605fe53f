//! Fixtures shared by the unit tests of several modules.

use lidarseg_runtime::classes::DatasetClasses;

/// The repository's SemanticKITTI class file (`configs/semantic-kitti.toml`), loaded.
pub(crate) fn semantic_kitti_classes() -> DatasetClasses {
    DatasetClasses::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/semantic-kitti.toml"),
    )
    .expect("configs/semantic-kitti.toml loads")
}
