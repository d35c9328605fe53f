//! A bundle's ONNX graphs read back into the burn model they were written from, so that a
//! deployed bundle can be fine-tuned without the training run that made it.
//!
//! The writer ([`super::model`]) names every node `{layer}.{op}_{n}` after the layer it comes
//! from (`context0.shortcut`, `encoder1.conv_b`, `tail.fuse`, `head`). The reader collects each
//! layer's convolution and BatchNorm tensors by that name, infers the network's widths from the
//! convolution weights ([`infer_config`]), builds that network and copies every tensor into it
//! ([`read_model`]), refusing a graph with a layer the network lacks or a tensor of another
//! shape. Whether the copy computes what tract computes from the same files is checked by the
//! caller, on the networks as the runtime loads them ([`crate::fewshot::base`]).

use std::collections::BTreeMap;

use burn::module::{Param, RunningState};
use burn::nn::BatchNorm;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor, TensorData};
use prost::Message;
use tract_onnx::pb;
use tract_onnx::pb::tensor_proto::DataType;

use crate::model::{BN_EPSILON, Backbone, Head, ModelConfig, SegmentationModel};

use super::graph::Weights;
use super::model::{TAIL_FEATURES, TAIL_INPUT, TAIL_LAYER, TailLayout};

/// The name of the head's one convolution in `head.onnx`.
const HEAD_LAYER: &str = "head";

/// Why a graph could not be read back into a model.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The bytes are not an ONNX model.
    #[error("{file}: not an ONNX model: {reason}")]
    Decode {
        /// The ONNX file.
        file: String,
        /// The decoder's complaint.
        reason: String,
    },
    /// A layer the network needs is not in the graph.
    #[error("{file}: no layer `{layer}` (is it a graph lidarseg-export wrote?)")]
    MissingLayer {
        /// The ONNX file.
        file: String,
        /// The layer, e.g. `encoder1.conv_b`.
        layer: String,
    },
    /// A layer's tensor is missing, not float, or of another shape than the network's.
    #[error("{file}: layer `{layer}`: {reason}")]
    Tensor {
        /// The ONNX file.
        file: String,
        /// The layer.
        layer: String,
        /// What is wrong.
        reason: String,
    },
    /// The layers do not make a network of this family.
    #[error("{file}: {reason}")]
    Network {
        /// The ONNX file.
        file: String,
        /// Why.
        reason: String,
    },
}

/// The tensors of one layer: its convolution's weight and bias, its BatchNorm's scale, bias,
/// mean and variance.
#[derive(Debug, Default)]
struct Layer {
    conv: Vec<Weights>,
    batch_norm: Vec<Weights>,
}

/// One ONNX graph's layers by name.
#[derive(Debug)]
pub struct GraphLayers {
    file: String,
    layers: BTreeMap<String, Layer>,
    tail_layout: TailLayout,
}

fn float_tensor(t: &pb::TensorProto) -> Result<Weights, String> {
    if t.data_type != DataType::Float as i32 {
        return Err(format!(
            "{} is of ONNX type {}, not float",
            t.name, t.data_type
        ));
    }
    let shape = t
        .dims
        .iter()
        .map(|&d| usize::try_from(d).map_err(|_| format!("{} has dimension {d}", t.name)))
        .collect::<Result<Vec<_>, _>>()?;
    let data: Vec<f32> = if t.raw_data.is_empty() {
        t.float_data.clone()
    } else {
        t.raw_data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    };
    if data.len() != shape.iter().product::<usize>() {
        return Err(format!(
            "{} holds {} values for shape {shape:?}",
            t.name,
            data.len()
        ));
    }
    Ok(Weights { data, shape })
}

