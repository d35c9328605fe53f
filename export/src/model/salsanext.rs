//! The SalsaNext-family network, split where the model bundle splits it:
//! [`Backbone`] (`[B, 5, H, W]` -> features `[B, C, H, W]`, `backbone.onnx`) and 1x1-conv
//! [`Head`]s (`[B, C, H, W]` -> logits `[B, K, H, W]`, `head.onnx`). [`SegmentationModel`]
//! holds one backbone and a list of heads whose logits it concatenates along channels: the base
//! model has one head of background + 15 base classes; few-shot adaptation appends a novel head
//! of 4 and serves `[background, 15 base, 4 novel]`.

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor};

use super::blocks::{ConvSpec, ConvUnit, ResBlock, ResContextBlock, UpBlock, upsample_nearest};
use super::config::{ModelConfig, ModelConfigError};
use super::conv::conv_forward;

/// Errors building or running the network on given shapes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ModelError {
    /// The model config was refused.
    #[error(transparent)]
    Config(#[from] ModelConfigError),
    /// An input tensor has the wrong shape.
    #[error("{what}: expected {expected}, got {got:?}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The expected shape, in words.
        expected: String,
        /// The shape received.
        got: Vec<usize>,
    },
    /// A head was asked to produce no classes.
    #[error("a head needs at least one class")]
    EmptyHead,
    /// The model is not one a novel head can be added to.
    #[error("not a base model with a background channel: {0}")]
    NotABaseModel(&'static str),
}

/// Full-resolution tail, present when the stem is strided: nearest upsampling by the stem
/// stride, concatenation with the raw input, `1x1 conv -> LeakyReLU -> BN`. The raw input gives
/// each full-resolution pixel its own range/xyz/remission back, so neighbouring columns that
/// shared one low-resolution feature can still be told apart at object boundaries.
#[derive(Module, Debug)]
pub struct Tail {
    /// The 1x1 fusion unit.
    pub fuse: ConvUnit,
    /// Upsampling factor, `[rows, cols]` (= the stem stride).
    pub factor: [usize; 2],
}

/// The backbone: context blocks, residual encoder, pixel-shuffle decoder, optional tail.
#[derive(Module, Debug)]
pub struct Backbone {
    /// Context (stem) blocks; the first carries the stem stride.
    pub context: Vec<ResContextBlock>,
    /// Encoder blocks; all but the last pool.
    pub encoder: Vec<ResBlock>,
    /// Up blocks, deepest first.
    pub decoder: Vec<UpBlock>,
    /// Full-resolution tail when the stem is strided.
    pub tail: Option<Tail>,
    /// Channels of the input.
    pub in_channels: usize,
    /// Channels of the output features.
    pub out_channels: usize,
    /// `[rows, cols]` that input sizes must be divisible by.
    pub downsampling: [usize; 2],
}

impl Backbone {
    /// Every convolution unit with the name of its layer (`context0.shortcut`,
    /// `encoder1.conv_b`, ..., `tail.fuse`), the names the ONNX writer gives them.
    pub fn units_mut(&mut self) -> Vec<(String, &mut ConvUnit)> {
        let mut units = Vec::new();
        for (i, b) in self.context.iter_mut().enumerate() {
            for (name, unit) in [
                ("shortcut", &mut b.shortcut),
                ("conv_a", &mut b.conv_a),
                ("conv_b", &mut b.conv_b),
            ] {
                units.push((format!("context{i}.{name}"), unit));
            }
        }
        for (i, b) in self.encoder.iter_mut().enumerate() {
            for (name, unit) in [
                ("shortcut", &mut b.shortcut),
                ("conv_a", &mut b.conv_a),
                ("conv_b", &mut b.conv_b),
                ("conv_c", &mut b.conv_c),
                ("fuse", &mut b.fuse),
            ] {
                units.push((format!("encoder{i}.{name}"), unit));
            }
        }
        for (i, b) in self.decoder.iter_mut().enumerate() {
            for (name, unit) in [
                ("conv_a", &mut b.conv_a),
                ("conv_b", &mut b.conv_b),
                ("conv_c", &mut b.conv_c),
                ("fuse", &mut b.fuse),
            ] {
                units.push((format!("decoder{i}.{name}"), unit));
            }
        }
        if let Some(tail) = &mut self.tail {
            units.push(("tail.fuse".to_string(), &mut tail.fuse));
        }
        units
    }

