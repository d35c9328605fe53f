//! Per-pixel predictions of a burn model as a [`PixelClassifier`], for evaluation during and
//! after training.

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};

use lidarseg_runtime::projection::CHANNELS;

use super::PixelClassifier;
use crate::model::SegmentationModel;

/// A burn model in inference mode as a [`PixelClassifier`].
pub struct BurnClassifier {
    model: SegmentationModel,
    device: Device,
}

impl BurnClassifier {
    /// Wraps `model`, switched to inference mode, on `device`.
    pub fn new(model: SegmentationModel, device: Device) -> Self {
        Self {
            model: model.valid(),
            device,
        }
    }
}

impl PixelClassifier for BurnClassifier {
    fn classify(
        &mut self,
        input: &[f32],
        height: usize,
        width: usize,
        out: &mut [u8],
    ) -> Result<(), String> {
        let x = Tensor::<4>::from_data(
            TensorData::new(input.to_vec(), [1, CHANNELS, height, width]),
            &self.device,
        );
        let channels = self
            .model
            .forward(x)
            .argmax(1)
            .try_into_vec_as::<i64>()
            .map_err(|e| format!("reading predictions back: {e:?}"))?;
        for (o, c) in out.iter_mut().zip(channels) {
            *o = u8::try_from(c).map_err(|_| format!("channel {c} does not fit a byte"))?;
        }
        Ok(())
    }
}
