//! The trained SalsaNext-family model written as the bundle's two ONNX graphs:
//! `backbone` (`input [1, 5, H, W]` -> `features [1, C, H, W]`) and `head`
//! (`features` -> `logits [1, K, H, W]`), the heads' 1x1 convolutions merged into one.
//! Dropout is an identity at inference and is not written. The full-resolution tail is written
//! in one of two [`TailLayout`]s that compute the same features.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::nn::pool::AvgPool2d;
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};
use tract_onnx::pb;

use crate::model::blocks::{ConvUnit, ResBlock, ResContextBlock, UpBlock};
use crate::model::{BN_EPSILON, Backbone, Head, LEAKY_RELU_SLOPE, Tail};

use super::graph::{ConvSpec, DepthToSpaceMode, GraphBuilder, Value, Weights};

/// Name of the backbone's input tensor.
pub const INPUT: &str = "input";
/// Name of the backbone's output and the head's input.
pub const FEATURES: &str = "features";
/// Name of the head's output.
pub const LOGITS: &str = "logits";

/// Why a model could not be written as ONNX.
#[derive(Debug, thiserror::Error)]
pub enum OnnxExportError {
    /// A weight tensor could not be read back from the device.
    #[error("reading weights of {layer}: {reason}")]
    Weights {
        /// The layer.
        layer: String,
        /// Why.
        reason: String,
    },
    /// A layer uses a setting the writer does not express.
    #[error("{layer}: {reason}")]
    Unsupported {
        /// The layer.
        layer: String,
        /// What.
        reason: String,
    },
    /// Heads to merge disagree on their input features.
    #[error("the heads take {0:?} input features; they must agree")]
    HeadFeatures(Vec<usize>),
}

fn weights<const D: usize>(label: &str, t: Tensor<D>) -> Result<Weights, OnnxExportError> {
    let shape = t.dims().to_vec();
    let data = t
        .try_into_vec_as::<f32>()
        .map_err(|e| OnnxExportError::Weights {
            layer: label.to_string(),
            reason: format!("{e:?}"),
        })?;
    Ok(Weights { data, shape })
}

fn pads(label: &str, padding: &PaddingConfig2d) -> Result<[usize; 4], OnnxExportError> {
    match padding {
        PaddingConfig2d::Valid => Ok([0; 4]),
        PaddingConfig2d::Explicit(top, left, bottom, right) => Ok([*top, *left, *bottom, *right]),
        PaddingConfig2d::Same => Err(OnnxExportError::Unsupported {
            layer: label.to_string(),
            reason: "`Same` padding is not written; use explicit padding".to_string(),
        }),
    }
}

fn conv(
    g: &mut GraphBuilder,
    label: &str,
    c: &Conv2d,
    x: &Value,
) -> Result<Value, OnnxExportError> {
    if c.groups != 1 {
        return Err(OnnxExportError::Unsupported {
            layer: label.to_string(),
            reason: format!("{} groups; only 1 is written", c.groups),
        });
    }
    let w = weights(label, c.weight.val())?;
    let b = c
        .bias
        .as_ref()
        .map(|b| weights(label, b.val()))
        .transpose()?;
    let spec = ConvSpec {
        stride: c.stride,
        pads: pads(label, &c.padding)?,
        dilation: c.dilation,
    };
    Ok(g.conv(label, x, &w, b.as_ref(), spec))
}

fn unit(
    g: &mut GraphBuilder,
    label: &str,
    u: &ConvUnit,
    x: &Value,
) -> Result<Value, OnnxExportError> {
    let y = conv(g, label, &u.conv, x)?;
    activate(g, label, u, &y)
}

/// `u`'s activation and BatchNorm (when it has one) over its convolution's output `y`.
fn activate(
    g: &mut GraphBuilder,
    label: &str,
    u: &ConvUnit,
    y: &Value,
) -> Result<Value, OnnxExportError> {
    let y = g.leaky_relu(label, y, LEAKY_RELU_SLOPE as f32);
    match &u.bn {
        None => Ok(y),
        Some(bn) => {
            let params = [
                weights(label, bn.gamma.val())?,
                weights(label, bn.beta.val())?,
                weights(label, bn.running_mean.value())?,
                weights(label, bn.running_var.value())?,
            ];
            Ok(g.batch_norm(
                label,
                &y,
                [&params[0], &params[1], &params[2], &params[3]],
                BN_EPSILON as f32,
            ))
        }
    }
}

fn pool(
    g: &mut GraphBuilder,
    label: &str,
    p: &AvgPool2d,
    x: &Value,
) -> Result<Value, OnnxExportError> {
    let [top, left, bottom, right] = pads(label, &p.padding)?;
    if top != bottom || left != right || p.ceil_mode {
        return Err(OnnxExportError::Unsupported {
            layer: label.to_string(),
            reason: "only symmetric, floor-mode average pooling is written".to_string(),
        });
    }
    Ok(g.avg_pool(
        label,
        x,
        p.kernel_size,
        p.stride,
        [top, left],
        p.count_include_pad,
    ))
}

