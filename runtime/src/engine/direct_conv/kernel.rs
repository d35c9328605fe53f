//! The kernels of [`DirectConv`](super::DirectConv): a stride-1 NCHW f32 convolution
//! computed straight from the input rows, a vector of output points of a row at a time and
//! eight output channels at a time, with the bias, the LeakyReLU and the per-channel affine
//! map after it applied before the block is stored. One generic loop nest, written once over
//! the few vector operations it needs ([`Isa`]), compiled for AVX-512 (16 points to a vector,
//! three vectors by eight channels: 24 accumulators of 32 registers) and for AVX2 + FMA (8
//! points, three vectors by four channels: 12 accumulators of 16).
//!
//! Why not tract's path: tract turns these convolutions into matrix products over an im2col
//! of the input, and on the network's 16- to 128-channel convolutions the packing costs as much
//! as the product (`runtime/results/tract-speed/README.md`). Here nothing is packed: each
//! input row is read in place, once per eight output channels, from the L1 cache; the padding
//! is the masked-off lanes of the loads.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m256, __m256i, __m512, __mmask16, _mm256_fmadd_ps, _mm256_maskload_ps, _mm256_maskstore_ps,
    _mm256_max_ps, _mm256_mul_ps, _mm256_set1_ps, _mm256_setr_epi32, _mm512_fmadd_ps,
    _mm512_mask_storeu_ps, _mm512_maskz_loadu_ps, _mm512_max_ps, _mm512_mul_ps, _mm512_set1_ps,
};

use super::geometry::{CHANNEL_BLOCK, Epilogue, PackedWeights};

/// The widest kernel (along W) the kernels take; wider ones stay with tract.
pub const MAX_KERNEL_W: usize = 8;

/// An instruction set a kernel is compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// AVX-512 F: 16 points to a vector, three vectors by eight channels to a block.
    Avx512,
    /// AVX2 with FMA: 8 points to a vector, three vectors by four channels to a block.
    Avx2,
}

impl Kernel {
    /// The fastest kernel this CPU runs, if any; decided at run time.
    pub fn detect() -> Option<Self> {
        [Self::Avx512, Self::Avx2]
            .into_iter()
            .find(|k| k.available())
    }

    /// Whether this CPU runs the kernel.
    pub fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            match self {
                Self::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
                Self::Avx2 => {
                    std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma")
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// Its name in tract's description of a plan's node.
    pub fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "avx512",
            Self::Avx2 => "avx2",
        }
    }
}

