//! One ONNX network as a tract plan with a fixed input shape, built once, with the state
//! that is reused from run to run.

use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tract_linalg::multithread::Executor;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::runtime::RunOptions;

use super::direct_conv;

/// Why a network could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    /// tract could not read, type or optimise the model.
    #[error("{file}: not a loadable ONNX model for input shape {input_shape:?}: {reason}")]
    Load {
        /// The ONNX file.
        file: String,
        /// The input shape it was loaded for.
        input_shape: Vec<usize>,
        /// tract's explanation.
        reason: String,
    },
    /// The model does not have exactly one input and one output.
    #[error("{file}: has {inputs} inputs and {outputs} outputs, expected one of each")]
    Arity {
        /// The ONNX file.
        file: String,
        /// Inputs found.
        inputs: usize,
        /// Outputs found.
        outputs: usize,
    },
    /// The output shape is not fully known after loading.
    #[error("{file}: output shape {shape} is not a fixed shape")]
    SymbolicOutput {
        /// The ONNX file.
        file: String,
        /// The shape tract inferred.
        shape: String,
    },
    /// tract panicked on the model (a bug of tract's on a malformed file, found by fuzzing:
    /// e.g. a convolution whose attributes disagree with its input's rank); the model is
    /// refused instead of taking the process down.
    #[error("{file}: tract failed on this model: {message}")]
    Panicked {
        /// The ONNX file.
        file: String,
        /// The panic's message.
        message: String,
    },
    /// A run failed.
    #[error("{file}: inference failed: {reason}")]
    Run {
        /// The ONNX file.
        file: String,
        /// tract's explanation.
        reason: String,
    },
}

impl NetworkError {
    /// The ONNX file the error is about.
    pub fn file(&self) -> &str {
        match self {
            Self::Load { file, .. }
            | Self::Arity { file, .. }
            | Self::SymbolicOutput { file, .. }
            | Self::Panicked { file, .. }
            | Self::Run { file, .. } => file,
        }
    }
}

/// Which code runs a network's convolutions (`convolutions` in `configs/runtime.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Convolutions {
    /// Our fastest kernel for this CPU ([`direct_conv`]) for the
    /// convolutions it takes, with the LeakyReLU and BatchNorm after them; tract's for the
    /// others, and for all of them on a CPU with neither AVX-512 nor AVX2.
    #[default]
    Direct,
    /// As `direct`, with the AVX-512 kernel.
    Avx512,
    /// As `direct`, with the AVX2 kernel (to measure it on an AVX-512 CPU).
    Avx2,
    /// tract's for every convolution: the reference the direct kernels are measured against,
    /// and the way back to tract alone without a rebuild.
    Tract,
}

impl Convolutions {
    /// The kernel this choice runs on this CPU, if any.
    pub fn kernel(self) -> Option<direct_conv::Kernel> {
        match self {
            Self::Direct => direct_conv::Kernel::detect(),
            Self::Avx512 => Some(direct_conv::Kernel::Avx512),
            Self::Avx2 => Some(direct_conv::Kernel::Avx2),
            Self::Tract => None,
        }
    }

    /// Whether this CPU can run the choice: `direct` and `tract` always, a named kernel only
    /// where its instruction set is present.
    pub fn runs_here(self) -> bool {
        match self {
            Self::Direct | Self::Tract => true,
            Self::Avx512 | Self::Avx2 => self.kernel().is_some_and(direct_conv::Kernel::available),
        }
    }
}

impl From<direct_conv::Kernel> for Convolutions {
    fn from(kernel: direct_conv::Kernel) -> Self {
        match kernel {
            direct_conv::Kernel::Avx512 => Self::Avx512,
            direct_conv::Kernel::Avx2 => Self::Avx2,
        }
    }
}

/// A loaded network: the optimised plan and its reusable run state.
#[derive(Debug)]
pub struct Network {
    file: String,
    input_shape: Vec<usize>,
    output_shape: Vec<usize>,
    state: TypedSimpleState,
}

impl Network {
    /// Loads the ONNX model in `bytes` (named `file` in errors) for a fixed `input_shape`,
    /// optimised, to run on `threads` threads (1 = the calling thread only). A panic inside
    /// tract while it reads or optimises the file is refused as [`NetworkError::Panicked`].
    pub fn from_bytes(
        file: &str,
        bytes: &[u8],
        input_shape: &[usize],
        threads: usize,
    ) -> Result<Self, NetworkError> {
        Self::from_bytes_with(file, bytes, input_shape, threads, Convolutions::default())
    }

