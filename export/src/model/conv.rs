//! Convolution forward that trains fast on burn-flex 0.22.
//!
//! burn 0.22's default convolution backward (which the flex backend uses) computes the weight
//! gradient as a convolution whose kernel is the whole `H x W` output gradient and the input
//! gradient as a transposed convolution; on the CPU that is 5-35x slower than the forward
//! (measured: a 1x1 16->16 conv at 64 x 256, forward 0.45 ms, backward 30 ms). Written as
//! im2col (pad, one shifted slice per kernel tap, concat) and one matrix product, the backward
//! is a matrix product plus slice scatters instead: 3x3 16->16 backward 80 ms -> 21 ms, 1x1
//! 30 ms -> 0.8 ms.
//!
//! [`conv_forward`] takes that path on autodiff devices (training) and burn's own `conv2d`
//! otherwise (inference); both compute the same function of the same `Conv2d` parameters, so
//! records, the ONNX export and the runtime are unaffected.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::Tensor;
use burn::tensor::ops::PadMode;

/// `conv.forward(x)`, through im2col + matmul when `x` is on an autodiff device.
///
/// The im2col path covers what this model uses: stride 1 with symmetric explicit (or no)
/// padding and any dilation, and the non-overlapping strided "patchify" convolution (kernel =
/// stride, no padding). Anything else (groups, other strides, `Same` padding) uses burn's
/// convolution.
pub fn conv_forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    if !x.is_autodiff() || conv.groups != 1 {
        return conv.forward(x);
    }
    let padding = match conv.padding {
        PaddingConfig2d::Valid => [0, 0],
        PaddingConfig2d::Explicit(top, left, bottom, right) if top == bottom && left == right => {
            [top, left]
        }
        _ => return conv.forward(x),
    };
    let patchify = conv.stride == conv.kernel_size && padding == [0, 0] && conv.dilation == [1, 1];
    if conv.stride == [1, 1] {
        im2col_conv(conv, x, padding)
    } else if patchify {
        patchify_conv(conv, x)
    } else {
        conv.forward(x)
    }
}

/// Weight `[Cout, Cin, kh, kw]` as a `[1, Cout, kh*kw*Cin]` matrix whose columns are ordered
/// (tap row, tap column, input channel), the order of the im2col rows below.
fn weight_matrix(conv: &Conv2d) -> Tensor<3> {
    let [cout, cin, kh, kw] = conv.weight.dims();
    conv.weight
        .val()
        .permute([0, 2, 3, 1])
        .reshape([1, cout, kh * kw * cin])
}

/// `[1, Cout, K] x [B, K, P] (+ bias)` reshaped to `[B, Cout, ho, wo]`.
fn project(conv: &Conv2d, cols: Tensor<3>, b: usize, ho: usize, wo: usize) -> Tensor<4> {
    let weight = weight_matrix(conv);
    let [_, cout, _] = weight.dims();
    let mut y = weight.matmul(cols);
    if let Some(bias) = &conv.bias {
        y = y + bias.val().reshape([1, cout, 1]);
    }
    y.reshape([b, cout, ho, wo])
}

/// Stride-1 convolution as pad + shifted slices + concat + matmul.
fn im2col_conv(conv: &Conv2d, x: Tensor<4>, padding: [usize; 2]) -> Tensor<4> {
    let [b, cin, h, w] = x.dims();
    let [kh, kw] = conv.kernel_size;
    let [dh, dw] = conv.dilation;
    let [ph, pw] = padding;
    let ho = (h + 2 * ph).saturating_sub(dh * (kh - 1));
    let wo = (w + 2 * pw).saturating_sub(dw * (kw - 1));
    if kh * kw == 1 {
        return project(conv, x.reshape([b, cin, h * w]), b, h, w);
    }
    let padded = if ph + pw > 0 {
        x.pad((pw, pw, ph, ph), PadMode::Constant(0.0))
    } else {
        x
    };
    let mut taps = Vec::with_capacity(kh * kw);
    for i in 0..kh {
        for j in 0..kw {
            taps.push(padded.clone().slice([
                0..b,
                0..cin,
                i * dh..i * dh + ho,
                j * dw..j * dw + wo,
            ]));
        }
    }
    let cols = Tensor::cat(taps, 1).reshape([b, kh * kw * cin, ho * wo]);
    project(conv, cols, b, ho, wo)
}

/// Kernel = stride, no padding: space-to-depth (a reshape and a permute) + matmul.
fn patchify_conv(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [b, cin, h, w] = x.dims();
    let [sh, sw] = conv.stride;
    let (ho, wo) = (h / sh, w / sw);
    // Drop a remainder as the convolution would.
    let x = if ho * sh != h || wo * sw != w {
        x.slice([0..b, 0..cin, 0..ho * sh, 0..wo * sw])
    } else {
        x
    };
    let cols = x
        .reshape([b, cin, ho, sh, wo, sw])
        .permute([0, 3, 5, 1, 2, 4])
        .reshape([b, sh * sw * cin, ho * wo]);
    project(conv, cols, b, ho, wo)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::blocks::ConvSpec;
    use burn::tensor::{Device, Distribution, Tolerance};

    /// The im2col path equals burn's convolution in value and in all three gradients.
    #[test]
    fn im2col_matches_burn_conv_and_its_gradients() {
        let d = Device::flex().autodiff();
        let specs = [
            ConvSpec::POINT,
            ConvSpec::K3,
            ConvSpec::K3_D2,
            ConvSpec::K2_D2,
            ConvSpec::patchify([1, 2]),
            ConvSpec::patchify([2, 2]),
        ];
        for spec in specs {
            let conv = spec.init(3, 4, &d);
            let x = Tensor::<4>::random([2, 3, 8, 12], Distribution::Default, &d).require_grad();
            let probe =
                Tensor::<4>::random(conv.forward(x.clone()).dims(), Distribution::Default, &d);
            let ours = conv_forward(&conv, x.clone());
            let theirs = conv.forward(x.clone());
            ours.clone().inner().into_data().assert_approx_eq::<f32>(
                &theirs.clone().inner().into_data(),
                Tolerance::absolute(1e-5),
            );
            let g_ours = (ours * probe.clone()).sum().backward();
            let g_theirs = (theirs * probe).sum().backward();
            let pairs = [
                (x.grad(&g_ours), x.grad(&g_theirs)),
                (
                    conv.weight.val().grad(&g_ours),
                    conv.weight.val().grad(&g_theirs),
                ),
            ];
            for (a, b) in pairs {
                a.unwrap()
                    .into_data()
                    .assert_approx_eq::<f32>(&b.unwrap().into_data(), Tolerance::absolute(1e-4));
            }
            let bias = conv.bias.as_ref().unwrap().val();
            bias.grad(&g_ours)
                .unwrap()
                .into_data()
                .assert_approx_eq::<f32>(
                    &bias.grad(&g_theirs).unwrap().into_data(),
                    Tolerance::absolute(1e-4),
                );
        }
    }
}
