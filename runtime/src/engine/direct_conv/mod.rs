//! A tract operator of our own for the network's convolutions: stride-1 NCHW f32
//! convolutions run by an AVX-512 or AVX2 kernel that reads the input rows in place, with the
//! LeakyReLU and BatchNorm that follow fused into the same pass ([`Kernel`]).
//!
//! tract runs the rest of the plan; [`rewrite`] swaps the convolutions it can take into a
//! typed model before tract optimises it, and leaves every other one (strided, grouped,
//! quantised, or on a CPU with neither instruction set) to tract. The ONNX files are unchanged,
//! so onnxruntime and burn read the same ones.

mod geometry;
mod kernel;
mod rewrite;

use std::sync::Arc;

use tract_linalg::multithread::Executor;
use tract_onnx::tract_core::internal::*;

pub use geometry::{CHANNEL_BLOCK, ConvGeometry, Epilogue, PackedWeights};
pub use kernel::Kernel;
pub use rewrite::rewrite;

/// One convolution (and what is fused after it) as a tract operator: input `[1, in, H, W]`,
/// output `[1, out, H', W']`, the weights held by the operator.
#[derive(Debug, Clone)]
pub struct DirectConv {
    kernel: Kernel,
    weights: Arc<PackedWeights>,
    epilogue: Arc<Epilogue>,
}

/// Two operators are the same when one is a clone of the other: tract merges equal nodes that
/// read the same inputs, which only a clone may be.
impl PartialEq for DirectConv {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.weights, &other.weights) && Arc::ptr_eq(&self.epilogue, &other.epilogue)
    }
}

impl Eq for DirectConv {}

impl DirectConv {
    /// The operator for `weights`, applying `epilogue` to each output point, run by
    /// `kernel`, or `None` if this CPU cannot run the kernel or the epilogue does not have
    /// one value per channel.
    pub fn new(kernel: Kernel, weights: PackedWeights, epilogue: Epilogue) -> Option<Self> {
        let channels = weights.geometry.out_channels;
        let fits = epilogue.bias.len() >= weights.blocks() * CHANNEL_BLOCK
            && epilogue.scale.len() == channels
            && epilogue.shift.len() == channels
            && epilogue
                .leaky
                .is_none_or(|alpha| (0.0..=1.0).contains(&alpha))
            && weights.geometry.kernel[1] <= kernel::MAX_KERNEL_W;
        (kernel.available() && fits).then(|| Self {
            kernel,
            weights: Arc::new(weights),
            epilogue: Arc::new(epilogue),
        })
    }

    /// The convolution it computes.
    pub fn geometry(&self) -> &ConvGeometry {
        &self.weights.geometry
    }

    fn output_shape(&self) -> [usize; 4] {
        let g = self.geometry();
        [1, g.out_channels, g.out_h, g.out_w]
    }

    fn compute(&self, input: &[f32], output: &mut [f32]) {
        let g = self.geometry();
        let rows = g.out_h;
        let out = SharedOutput(output.as_mut_ptr());
        let run = |range: std::ops::Range<usize>| {
            // SAFETY: the kernel's availability was checked in `new`; the slices have the
            // geometry's sizes (checked by `eval`); each range of rows is written by one call.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                kernel::rows(
                    self.kernel,
                    &self.weights,
                    &self.epilogue,
                    input.as_ptr(),
                    out.get(),
                    range,
                )
            };
            #[cfg(not(target_arch = "x86_64"))]
            let _ = range;
        };
        match tract_linalg::multithread::current_tract_executor() {
            Executor::MultiThread(pool) if rows > 1 => {
                let threads = pool.current_num_threads().max(1);
                let chunk = rows.div_ceil(threads * 2);
                pool.install(|| {
                    use rayon::prelude::*;
                    (0..rows.div_ceil(chunk)).into_par_iter().for_each(|part| {
                        run(part * chunk..((part + 1) * chunk).min(rows));
                    });
                });
            }
            _ => run(0..rows),
        }
    }
}

