//! Swapping tract's convolutions for [`DirectConv`]s in a typed model (constants propagated,
//! not yet decluttered: declutter turns 1x1 convolutions into einsums), each with the LeakyReLU,
//! multiplication and addition by per-channel constants (an inference BatchNorm) that follow it
//! alone.

use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::binary::{BinMiniOp, TypedBinOp};
use tract_onnx::tract_core::ops::cnn::{Conv, KernelFormat, PaddingSpec};
use tract_onnx::tract_core::ops::element_wise::ElementWiseOp;
use tract_onnx::tract_core::ops::math::{Add, Mul};
use tract_onnx::tract_core::ops::nn::{DataFormat, LeakyRelu};

use super::{ConvGeometry, DirectConv, Epilogue, Kernel, PackedWeights};

/// Replaces every convolution of `model` (typed, concrete shapes, constants propagated) that
/// [`DirectConv`] computes with `kernel`, and the per-point operations after it, and returns
/// how many it replaced. On a CPU without the kernel it changes nothing.
pub fn rewrite(model: &mut TypedModel, kernel: Kernel) -> TractResult<usize> {
    if !kernel.available() {
        return Ok(0);
    }
    let mut replaced = 0;
    for id in model.eval_order()? {
        let Some((op, last)) = plan(model, id, kernel)? else {
            continue;
        };
        let mut patch = TypedModelPatch::default();
        let node = model.node(id);
        let input = patch.tap_model(model, node.inputs[0])?;
        let output = patch.wire_node(&node.name, op, &[input])?[0];
        patch.shunt_outside(model, last, output)?;
        patch.apply(model)?;
        replaced += 1;
    }
    Ok(replaced)
}

/// The operator for node `id` if it is a convolution [`DirectConv`] takes, with the outlet it
/// replaces (the convolution's, or the last fused operation's).
fn plan(
    model: &TypedModel,
    id: usize,
    kernel: Kernel,
) -> TractResult<Option<(DirectConv, OutletId)>> {
    let node = model.node(id);
    let Some(conv) = node.op_as::<Conv>() else {
        return Ok(None);
    };
    let spec = &conv.pool_spec;
    let plain = conv.q_params.is_none()
        && conv.group == 1
        && conv.kernel_fmt == KernelFormat::OIHW
        && spec.data_format == DataFormat::NCHW
        && spec.kernel_shape.len() == 2
        && spec.strides().iter().all(|&s| s == 1)
        && node.inputs.len() == 3;
    if !plain {
        return Ok(None);
    }
    let (before, after) = match &spec.padding {
        PaddingSpec::Explicit(b, a) | PaddingSpec::ExplicitOnnxPool(b, a, _) => {
            (b.as_slice(), a.as_slice())
        }
        PaddingSpec::Valid => (&[0, 0][..], &[0, 0][..]),
        _ => return Ok(None),
    };
    let input = model.outlet_fact(node.inputs[0])?;
    let (Some(&[1, channels, h, w]), Some(weights), Some(bias)) = (
        input.shape.as_concrete(),
        model.outlet_fact(node.inputs[1])?.konst.as_ref(),
        model.outlet_fact(node.inputs[2])?.konst.as_ref(),
    ) else {
        return Ok(None);
    };
    if input.datum_type != f32::datum_type()
        || weights.datum_type() != f32::datum_type()
        || bias.datum_type() != f32::datum_type()
        || before.len() != 2
        || after.len() != 2
    {
        return Ok(None);
    }
    let &[out_channels, in_channels, kh, kw] = weights.shape() else {
        return Ok(None);
    };
    let dilations = spec.dilations();
    let Some(geometry) = ConvGeometry::new(
        [channels, h, w],
        out_channels,
        [kh, kw],
        [dilations[0], dilations[1]],
        [before[0], before[1]],
        [after[0], after[1]],
    ) else {
        return Ok(None);
    };
    let output_shape = [1, out_channels, geometry.out_h, geometry.out_w];
    if in_channels != channels
        || model.outlet_fact(OutletId::new(id, 0))?.shape.as_concrete() != Some(&output_shape)
    {
        return Ok(None);
    }
    let Some(bias) = per_channel(bias, out_channels) else {
        return Ok(None);
    };
    let Some(weights) = PackedWeights::pack(geometry, weights.try_as_plain_ram()?.as_slice()?)
    else {
        return Ok(None);
    };
    let mut epilogue = Epilogue::bias(&bias);
    let last = fuse(model, id, out_channels, &mut epilogue)?;
    Ok(DirectConv::new(kernel, weights, epilogue).map(|op| (op, last)))
}

