//! A model bundle's networks, run by tract as the runtime runs them, as a
//! [`PixelClassifier`]: so a bundle (the shipped default one, one a user was given) is scored,
//! perturbed and asked for predictions with the same commands as a training run.

use std::path::Path;
use std::sync::Arc;

use tract_onnx::prelude::{TValue, Tensor};

use lidarseg_runtime::bundle::manifest::Manifest;
use lidarseg_runtime::engine::load::{OpenError, open_full};
use lidarseg_runtime::engine::network::Network;
use lidarseg_runtime::engine::segmenter::argmax_channels;

use super::PixelClassifier;

/// A full bundle's backbone and head on one thread.
#[derive(Debug)]
pub struct BundleClassifier {
    backbone: Network,
    head: Network,
}

impl BundleClassifier {
    /// Verifies and loads the full bundle at `dir`; returns it with its manifest (sensor,
    /// normalisation, class table).
    pub fn open(dir: &Path) -> Result<(Self, Manifest), OpenError> {
        let bundle = open_full(dir, 1)?;
        Ok((
            Self {
                backbone: bundle.backbone,
                head: bundle.head,
            },
            bundle.manifest,
        ))
    }
}

impl PixelClassifier for BundleClassifier {
    fn classify(
        &mut self,
        input: &[f32],
        height: usize,
        width: usize,
        out: &mut [u8],
    ) -> Result<(), String> {
        let shape = self.backbone.input_shape().to_vec();
        let tensor = Tensor::from_shape(&shape, input).map_err(|e| {
            format!("a {height} x {width} image does not fit the bundle's input {shape:?}: {e}")
        })?;
        let features = self
            .backbone
            .run(TValue::from_const(Arc::new(tensor)))
            .map_err(|e| e.to_string())?;
        let logits = self.head.run(features).map_err(|e| e.to_string())?;
        let view = logits
            .try_as_plain_ram()
            .map_err(|e| format!("logits: {e}"))?;
        let values = view.as_slice::<f32>().map_err(|e| format!("logits: {e}"))?;
        argmax_channels(values, height * width, out);
        Ok(())
    }
}
