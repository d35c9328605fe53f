//! Checkpoints of a run directory ([`RunDir`]): the model and optimiser state loaded back,
//! and a whole saved run ([`SavedRun`]: its config, model shape, class table, data statistics
//! and latest weights) as `finetune`, `eval` and `export` read it.

use std::path::Path;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device};

use lidarseg_runtime::classes::table::{ChannelRole, ClassTable};

use super::config::TrainConfig;
use super::dir::{CheckpointError, DataStats, RunDir, RunState, file_error, read_toml};
use crate::model::{Head, ModelConfig, SegmentationModel};

/// Loads model weights from the checkpoint file `path` into a fresh model of `config` with
/// `classes` outputs per head in `heads`.
pub fn load_model(
    path: &Path,
    config: &ModelConfig,
    heads: &[usize],
    device: &Device,
) -> Result<SegmentationModel, CheckpointError> {
    let record_error = |reason: String| CheckpointError::Record {
        path: path.to_path_buf(),
        reason,
    };
    let (&first, rest) = heads
        .split_first()
        .ok_or_else(|| record_error("a model needs at least one head".to_string()))?;
    let mut model =
        SegmentationModel::new(config, first, device).map_err(|e| record_error(e.to_string()))?;
    for &classes in rest {
        let head = Head::new(config.feature_channels(), classes, device)
            .map_err(|e| record_error(e.to_string()))?;
        model
            .push_head(head)
            .map_err(|e| record_error(e.to_string()))?;
    }
    let bytes = std::fs::read(path).map_err(|e| file_error(path, e))?;
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| record_error(format!("{e:?}")))?;
    model
        .try_load_record(record)
        .map_err(|e| record_error(format!("{e:?}")))
}

/// The heads of a model with output channels `classes`: one head for background + base, and
/// a second one for the novel classes where the table has them (a few-shot run's model).
pub fn head_sizes(classes: &ClassTable) -> Vec<usize> {
    let novel = classes.channels_with(ChannelRole::Novel).len();
    if novel == 0 {
        vec![classes.len()]
    } else {
        vec![classes.len() - novel, novel]
    }
}

/// A finished (or interrupted) run as its directory holds it: the config, model shape,
/// class table and data statistics it was trained with, and its latest checkpoint loaded.
pub struct SavedRun {
    /// The run directory.
    pub dir: RunDir,
    /// The training config.
    pub config: TrainConfig,
    /// The network's shape.
    pub model_config: ModelConfig,
    /// The model's output channels.
    pub classes: ClassTable,
    /// Normalisation and class weights of the training data.
    pub stats: DataStats,
    /// Where the run stands.
    pub state: RunState,
    /// The latest checkpoint's weights.
    pub model: SegmentationModel,
}

impl SavedRun {
    /// Reads the run at `root` and loads its latest checkpoint onto `device`.
    pub fn load(root: &Path, device: &Device) -> Result<Self, CheckpointError> {
        let dir = RunDir::open(root)?;
        let config: TrainConfig = read_toml(&dir.path("config.toml"))?;
        let model_config: ModelConfig = read_toml(&dir.path("model.toml"))?;
        let classes: ClassTable = read_toml(&dir.path("classes.toml"))?;
        let stats: DataStats = read_toml(&dir.path("data_stats.toml"))?;
        let state = dir.state()?;
        let model = load_model(
            &dir.path(&state.model),
            &model_config,
            &head_sizes(&classes),
            device,
        )?;
        Ok(Self {
            dir,
            config,
            model_config,
            classes,
            stats,
            state,
            model,
        })
    }
}

/// Loads optimiser state from `path` into `optim`.
pub fn load_optimizer(
    path: &Path,
    optim: ModuleOptimizer,
) -> Result<ModuleOptimizer, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| file_error(path, e))?;
    optim
        .from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| CheckpointError::Record {
            path: path.to_path_buf(),
            reason: format!("{e:?}"),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::optim::{GradientsParams, SgdConfig};
    use burn::tensor::{Distribution, Tensor, Tolerance};

    /// A model trained on an autodiff device (so BatchNorm running statistics move), saved and
    /// reloaded on the inference device, computes what the trained model computes in
    /// inference mode.
    #[test]
    fn saved_checkpoint_reproduces_the_trained_model() {
        let train = Device::flex().autodiff();
        let mut model = SegmentationModel::new(&ModelConfig::tiny(), 16, &train).unwrap();
        let mut optim = SgdConfig::new().init();
        for _ in 0..3 {
            let x = Tensor::<4>::random([2, 5, 16, 64], Distribution::Normal(0.5, 2.0), &train);
            let loss = model.forward(x).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(0.05, model, grads);
        }
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::create(dir.path()).unwrap();
        let state = run.save(&model, &optim, 1, 3).unwrap();
        let infer = Device::flex();
        let loaded =
            load_model(&run.path(&state.model), &ModelConfig::tiny(), &[16], &infer).unwrap();
        let x = Tensor::<4>::random([1, 5, 16, 64], Distribution::Normal(0.5, 2.0), &infer);
        let want = model.valid().forward(x.clone()).into_data();
        loaded
            .forward(x)
            .into_data()
            .assert_approx_eq::<f32>(&want, Tolerance::absolute(1e-6));
    }
}
