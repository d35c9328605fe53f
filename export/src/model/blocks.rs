//! SalsaNext's building blocks: context block, residual encoder block, pixel-shuffle up block.
//!
//! Every operator is one the ONNX writer and tract support: Conv (with dilation and stride),
//! BatchNormalization, LeakyRelu, AveragePool (count_include_pad = 1), DepthToSpace (CRD),
//! Concat, Add; dropout is the identity at inference.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{AvgPool2d, AvgPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::leaky_relu;
use burn::tensor::{Device, Tensor};

use super::conv::conv_forward;
use super::dropout::Dropout2d;

/// Negative slope of every LeakyReLU (PyTorch's default, which SalsaNext uses).
pub const LEAKY_RELU_SLOPE: f64 = 0.01;
/// BatchNorm epsilon (PyTorch's default); the ONNX writer must use the same value.
pub const BN_EPSILON: f64 = 1e-5;
/// BatchNorm running-statistics momentum (PyTorch's default).
pub const BN_MOMENTUM: f64 = 0.1;

/// Geometry of one convolution: kernel, dilation, symmetric padding and stride, `[rows, cols]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    /// Kernel size.
    pub kernel: [usize; 2],
    /// Dilation.
    pub dilation: [usize; 2],
    /// Zero padding on each side.
    pub padding: [usize; 2],
    /// Stride.
    pub stride: [usize; 2],
}

impl ConvSpec {
    /// 1x1, no padding, stride 1.
    pub const POINT: Self = Self::square(1, 1, 0);
    /// 3x3, padding 1.
    pub const K3: Self = Self::square(3, 1, 1);
    /// 3x3, dilation 2, padding 2.
    pub const K3_D2: Self = Self::square(3, 2, 2);
    /// 2x2, dilation 2, padding 1 (keeps the size: 2 + 2*1 - 2*(2-1) - 1 + 1 = input).
    pub const K2_D2: Self = Self::square(2, 2, 1);

    /// A square kernel of size `k`, dilation `d` and padding `p`, stride 1.
    pub const fn square(k: usize, d: usize, p: usize) -> Self {
        Self {
            kernel: [k, k],
            dilation: [d, d],
            padding: [p, p],
            stride: [1, 1],
        }
    }

    /// The non-overlapping "patchify" convolution: kernel = stride, no padding.
    pub const fn patchify(stride: [usize; 2]) -> Self {
        Self {
            kernel: stride,
            dilation: [1, 1],
            padding: [0, 0],
            stride,
        }
    }

    /// A burn convolution with this geometry and a bias, initialised as PyTorch does
    /// (Kaiming-uniform, burn's default).
    pub fn init(&self, channels_in: usize, channels_out: usize, device: &Device) -> Conv2d {
        let [ph, pw] = self.padding;
        Conv2dConfig::new([channels_in, channels_out], self.kernel)
            .with_stride(self.stride)
            .with_dilation(self.dilation)
            .with_padding(PaddingConfig2d::Explicit(ph, pw, ph, pw))
            .init(device)
    }
}

/// Convolution followed by LeakyReLU (and BatchNorm when present), SalsaNext's unit.
#[derive(Module, Debug)]
pub struct ConvUnit {
    /// The convolution.
    pub conv: Conv2d,
    /// BatchNorm after the activation; absent for the context block's shortcut.
    pub bn: Option<BatchNorm>,
}

impl ConvUnit {
    /// `conv -> LeakyReLU -> BN` (or without BN when `with_bn` is false).
    pub fn new(
        spec: ConvSpec,
        channels_in: usize,
        channels_out: usize,
        with_bn: bool,
        device: &Device,
    ) -> Self {
        let bn = with_bn.then(|| {
            BatchNormConfig::new(channels_out)
                .with_epsilon(BN_EPSILON)
                .with_momentum(BN_MOMENTUM)
                .init(device)
        });
        Self {
            conv: spec.init(channels_in, channels_out, device),
            bn,
        }
    }

    /// Applies the unit.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = leaky_relu(conv_forward(&self.conv, x), LEAKY_RELU_SLOPE);
        match &self.bn {
            Some(bn) => bn.forward(x),
            None => x,
        }
    }
}

/// PyTorch `PixelShuffle(r)` = ONNX `DepthToSpace` in CRD mode:
/// `[B, C*r*r, H, W] -> reshape [B, C, r, r, H, W] -> permute [B, C, H, r, W, r] -> [B, C, H*r, W*r]`.
pub fn pixel_shuffle(x: Tensor<4>, r: usize) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let out = c / (r * r);
    x.reshape([b, out, r, r, h, w])
        .permute([0, 1, 4, 2, 5, 3])
        .reshape([b, out, h * r, w * r])
}

/// Nearest-neighbour upsampling by integer factors `[rows, cols]`: `out[i, j] = in[i / sr, j / sc]`,
/// i.e. ONNX `Resize` mode nearest, coordinate_transformation_mode asymmetric, nearest_mode floor.
/// Written as expand + reshape so its backward is a plain sum.
pub fn upsample_nearest(x: Tensor<4>, factor: [usize; 2]) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let [sr, sc] = factor;
    if sr == 1 && sc == 1 {
        return x;
    }
    x.reshape([b, c, h, 1, w, 1])
        .expand([b, c, h, sr, w, sc])
        .reshape([b, c, h * sr, w * sc])
}