fn context_block(
    g: &mut GraphBuilder,
    label: &str,
    b: &ResContextBlock,
    x: &Value,
) -> Result<Value, OnnxExportError> {
    let s = unit(g, &format!("{label}.shortcut"), &b.shortcut, x)?;
    let a = unit(g, &format!("{label}.conv_a"), &b.conv_a, &s)?;
    let c = unit(g, &format!("{label}.conv_b"), &b.conv_b, &a)?;
    Ok(g.add(label, &s, &c))
}

fn res_block(
    g: &mut GraphBuilder,
    label: &str,
    b: &ResBlock,
    x: &Value,
) -> Result<(Value, Value), OnnxExportError> {
    let shortcut = unit(g, &format!("{label}.shortcut"), &b.shortcut, x)?;
    let a1 = unit(g, &format!("{label}.conv_a"), &b.conv_a, x)?;
    let a2 = unit(g, &format!("{label}.conv_b"), &b.conv_b, &a1)?;
    let a3 = unit(g, &format!("{label}.conv_c"), &b.conv_c, &a2)?;
    let cat = g.concat(label, &[&a1, &a2, &a3], 1);
    let fused = unit(g, &format!("{label}.fuse"), &b.fuse, &cat)?;
    let r = g.add(label, &fused, &shortcut);
    let out = match &b.pool {
        Some(p) => pool(g, &format!("{label}.pool"), p, &r)?,
        None => r.clone(),
    };
    Ok((out, r))
}

fn up_block(
    g: &mut GraphBuilder,
    label: &str,
    b: &UpBlock,
    x: &Value,
    skip: &Value,
) -> Result<Value, OnnxExportError> {
    let u = g.depth_to_space(label, x, 2, DepthToSpaceMode::Crd);
    let v = g.concat(label, &[&u, skip], 1);
    let e1 = unit(g, &format!("{label}.conv_a"), &b.conv_a, &v)?;
    let e2 = unit(g, &format!("{label}.conv_b"), &b.conv_b, &e1)?;
    let e3 = unit(g, &format!("{label}.conv_c"), &b.conv_c, &e2)?;
    let cat = g.concat(label, &[&e1, &e2, &e3], 1);
    unit(g, &format!("{label}.fuse"), &b.fuse, &cat)
}

/// How the backbone's full-resolution tail is written. Both compute the same features; a
/// bundle's backbone is named by the sha256 of its file, so a head adapted on a served
/// bundle is exported with the layout that bundle was written in, to name the same backbone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TailLayout {
    /// One 1x1 convolution over the concatenation of the upsampled features and the input
    /// (how bundles up to the default bundle's version 6 were written).
    Joined,
    /// The convolution split by input channel, the features' part before the upsampling
    /// ([`tail_unit`]): what new bundles are written with.
    Split,
}

impl TailLayout {
    /// The layout new bundles are written with.
    pub const CURRENT: Self = Self::Split;
}

/// The tail's fusion unit, whose convolution [`tail_unit`] splits in two.
pub(crate) const TAIL_LAYER: &str = "tail.fuse";
/// The layer of the tail's 1x1 convolution over the upsampled decoder features.
pub(crate) const TAIL_FEATURES: &str = "tail.fuse.features";
/// The layer of the tail's 1x1 convolution over the network's input.
pub(crate) const TAIL_INPUT: &str = "tail.fuse.input";

