//! Lovasz-softmax loss (Berman, Rannen Triki, Blaschko, CVPR 2018), batch-level, classes
//! present in the batch's valid labels only, invalid pixels removed (SalsaNext's
//! `Lovasz_softmax(classes="present", per_image=False, ignore=0)`).
//!
//! For each present class `c`: errors `e_i = |[y_i = c] - p_ic|` over the valid pixels, sorted
//! descending; with the ground truth `g` permuted the same way, `J_i = 1 - (G - cumsum(g)_i) /
//! (G + cumsum(1 - g)_i)` (`G = sum(g)`), the Jaccard gradient `d = [J_0, J_1 - J_0, ...]` and
//! the class loss `dot(e_sorted, d)`. The loss is the mean over present classes.
//!
//! The gradient flows through the errors only: the sort order and `d` are constants. They are
//! computed on the host from detached probabilities — one sort of the valid pixels per present
//! class per batch (`O(K M log M)` for `M` valid pixels), plus one read-back of the
//! probabilities and one upload of a coefficient tensor of the same size. Because
//! `e_i = g_i + (1 - 2 g_i) p_i` is affine in `p`, the loss is written as
//! `(sum(A * P) + const) / n_present` with `A_ic = d_c[rank_c(i)] (1 - 2 g_ic)` scattered back
//! to pixel order: on the device it is one multiply and one sum, with no gather or sort.

use burn::tensor::{Tensor, TensorData};

use super::{LossError, Target};

/// The constant part of the Lovasz-softmax loss for one batch: `loss = (sum(A * P) + constant)
/// / present` where `P` are the probabilities.
#[derive(Debug, Clone, PartialEq)]
pub struct LovaszPlan {
    /// `A`, laid out like the probabilities `[B, K, H, W]`; 0 at invalid pixels and absent
    /// classes.
    pub coefficients: Vec<f32>,
    /// `sum over present classes and valid pixels of d * g`.
    pub constant: f64,
    /// Number of classes present among the valid labels.
    pub present: usize,
}

/// Computes the [`LovaszPlan`] on the host from probabilities `probs` (`[B, K, H, W]`,
/// row-major), labels and validity (`[B, H, W]`).
pub fn lovasz_plan(
    probs: &[f32],
    labels: &[i64],
    valid: &[bool],
    dims: [usize; 4],
) -> Result<LovaszPlan, LossError> {
    let [b, k, h, w] = dims;
    let plane = h * w;
    let pixels = b * plane;
    if probs.len() != b * k * plane {
        return Err(LossError::Shape {
            what: "probabilities",
            expected: dims.to_vec(),
            got: vec![probs.len()],
        });
    }
    if labels.len() != pixels || valid.len() != pixels {
        return Err(LossError::Shape {
            what: "target",
            expected: vec![b, h, w],
            got: vec![labels.len().min(valid.len())],
        });
    }
    let valid_pixels: Vec<usize> = (0..pixels).filter(|&n| valid[n]).collect();
    let mut counts = vec![0usize; k];
    for &n in &valid_pixels {
        let label = labels[n];
        if label < 0 || label as usize >= k {
            return Err(LossError::LabelOutOfRange { label, classes: k });
        }
        counts[label as usize] += 1;
    }

    let prob_index = |n: usize, c: usize| (n / plane * k + c) * plane + n % plane;
    let mut coefficients = vec![0f32; probs.len()];
    let mut constant = 0f64;
    let mut present = 0usize;
    // Sort keys: descending error, ties by pixel order. Errors lie in [0, 1], where the bit
    // pattern of an f32 orders like its value, so `!bits` sorts descending as an integer.
    let mut keys: Vec<u64> = Vec::with_capacity(valid_pixels.len());
    for (c, &fg_total) in counts.iter().enumerate() {
        if fg_total == 0 {
            continue;
        }
        present += 1;
        keys.clear();
        keys.extend(valid_pixels.iter().enumerate().map(|(slot, &n)| {
            let p = probs[prob_index(n, c)];
            let error = if labels[n] as usize == c { 1.0 - p } else { p };
            let bits = error.clamp(0.0, 1.0).to_bits();
            (u64::from(!bits) << 32) | slot as u64
        }));
        keys.sort_unstable();
        let total = fg_total as f64;
        let (mut fg_seen, mut bg_seen) = (0f64, 0f64);
        let mut previous = 0f64;
        for key in &keys {
            let n = valid_pixels[(key & 0xffff_ffff) as usize];
            let fg = labels[n] as usize == c;
            if fg {
                fg_seen += 1.0;
            } else {
                bg_seen += 1.0;
            }
            let jaccard = 1.0 - (total - fg_seen) / (total + bg_seen);
            let d = jaccard - previous;
            previous = jaccard;
            // e = g + (1 - 2g) p
            let (slope, offset) = if fg { (-d, d) } else { (d, 0.0) };
            coefficients[prob_index(n, c)] = slope as f32;
            constant += offset;
        }
    }
    Ok(LovaszPlan {
        coefficients,
        constant,
        present,
    })
}