/// SalsaNext `ResContextBlock`: `s = LeakyReLU(conv1x1(x))`;
/// `a = BN(LeakyReLU(conv3x3(s)))`; `b = BN(LeakyReLU(conv3x3_dil2(a)))`; output `s + b`.
/// The stem's first block uses a strided patchify shortcut instead of the 1x1 (see
/// [`ModelConfig::stem_stride`](super::ModelConfig::stem_stride)).
#[derive(Module, Debug)]
pub struct ResContextBlock {
    /// Shortcut convolution + LeakyReLU (no BN).
    pub shortcut: ConvUnit,
    /// 3x3 convolution unit.
    pub conv_a: ConvUnit,
    /// 3x3 dilation-2 convolution unit.
    pub conv_b: ConvUnit,
}

impl ResContextBlock {
    /// A context block `channels_in -> channels_out`, its shortcut strided by `stride`.
    pub fn new(
        channels_in: usize,
        channels_out: usize,
        stride: [usize; 2],
        device: &Device,
    ) -> Self {
        let shortcut_spec = if stride == [1, 1] {
            ConvSpec::POINT
        } else {
            ConvSpec::patchify(stride)
        };
        Self {
            shortcut: ConvUnit::new(shortcut_spec, channels_in, channels_out, false, device),
            conv_a: ConvUnit::new(ConvSpec::K3, channels_out, channels_out, true, device),
            conv_b: ConvUnit::new(ConvSpec::K3_D2, channels_out, channels_out, true, device),
        }
    }

    /// Applies the block.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let s = self.shortcut.forward(x);
        let a = self.conv_a.forward(s.clone());
        let b = self.conv_b.forward(a);
        s + b
    }
}

/// SalsaNext `ResBlock`: shortcut `LeakyReLU(conv1x1(x))`; `a1 = unit3x3(x)`,
/// `a2 = unit3x3_dil2(a1)`, `a3 = unit2x2_dil2(a2)`; `r = unit1x1(cat(a1, a2, a3)) + shortcut`;
/// then channel dropout and, for pooled blocks, AvgPool 3x3 stride 2 pad 1 (count_include_pad).
#[derive(Module, Debug)]
pub struct ResBlock {
    /// 1x1 shortcut + LeakyReLU (no BN, as SalsaNext).
    pub shortcut: ConvUnit,
    /// 3x3 unit.
    pub conv_a: ConvUnit,
    /// 3x3 dilation-2 unit.
    pub conv_b: ConvUnit,
    /// 2x2 dilation-2 unit.
    pub conv_c: ConvUnit,
    /// 1x1 fusion of the three branches.
    pub fuse: ConvUnit,
    /// Dropout before pooling (`None` where SalsaNext has none: the first encoder block).
    pub dropout: Option<Dropout2d>,
    /// Downsampling; `None` for the last (unpooled) encoder block.
    pub pool: Option<AvgPool2d>,
}

impl ResBlock {
    /// A residual block `channels_in -> channels_out`; `dropout` of 0 or `None` disables it.
    pub fn new(
        channels_in: usize,
        channels_out: usize,
        dropout: Option<f64>,
        pooling: bool,
        device: &Device,
    ) -> Self {
        let pool = pooling.then(|| {
            AvgPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .with_count_include_pad(true)
                .init()
        });
        Self {
            shortcut: ConvUnit::new(ConvSpec::POINT, channels_in, channels_out, false, device),
            conv_a: ConvUnit::new(ConvSpec::K3, channels_in, channels_out, true, device),
            conv_b: ConvUnit::new(ConvSpec::K3_D2, channels_out, channels_out, true, device),
            conv_c: ConvUnit::new(ConvSpec::K2_D2, channels_out, channels_out, true, device),
            fuse: ConvUnit::new(
                ConvSpec::POINT,
                3 * channels_out,
                channels_out,
                true,
                device,
            ),
            dropout: dropout.filter(|&p| p > 0.0).map(Dropout2d::new),
            pool,
        }
    }

    /// Returns `(output, skip)`: `output` is the dropped-out and pooled result (not pooled for
    /// the unpooled block), `skip` the pre-dropout, pre-pool features the decoder joins.
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let shortcut = self.shortcut.forward(x.clone());
        let a1 = self.conv_a.forward(x);
        let a2 = self.conv_b.forward(a1.clone());
        let a3 = self.conv_c.forward(a2.clone());
        let r = self.fuse.forward(Tensor::cat(vec![a1, a2, a3], 1)) + shortcut;
        let out = match &self.dropout {
            Some(d) => d.forward(r.clone()),
            None => r.clone(),
        };
        let out = match &self.pool {
            Some(p) => p.forward(out),
            None => out,
        };
        (out, r)
    }
}

