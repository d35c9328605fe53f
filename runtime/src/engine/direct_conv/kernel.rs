//! The AVX-512 kernel of [`DirectConv`](super::DirectConv): a stride-1 NCHW f32 convolution
//! computed straight from the input rows, sixteen output points of a row to a vector and eight
//! output channels at a time, with the bias, the LeakyReLU and the per-channel affine map after
//! it applied before the block is stored.
//!
//! Why not tract's path: tract turns these convolutions into matrix products over an im2col
//! of the input, and on the network's 16- to 128-channel convolutions the packing costs as much
//! as the product (`runtime/results/tract-speed/README.md`). Here nothing is packed: each
//! input row is read in place, once per eight output channels, from the L1 cache.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m512, __mmask16, _mm512_fmadd_ps, _mm512_mask_storeu_ps, _mm512_maskz_loadu_ps,
    _mm512_max_ps, _mm512_mul_ps, _mm512_set1_ps,
};

use super::geometry::{CHANNEL_BLOCK, Epilogue, PackedWeights};

/// Output points of a row per vector.
pub const LANES: usize = 16;

/// Vectors of a row computed together: 8 channels x 3 vectors = 24 accumulators, which with
/// the three input vectors fit the 32 vector registers.
const VECTORS: usize = 3;

/// The widest kernel (along W) the kernel takes; wider ones stay with tract.
pub const MAX_KERNEL_W: usize = 8;

/// Whether this CPU runs the kernel (AVX-512 F); decided once per process.
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Computes output rows `rows` of the convolution.
///
/// # Safety
/// [`available`] returned true; `input` holds `in_channels x in_h x in_w` floats and `output`
/// `out_channels x out_h x out_w`, of the geometry `weights` was packed for; no other thread
/// writes the rows `rows` of `output`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub unsafe fn rows(
    weights: &PackedWeights,
    epilogue: &Epilogue,
    input: *const f32,
    output: *mut f32,
    rows: std::ops::Range<usize>,
) {
    let g = &weights.geometry;
    for y in rows {
        // The kernel rows that land inside the input for this output row.
        let first = g.pad_top.saturating_sub(y).div_ceil(g.dilation[0]);
        let last = (g.in_h + g.pad_top)
            .saturating_sub(y)
            .div_ceil(g.dilation[0])
            .min(g.kernel[0]);
        let mut x = 0;
        while x < g.out_w {
            let vectors = (g.out_w - x).div_ceil(LANES).min(VECTORS);
            let block = Block {
                y,
                x,
                taps: first..last,
            };
            // SAFETY: forwarded from the caller; `block` lies inside the output.
            unsafe {
                match vectors {
                    3 => block.run::<3>(weights, epilogue, input, output),
                    2 => block.run::<2>(weights, epilogue, input, output),
                    _ => block.run::<1>(weights, epilogue, input, output),
                }
            }
            x += vectors * LANES;
        }
    }
}

/// The lanes of a vector starting at `start` (may be negative) that lie in `0..len`.
fn lanes_within(start: isize, len: usize) -> u16 {
    let mut mask = 0u16;
    for lane in 0..LANES as isize {
        let at = start + lane;
        if at >= 0 && (at as usize) < len {
            mask |= 1 << lane;
        }
    }
    mask
}

/// One block of output: `V` vectors of row `y` from column `x`, for every output channel.
struct Block {
    y: usize,
    x: usize,
    /// The kernel rows that read inside the input.
    taps: std::ops::Range<usize>,
}

impl Block {
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn run<const V: usize>(
        &self,
        weights: &PackedWeights,
        epilogue: &Epilogue,
        input: *const f32,
        output: *mut f32,
    ) {
        let g = &weights.geometry;
        let plane_in = g.in_h * g.in_w;
        let plane_out = g.out_h * g.out_w;
        // Which lanes of each input vector are inside the row, per kernel column; the others
        // read as the zero padding.
        let mut load_masks = [[0 as __mmask16; V]; MAX_KERNEL_W];
        for (kx, masks) in load_masks.iter_mut().take(g.kernel[1]).enumerate() {
            for (v, mask) in masks.iter_mut().enumerate() {
                let start =
                    (self.x + v * LANES + kx * g.dilation[1]) as isize - g.pad_left as isize;
                *mask = lanes_within(start, g.in_w);
            }
        }
        let mut store_masks = [0 as __mmask16; V];
        for (v, mask) in store_masks.iter_mut().enumerate() {
            *mask = lanes_within((self.x + v * LANES) as isize, g.out_w);
        }
        let taps_per_channel = g.kernel[0] * g.kernel[1];
        for block in 0..weights.blocks() {
            let w = weights.block(block).as_ptr();
            let mut acc = [[_mm512_set1_ps(0.0); V]; CHANNEL_BLOCK];
            for (c, acc) in acc.iter_mut().enumerate() {
                let bias = _mm512_set1_ps(epilogue.bias[block * CHANNEL_BLOCK + c]);
                *acc = [bias; V];
            }
            for ci in 0..g.in_channels {
                // SAFETY: `ci` is an input channel.
                let plane = unsafe { input.add(ci * plane_in) };
                for ky in self.taps.clone() {
                    let iy = self.y + ky * g.dilation[0] - g.pad_top;
                    // SAFETY: `iy` is a row of the input (`taps` says so).
                    let row = unsafe { plane.add(iy * g.in_w) };
                    for (kx, masks) in load_masks.iter().enumerate().take(g.kernel[1]) {
                        let start = (self.x + kx * g.dilation[1]) as isize - g.pad_left as isize;
                        let at = row.wrapping_offset(start);
                        let mut vs = [_mm512_set1_ps(0.0); V];
                        for (v, vs) in vs.iter_mut().enumerate() {
                            // SAFETY: the mask selects only lanes inside the row.
                            *vs = unsafe {
                                _mm512_maskz_loadu_ps(masks[v], at.wrapping_add(v * LANES))
                            };
                        }
                        let tap = (ci * taps_per_channel + ky * g.kernel[1] + kx) * CHANNEL_BLOCK;
                        for (c, acc) in acc.iter_mut().enumerate() {
                            // SAFETY: the packed block holds every tap of every input channel.
                            let wv = _mm512_set1_ps(unsafe { *w.add(tap + c) });
                            for v in 0..V {
                                acc[v] = _mm512_fmadd_ps(vs[v], wv, acc[v]);
                            }
                        }
                    }
                }
            }
            let alpha = _mm512_set1_ps(epilogue.leaky.unwrap_or(1.0));
            for (c, acc) in acc.iter().enumerate() {
                let co = block * CHANNEL_BLOCK + c;
                if co >= g.out_channels {
                    break;
                }
                let scale = _mm512_set1_ps(epilogue.scale[co]);
                let shift = _mm512_set1_ps(epilogue.shift[co]);
                // SAFETY: `co`, `y` and the masked lanes are inside the output.
                let out = unsafe { output.add(co * plane_out + self.y * g.out_w + self.x) };
                for v in 0..V {
                    let mut value: __m512 = acc[v];
                    if epilogue.leaky.is_some() {
                        value = _mm512_max_ps(value, _mm512_mul_ps(value, alpha));
                    }
                    value = _mm512_fmadd_ps(value, scale, shift);
                    // SAFETY: as above.
                    unsafe { _mm512_mask_storeu_ps(out.add(v * LANES), store_masks[v], value) };
                }
            }
        }
    }
}