/// The tail: `unit(concat(upsample(x), input))` over the `inputs` input channels, written as
/// `unit`'s activation and BatchNorm over `upsample(W_x * x + b) + W_i * input`, where
/// `W = [W_x | W_i]` splits the 1x1 convolution's weight by input channel. The two are equal (a 1x1 convolution is linear and
/// per pixel, and nearest upsampling repeats pixels), but the split form convolves the
/// decoder's features at the low resolution, upsamples fewer channels and never builds the
/// full-resolution concatenation: on tract this is the cheaper graph (issue 22's profile).
fn tail_unit(
    g: &mut GraphBuilder,
    tail: &Tail,
    x: &Value,
    input: &Value,
    inputs: usize,
) -> Result<Value, OnnxExportError> {
    let label = TAIL_LAYER;
    let c = &tail.fuse.conv;
    let w = weights(label, c.weight.val())?;
    let [out, channels, kh, kw] = w.shape[..] else {
        return Err(OnnxExportError::Unsupported {
            layer: label.to_string(),
            reason: format!("weight of shape {:?}, expected 4 dimensions", w.shape),
        });
    };
    if kh != 1 || kw != 1 || c.groups != 1 || channels <= inputs {
        return Err(OnnxExportError::Unsupported {
            layer: label.to_string(),
            reason: format!(
                "a {kh}x{kw} convolution in {} groups over {channels} channels; the tail is a \
                 1x1 convolution over the features and the {inputs} input channels",
                c.groups
            ),
        });
    }
    let features = channels - inputs;
    let (mut w_features, mut w_input) = (Vec::new(), Vec::new());
    for row in w.data.chunks_exact(channels) {
        w_features.extend_from_slice(&row[..features]);
        w_input.extend_from_slice(&row[features..]);
    }
    let bias = c
        .bias
        .as_ref()
        .map(|b| weights(label, b.val()))
        .transpose()?;
    let low = g.conv(
        TAIL_FEATURES,
        x,
        &Weights {
            data: w_features,
            shape: vec![out, features, 1, 1],
        },
        bias.as_ref(),
        ConvSpec::POINTWISE,
    );
    let up = g.resize_nearest("tail", &low, [1, 1, tail.factor[0], tail.factor[1]]);
    let direct = g.conv(
        TAIL_INPUT,
        input,
        &Weights {
            data: w_input,
            shape: vec![out, inputs, 1, 1],
        },
        None,
        ConvSpec::POINTWISE,
    );
    let y = g.add("tail", &up, &direct);
    activate(g, label, &tail.fuse, &y)
}

/// The backbone as an ONNX model for a fixed `height` x `width` input, its tail written in
/// `layout`.
pub fn backbone_graph(
    backbone: &Backbone,
    height: usize,
    width: usize,
    layout: TailLayout,
) -> Result<pb::ModelProto, OnnxExportError> {
    let mut g = GraphBuilder::new("lidarseg-backbone");
    let input = g.input(INPUT, &[1, backbone.in_channels, height, width]);
    let mut x = input.clone();
    for (i, b) in backbone.context.iter().enumerate() {
        x = context_block(&mut g, &format!("context{i}"), b, &x)?;
    }
    let mut skips = Vec::with_capacity(backbone.encoder.len());
    for (i, b) in backbone.encoder.iter().enumerate() {
        let (out, skip) = res_block(&mut g, &format!("encoder{i}"), b, &x)?;
        skips.push(skip);
        x = out;
    }
    skips.pop();
    for (i, b) in backbone.decoder.iter().enumerate() {
        let Some(skip) = skips.pop() else { break };
        x = up_block(&mut g, &format!("decoder{i}"), b, &x, &skip)?;
    }
    if let Some(tail) = &backbone.tail {
        x = match layout {
            TailLayout::Joined => {
                let up = g.resize_nearest("tail", &x, [1, 1, tail.factor[0], tail.factor[1]]);
                let cat = g.concat("tail", &[&up, &input], 1);
                unit(&mut g, TAIL_LAYER, &tail.fuse, &cat)?
            }
            TailLayout::Split => tail_unit(&mut g, tail, &x, &input, backbone.in_channels)?,
        };
    }
    g.output(&x, FEATURES, &[1, backbone.out_channels, height, width]);
    Ok(g.finish("lidarseg-export"))
}

/// The heads, merged into one 1x1 convolution whose outputs are the heads' outputs in
/// order, as an ONNX model for a fixed `height` x `width` feature map.
pub fn head_graph(
    heads: &[Head],
    height: usize,
    width: usize,
) -> Result<pb::ModelProto, OnnxExportError> {
    let features: Vec<usize> = heads.iter().map(Head::features).collect();
    let Some(&c) = features.first() else {
        return Err(OnnxExportError::HeadFeatures(features));
    };
    if features.iter().any(|&f| f != c) {
        return Err(OnnxExportError::HeadFeatures(features));
    }
    let (mut w, mut b) = (Vec::new(), Vec::new());
    let mut k = 0;
    for (i, head) in heads.iter().enumerate() {
        let label = format!("head{i}");
        w.extend(weights(&label, head.conv.weight.val())?.data);
        let bias = match &head.conv.bias {
            Some(bias) => weights(&label, bias.val())?.data,
            None => vec![0.0; head.classes()],
        };
        b.extend(bias);
        k += head.classes();
    }
    let mut g = GraphBuilder::new("lidarseg-head");
    let x = g.input(FEATURES, &[1, c, height, width]);
    let weight = Weights {
        data: w,
        shape: vec![k, c, 1, 1],
    };
    let bias = Weights {
        data: b,
        shape: vec![k],
    };
    let logits = g.conv("head", &x, &weight, Some(&bias), ConvSpec::POINTWISE);
    g.output(&logits, LOGITS, &[1, k, height, width]);
    Ok(g.finish("lidarseg-export"))
}