/// The output pointer, shared by the threads that write disjoint rows of it.
#[derive(Clone, Copy)]
struct SharedOutput(*mut f32);

impl SharedOutput {
    fn get(self) -> *mut f32 {
        self.0
    }
}

// SAFETY: every thread writes other rows of the output (see `DirectConv::compute`).
unsafe impl Send for SharedOutput {}
// SAFETY: as above.
unsafe impl Sync for SharedOutput {}

impl Op for DirectConv {
    fn name(&self) -> StaticName {
        "DirectConv".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        let g = self.geometry();
        Ok(vec![format!(
            "{} -> {}, {}x{} dilated {}x{}, {}x{}, leaky {:?} [lidarseg {}]",
            g.in_channels,
            g.out_channels,
            g.kernel[0],
            g.kernel[1],
            g.dilation[0],
            g.dilation[1],
            g.out_h,
            g.out_w,
            self.epilogue.leaky,
            self.kernel.name()
        )])
    }

    fn validation(&self) -> Validation {
        Validation::Rounding
    }

    op_as_typed_op!();
}

/// The output is a new tensor each run, as tract's own operators make theirs: the plan frees
/// it after its last reader, which may then work in place on it (the residual additions do).
/// Keeping it from run to run instead (an `OpState` holding it, written again once the plan has
/// dropped it) saved 38 of the 208 allocations of a scan but took 3-5% longer, the additions
/// then copying; under the serving heap policy (`heap`) the allocations fault no page.
impl EvalOp for DirectConv {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = args_1!(inputs);
        let g = self.geometry();
        let expected = [1, g.in_channels, g.in_h, g.in_w];
        ensure!(
            input.shape() == expected,
            "DirectConv: input of shape {:?}, expected {:?}",
            input.shape(),
            expected
        );
        let input = input.try_as_plain_ram()?;
        // SAFETY: the kernel writes every point of every output channel before it is read.
        let mut output = unsafe { Tensor::uninitialized::<f32>(&self.output_shape())? };
        self.compute(
            input.as_slice::<f32>()?,
            output.try_as_plain_ram_mut()?.as_slice_mut::<f32>()?,
        );
        Ok(tvec!(output.into_tvalue()))
    }
}