    /// Makes every BatchNorm normalise with its running statistics, and keep them, even where
    /// the backbone trains (its scale and shift still learn): for fine-tuning on batches too
    /// small to estimate statistics from.
    pub fn keep_batch_norm_statistics(&mut self) {
        for (_, unit) in self.units_mut() {
            if let Some(bn) = &mut unit.bn {
                bn.training = bn.training.clone().with_value(false);
            }
        }
    }

    /// Builds a freshly initialised backbone after validating `config`.
    pub fn new(config: &ModelConfig, device: &Device) -> Result<Self, ModelConfigError> {
        config.validate()?;
        let cw = config.context_width;
        let context = (0..config.context_blocks)
            .map(|i| {
                let (cin, stride) = if i == 0 {
                    (config.in_channels, config.stem_stride)
                } else {
                    (cw, [1, 1])
                };
                ResContextBlock::new(cin, cw, stride, device)
            })
            .collect();

        let pooled = config.pooled_blocks();
        let mut encoder = Vec::with_capacity(config.encoder_widths.len());
        let mut cin = cw;
        for (i, &w) in config.encoder_widths.iter().enumerate() {
            // SalsaNext: no dropout in the first encoder block, dropout in all the others.
            let dropout = (i > 0).then_some(config.dropout);
            encoder.push(ResBlock::new(cin, w, dropout, i < pooled, device));
            cin = w;
        }

        let mut decoder = Vec::with_capacity(config.decoder_widths.len());
        for (i, &w) in config.decoder_widths.iter().enumerate() {
            let skip = config.encoder_widths[pooled - 1 - i];
            // SalsaNext: dropout in all up blocks but the last.
            let dropout = (i + 1 < config.decoder_widths.len()).then_some(config.dropout);
            decoder.push(UpBlock::new(cin, skip, w, dropout, device));
            cin = w;
        }

        let tail = config.has_tail().then(|| Tail {
            fuse: ConvUnit::new(
                ConvSpec::POINT,
                cin + config.in_channels,
                config.tail_width,
                true,
                device,
            ),
            factor: config.stem_stride,
        });

        Ok(Self {
            context,
            encoder,
            decoder,
            tail,
            in_channels: config.in_channels,
            out_channels: config.feature_channels(),
            downsampling: config.downsampling(),
        })
    }

    /// Checks that `x` is `[B, in_channels, H, W]` with H and W divisible by the downsampling.
    pub fn check_input(&self, dims: [usize; 4]) -> Result<(), ModelError> {
        let [b, c, h, w] = dims;
        let [dh, dw] = self.downsampling;
        if b == 0
            || c != self.in_channels
            || h == 0
            || w == 0
            || !h.is_multiple_of(dh)
            || !w.is_multiple_of(dw)
        {
            return Err(ModelError::Shape {
                what: "backbone input",
                expected: format!(
                    "[B >= 1, {}, H, W] with H a multiple of {dh} and W a multiple of {dw}",
                    self.in_channels
                ),
                got: dims.to_vec(),
            });
        }
        Ok(())
    }

    /// Features `[B, C, H, W]` of a `[B, in_channels, H, W]` input. Panics (inside burn) on a
    /// wrong shape; call [`check_input`](Self::check_input) first for a typed error.
    pub fn forward(&self, input: Tensor<4>) -> Tensor<4> {
        let mut x = input.clone();
        for block in &self.context {
            x = block.forward(x);
        }
        let mut skips = Vec::with_capacity(self.encoder.len());
        for block in &self.encoder {
            let (out, skip) = block.forward(x);
            skips.push(skip);
            x = out;
        }
        // The last encoder block is unpooled; its skip is not used.
        skips.pop();
        for block in &self.decoder {
            // Validation guarantees one skip per up block.
            let Some(skip) = skips.pop() else { break };
            x = block.forward(x, skip);
        }
        if let Some(tail) = &self.tail {
            let up = upsample_nearest(x, tail.factor);
            x = tail.fuse.forward(Tensor::cat(vec![up, input], 1));
        }
        x
    }
}

