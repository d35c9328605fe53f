//! Host batches to device tensors: inputs `[B, 5, H, W]` and loss targets with their
//! validity mask (ignored labels and empty pixels are invalid).

use burn::tensor::{Device, Int, Tensor, TensorData};

use lidarseg_runtime::classes::table::IGNORE_TARGET;
use lidarseg_runtime::projection::CHANNELS;

use crate::dataset::loader::Batch;
use crate::loss::Target;

/// The batch's input tensor.
pub fn input_tensor(batch: &Batch, device: &Device) -> Tensor<4> {
    Tensor::from_data(
        TensorData::new(
            batch.inputs.clone(),
            [batch.size, CHANNELS, batch.height, batch.width],
        ),
        device,
    )
}

/// The batch's targets; [`IGNORE_TARGET`] pixels are masked out.
pub fn target(batch: &Batch, device: &Device) -> Target {
    let labels: Vec<i64> = batch.targets.iter().map(|&t| i64::from(t)).collect();
    let labels = Tensor::<3, Int>::from_data(
        TensorData::new(labels, [batch.size, batch.height, batch.width]),
        device,
    );
    Target::from_labels(labels, i64::from(IGNORE_TARGET))
}