impl TypedOp for DirectConv {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(inputs.len() == 1, "DirectConv takes one input");
        Ok(tvec!(f32::fact(self.output_shape())))
    }

    fn cost(&self, _inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        Ok(tvec!((
            Cost::FMA(f32::datum_type()),
            self.geometry().multiply_adds().into()
        )))
    }

    as_op!();
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    /// The convolution computed point by point, as ONNX defines it.
    fn reference(g: &ConvGeometry, oihw: &[f32], epilogue: &Epilogue, input: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; g.out_channels * g.out_h * g.out_w];
        for co in 0..g.out_channels {
            for y in 0..g.out_h {
                for x in 0..g.out_w {
                    let mut sum = 0.0f32;
                    for ci in 0..g.in_channels {
                        for ky in 0..g.kernel[0] {
                            for kx in 0..g.kernel[1] {
                                let iy = (y + ky * g.dilation[0]) as isize - g.pad_top as isize;
                                let ix = (x + kx * g.dilation[1]) as isize - g.pad_left as isize;
                                if iy < 0
                                    || ix < 0
                                    || iy >= g.in_h as isize
                                    || ix >= g.in_w as isize
                                {
                                    continue;
                                }
                                let w = oihw[((co * g.in_channels + ci) * g.kernel[0] + ky)
                                    * g.kernel[1]
                                    + kx];
                                sum +=
                                    w * input[(ci * g.in_h + iy as usize) * g.in_w + ix as usize];
                            }
                        }
                    }
                    out[(co * g.out_h + y) * g.out_w + x] = epilogue.apply(co, sum);
                }
            }
        }
        out
    }

    /// Deterministic values in `-1..1`.
    fn values(len: usize, seed: u64) -> Vec<f32> {
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..len)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// Runs the operator with every kernel this CPU has and the reference on one geometry and
    /// returns the largest difference, or `None` on a CPU without either kernel.
    fn largest_difference(g: ConvGeometry, leaky: Option<f32>, affine: bool) -> Option<f32> {
        [Kernel::Avx512, Kernel::Avx2]
            .into_iter()
            .filter_map(|kernel| difference(kernel, g.clone(), leaky, affine))
            .reduce(f32::max)
    }

    fn difference(
        kernel: Kernel,
        g: ConvGeometry,
        leaky: Option<f32>,
        affine: bool,
    ) -> Option<f32> {
        let taps = g.in_channels * g.kernel[0] * g.kernel[1];
        let oihw = values(g.out_channels * taps, 1);
        let input = values(g.in_channels * g.in_h * g.in_w, 2);
        let mut epilogue = Epilogue::bias(&values(g.out_channels, 3));
        epilogue.leaky = leaky;
        if affine {
            epilogue.scale = values(g.out_channels, 4);
            epilogue.shift = values(g.out_channels, 5);
        }
        let expected = reference(&g, &oihw, &epilogue, &input);
        let weights = PackedWeights::pack(g.clone(), &oihw).expect("weights fit");
        let op = DirectConv::new(kernel, weights, epilogue)?;
        let mut output = vec![f32::NAN; expected.len()];
        op.compute(&input, &mut output);
        Some(
            expected
                .iter()
                .zip(&output)
                .map(|(e, o)| (e - o).abs())
                .fold(
                    0.0,
                    |m, d| if d.is_nan() { f32::INFINITY } else { m.max(d) },
                ),
        )
    }

    fn geometry(
        channels: [usize; 2],
        hw: [usize; 2],
        kernel: [usize; 2],
        dilation: [usize; 2],
        pads: [usize; 4],
    ) -> ConvGeometry {
        ConvGeometry::new(
            [channels[0], hw[0], hw[1]],
            channels[1],
            kernel,
            dilation,
            [pads[0], pads[1]],
            [pads[2], pads[3]],
        )
        .expect("a non-empty output")
    }

    #[test]
    fn the_networks_convolutions_match_the_definition() {
        let cases = [
            // 3x3, 3x3 dilated, 2x2 dilated with one pad each side, 1x1, as in the backbone.
            geometry([16, 16], [8, 512], [3, 3], [1, 1], [1, 1, 1, 1]),
            geometry([16, 16], [8, 512], [3, 3], [2, 2], [2, 2, 2, 2]),
            geometry([32, 32], [4, 128], [2, 2], [2, 2], [1, 1, 1, 1]),
            geometry([48, 16], [4, 64], [1, 1], [1, 1], [0, 0, 0, 0]),
            // The head: channels not a multiple of the block, a full-width row.
            geometry([12, 20], [2, 2048], [1, 1], [1, 1], [0, 0, 0, 0]),
            // Rows narrower than one vector, a two-row image.
            geometry([128, 128], [2, 32], [3, 3], [2, 2], [2, 2, 2, 2]),
        ];
        for g in cases {
            for (leaky, affine) in [(None, false), (Some(0.01), true)] {
                let Some(diff) = largest_difference(g.clone(), leaky, affine) else {
                    return;
                };
                assert!(diff < 1e-4, "{g:?} leaky {leaky:?}: {diff}");
            }
        }
    }

    #[test]
    fn two_threads_compute_what_one_does() {
        let g = geometry([16, 24], [9, 100], [3, 3], [2, 2], [2, 2, 2, 2]);
        let oihw = values(24 * 16 * 9, 1);
        let input = values(16 * 9 * 100, 2);
        let weights = PackedWeights::pack(g, &oihw).expect("weights fit");
        for kernel in [Kernel::Avx512, Kernel::Avx2] {
            let epilogue = Epilogue::bias(&values(24, 3));
            let Some(op) = DirectConv::new(kernel, weights.clone(), epilogue) else {
                continue;
            };
            let mut one = vec![0.0; 24 * 9 * 100];
            op.compute(&input, &mut one);
            let mut two = vec![f32::NAN; one.len()];
            tract_linalg::multithread::multithread_tract_scope(Executor::multithread(2), || {
                op.compute(&input, &mut two);
            });
            assert_eq!(one, two, "{kernel:?}");
        }
    }

    #[test]
    fn a_cpu_without_the_kernel_gets_no_operator() {
        let g = geometry([4, 4], [4, 4], [3, 3], [1, 1], [1, 1, 1, 1]);
        let weights = PackedWeights::pack(g.clone(), &values(4 * 4 * 9, 1)).expect("weights fit");
        for kernel in [Kernel::Avx512, Kernel::Avx2] {
            let op = DirectConv::new(kernel, weights.clone(), Epilogue::bias(&[0.0; 4]));
            assert_eq!(op.is_some(), kernel.available(), "{kernel:?}");
        }
    }

    #[test]
    fn zero_sizes_dilations_and_overflowing_pads_have_no_geometry() {
        let new = |channels: [usize; 3], kernel, dilation| {
            ConvGeometry::new(channels, 4, kernel, dilation, [1, 1], [1, 1])
        };
        assert!(new([4, 4, 4], [3, 3], [1, 1]).is_some());
        assert!(new([4, 4, 4], [3, 3], [0, 1]).is_none());
        assert!(new([4, 4, 4], [3, 3], [1, 0]).is_none());
        assert!(new([4, 4, 4], [0, 3], [1, 1]).is_none());
        assert!(new([0, 4, 4], [3, 3], [1, 1]).is_none());
        assert!(new([4, 4, 0], [3, 3], [1, 1]).is_none());
        let padded = |pad: usize| ConvGeometry::new([4, 4, 4], 4, [3, 3], [1, 1], [pad, 1], [1, 1]);
        assert!(padded(usize::MAX).is_none());
        assert!(padded(isize::MAX as usize).is_none());
    }

    #[test]
    fn weights_of_another_shape_are_refused() {
        let g = geometry([4, 8], [4, 4], [3, 3], [1, 1], [1, 1, 1, 1]);
        assert!(PackedWeights::pack(g, &[0.0; 4 * 8 * 9 - 1]).is_none());
    }

    #[test]
    fn an_epilogue_without_a_value_per_channel_is_refused() {
        let g = geometry([4, 8], [4, 4], [3, 3], [1, 1], [1, 1, 1, 1]);
        let weights = PackedWeights::pack(g, &[0.0; 4 * 8 * 9]).expect("weights fit");
        let mut epilogue = Epilogue::bias(&[0.0; 8]);
        epilogue.scale.pop();
        assert!(DirectConv::new(Kernel::Avx2, weights, epilogue).is_none());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn any_stride_one_convolution_matches_the_definition(
            in_channels in 1usize..20,
            out_channels in 1usize..20,
            h in 1usize..6,
            w in 1usize..70,
            kernel in (1usize..4, 1usize..4),
            dilation in (1usize..3, 1usize..3),
            pads in (0usize..3, 0usize..3, 0usize..3, 0usize..3),
            leaky in proptest::option::of(0.0f32..1.0),
        ) {
            let g = ConvGeometry::new(
                [in_channels, h, w],
                out_channels,
                [kernel.0, kernel.1],
                [dilation.0, dilation.1],
                [pads.0, pads.1],
                [pads.2, pads.3],
            );
            prop_assume!(g.is_some());
            let g = g.expect("assumed");
            if let Some(diff) = largest_difference(g.clone(), leaky, true) {
                prop_assert!(diff < 1e-4, "{:?}: {}", g, diff);
            }
        }
    }
}
