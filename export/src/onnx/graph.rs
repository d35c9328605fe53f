//! A small builder of ONNX graphs for the layers our networks use, over the prost-generated
//! ONNX types that tract itself reads (`tract_onnx::pb`). Weights are stored as raw
//! little-endian initialisers. Every node gets a readable, unique name so that a profile or
//! an error from tract points back to the layer.

use prost::Message;
use tract_onnx::pb;
use tract_onnx::pb::attribute_proto::AttributeType;
use tract_onnx::pb::tensor_proto::DataType;

/// The ONNX opset the graphs are written against.
pub const OPSET: i64 = 13;

/// ONNX IR version of opset 13.
const IR_VERSION: i64 = 7;

/// A named tensor inside the graph being built.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Value(String);

impl Value {
    /// The tensor's name in the graph.
    pub fn name(&self) -> &str {
        &self.0
    }
}

/// A float tensor of weights: row-major data and its shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    /// Values, row-major.
    pub data: Vec<f32>,
    /// Shape.
    pub shape: Vec<usize>,
}

/// Parameters of a 2-D convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    /// Stride along rows and columns.
    pub stride: [usize; 2],
    /// Padding: top, left, bottom, right (ONNX order: begins then ends).
    pub pads: [usize; 4],
    /// Dilation along rows and columns.
    pub dilation: [usize; 2],
}

impl ConvSpec {
    /// A 1x1 convolution's: unit stride and dilation, no padding.
    pub const POINTWISE: Self = Self {
        stride: [1, 1],
        pads: [0; 4],
        dilation: [1, 1],
    };
}

/// How DepthToSpace orders channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthToSpaceMode {
    /// Column-row-depth: PyTorch's `pixel_shuffle`.
    Crd,
    /// Depth-column-row: TensorFlow's `depth_to_space`.
    Dcr,
}

/// Builds one ONNX model.
#[derive(Debug, Default)]
pub struct GraphBuilder {
    name: String,
    nodes: Vec<pb::NodeProto>,
    initializers: Vec<pb::TensorProto>,
    inputs: Vec<pb::ValueInfoProto>,
    outputs: Vec<pb::ValueInfoProto>,
    counter: usize,
}

fn float_info(name: &str, shape: &[usize]) -> pb::ValueInfoProto {
    let dim = shape
        .iter()
        .map(|&d| pb::tensor_shape_proto::Dimension {
            value: Some(pb::tensor_shape_proto::dimension::Value::DimValue(d as i64)),
            ..Default::default()
        })
        .collect();
    pb::ValueInfoProto {
        name: name.to_string(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: DataType::Float as i32,
                shape: Some(pb::TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn ints(name: &str, values: &[usize]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.to_string(),
        r#type: AttributeType::Ints as i32,
        ints: values.iter().map(|&v| v as i64).collect(),
        ..Default::default()
    }
}

fn int(name: &str, value: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.to_string(),
        r#type: AttributeType::Int as i32,
        i: value,
        ..Default::default()
    }
}

fn float(name: &str, value: f32) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.to_string(),
        r#type: AttributeType::Float as i32,
        f: value,
        ..Default::default()
    }
}

fn string(name: &str, value: &str) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.to_string(),
        r#type: AttributeType::String as i32,
        s: value.as_bytes().to_vec(),
        ..Default::default()
    }
}