    /// [`from_bytes`](Self::from_bytes) with the convolutions run by `convolutions`.
    pub fn from_bytes_with(
        file: &str,
        bytes: &[u8],
        input_shape: &[usize],
        threads: usize,
        convolutions: Convolutions,
    ) -> Result<Self, NetworkError> {
        let load =
            AssertUnwindSafe(|| Self::build(file, bytes, input_shape, threads, convolutions));
        std::panic::catch_unwind(load).unwrap_or_else(|panic| {
            let message = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("a panic without a message");
            Err(NetworkError::Panicked {
                file: file.to_string(),
                message: message.to_string(),
            })
        })
    }

    fn build(
        file: &str,
        bytes: &[u8],
        input_shape: &[usize],
        threads: usize,
        convolutions: Convolutions,
    ) -> Result<Self, NetworkError> {
        let load = |reason: String| NetworkError::Load {
            file: file.to_string(),
            input_shape: input_shape.to_vec(),
            reason,
        };
        let mut model = tract_onnx::onnx()
            .model_for_read(&mut &bytes[..])
            .map_err(|e| load(format!("{e:#}")))?;
        let (inputs, outputs) = (model.inputs.len(), model.outputs.len());
        if inputs != 1 || outputs != 1 {
            return Err(NetworkError::Arity {
                file: file.to_string(),
                inputs,
                outputs,
            });
        }
        model
            .set_input_fact(0, f32::fact(input_shape).into())
            .map_err(|e| load(format!("{e:#}")))?;
        let mut typed = model
            .into_typed()
            .and_then(|mut typed| typed.prop_consts().map(|()| typed))
            .map_err(|e| load(format!("{e:#}")))?;
        if let Some(kernel) = convolutions.kernel() {
            direct_conv::rewrite(&mut typed, kernel).map_err(|e| load(format!("{e:#}")))?;
        }
        let typed = typed.into_optimized().map_err(|e| load(format!("{e:#}")))?;
        let fact = typed
            .output_fact(0)
            .map_err(|e| load(format!("{e:#}")))?
            .clone();
        let output_shape = fact
            .shape
            .as_concrete()
            .map(<[usize]>::to_vec)
            .ok_or_else(|| NetworkError::SymbolicOutput {
                file: file.to_string(),
                shape: format!("{:?}", fact.shape),
            })?;
        let options = RunOptions {
            executor: (threads > 1).then(|| Executor::multithread(threads)),
            ..RunOptions::default()
        };
        let plan: Arc<TypedRunnableModel> = typed
            .into_runnable_with_options(&options)
            .map_err(|e| load(format!("{e:#}")))?;
        let state = plan.spawn().map_err(|e| load(format!("{e:#}")))?;
        Ok(Self {
            file: file.to_string(),
            input_shape: input_shape.to_vec(),
            output_shape,
            state,
        })
    }

    /// The file the network was loaded from.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// The fixed input shape.
    pub fn input_shape(&self) -> &[usize] {
        &self.input_shape
    }

    /// The output shape.
    pub fn output_shape(&self) -> &[usize] {
        &self.output_shape
    }

    /// Runs the network on `input` (of the input shape) and returns its output.
    pub fn run(&mut self, input: TValue) -> Result<TValue, NetworkError> {
        let run = |e: TractError| NetworkError::Run {
            file: self.file.clone(),
            reason: format!("{e:#}"),
        };
        let mut outputs = self.state.run(tvec![input]).map_err(run)?;
        outputs.pop().ok_or_else(|| NetworkError::Run {
            file: self.file.clone(),
            reason: "the model produced no output".to_string(),
        })
    }