impl GraphLayers {
    /// Decodes the ONNX model `bytes` (named `file` in errors) and collects the initialisers of
    /// its `Conv` and `BatchNormalization` nodes by layer.
    pub fn decode(file: &str, bytes: &[u8]) -> Result<Self, ReadError> {
        let model = pb::ModelProto::decode(bytes).map_err(|e| ReadError::Decode {
            file: file.to_string(),
            reason: e.to_string(),
        })?;
        let graph = model.graph.unwrap_or_default();
        let initializers: BTreeMap<&str, &pb::TensorProto> = graph
            .initializer
            .iter()
            .map(|t| (t.name.as_str(), t))
            .collect();
        let mut layers: BTreeMap<String, Layer> = BTreeMap::new();
        for node in &graph.node {
            let is_conv = node.op_type == "Conv";
            if !is_conv && node.op_type != "BatchNormalization" {
                continue;
            }
            let label = node
                .name
                .rsplit_once('.')
                .map_or(node.name.as_str(), |(label, _)| label);
            let tensor_error = |reason: String| ReadError::Tensor {
                file: file.to_string(),
                layer: label.to_string(),
                reason,
            };
            let tensors = node
                .input
                .iter()
                .skip(1)
                .map(|name| {
                    let t = initializers
                        .get(name.as_str())
                        .ok_or_else(|| format!("input {name} is not an initialiser"))?;
                    float_tensor(t)
                })
                .collect::<Result<Vec<_>, _>>()
                .map_err(tensor_error)?;
            let layer = layers.entry(label.to_string()).or_default();
            let slot = if is_conv {
                &mut layer.conv
            } else {
                &mut layer.batch_norm
            };
            if !slot.is_empty() {
                return Err(tensor_error(format!("a second {} node", node.op_type)));
            }
            if !is_conv {
                check_epsilon(node).map_err(tensor_error)?;
            }
            *slot = tensors;
        }
        let tail_layout = merge_split_tail(file, &mut layers)?;
        Ok(Self {
            file: file.to_string(),
            layers,
            tail_layout,
        })
    }

    /// The layout the graph's tail was written in (`Joined` for a graph without a tail), to
    /// write the model again as the same bytes.
    pub fn tail_layout(&self) -> TailLayout {
        self.tail_layout
    }

    fn layer(&self, label: &str) -> Result<&Layer, ReadError> {
        self.layers
            .get(label)
            .ok_or_else(|| ReadError::MissingLayer {
                file: self.file.clone(),
                layer: label.to_string(),
            })
    }

    /// The shape of `label`'s convolution weight, `[out, in, kh, kw]`.
    fn conv_shape(&self, label: &str) -> Result<&[usize], ReadError> {
        let layer = self.layer(label)?;
        match layer.conv.first() {
            Some(w) if w.shape.len() == 4 => Ok(&w.shape),
            _ => Err(ReadError::Tensor {
                file: self.file.clone(),
                layer: label.to_string(),
                reason: "no 4-D convolution weight".to_string(),
            }),
        }
    }

    /// How many of `prefix{0}.{unit}`, `prefix{1}.{unit}`, ... the graph holds, in a row.
    fn count(&self, prefix: &str, unit: &str) -> usize {
        (0..)
            .take_while(|i| self.layers.contains_key(&format!("{prefix}{i}.{unit}")))
            .count()
    }

    fn tensor_error(&self, layer: &str, reason: String) -> ReadError {
        ReadError::Tensor {
            file: self.file.clone(),
            layer: layer.to_string(),
            reason,
        }
    }
}

/// Joins the tail's two convolutions (over the features, with the bias, and over the input;
/// see [`super::model`]) back into the one `tail.fuse` convolution over both that the network
/// has, their weights side by side along the input channels. A graph written before the split
/// already has `tail.fuse`'s convolution and is left as it is. Returns the layout found.
fn merge_split_tail(
    file: &str,
    layers: &mut BTreeMap<String, Layer>,
) -> Result<TailLayout, ReadError> {
    let error = |reason: String| ReadError::Tensor {
        file: file.to_string(),
        layer: TAIL_LAYER.to_string(),
        reason,
    };
    let (features, input) = match (layers.remove(TAIL_FEATURES), layers.remove(TAIL_INPUT)) {
        (None, None) => return Ok(TailLayout::Joined),
        (Some(f), Some(i)) => (f, i),
        (Some(_), None) => return Err(error(format!("`{TAIL_FEATURES}` without `{TAIL_INPUT}`"))),
        (None, Some(_)) => return Err(error(format!("`{TAIL_INPUT}` without `{TAIL_FEATURES}`"))),
    };
    let tail = layers.entry(TAIL_LAYER.to_string()).or_default();
    if !tail.conv.is_empty() || !features.batch_norm.is_empty() || !input.batch_norm.is_empty() {
        return Err(error(
            "a convolution or BatchNorm besides the split ones".to_string(),
        ));
    }
    let ([w_features, bias @ ..], [w_input]) = (&features.conv[..], &input.conv[..]) else {
        return Err(error(
            "the split convolutions are not a weight and bias, and a weight".to_string(),
        ));
    };
    let ([out, f, 1, 1], [out_i, i, 1, 1]) = (&w_features.shape[..], &w_input.shape[..]) else {
        return Err(error(format!(
            "split weights of shapes {:?} and {:?}, expected two 1x1 convolutions",
            w_features.shape, w_input.shape
        )));
    };
    if out != out_i {
        return Err(error(format!("split weights of {out} and {out_i} outputs")));
    }
    let mut data = Vec::with_capacity(out * (f + i));
    for (a, b) in w_features
        .data
        .chunks_exact(*f)
        .zip(w_input.data.chunks_exact(*i))
    {
        data.extend_from_slice(a);
        data.extend_from_slice(b);
    }
    tail.conv.push(Weights {
        data,
        shape: vec![*out, f + i, 1, 1],
    });
    tail.conv.extend(bias.iter().cloned());
    Ok(TailLayout::Split)
}