impl GraphBuilder {
    /// An empty graph called `name`.
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            ..Self::default()
        }
    }

    fn fresh(&mut self, op: &str) -> String {
        self.counter += 1;
        format!("{}_{}", op.to_ascii_lowercase(), self.counter)
    }

    fn node(
        &mut self,
        op: &str,
        label: &str,
        inputs: Vec<String>,
        attribute: Vec<pb::AttributeProto>,
    ) -> Value {
        let base = self.fresh(op);
        let name = if label.is_empty() {
            base
        } else {
            format!("{label}.{base}")
        };
        let output = format!("{name}.out");
        self.nodes.push(pb::NodeProto {
            input: inputs,
            output: vec![output.clone()],
            name,
            op_type: op.to_string(),
            attribute,
            ..Default::default()
        });
        Value(output)
    }

    /// Adds a weight tensor and returns its name.
    pub fn constant(&mut self, label: &str, weights: &Weights) -> Value {
        let name = format!("{label}.{}", self.fresh("w"));
        self.initializers.push(pb::TensorProto {
            dims: weights.shape.iter().map(|&d| d as i64).collect(),
            data_type: DataType::Float as i32,
            name: name.clone(),
            raw_data: weights.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        Value(name)
    }

    /// Declares a float graph input of fixed `shape`.
    pub fn input(&mut self, name: &str, shape: &[usize]) -> Value {
        self.inputs.push(float_info(name, shape));
        Value(name.to_string())
    }

    /// Declares `value` a graph output called `name` with fixed `shape` (an Identity node
    /// gives it the public name).
    pub fn output(&mut self, value: &Value, name: &str, shape: &[usize]) {
        self.nodes.push(pb::NodeProto {
            input: vec![value.0.clone()],
            output: vec![name.to_string()],
            name: format!("{name}.identity"),
            op_type: "Identity".to_string(),
            ..Default::default()
        });
        self.outputs.push(float_info(name, shape));
    }

    /// `Conv` with weight `[out, in, kh, kw]` and an optional bias `[out]`.
    pub fn conv(
        &mut self,
        label: &str,
        x: &Value,
        weight: &Weights,
        bias: Option<&Weights>,
        spec: ConvSpec,
    ) -> Value {
        let mut inputs = vec![x.0.clone(), self.constant(label, weight).0];
        if let Some(b) = bias {
            inputs.push(self.constant(label, b).0);
        }
        let kernel = [weight.shape[2], weight.shape[3]];
        self.node(
            "Conv",
            label,
            inputs,
            vec![
                ints("kernel_shape", &kernel),
                ints("strides", &spec.stride),
                ints("pads", &spec.pads),
                ints("dilations", &spec.dilation),
                int("group", 1),
            ],
        )
    }

    /// `BatchNormalization` in inference mode with per-channel scale, bias, mean and
    /// variance.
    pub fn batch_norm(
        &mut self,
        label: &str,
        x: &Value,
        params: [&Weights; 4],
        epsilon: f32,
    ) -> Value {
        let mut inputs = vec![x.0.clone()];
        for p in params {
            inputs.push(self.constant(label, p).0);
        }
        self.node(
            "BatchNormalization",
            label,
            inputs,
            vec![float("epsilon", epsilon)],
        )
    }

    /// `LeakyRelu` with negative slope `alpha`.
    pub fn leaky_relu(&mut self, label: &str, x: &Value, alpha: f32) -> Value {
        self.node(
            "LeakyRelu",
            label,
            vec![x.0.clone()],
            vec![float("alpha", alpha)],
        )
    }

    /// `AveragePool` over `kernel` with `stride` and symmetric `pad`, counting padded cells
    /// in the divisor when `count_include_pad` (PyTorch's and burn's default).
    pub fn avg_pool(
        &mut self,
        label: &str,
        x: &Value,
        kernel: [usize; 2],
        stride: [usize; 2],
        pad: [usize; 2],
        count_include_pad: bool,
    ) -> Value {
        self.node(
            "AveragePool",
            label,
            vec![x.0.clone()],
            vec![
                ints("kernel_shape", &kernel),
                ints("strides", &stride),
                ints("pads", &[pad[0], pad[1], pad[0], pad[1]]),
                int("count_include_pad", i64::from(count_include_pad)),
            ],
        )
    }

    /// `DepthToSpace` (pixel shuffle) by `block`.
    pub fn depth_to_space(
        &mut self,
        label: &str,
        x: &Value,
        block: usize,
        mode: DepthToSpaceMode,
    ) -> Value {
        let mode = match mode {
            DepthToSpaceMode::Crd => "CRD",
            DepthToSpaceMode::Dcr => "DCR",
        };
        self.node(
            "DepthToSpace",
            label,
            vec![x.0.clone()],
            vec![int("blocksize", block as i64), string("mode", mode)],
        )
    }

    /// `Concat` along `axis`.
    pub fn concat(&mut self, label: &str, xs: &[&Value], axis: i64) -> Value {
        self.node(
            "Concat",
            label,
            xs.iter().map(|x| x.0.clone()).collect(),
            vec![int("axis", axis)],
        )
    }

    /// Nearest-neighbour `Resize` by integer `scale` per axis (`asymmetric` coordinates,
    /// `floor` rounding: output cell x reads input cell floor(x / scale)), as a repeat of
    /// rows and columns.
    pub fn resize_nearest(&mut self, label: &str, x: &Value, scale: [usize; 4]) -> Value {
        let scales = Weights {
            data: scale.iter().map(|&s| s as f32).collect(),
            shape: vec![4],
        };
        let scales = self.constant(label, &scales);
        self.node(
            "Resize",
            label,
            vec![x.0.clone(), String::new(), scales.0],
            vec![
                string("mode", "nearest"),
                string("coordinate_transformation_mode", "asymmetric"),
                string("nearest_mode", "floor"),
            ],
        )
    }

    /// Element-wise `Add`.
    pub fn add(&mut self, label: &str, a: &Value, b: &Value) -> Value {
        self.node("Add", label, vec![a.0.clone(), b.0.clone()], vec![])
    }

    /// The finished model.
    pub fn finish(self, producer: &str) -> pb::ModelProto {
        pb::ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![pb::OperatorSetIdProto {
                domain: String::new(),
                version: OPSET,
            }],
            producer_name: producer.to_string(),
            producer_version: env!("CARGO_PKG_VERSION").to_string(),
            graph: Some(pb::GraphProto {
                node: self.nodes,
                name: self.name,
                initializer: self.initializers,
                input: self.inputs,
                output: self.outputs,
                ..Default::default()
            }),
            ..Default::default()
        }
    }
}

/// The serialised bytes of `model`.
pub fn encode(model: &pb::ModelProto) -> Vec<u8> {
    model.encode_to_vec()
}
