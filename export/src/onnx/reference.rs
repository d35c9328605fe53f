//! Naive reference implementations of the ONNX ops the writer emits, written from the ONNX
//! operator definitions, so tests can check what tract computes from our graphs. Tensors
//! are `(data, [n, c, h, w])`, row-major.

/// A 4-D tensor: data and shape `[n, c, h, w]`.
pub type T4 = (Vec<f32>, [usize; 4]);

fn idx(s: [usize; 4], n: usize, c: usize, h: usize, w: usize) -> usize {
    ((n * s[1] + c) * s[2] + h) * s[3] + w
}

/// Conv2d with weight `[co, ci, kh, kw]`, bias, stride, pads (top, left, bottom, right),
/// dilation.
pub fn conv(
    x: &T4,
    weight: &[f32],
    wshape: [usize; 4],
    bias: Option<&[f32]>,
    stride: [usize; 2],
    pads: [usize; 4],
    dil: [usize; 2],
) -> T4 {
    let [n, ci, h, w] = x.1;
    let [co, _, kh, kw] = wshape;
    let ho = (h + pads[0] + pads[2] - dil[0] * (kh - 1) - 1) / stride[0] + 1;
    let wo = (w + pads[1] + pads[3] - dil[1] * (kw - 1) - 1) / stride[1] + 1;
    let s = [n, co, ho, wo];
    let mut out = vec![0.0f32; n * co * ho * wo];
    for b in 0..n {
        for o in 0..co {
            for y in 0..ho {
                for xo in 0..wo {
                    let mut acc = bias.map_or(0.0, |bs| bs[o]);
                    for i in 0..ci {
                        for ky in 0..kh {
                            for kx in 0..kw {
                                let iy = (y * stride[0] + ky * dil[0]) as isize - pads[0] as isize;
                                let ix = (xo * stride[1] + kx * dil[1]) as isize - pads[1] as isize;
                                if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                    continue;
                                }
                                acc += x.0[idx(x.1, b, i, iy as usize, ix as usize)]
                                    * weight[((o * ci + i) * kh + ky) * kw + kx];
                            }
                        }
                    }
                    out[idx(s, b, o, y, xo)] = acc;
                }
            }
        }
    }
    (out, s)
}

/// Inference batch norm.
pub fn batch_norm(x: &T4, scale: &[f32], bias: &[f32], mean: &[f32], var: &[f32], eps: f32) -> T4 {
    let mut out = x.0.clone();
    let [n, c, h, w] = x.1;
    for b in 0..n {
        for ch in 0..c {
            for i in 0..h * w {
                let j = (b * c + ch) * h * w + i;
                out[j] = (x.0[j] - mean[ch]) / (var[ch] + eps).sqrt() * scale[ch] + bias[ch];
            }
        }
    }
    (out, x.1)
}

/// Leaky ReLU.
pub fn leaky_relu(x: &T4, alpha: f32) -> T4 {
    (
        x.0.iter()
            .map(|&v| if v < 0.0 { alpha * v } else { v })
            .collect(),
        x.1,
    )
}

/// Average pool, padded cells counted in the divisor.
pub fn avg_pool_include_pad(x: &T4, k: usize, stride: usize, pad: usize) -> T4 {
    let [n, c, h, w] = x.1;
    let (ho, wo) = (
        (h + 2 * pad - k) / stride + 1,
        (w + 2 * pad - k) / stride + 1,
    );
    let s = [n, c, ho, wo];
    let mut out = vec![0.0; n * c * ho * wo];
    for b in 0..n {
        for ch in 0..c {
            for y in 0..ho {
                for xo in 0..wo {
                    let mut acc = 0.0;
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = (y * stride + ky) as isize - pad as isize;
                            let ix = (xo * stride + kx) as isize - pad as isize;
                            if iy >= 0 && ix >= 0 && iy < h as isize && ix < w as isize {
                                acc += x.0[idx(x.1, b, ch, iy as usize, ix as usize)];
                            }
                        }
                    }
                    out[idx(s, b, ch, y, xo)] = acc / (k * k) as f32;
                }
            }
        }
    }
    (out, s)
}

/// Pixel shuffle (DepthToSpace CRD): channel `c * r * r + i * r + j` goes to
/// `(c, y * r + i, x * r + j)`.
pub fn pixel_shuffle(x: &T4, r: usize) -> T4 {
    let [n, c, h, w] = x.1;
    let co = c / (r * r);
    let s = [n, co, h * r, w * r];
    let mut out = vec![0.0; x.0.len()];
    for b in 0..n {
        for o in 0..co {
            for i in 0..r {
                for j in 0..r {
                    for y in 0..h {
                        for xx in 0..w {
                            out[idx(s, b, o, y * r + i, xx * r + j)] =
                                x.0[idx(x.1, b, o * r * r + i * r + j, y, xx)];
                        }
                    }
                }
            }
        }
    }
    (out, s)
}

/// Nearest-neighbour upsampling by integer factors along rows and columns.
pub fn upsample_nearest(x: &T4, sh: usize, sw: usize) -> T4 {
    let [n, c, h, w] = x.1;
    let s = [n, c, h * sh, w * sw];
    let mut out = vec![0.0; x.0.len() * sh * sw];
    for b in 0..n {
        for ch in 0..c {
            for y in 0..h * sh {
                for xx in 0..w * sw {
                    out[idx(s, b, ch, y, xx)] = x.0[idx(x.1, b, ch, y / sh, xx / sw)];
                }
            }
        }
    }
    (out, s)
}

/// Concatenation along channels.
pub fn concat_channels(xs: &[&T4]) -> T4 {
    let [n, _, h, w] = xs[0].1;
    let c: usize = xs.iter().map(|x| x.1[1]).sum();
    let mut out = Vec::with_capacity(n * c * h * w);
    for b in 0..n {
        for x in xs {
            let per = x.1[1] * h * w;
            out.extend_from_slice(&x.0[b * per..(b + 1) * per]);
        }
    }
    (out, [n, c, h, w])
}

/// Element-wise sum.
pub fn add(a: &T4, b: &T4) -> T4 {
    (a.0.iter().zip(&b.0).map(|(x, y)| x + y).collect(), a.1)
}
