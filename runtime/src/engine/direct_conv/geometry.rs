//! What a [`DirectConv`](super::DirectConv) computes: the convolution's shape, its weights
//! packed for the kernel, and what is applied to each output point before it is stored.

/// Output channels computed together by the kernel; the packed weights pad the channels to a
/// multiple of it with zeros.
pub const CHANNEL_BLOCK: usize = 8;

/// A stride-1, group-1 2-D convolution over one NCHW image (batch 1).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct ConvGeometry {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Input rows.
    pub in_h: usize,
    /// Input columns.
    pub in_w: usize,
    /// Kernel rows and columns.
    pub kernel: [usize; 2],
    /// Dilation along rows and columns.
    pub dilation: [usize; 2],
    /// Zero rows above the input.
    pub pad_top: usize,
    /// Zero columns left of the input.
    pub pad_left: usize,
    /// Output rows.
    pub out_h: usize,
    /// Output columns.
    pub out_w: usize,
}

impl ConvGeometry {
    /// The geometry for the given input, kernel, dilation and padding (before, after), or
    /// `None` where the output would be empty, a size or dilation is zero, or an extent
    /// overflows.
    pub fn new(
        [in_channels, in_h, in_w]: [usize; 3],
        out_channels: usize,
        kernel: [usize; 2],
        dilation: [usize; 2],
        pad_before: [usize; 2],
        pad_after: [usize; 2],
    ) -> Option<Self> {
        let sizes = [in_channels, in_h, in_w, out_channels, kernel[0], kernel[1]];
        if sizes.contains(&0) || dilation.contains(&0) {
            return None;
        }
        // Every extent fits an `isize`, the kernels' signed column arithmetic, or there is no
        // geometry (a hostile file's padding cannot wrap around).
        let out = |axis: usize, len: usize| {
            let padded = len
                .checked_add(pad_before[axis])?
                .checked_add(pad_after[axis])?;
            let reach = dilation[axis].checked_mul(kernel[axis])?;
            isize::try_from(padded.checked_add(reach)?).ok()?;
            padded
                .checked_sub(reach - dilation[axis])
                .filter(|&n| n > 0)
        };
        Some(Self {
            in_channels,
            out_channels,
            in_h,
            in_w,
            kernel,
            dilation,
            pad_top: pad_before[0],
            pad_left: pad_before[1],
            out_h: out(0, in_h)?,
            out_w: out(1, in_w)?,
        })
    }

    /// Multiply-adds of one run.
    pub fn multiply_adds(&self) -> usize {
        self.out_channels
            * self.out_h
            * self.out_w
            * self.in_channels
            * self.kernel[0]
            * self.kernel[1]
    }
}

/// The weights as the kernel reads them: per block of [`CHANNEL_BLOCK`] output channels, for
/// each input channel, kernel row and column, the block's eight weights side by side.
#[derive(Debug, Clone, PartialEq)]
pub struct PackedWeights {
    /// The convolution they are for.
    pub geometry: ConvGeometry,
    values: Vec<f32>,
}

impl PackedWeights {
    /// Packs weights of ONNX's layout (`[out, in, kh, kw]`, row-major, `oihw.len()` equal to
    /// their product), or `None` if the length does not match the geometry.
    pub fn pack(geometry: ConvGeometry, oihw: &[f32]) -> Option<Self> {
        let taps = geometry.kernel[0] * geometry.kernel[1];
        let per_out = geometry.in_channels * taps;
        if oihw.len() != geometry.out_channels * per_out {
            return None;
        }
        let blocks = geometry.out_channels.div_ceil(CHANNEL_BLOCK);
        let mut values = vec![0.0; blocks * per_out * CHANNEL_BLOCK];
        for (co, weights) in oihw.chunks_exact(per_out).enumerate() {
            let (block, lane) = (co / CHANNEL_BLOCK, co % CHANNEL_BLOCK);
            for (k, w) in weights.iter().enumerate() {
                values[(block * per_out + k) * CHANNEL_BLOCK + lane] = *w;
            }
        }
        Some(Self { geometry, values })
    }

    /// Blocks of output channels.
    pub fn blocks(&self) -> usize {
        self.geometry.out_channels.div_ceil(CHANNEL_BLOCK)
    }

    /// The packed weights of block `block`.
    pub fn block(&self, block: usize) -> &[f32] {
        let len = self.geometry.in_channels
            * self.geometry.kernel[0]
            * self.geometry.kernel[1]
            * CHANNEL_BLOCK;
        &self.values[block * len..][..len]
    }
}

/// What happens to an output point after the sum: `shift + scale * act(sum + bias)`, `act`
/// the LeakyReLU of slope `leaky` or the identity. A convolution followed by LeakyReLU and an
/// inference BatchNorm (the network's blocks) is one pass over the output.
#[derive(Debug, Clone, PartialEq)]
pub struct Epilogue {
    /// Per output channel, added to the sum.
    pub bias: Vec<f32>,
    /// The LeakyReLU's slope for negative values (in `0..=1`), if one follows.
    pub leaky: Option<f32>,
    /// Per output channel, multiplied after the activation.
    pub scale: Vec<f32>,
    /// Per output channel, added last.
    pub shift: Vec<f32>,
}

impl Epilogue {
    /// The bias alone: scale 1, shift 0, no activation. Padded with zeros to whole channel
    /// blocks, which the kernel reads.
    pub fn bias(bias: &[f32]) -> Self {
        let padded = bias.len().div_ceil(CHANNEL_BLOCK) * CHANNEL_BLOCK;
        let mut with_padding = bias.to_vec();
        with_padding.resize(padded, 0.0);
        Self {
            bias: with_padding,
            leaky: None,
            scale: vec![1.0; bias.len()],
            shift: vec![0.0; bias.len()],
        }
    }

    /// Applies the epilogue to one sum of output channel `co` (the reference of the kernel's).
    pub fn apply(&self, co: usize, sum: f32) -> f32 {
        let mut value = sum + self.bias[co];
        if let Some(alpha) = self.leaky {
            value = value.max(value * alpha);
        }
        value * self.scale[co] + self.shift[co]
    }
}
