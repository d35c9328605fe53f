//! `lidarseg-export export`: a training run directory's latest checkpoint as a bundle.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use lidarseg_runtime::bundle::manifest::{BundleKind, Manifest, TrainingInfo};
use lidarseg_runtime::config::ConfigError;
use lidarseg_runtime::scan::sensor::SensorConfig;

use crate::eval::metrics::Scores;
use crate::fewshot::finetune::FewShotRecord;
use crate::onnx::model::TailLayout;
use crate::run::checkpoint::SavedRun;
use crate::run::device::inference_device;
use crate::run::dir::{CheckpointError, read_toml};

use super::build::{BuildError, BundleMeta, build_bundle};
use super::write::{WriteError, write_bundle_dir};

/// Why a run could not be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The run directory or its checkpoint could not be read.
    #[error(transparent)]
    Run(#[from] CheckpointError),
    /// The run's sensor config could not be read.
    #[error(transparent)]
    Sensor(#[from] ConfigError),
    /// The run's final scores could not be read.
    #[error("{path}: {reason}")]
    Scores {
        /// The scores file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The model could not be made into a bundle.
    #[error(transparent)]
    Build(#[from] BuildError),
    /// The bundle directory could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// How to name and shape the bundle.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// Bundle id; the run directory's name when `None`.
    pub id: Option<String>,
    /// Bundle version.
    pub version: u32,
    /// Full bundle or head only.
    pub kind: BundleKind,
    /// The sensor config the bundle serves, in place of the run's own: the networks are
    /// fully convolutional, so a model trained on one sensor's range images can be exported
    /// for another's projection (image size, field of view, remission scale).
    pub sensor: Option<PathBuf>,
}

/// Validation scores of a run in percent, by the manifest's metric names.
fn run_metrics(path: &Path) -> Result<BTreeMap<String, f64>, ExportError> {
    if !path.is_file() {
        return Ok(BTreeMap::new());
    }
    let scores_error = |reason: String| ExportError::Scores {
        path: path.to_path_buf(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|e| scores_error(e.to_string()))?;
    let scores: Scores = serde_json::from_str(&text).map_err(|e| scores_error(e.to_string()))?;
    Ok(BTreeMap::from([
        ("miou_base".to_string(), scores.miou_base),
        ("miou_novel".to_string(), scores.miou_novel),
        ("miou".to_string(), scores.miou),
        ("accuracy".to_string(), scores.accuracy),
    ]))
}

/// Writes the latest checkpoint of the base-training run at `run` as the bundle directory
/// `out` (atomically; `out` must not exist) and returns its manifest.
pub fn export_run(
    run: &Path,
    out: &Path,
    options: &ExportOptions,
) -> Result<Manifest, ExportError> {
    let saved = SavedRun::load(run, &inference_device())?;
    let record = saved.dir.path("fewshot.toml");
    let fewshot: Option<FewShotRecord> = if record.is_file() {
        Some(read_toml(&record)?)
    } else {
        None
    };
    let sensor = SensorConfig::load(options.sensor.as_ref().unwrap_or(&saved.config.data.sensor))?;
    let id = options.id.clone().unwrap_or_else(|| {
        run.file_name().map_or_else(
            || "bundle".to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    });
    let meta = BundleMeta {
        id,
        version: options.version,
        sensor,
        normalization: saved.stats.normalization,
        classes: saved.classes,
        training: TrainingInfo {
            method: fewshot
                .as_ref()
                .map_or_else(|| "base".to_string(), |f| f.method.clone()),
            shots: fewshot
                .as_ref()
                .map_or(0, |f| u32::try_from(f.shots).unwrap_or(u32::MAX)),
            seed: fewshot.as_ref().map_or(saved.config.seed, |f| f.seed),
            run: format!("{} (epoch {})", run.display(), saved.state.epochs_done),
            metrics: run_metrics(&saved.dir.path("eval.json"))?,
            shot_labels: fewshot.as_ref().map(|f| f.config.shot_labels),
        },
        layout: fewshot
            .as_ref()
            .and_then(|f| f.backbone_layout)
            .unwrap_or(TailLayout::CURRENT),
    };
    let built = build_bundle(&saved.model, &saved.model_config, meta, options.kind)?;
    write_bundle_dir(out, &built.files)?;
    Ok(built.manifest)
}