/// A classification head: one 1x1 convolution with bias, features -> logits.
#[derive(Module, Debug)]
pub struct Head {
    /// The 1x1 convolution, weight `[K, C, 1, 1]`, bias `[K]`.
    pub conv: Conv2d,
}

impl Head {
    /// A freshly initialised head of `classes` outputs over `features` channels.
    pub fn new(features: usize, classes: usize, device: &Device) -> Result<Self, ModelError> {
        if classes == 0 {
            return Err(ModelError::EmptyHead);
        }
        Ok(Self {
            conv: ConvSpec::POINT.init(features, classes, device),
        })
    }

    /// Number of classes (output channels).
    pub fn classes(&self) -> usize {
        self.conv.weight.dims()[0]
    }

    /// Number of input feature channels.
    pub fn features(&self) -> usize {
        self.conv.weight.dims()[1]
    }

    /// Logits `[B, K, H, W]` of features `[B, C, H, W]`.
    pub fn forward(&self, features: Tensor<4>) -> Tensor<4> {
        conv_forward(&self.conv, features)
    }
}

/// Backbone plus heads; logits are the heads' outputs concatenated along channels in order.
#[derive(Module, Debug)]
pub struct SegmentationModel {
    /// Shared feature extractor.
    pub backbone: Backbone,
    /// Heads, in class order (base head first).
    pub heads: Vec<Head>,
}

impl SegmentationModel {
    /// A freshly initialised model with one head of `base_classes` outputs.
    pub fn new(
        config: &ModelConfig,
        base_classes: usize,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let backbone = Backbone::new(config, device)?;
        let head = Head::new(backbone.out_channels, base_classes, device)?;
        Ok(Self {
            backbone,
            heads: vec![head],
        })
    }

    /// Appends a head (e.g. the novel head of few-shot adaptation); its classes follow the
    /// existing ones in the logits.
    pub fn push_head(&mut self, head: Head) -> Result<(), ModelError> {
        if head.features() != self.backbone.out_channels {
            return Err(ModelError::Shape {
                what: "head weight",
                expected: format!("{} input features", self.backbone.out_channels),
                got: head.conv.weight.dims().to_vec(),
            });
        }
        self.heads.push(head);
        Ok(())
    }

    /// Total number of classes over all heads.
    pub fn classes(&self) -> usize {
        self.heads.iter().map(Head::classes).sum()
    }

    /// Features of the backbone (what `backbone.onnx` computes).
    pub fn backbone_forward(&self, input: Tensor<4>) -> Tensor<4> {
        self.backbone.forward(input)
    }

    /// Logits of all heads over given features, concatenated along channels (what `head.onnx`
    /// computes).
    pub fn head_forward(&self, features: Tensor<4>) -> Tensor<4> {
        match self.heads.as_slice() {
            [single] => single.forward(features),
            heads => Tensor::cat(
                heads.iter().map(|h| h.forward(features.clone())).collect(),
                1,
            ),
        }
    }

    /// Logits `[B, K, H, W]` of an input `[B, in_channels, H, W]`.
    pub fn forward(&self, input: Tensor<4>) -> Tensor<4> {
        self.head_forward(self.backbone_forward(input))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, Tolerance};

    #[test]
    fn forward_shapes_default_and_tiny() {
        let d = Device::flex();
        for (config, (h, w)) in [
            (ModelConfig::small(), (32, 128)),
            (ModelConfig::tiny(), (16, 64)),
        ] {
            let model = SegmentationModel::new(&config, 16, &d).unwrap();
            let x = Tensor::<4>::random([2, 5, h, w], Distribution::Default, &d);
            model.backbone.check_input(x.dims()).unwrap();
            let f = model.backbone_forward(x.clone());
            assert_eq!(f.dims(), [2, config.feature_channels(), h, w]);
            assert_eq!(model.forward(x).dims(), [2, 16, h, w]);
        }
        let paper = SegmentationModel::new(&ModelConfig::paper(), 16, &d).unwrap();
        let x = Tensor::<4>::random([1, 5, 16, 32], Distribution::Default, &d);
        assert_eq!(paper.forward(x).dims(), [1, 16, 16, 32]);
    }

