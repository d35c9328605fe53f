//! Why training stopped: the one error of base training, which few-shot adaptation wraps for
//! the failures it shares with it.

use crate::dataset::normalization::NormalizationError;
use crate::dataset::sample::SampleError;
use crate::eval::EvalError;
use crate::loss::LossError;
use crate::run::dir::CheckpointError;
use crate::run::prepare::PrepareError;
use crate::stats::StatsError;

use super::replicas::ReplicaError;

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The config, the sensor or the dataset could not be loaded, or do not fit together.
    #[error(transparent)]
    Prepare(#[from] PrepareError),
    /// A sample could not be made.
    #[error(transparent)]
    Sample(#[from] SampleError),
    /// Channel statistics could not be computed.
    #[error(transparent)]
    Normalization(#[from] NormalizationError),
    /// Class frequencies could not be counted.
    #[error(transparent)]
    Stats(#[from] StatsError),
    /// The loss could not be computed.
    #[error(transparent)]
    Loss(#[from] LossError),
    /// The run directory could not be used.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// Evaluation failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// A data-parallel step failed.
    #[error(transparent)]
    Replica(#[from] ReplicaError),
    /// The config does not fit the data or the sensor.
    #[error("{0}")]
    Mismatch(String),
    /// The loss became NaN or infinite.
    #[error("epoch {epoch}, step {step}: the loss is {loss}; lower optim.lr or check the data")]
    Diverged {
        /// Epoch.
        epoch: usize,
        /// Step within the run.
        step: usize,
        /// The loss value.
        loss: f32,
    },
}