/// Folds the LeakyReLU, then the multiplication, then the addition by per-channel constants
/// that follow node `id` alone (each the only reader of the one before) into `epilogue`, and
/// returns the outlet of the last one folded.
fn fuse(
    model: &TypedModel,
    id: usize,
    channels: usize,
    epilogue: &mut Epilogue,
) -> TractResult<OutletId> {
    let mut last = OutletId::new(id, 0);
    let next = |outlet: OutletId| -> TractResult<Option<&TypedNode>> {
        if model.output_outlets()?.contains(&outlet) {
            return Ok(None);
        }
        model.single_succ(outlet.node)
    };
    if let Some(succ) = next(last)? {
        let leaky = succ
            .op_as::<ElementWiseOp>()
            .and_then(|op| op.0.downcast_ref::<LeakyRelu>())
            .map(|op| op.alpha)
            .filter(|alpha| (0.0..=1.0).contains(alpha));
        if let Some(alpha) = leaky {
            epilogue.leaky = Some(alpha);
            last = OutletId::new(succ.id, 0);
        }
    }
    if let Some((succ, scale)) = next(last)?.and_then(|n| constant_operand::<Mul>(model, n, last)) {
        let scale = per_channel(&scale, channels);
        if let Some(scale) = scale {
            epilogue.scale = scale;
            last = OutletId::new(succ.id, 0);
        } else {
            return Ok(last);
        }
    }
    // A shift after a scale is added after it, which the epilogue's order matches.
    if let Some((succ, shift)) = next(last)?.and_then(|n| constant_operand::<Add>(model, n, last))
        && let Some(shift) = per_channel(&shift, channels)
    {
        epilogue.shift = shift;
        last = OutletId::new(succ.id, 0);
    }
    Ok(last)
}

/// If `node` applies the binary operation `M` to `from` and a constant, the node and the
/// constant, provided the output has `from`'s shape (no broadcast beyond it).
fn constant_operand<'m, M: BinMiniOp>(
    model: &'m TypedModel,
    node: &'m TypedNode,
    from: OutletId,
) -> Option<(&'m TypedNode, Arc<Tensor>)> {
    let op = node.op_as::<TypedBinOp>()?;
    op.0.downcast_ref::<M>()?;
    let other = match node.inputs.as_slice() {
        [a, b] if *a == from => *b,
        [a, b] if *b == from => *a,
        _ => return None,
    };
    let same_shape = model.outlet_fact(from).ok()?.shape
        == model.outlet_fact(OutletId::new(node.id, 0)).ok()?.shape;
    let konst = model.outlet_fact(other).ok()?.konst.clone()?;
    same_shape.then_some((node, konst))
}

/// The values of `tensor` as one per output channel of an NCHW output: a single value
/// repeated, or `channels` values along the channel axis (shape `[1, C, 1, 1]`, `[C, 1, 1]`
/// or `[C]` for a bias).
fn per_channel(tensor: &Tensor, channels: usize) -> Option<Vec<f32>> {
    if tensor.datum_type() != f32::datum_type() {
        return None;
    }
    let values = tensor
        .try_as_plain_ram()
        .ok()?
        .as_slice::<f32>()
        .ok()?
        .to_vec();
    let shape = tensor.shape();
    let along_channels = match shape.len() {
        0 => false,
        1 => shape[0] == channels,
        4 => shape == [1, channels, 1, 1],
        3 => shape == [channels, 1, 1],
        _ => false,
    };
    match values.len() {
        1 => Some(vec![values[0]; channels]),
        n if n == channels && along_channels => Some(values),
        _ => None,
    }
}