fn check_epsilon(node: &pb::NodeProto) -> Result<(), String> {
    let epsilon = node
        .attribute
        .iter()
        .find(|a| a.name == "epsilon")
        .map_or(1e-5, |a| a.f);
    if (f64::from(epsilon) - BN_EPSILON).abs() > 1e-9 {
        return Err(format!(
            "BatchNorm epsilon {epsilon}; the model uses {BN_EPSILON}"
        ));
    }
    Ok(())
}

/// The model config of the backbone graph `backbone`: widths, block counts and stem stride
/// from its convolution weights; `dropout` (which inference graphs do not hold) as given.
pub fn infer_config(backbone: &GraphLayers, dropout: f64) -> Result<ModelConfig, ReadError> {
    let stem = backbone.conv_shape("context0.shortcut")?;
    let width = |label: &str| backbone.conv_shape(label).map(|s| s[0]);
    let encoder_widths = (0..backbone.count("encoder", "shortcut"))
        .map(|i| width(&format!("encoder{i}.shortcut")))
        .collect::<Result<Vec<_>, _>>()?;
    let decoder_widths = (0..backbone.count("decoder", "fuse"))
        .map(|i| width(&format!("decoder{i}.fuse")))
        .collect::<Result<Vec<_>, _>>()?;
    let stem_stride = [stem[2], stem[3]];
    let tail_width = if backbone.layers.contains_key(TAIL_LAYER) {
        width(TAIL_LAYER)?
    } else {
        decoder_widths.last().copied().unwrap_or(stem[0])
    };
    let config = ModelConfig {
        in_channels: stem[1],
        context_width: stem[0],
        context_blocks: backbone.count("context", "shortcut"),
        encoder_widths,
        decoder_widths,
        stem_stride,
        tail_width,
        dropout,
    };
    config.validate().map_err(|e| ReadError::Network {
        file: backbone.file.clone(),
        reason: e.to_string(),
    })?;
    Ok(config)
}

/// `weights` as a tensor of `expected` shape on `device`.
fn tensor<const D: usize>(
    graph: &GraphLayers,
    layer: &str,
    what: &str,
    weights: Option<&Weights>,
    expected: [usize; D],
    device: &Device,
) -> Result<Tensor<D>, ReadError> {
    let w = weights.ok_or_else(|| graph.tensor_error(layer, format!("no {what}")))?;
    if w.shape != expected {
        return Err(graph.tensor_error(
            layer,
            format!(
                "{what} of shape {:?}; the network has {expected:?}",
                w.shape
            ),
        ));
    }
    Ok(Tensor::from_data(
        TensorData::new(w.data.clone(), w.shape.clone()),
        device,
    ))
}

fn read_conv(
    graph: &GraphLayers,
    label: &str,
    tensors: &[Weights],
    conv: &mut Conv2d,
    device: &Device,
) -> Result<(), ReadError> {
    let weight = tensor(
        graph,
        label,
        "weight",
        tensors.first(),
        conv.weight.dims(),
        device,
    )?;
    conv.weight = Param::from_tensor(weight);
    if let Some(bias) = &mut conv.bias {
        *bias = Param::from_tensor(tensor(
            graph,
            label,
            "bias",
            tensors.get(1),
            bias.dims(),
            device,
        )?);
    } else if tensors.len() > 1 {
        return Err(graph.tensor_error(label, "a bias the network does not have".to_string()));
    }
    Ok(())
}