/// Lovasz-softmax of probabilities `[B, K, H, W]` (softmax over channels) against `target`
/// (see the module docs). Returns a one-element tensor; 0 when no valid pixel exists.
pub fn lovasz_softmax(probs: Tensor<4>, target: &Target) -> Result<Tensor<1>, LossError> {
    let dims = probs.dims();
    let [b, _, h, w] = dims;
    if target.dims() != [b, h, w] {
        return Err(LossError::Shape {
            what: "target",
            expected: vec![b, h, w],
            got: target.dims().to_vec(),
        });
    }
    let read = |what: &'static str| {
        move |e: burn::tensor::TensorReadError| LossError::Read {
            what,
            reason: format!("{e:?}"),
        }
    };
    let host_probs = probs
        .clone()
        .detach()
        .try_into_vec_as::<f32>()
        .map_err(read("probabilities"))?;
    let labels = target
        .labels
        .clone()
        .try_into_vec_as::<i64>()
        .map_err(read("labels"))?;
    let valid = target
        .valid
        .clone()
        .try_into_vec_as::<bool>()
        .map_err(read("validity mask"))?;
    let plan = lovasz_plan(&host_probs, &labels, &valid, dims)?;
    if plan.present == 0 {
        return Ok(probs.sum().mul_scalar(0.0));
    }
    let device = probs.device();
    let a = Tensor::<4>::from_data(TensorData::new(plan.coefficients, dims), &device);
    Ok((probs * a)
        .sum()
        .add_scalar(plan.constant)
        .div_scalar(plan.present as f64))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Bool, Device, Int};

    /// Small deterministic generator (SplitMix64) so the tests need no RNG crate.
    struct SplitMix(u64);
    impl SplitMix {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        }
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
        fn below(&mut self, n: usize) -> usize {
            (self.next() % n as u64) as usize
        }
    }

    /// Jaccard loss of a set of mispredicted pixels `s` given the ground-truth set `g`:
    /// `|s| / |g ∪ s|` (Berman et al., Eq. 4), computed directly from the sets.
    fn jaccard_loss(s: &[bool], g: &[bool]) -> f64 {
        let size = s.iter().filter(|&&x| x).count();
        let union = s.iter().zip(g).filter(|(a, b)| **a || **b).count();
        if union == 0 {
            0.0
        } else {
            size as f64 / union as f64
        }
    }

    /// `sum_i e_{pi(i)} (Δ(S_i) - Δ(S_{i-1}))` for the ordering `order`.
    fn ordered_sum(e: &[f64], g: &[bool], order: &[usize]) -> f64 {
        let mut s = vec![false; e.len()];
        let mut previous = 0.0;
        let mut sum = 0.0;
        for &i in order {
            s[i] = true;
            let now = jaccard_loss(&s, g);
            sum += e[i] * (now - previous);
            previous = now;
        }
        sum
    }

    /// Every permutation of `0..n` (Heap's algorithm).
    fn permutations(n: usize) -> Vec<Vec<usize>> {
        fn heap(k: usize, a: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
            if k <= 1 {
                out.push(a.clone());
                return;
            }
            for i in 0..k {
                heap(k - 1, a, out);
                let j = if k.is_multiple_of(2) { i } else { 0 };
                a.swap(j, k - 1);
            }
        }
        let mut out = Vec::new();
        heap(n, &mut (0..n).collect(), &mut out);
        out
    }

    /// The Lovasz extension by brute force: the Jaccard loss is submodular, so its Lovasz
    /// extension is the maximum over all orderings of the ordered sum. Also checks that the
    /// descending-error ordering attains that maximum.
    fn lovasz_brute(e: &[f64], g: &[bool]) -> f64 {
        let brute = permutations(e.len())
            .iter()
            .map(|order| ordered_sum(e, g, order))
            .fold(f64::NEG_INFINITY, f64::max);
        let mut sorted: Vec<usize> = (0..e.len()).collect();
        sorted.sort_by(|&a, &b| e[b].total_cmp(&e[a]));
        let by_sort = ordered_sum(e, g, &sorted);
        assert!((brute - by_sort).abs() < 1e-12, "{brute} vs {by_sort}");
        brute
    }

    /// Random case: `[1, K, 1, W]` probabilities, labels and validity.
    fn random_case(rng: &mut SplitMix, k: usize, w: usize) -> (Vec<f32>, Vec<i64>, Vec<bool>) {
        let mut probs = vec![0f32; k * w];
        for n in 0..w {
            let z: Vec<f64> = (0..k).map(|_| 3.0 * (rng.unit() - 0.5)).collect();
            let total: f64 = z.iter().map(|v| v.exp()).sum();
            for c in 0..k {
                probs[c * w + n] = (z[c].exp() / total) as f32;
            }
        }
        let labels = (0..w).map(|_| rng.below(k) as i64).collect();
        let valid = (0..w).map(|_| true).collect();
        (probs, labels, valid)
    }

    /// Mean over present classes of the brute-force extension, for a `[1, K, 1, W]` case.
    fn reference(probs: &[f32], labels: &[i64], valid: &[bool], k: usize) -> f64 {
        let w = labels.len();
        let kept: Vec<usize> = (0..w).filter(|&n| valid[n]).collect();
        let mut losses = Vec::new();
        for c in 0..k {
            let g: Vec<bool> = kept.iter().map(|&n| labels[n] == c as i64).collect();
            if !g.iter().any(|&x| x) {
                continue;
            }
            let e: Vec<f64> = kept
                .iter()
                .zip(&g)
                .map(|(&n, &fg)| (f64::from(fg as u8) - f64::from(probs[c * w + n])).abs())
                .collect();
            losses.push(lovasz_brute(&e, &g));
        }
        if losses.is_empty() {
            0.0
        } else {
            losses.iter().sum::<f64>() / losses.len() as f64
        }
    }

    fn run_burn(probs: &[f32], labels: &[i64], valid: &[bool], k: usize) -> f32 {
        let d = Device::flex();
        let w = labels.len();
        let p = Tensor::<4>::from_data(TensorData::new(probs.to_vec(), [1, k, 1, w]), &d);
        let l = Tensor::<3, Int>::from_data(TensorData::new(labels.to_vec(), [1, 1, w]), &d);
        let v = Tensor::<3, Bool>::from_data(TensorData::new(valid.to_vec(), [1, 1, w]), &d);
        let target = Target::new(l, v).unwrap();
        lovasz_softmax(p, &target).unwrap().into_scalar()
    }

    #[test]
    fn matches_brute_force_lovasz_extension() {
        let mut rng = SplitMix(7);
        let k = 3;
        for case in 0..40 {
            // 5 or 7 pixels; with 7, two are ignored so 5 remain for the brute force.
            let w = if case % 2 == 0 { 5 } else { 7 };
            let (probs, mut labels, mut valid) = random_case(&mut rng, k, w);
            if w == 7 {
                // Ignore two pixels; give one of them the class kept absent below, so an
                // ignored label must not make its class present.
                valid[1] = false;
                valid[4] = false;
                labels[4] = 2;
            }
            if case % 3 == 0 {
                // Class 2 absent from the valid labels.
                for (n, l) in labels.iter_mut().enumerate() {
                    if valid[n] && *l == 2 {
                        *l = 1;
                    }
                }
            }
            let want = reference(&probs, &labels, &valid, k);
            let got = run_burn(&probs, &labels, &valid, k);
            assert!(
                (f64::from(got) - want).abs() < 1e-5,
                "case {case}: burn {got}, brute force {want}"
            );
        }
    }

    #[test]
    fn perfect_prediction_is_zero_and_no_valid_pixel_is_zero() {
        let probs = vec![1.0, 0.0, 0.0, 0.0, 1.0, 1.0];
        let labels = vec![0, 1, 1];
        let got = run_burn(&probs, &labels, &[true, true, true], 2);
        assert!(got.abs() < 1e-7, "{got}");
        let got = run_burn(&probs, &labels, &[false, false, false], 2);
        assert_eq!(got, 0.0);
    }

    #[test]
    fn gradient_is_the_coefficients() {
        // d loss / d P = A / present, zero at ignored pixels.
        let mut rng = SplitMix(11);
        let (probs, labels, mut valid) = random_case(&mut rng, 3, 6);
        valid[2] = false;
        let plan = lovasz_plan(&probs, &labels, &valid, [1, 3, 1, 6]).unwrap();
        let d = Device::flex().autodiff();
        let p =
            Tensor::<4>::from_data(TensorData::new(probs.clone(), [1, 3, 1, 6]), &d).require_grad();
        let l = Tensor::<3, Int>::from_data(TensorData::new(labels, [1, 1, 6]), &d);
        let v = Tensor::<3, Bool>::from_data(TensorData::new(valid, [1, 1, 6]), &d);
        let target = Target::new(l, v).unwrap();
        let loss = lovasz_softmax(p.clone(), &target).unwrap();
        let grads = loss.backward();
        let g = p.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap();
        for (i, (&gi, &ai)) in g.iter().zip(&plan.coefficients).enumerate() {
            let want = ai / plan.present as f32;
            assert!((gi - want).abs() < 1e-6, "[{i}] {gi} vs {want}");
        }
        for c in 0..3 {
            assert_eq!(g[c * 6 + 2], 0.0);
        }
    }

    #[test]
    fn out_of_range_label_is_an_error() {
        let err = lovasz_plan(&[0.5; 4], &[0, 2], &[true, true], [1, 2, 1, 2]).unwrap_err();
        assert!(matches!(err, LossError::LabelOutOfRange { label: 2, .. }));
        // An invalid pixel may hold anything.
        assert!(lovasz_plan(&[0.5; 4], &[0, 9], &[true, false], [1, 2, 1, 2]).is_ok());
    }
}