    /// Runs the network once on `input`, timing every node, and returns each node's time in
    /// plan order, with the kernel tract chose for it. For finding where a model's latency
    /// goes ([`by_operator`] sums it per operator); the serving path uses [`run`](Self::run).
    pub fn profile(&mut self, input: TValue) -> Result<Vec<NodeTime>, NetworkError> {
        let mut times: Vec<NodeTime> = Vec::new();
        let timed = |ctx: &tract_onnx::tract_core::plan::EvalContext<'_>,
                     state: Option<&mut (dyn tract_onnx::tract_core::ops::OpState + 'static)>,
                     node: &TypedNode,
                     inputs: TVec<TValue>|
         -> TractResult<TVec<TValue>> {
            let started = Instant::now();
            let out = tract_onnx::tract_core::plan::eval(ctx, state, node, inputs)?;
            let time = started.elapsed();
            times.push(NodeTime {
                node: node.name.clone(),
                op: node.op().name().to_string(),
                detail: node.op().info()?.join("; "),
                time,
            });
            Ok(out)
        };
        self.state
            .run_plan_with_eval(tvec![input], timed)
            .map_err(|e| NetworkError::Run {
                file: self.file.clone(),
                reason: format!("{e:#}"),
            })?;
        Ok(times)
    }
}

/// Every node's time in one run of `backbone` then `head` on `input` (the backbone runs once
/// more first, for the head's input), the backbone's nodes first: where a bundle's latency
/// goes.
pub fn profile_pair(
    backbone: &mut Network,
    head: &mut Network,
    input: TValue,
) -> Result<Vec<NodeTime>, NetworkError> {
    let features = backbone.run(input.clone())?;
    let mut nodes = backbone.profile(input)?;
    nodes.extend(head.profile(features)?);
    Ok(nodes)
}

/// How far a network's output is from a reference output of the same network:
/// `max |ours - reference| / max |reference|`, NaN when the lengths differ. The one measure
/// every parity check between two runs of a network uses (tract against burn, a rewritten
/// bundle against its source, the direct convolutions against tract's).
pub fn relative_difference(ours: &[f32], reference: &[f32]) -> f32 {
    if ours.len() != reference.len() {
        return f32::NAN;
    }
    let scale = reference
        .iter()
        .fold(0.0f32, |m, v| m.max(v.abs()))
        .max(1e-6);
    let diff = ours
        .iter()
        .zip(reference)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    diff / scale
}

/// The time of one node in [`Network::profile`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeTime {
    /// The node's name in tract's optimised plan (derived from the ONNX node's).
    pub node: String,
    /// tract's name of the operator, e.g. `OptMatMul`, `NearestUpsample`.
    pub op: String,
    /// tract's description of the node: for a matrix product its shape and kernel
    /// (`Mult: m:16 k:144 n:16384 with [avx512_mmm_f32_16x12]`).
    pub detail: String,
    /// Its run time.
    pub time: Duration,
}

impl std::fmt::Display for NodeTime {
    /// `0.71 ms OptMatMul encoder1.conv_b.leakyrelu_83 (...)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.2} ms {} {} ({})",
            self.time.as_secs_f64() * 1e3,
            self.op,
            self.node,
            self.detail
        )
    }
}

/// `nodes`' time summed per operator kind, largest first.
pub fn by_operator(nodes: &[NodeTime]) -> Vec<OpTime> {
    let mut ops: Vec<OpTime> = Vec::new();
    for n in nodes {
        match ops.iter_mut().find(|o| o.op == n.op) {
            Some(o) => {
                o.time += n.time;
                o.nodes += 1;
            }
            None => ops.push(OpTime {
                op: n.op.clone(),
                time: n.time,
                nodes: 1,
            }),
        }
    }
    ops.sort_by_key(|o| std::cmp::Reverse(o.time));
    ops
}

/// Time spent in one operator kind over a profile's nodes ([`by_operator`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpTime {
    /// tract's name of the operator.
    pub op: String,
    /// Total time over its nodes.
    pub time: Duration,
    /// How many nodes of this kind ran.
    pub nodes: usize,
}

impl std::fmt::Display for OpTime {
    /// `OptMatMul x61 31.9`: the operator, its node count and its milliseconds.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} x{} {:.1}",
            self.op,
            self.nodes,
            self.time.as_secs_f64() * 1e3
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node(op: &str, ms: u64) -> NodeTime {
        NodeTime {
            node: format!("{op}_{ms}"),
            op: op.to_string(),
            detail: String::new(),
            time: Duration::from_millis(ms),
        }
    }

    #[test]
    fn relative_difference_is_against_the_reference_and_nan_for_other_lengths() {
        assert_eq!(relative_difference(&[1.0, 2.5], &[1.0, 2.0]), 0.25);
        assert_eq!(relative_difference(&[1.0, 2.0], &[1.0, 2.5]), 0.2);
        assert!(relative_difference(&[1.0], &[1.0, 2.0]).is_nan());
    }

    #[test]
    fn by_operator_sums_each_kind_and_puts_the_largest_first() {
        let nodes = [
            node("Pad", 1),
            node("OptMatMul", 3),
            node("Pad", 4),
            node("OptMatMul", 1),
            node("OptMatMul", 2),
        ];
        let ops = by_operator(&nodes);
        let summary: Vec<(&str, u128, usize)> = ops
            .iter()
            .map(|o| (o.op.as_str(), o.time.as_millis(), o.nodes))
            .collect();
        assert_eq!(summary, [("OptMatMul", 6, 3), ("Pad", 5, 2)]);
    }
}