fn read_batch_norm(
    graph: &GraphLayers,
    label: &str,
    tensors: &[Weights],
    bn: &mut BatchNorm,
    device: &Device,
) -> Result<(), ReadError> {
    let dims = bn.gamma.dims();
    let [gamma, beta, mean, var] = ["scale", "bias", "mean", "variance"]
        .iter()
        .enumerate()
        .map(|(i, what)| tensor(graph, label, what, tensors.get(i), dims, device))
        .collect::<Result<Vec<_>, _>>()?
        .try_into()
        .map_err(|_| graph.tensor_error(label, "BatchNorm tensors".to_string()))?;
    bn.gamma = Param::from_tensor(gamma);
    bn.beta = Param::from_tensor(beta);
    bn.running_mean = RunningState::new(mean);
    bn.running_var = RunningState::new(var);
    Ok(())
}

fn read_backbone(
    graph: &GraphLayers,
    backbone: &mut Backbone,
    device: &Device,
) -> Result<(), ReadError> {
    let units = backbone.units_mut();
    if units.len() != graph.layers.len() {
        let known: Vec<&str> = units.iter().map(|(l, _)| l.as_str()).collect();
        let extra: Vec<&String> = graph
            .layers
            .keys()
            .filter(|l| !known.contains(&l.as_str()))
            .collect();
        return Err(ReadError::Network {
            file: graph.file.clone(),
            reason: format!("layers {extra:?} are not part of the network its widths describe"),
        });
    }
    for (label, unit) in units {
        let layer = graph.layer(&label)?;
        read_conv(graph, &label, &layer.conv, &mut unit.conv, device)?;
        match (&mut unit.bn, layer.batch_norm.is_empty()) {
            (Some(bn), false) => read_batch_norm(graph, &label, &layer.batch_norm, bn, device)?,
            (None, true) => {}
            (Some(_), true) => {
                return Err(graph.tensor_error(&label, "no BatchNorm after it".to_string()));
            }
            (None, false) => {
                return Err(
                    graph.tensor_error(&label, "a BatchNorm the network does not have".to_string())
                );
            }
        }
    }
    Ok(())
}

/// Splits the one merged head convolution of `graph` into heads of `sizes` classes each.
fn read_heads(
    graph: &GraphLayers,
    features: usize,
    sizes: &[usize],
    device: &Device,
) -> Result<Vec<Head>, ReadError> {
    let layer = graph.layer(HEAD_LAYER)?;
    let total: usize = sizes.iter().sum();
    let weight = tensor(
        graph,
        HEAD_LAYER,
        "weight",
        layer.conv.first(),
        [total, features, 1, 1],
        device,
    )?;
    let bias = tensor(
        graph,
        HEAD_LAYER,
        "bias",
        layer.conv.get(1),
        [total],
        device,
    )?;
    let mut heads = Vec::with_capacity(sizes.len());
    let mut start = 0;
    for &k in sizes {
        let mut head = Head::new(features, k, device)
            .map_err(|e| graph.tensor_error(HEAD_LAYER, e.to_string()))?;
        head.conv.weight = Param::from_tensor(weight.clone().narrow(0, start, k));
        head.conv.bias = Some(Param::from_tensor(bias.clone().narrow(0, start, k)));
        heads.push(head);
        start += k;
    }
    Ok(heads)
}

/// The model that `backbone.onnx` and `head.onnx` (as [`super::model`] writes them) compute,
/// on `device`, with heads of `head_sizes` classes (the head file's channels in order) and the
/// given training-time `dropout`; returned with its config.
pub fn read_model(
    backbone: &GraphLayers,
    head: &GraphLayers,
    head_sizes: &[usize],
    dropout: f64,
    device: &Device,
) -> Result<(SegmentationModel, ModelConfig), ReadError> {
    let config = infer_config(backbone, dropout)?;
    let mut net = Backbone::new(&config, device).map_err(|e| ReadError::Network {
        file: backbone.file.clone(),
        reason: e.to_string(),
    })?;
    read_backbone(backbone, &mut net, device)?;
    let heads = read_heads(head, net.out_channels, head_sizes, device)?;
    if head.layers.len() != 1 {
        return Err(ReadError::Network {
            file: head.file.clone(),
            reason: format!("{} layers; a head is one convolution", head.layers.len()),
        });
    }
    Ok((
        SegmentationModel {
            backbone: net,
            heads,
        },
        config,
    ))
}