/// Computes output rows `rows` of the convolution with `kernel`.
///
/// # Safety
/// `kernel.available()`; `input` holds `in_channels x in_h x in_w` floats and `output`
/// `out_channels x out_h x out_w`, of the geometry `weights` was packed for; no other thread
/// writes the rows `rows` of `output`.
#[cfg(target_arch = "x86_64")]
pub unsafe fn rows(
    kernel: Kernel,
    weights: &PackedWeights,
    epilogue: &Epilogue,
    input: *const f32,
    output: *mut f32,
    rows: std::ops::Range<usize>,
) {
    // SAFETY: forwarded from the caller, who checked the kernel runs here.
    unsafe {
        match kernel {
            Kernel::Avx512 => rows_avx512(weights, epilogue, input, output, rows),
            Kernel::Avx2 => rows_avx2(weights, epilogue, input, output, rows),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn rows_avx512(
    weights: &PackedWeights,
    epilogue: &Epilogue,
    input: *const f32,
    output: *mut f32,
    rows: std::ops::Range<usize>,
) {
    // SAFETY: forwarded; AVX-512 F is enabled here.
    unsafe { rows_with::<Avx512, 3, 8>(weights, epilogue, input, output, rows) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_avx2(
    weights: &PackedWeights,
    epilogue: &Epilogue,
    input: *const f32,
    output: *mut f32,
    rows: std::ops::Range<usize>,
) {
    // SAFETY: forwarded; AVX2 and FMA are enabled here.
    unsafe { rows_with::<Avx2, 3, 4>(weights, epilogue, input, output, rows) }
}

/// The vector operations the loop nest is written in. Every method is inlined into the
/// `#[target_feature]` function that instantiates the loop nest, and only called there.
trait Isa {
    /// A vector of floats.
    type V: Copy;
    /// Which lanes of a vector a load or store touches.
    type M: Copy;
    /// Floats to a vector.
    const LANES: usize;
    /// A vector of `x`.
    unsafe fn splat(x: f32) -> Self::V;
    /// The selected lanes at `at`, zero elsewhere; the others are not read.
    unsafe fn load(mask: Self::M, at: *const f32) -> Self::V;
    /// `a * b + c`.
    unsafe fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// `max(v, v * alpha)`: LeakyReLU for a slope in `0..=1`.
    unsafe fn leaky(v: Self::V, alpha: Self::V) -> Self::V;
    /// Writes the selected lanes at `at`.
    unsafe fn store(at: *mut f32, mask: Self::M, v: Self::V);
    /// The lanes of a vector starting at `start` (may be negative) that lie in `0..len`.
    unsafe fn within(start: isize, len: usize) -> Self::M;
}

/// The lanes starting at `start` that lie in `0..len`, as a bit per lane.
fn lane_bits(start: isize, len: usize, lanes: usize) -> u16 {
    (0..lanes as isize)
        .filter(|lane| (0..len as isize).contains(&(start + lane)))
        .fold(0u16, |bits, lane| bits | 1 << lane)
}

#[cfg(target_arch = "x86_64")]
struct Avx512;

#[cfg(target_arch = "x86_64")]
impl Isa for Avx512 {
    type V = __m512;
    type M = __mmask16;
    const LANES: usize = 16;

    #[inline(always)]
    unsafe fn splat(x: f32) -> __m512 {
        // SAFETY: the instruction set is enabled where this is inlined.
        unsafe { _mm512_set1_ps(x) }
    }

    #[inline(always)]
    unsafe fn load(mask: __mmask16, at: *const f32) -> __m512 {
        // SAFETY: the caller's mask selects only lanes inside the row.
        unsafe { _mm512_maskz_loadu_ps(mask, at) }
    }

    #[inline(always)]
    unsafe fn fma(a: __m512, b: __m512, c: __m512) -> __m512 {
        // SAFETY: the instruction set is enabled where this is inlined.
        unsafe { _mm512_fmadd_ps(a, b, c) }
    }

    #[inline(always)]
    unsafe fn leaky(v: __m512, alpha: __m512) -> __m512 {
        // SAFETY: the instruction set is enabled where this is inlined.
        unsafe { _mm512_max_ps(v, _mm512_mul_ps(v, alpha)) }
    }

    #[inline(always)]
    unsafe fn store(at: *mut f32, mask: __mmask16, v: __m512) {
        // SAFETY: the caller's mask selects only lanes inside the output row.
        unsafe { _mm512_mask_storeu_ps(at, mask, v) }
    }

    #[inline(always)]
    unsafe fn within(start: isize, len: usize) -> __mmask16 {
        lane_bits(start, len, Self::LANES)
    }
}

#[cfg(target_arch = "x86_64")]
struct Avx2;

#[cfg(target_arch = "x86_64")]
impl Isa for Avx2 {
    type V = __m256;
    type M = __m256i;
    const LANES: usize = 8;

    #[inline(always)]
    unsafe fn splat(x: f32) -> __m256 {
        // SAFETY: the instruction set is enabled where this is inlined.
        unsafe { _mm256_set1_ps(x) }
    }

    #[inline(always)]
    unsafe fn load(mask: __m256i, at: *const f32) -> __m256 {
        // SAFETY: the caller's mask selects only lanes inside the row.
        unsafe { _mm256_maskload_ps(at, mask) }
    }

    #[inline(always)]
    unsafe fn fma(a: __m256, b: __m256, c: __m256) -> __m256 {
        // SAFETY: the instruction set is enabled where this is inlined.
        unsafe { _mm256_fmadd_ps(a, b, c) }
    }

    #[inline(always)]
    unsafe fn leaky(v: __m256, alpha: __m256) -> __m256 {
        // SAFETY: the instruction set is enabled where this is inlined.
        unsafe { _mm256_max_ps(v, _mm256_mul_ps(v, alpha)) }
    }

    #[inline(always)]
    unsafe fn store(at: *mut f32, mask: __m256i, v: __m256) {
        // SAFETY: the caller's mask selects only lanes inside the output row.
        unsafe { _mm256_maskstore_ps(at, mask, v) }
    }

    #[inline(always)]
    unsafe fn within(start: isize, len: usize) -> __m256i {
        let bits = lane_bits(start, len, Self::LANES);
        let lane = |i: u16| -i32::from(bits >> i & 1);
        // SAFETY: the instruction set is enabled where this is inlined.
        unsafe {
            _mm256_setr_epi32(
                lane(0),
                lane(1),
                lane(2),
                lane(3),
                lane(4),
                lane(5),
                lane(6),
                lane(7),
            )
        }
    }
}

/// The loop over output rows and blocks of each row, for up to `MAX_V` vectors a block and
/// `C` output channels at a time (a divisor of [`CHANNEL_BLOCK`]).
#[inline(always)]
unsafe fn rows_with<I: Isa, const MAX_V: usize, const C: usize>(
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
            let vectors = (g.out_w - x).div_ceil(I::LANES).min(MAX_V);
            let block = Block {
                y,
                x,
                taps: first..last,
            };
            // SAFETY: forwarded from the caller; `block` lies inside the output.
            unsafe {
                match vectors {
                    3 => block.run::<I, 3, C>(weights, epilogue, input, output),
                    2 => block.run::<I, 2, C>(weights, epilogue, input, output),
                    _ => block.run::<I, 1, C>(weights, epilogue, input, output),
                }
            }
            x += vectors * I::LANES;
        }
    }
}

/// One block of output: `V` vectors of row `y` from column `x`, for every output channel.
struct Block {
    y: usize,
    x: usize,
    /// The kernel rows that read inside the input.
    taps: std::ops::Range<usize>,
}

impl Block {
    #[inline(always)]
    unsafe fn run<I: Isa, const V: usize, const C: usize>(
        &self,
        weights: &PackedWeights,
        epilogue: &Epilogue,
        input: *const f32,
        output: *mut f32,
    ) {
        let g = &weights.geometry;
        let plane_in = g.in_h * g.in_w;
        let plane_out = g.out_h * g.out_w;
        // SAFETY (all the unsafe calls below): the instruction set is enabled in the caller;
        // the pointers stay inside the input and output of the caller's geometry, and the
        // masks select only lanes inside a row.
        unsafe {
            // Which lanes of each input vector are inside the row, per kernel column; the
            // others read as the zero padding.
            let none = I::within(0, 0);
            let mut load_masks = [[none; V]; MAX_KERNEL_W];
            for (kx, masks) in load_masks.iter_mut().take(g.kernel[1]).enumerate() {
                for (v, mask) in masks.iter_mut().enumerate() {
                    let start =
                        (self.x + v * I::LANES + kx * g.dilation[1]) as isize - g.pad_left as isize;
                    *mask = I::within(start, g.in_w);
                }
            }
            let mut store_masks = [none; V];
            for (v, mask) in store_masks.iter_mut().enumerate() {
                *mask = I::within((self.x + v * I::LANES) as isize, g.out_w);
            }
            let taps_per_channel = g.kernel[0] * g.kernel[1];
            for group in 0..weights.blocks() * (CHANNEL_BLOCK / C) {
                let (block, first) = (group / (CHANNEL_BLOCK / C), group % (CHANNEL_BLOCK / C) * C);
                let w = weights.block(block).as_ptr().add(first);
                let mut acc = [[I::splat(0.0); V]; C];
                for (c, acc) in acc.iter_mut().enumerate() {
                    *acc = [I::splat(epilogue.bias[block * CHANNEL_BLOCK + first + c]); V];
                }
                for ci in 0..g.in_channels {
                    let plane = input.add(ci * plane_in);
                    for ky in self.taps.clone() {
                        let iy = self.y + ky * g.dilation[0] - g.pad_top;
                        let row = plane.add(iy * g.in_w);
                        for (kx, masks) in load_masks.iter().enumerate().take(g.kernel[1]) {
                            let start =
                                (self.x + kx * g.dilation[1]) as isize - g.pad_left as isize;
                            let at = row.wrapping_offset(start);
                            let mut vs = [I::splat(0.0); V];
                            for (v, vs) in vs.iter_mut().enumerate() {
                                *vs = I::load(masks[v], at.wrapping_add(v * I::LANES));
                            }
                            let tap =
                                (ci * taps_per_channel + ky * g.kernel[1] + kx) * CHANNEL_BLOCK;
                            for (c, acc) in acc.iter_mut().enumerate() {
                                let wv = I::splat(*w.add(tap + c));
                                for v in 0..V {
                                    acc[v] = I::fma(vs[v], wv, acc[v]);
                                }
                            }
                        }
                    }
                }
                let alpha = I::splat(epilogue.leaky.unwrap_or(1.0));
                for (c, acc) in acc.iter().enumerate() {
                    let co = block * CHANNEL_BLOCK + first + c;
                    if co >= g.out_channels {
                        break;
                    }
                    let scale = I::splat(epilogue.scale[co]);
                    let shift = I::splat(epilogue.shift[co]);
                    let out = output.add(co * plane_out + self.y * g.out_w + self.x);
                    for v in 0..V {
                        let mut value = acc[v];
                        if epilogue.leaky.is_some() {
                            value = I::leaky(value, alpha);
                        }
                        I::store(
                            out.wrapping_add(v * I::LANES),
                            store_masks[v],
                            I::fma(value, scale, shift),
                        );
                    }
                }
            }
        }
    }
}