    #[test]
    fn split_equals_joined_and_heads_concatenate() {
        let d = Device::flex();
        let mut model = SegmentationModel::new(&ModelConfig::tiny(), 16, &d).unwrap();
        model.push_head(Head::new(6, 4, &d).unwrap()).unwrap();
        assert_eq!(model.classes(), 20);
        // Inference mode: no dropout, BN on running statistics; the device has no autodiff
        // either way.
        let model = model.valid();
        let x = Tensor::<4>::random([1, 5, 16, 64], Distribution::Default, &d);
        let joined = model.forward(x.clone());
        let features = model.backbone_forward(x);
        let split = model.head_forward(features.clone());
        assert_eq!(joined.dims(), [1, 20, 16, 64]);
        joined
            .clone()
            .into_data()
            .assert_approx_eq::<f32>(&split.into_data(), Tolerance::absolute(1e-6));
        // The first 16 channels are the base head alone.
        let base = model.heads[0].forward(features);
        joined
            .narrow(1, 0, 16)
            .into_data()
            .assert_approx_eq::<f32>(&base.into_data(), Tolerance::absolute(1e-6));
    }

    /// One SGD step (momentum 0.9 without dampening, as PyTorch; weight decay 1e-4) on an
    /// autodiff device changes the parameters and keeps them finite.
    #[test]
    fn sgd_step_trains() {
        use burn::optim::decay::WeightDecayConfig;
        use burn::optim::momentum::MomentumConfig;
        use burn::optim::{GradientsParams, SgdConfig};
        let d = Device::flex().autodiff();
        let model = SegmentationModel::new(&ModelConfig::tiny(), 16, &d).unwrap();
        let before = model.heads[0].conv.weight.val().inner();
        let mut optim = SgdConfig::new()
            .with_momentum(Some(
                MomentumConfig::new().with_momentum(0.9).with_dampening(0.0),
            ))
            .with_weight_decay(Some(WeightDecayConfig::new(1e-4)))
            .init();
        let x = Tensor::<4>::random([2, 5, 16, 64], Distribution::Default, &d);
        let loss = model.forward(x).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        let model = optim.step(0.01, model, grads);
        let after = model.heads[0].conv.weight.val().inner();
        let change: f32 = (after.clone() - before).abs().sum().into_scalar();
        assert!(change > 0.0);
        assert!(!after.contains_nan().into_scalar::<bool>());
    }

    #[test]
    fn wrong_shapes_are_typed_errors() {
        let d = Device::flex();
        let mut model = SegmentationModel::new(&ModelConfig::tiny(), 16, &d).unwrap();
        assert!(model.backbone.check_input([1, 5, 16, 60]).is_err());
        assert!(model.backbone.check_input([1, 4, 16, 64]).is_err());
        assert!(model.push_head(Head::new(5, 4, &d).unwrap()).is_err());
        assert_eq!(Head::new(6, 0, &d).unwrap_err(), ModelError::EmptyHead);
    }

    #[test]
    fn record_round_trip_keeps_outputs() {
        let d = Device::flex();
        let model = SegmentationModel::new(&ModelConfig::tiny(), 16, &d)
            .unwrap()
            .valid();
        let x = Tensor::<4>::random([1, 5, 16, 64], Distribution::Default, &d);
        let want = model.forward(x.clone());
        let bytes = model.clone().into_record().into_bytes().unwrap();
        let fresh = SegmentationModel::new(&ModelConfig::tiny(), 16, &d)
            .unwrap()
            .valid();
        let record = burn::store::ModuleRecord::from_bytes(bytes).unwrap();
        let loaded = fresh.try_load_record(record).unwrap();
        loaded
            .forward(x)
            .into_data()
            .assert_approx_eq::<f32>(&want.into_data(), Tolerance::absolute(1e-6));
    }
}