/// SalsaNext `UpBlock`: `u = dropout(pixel_shuffle_x2(x))`; `v = dropout(cat(u, skip))`;
/// `e1 = unit3x3(v)`, `e2 = unit3x3_dil2(e1)`, `e3 = unit2x2_dil2(e2)`;
/// output `dropout(unit1x1(cat(e1, e2, e3)))`.
#[derive(Module, Debug)]
pub struct UpBlock {
    /// 3x3 unit on the joined input.
    pub conv_a: ConvUnit,
    /// 3x3 dilation-2 unit.
    pub conv_b: ConvUnit,
    /// 2x2 dilation-2 unit.
    pub conv_c: ConvUnit,
    /// 1x1 fusion of the three branches.
    pub fuse: ConvUnit,
    /// The three dropouts (after the shuffle, after the concat, at the output); `None` for the
    /// last up block, as in SalsaNext.
    pub dropout: Option<Dropout2d>,
}

impl UpBlock {
    /// An up block taking `channels_in` (a multiple of 4) and a skip of `skip_channels`.
    pub fn new(
        channels_in: usize,
        skip_channels: usize,
        channels_out: usize,
        dropout: Option<f64>,
        device: &Device,
    ) -> Self {
        let joined = channels_in / 4 + skip_channels;
        Self {
            conv_a: ConvUnit::new(ConvSpec::K3, joined, channels_out, true, device),
            conv_b: ConvUnit::new(ConvSpec::K3_D2, channels_out, channels_out, true, device),
            conv_c: ConvUnit::new(ConvSpec::K2_D2, channels_out, channels_out, true, device),
            fuse: ConvUnit::new(
                ConvSpec::POINT,
                3 * channels_out,
                channels_out,
                true,
                device,
            ),
            dropout: dropout.filter(|&p| p > 0.0).map(Dropout2d::new),
        }
    }

    /// Applies the block to `x` (`[B, Cin, H, W]`) and `skip` (`[B, Cs, 2H, 2W]`).
    pub fn forward(&self, x: Tensor<4>, skip: Tensor<4>) -> Tensor<4> {
        let drop = |t: Tensor<4>| match &self.dropout {
            Some(d) => d.forward(t),
            None => t,
        };
        let u = drop(pixel_shuffle(x, 2));
        let v = drop(Tensor::cat(vec![u, skip], 1));
        let e1 = self.conv_a.forward(v);
        let e2 = self.conv_b.forward(e1.clone());
        let e3 = self.conv_c.forward(e2.clone());
        drop(self.fuse.forward(Tensor::cat(vec![e1, e2, e3], 1)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};

    fn device() -> Device {
        Device::flex()
    }

    #[test]
    fn pixel_shuffle_is_depth_to_space_crd() {
        // [1, 8, 2, 3] -> [1, 2, 4, 6]; CRD: out[c, h*r+i, w*r+j] = in[c*r*r + i*r + j, h, w].
        let (c, h, w, r) = (8usize, 2usize, 3usize, 2usize);
        let data: Vec<f32> = (0..c * h * w).map(|v| v as f32).collect();
        let x = Tensor::<4>::from_data(TensorData::new(data.clone(), [1, c, h, w]), &device());
        let y = pixel_shuffle(x, r);
        assert_eq!(y.dims(), [1, 2, 4, 6]);
        let got = y.try_into_vec_as::<f32>().unwrap();
        for oc in 0..c / (r * r) {
            for oh in 0..h * r {
                for ow in 0..w * r {
                    let ic = oc * r * r + (oh % r) * r + (ow % r);
                    let want = data[(ic * h + oh / r) * w + ow / r];
                    assert_eq!(got[(oc * h * r + oh) * w * r + ow], want);
                }
            }
        }
    }

    #[test]
    fn upsample_nearest_repeats_columns() {
        let x = Tensor::<4>::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0], [1, 1, 2, 2]),
            &device(),
        );
        let y = upsample_nearest(x, [1, 2]);
        assert_eq!(y.dims(), [1, 1, 2, 4]);
        assert_eq!(
            y.try_into_vec_as::<f32>().unwrap(),
            vec![1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 4.0, 4.0]
        );
    }

    #[test]
    fn blocks_keep_or_halve_the_size() {
        let d = device();
        let x = Tensor::<4>::random([2, 5, 8, 16], Distribution::Default, &d);
        let ctx = ResContextBlock::new(5, 8, [1, 1], &d);
        let c = ctx.forward(x.clone());
        assert_eq!(c.dims(), [2, 8, 8, 16]);
        let strided = ResContextBlock::new(5, 8, [1, 2], &d);
        assert_eq!(strided.forward(x).dims(), [2, 8, 8, 8]);
        let res = ResBlock::new(8, 12, Some(0.2), true, &d);
        let (pooled, skip) = res.forward(c);
        assert_eq!(pooled.dims(), [2, 12, 4, 8]);
        assert_eq!(skip.dims(), [2, 12, 8, 16]);
        let up = UpBlock::new(12, 12, 6, Some(0.2), &d);
        assert_eq!(up.forward(pooled, skip).dims(), [2, 6, 8, 16]);
    }
}
