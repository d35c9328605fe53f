//! The few-shot stage's losses (the paper's Section III-C, after MiB): unbiased cross-entropy
//! (Eq. 9), unbiased knowledge distillation (Eq. 11), their plain counterparts (LwF), and
//! Lovasz-softmax over background + novel classes.
//!
//! The fine-tuned model's logits are `[background, base..., novel...]`: the first `old`
//! channels are the base model's (background and base classes), the rest are novel. In the
//! few-shot stage only novel classes are labelled: novel points are foreground, every other
//! labelled point is background. A [`Target`] here holds *full* channel indices: 0 for
//! background, `old + j` for novel class `j`.
//!
//! **Which reading of Eq. 9.** The background probability of the unbiased CE is
//! `p(bg) = sum over {background} + base classes of the CURRENT model's softmax`, i.e.
//! `log p(bg) = logsumexp(z_0..z_old) - logsumexp(z)`, as MiB implements it. The paper's text
//! can also be read as summing the frozen base model's probabilities; that reading is a
//! constant for the student and gives no gradient to the base channels, so a background point
//! could not teach the model that it is background-or-base. The current-model reading lets a
//! point labelled background be explained by any old class, which is the point of the loss: the
//! few-shot labels call base-class points "background", and the model must not unlearn them.

use burn::tensor::Tensor;
use burn::tensor::activation::{log_softmax, softmax};

use super::cross_entropy::{LOG_PROB_FLOOR, masked_nll};
use super::lovasz::lovasz_softmax;
use super::{LossError, Target};

/// `log(sum(exp(x)))` over channels `[from, to)` of `x: [B, K, H, W]`, keeping the channel
/// dimension (`[B, 1, H, W]`); stable for any magnitude.
fn logsumexp(x: Tensor<4>, from: usize, to: usize) -> Tensor<4> {
    let part = x.narrow(1, from, to - from);
    let max = part.clone().max_dim(1).detach();
    (part - max.clone()).exp().sum_dim(1).log() + max
}

fn check_split(dims: [usize; 4], old: usize) -> Result<usize, LossError> {
    let k = dims[1];
    if old == 0 || old >= k {
        return Err(LossError::Shape {
            what: "fine-tuned logits (background + base channels, then novel)",
            expected: vec![dims[0], old + 1, dims[2], dims[3]],
            got: dims.to_vec(),
        });
    }
    Ok(k - old)
}

/// The unbiased log-probabilities over `[background, novel...]`, `[B, 1 + N, H, W]`:
/// background merges background and every base class of the current model (Eq. 9), each
/// novel class keeps its own probability.
pub fn unbiased_log_probs(logits: Tensor<4>, old: usize) -> Result<Tensor<4>, LossError> {
    let dims = logits.dims();
    let novel = check_split(dims, old)?;
    let all = logsumexp(logits.clone(), 0, dims[1]);
    let background = logsumexp(logits.clone(), 0, old) - all.clone();
    let novel = logits.narrow(1, old, novel) - all;
    Ok(Tensor::cat(vec![background, novel], 1))
}

/// `target` (full channel indices) mapped onto `[background, novel...]`: 0 stays 0 and
/// `old + j` becomes `1 + j`.
pub fn reduced_target(target: &Target, old: usize) -> Result<Target, LossError> {
    let shift = i64::try_from(old).unwrap_or(i64::MAX) - 1;
    Target::new(
        (target.labels.clone() - shift).clamp_min(0),
        target.valid.clone(),
    )
}

/// Unbiased cross-entropy (Eq. 9) of fine-tuned logits `[B, K, H, W]` whose first `old`
/// channels are background + base, against `target` in full channel indices (background or
/// novel), weighted per class by `weights` (`[K]`, Eq. 9's `alpha_k`; only the background and
/// novel entries are used) as the base stage's cross-entropy is.
pub fn unbiased_cross_entropy(
    logits: Tensor<4>,
    target: &Target,
    old: usize,
    weights: Option<&Tensor<1>>,
) -> Result<Tensor<1>, LossError> {
    let dims = logits.dims();
    let novel = check_split(dims, old)?;
    let log_probs = unbiased_log_probs(logits, old)?.clamp_min(LOG_PROB_FLOOR);
    let reduced = match weights {
        Some(w) if w.dims() == [dims[1]] => Some(Tensor::cat(
            vec![w.clone().narrow(0, 0, 1), w.clone().narrow(0, old, novel)],
            0,
        )),
        Some(w) => {
            return Err(LossError::Shape {
                what: "class weights",
                expected: vec![dims[1]],
                got: w.dims().to_vec(),
            });
        }
        None => None,
    };
    masked_nll(log_probs, &reduced_target(target, old)?, reduced.as_ref())
}

/// Plain cross-entropy over all channels (GFSS, LwF), weighted per class by `weights`
/// (`[K]`): background points must be channel 0, so base-class points labelled background
/// push their base channels down.
pub fn plain_cross_entropy(
    logits: Tensor<4>,
    target: &Target,
    weights: Option<&Tensor<1>>,
) -> Result<Tensor<1>, LossError> {
    masked_nll(
        log_softmax(logits, 1).clamp_min(LOG_PROB_FLOOR),
        target,
        weights,
    )
}

/// The distillation reduction of Eq. 10: `- mean over valid pixels of (sum over the teacher's
/// channels of t_k * log s_k)`. The paper sums over the classes; MiB's code averages over them,
/// which weakens the term by the number of old channels (16 here) — with that, distillation
/// barely holds the base classes against a cross-entropy that calls them background.
fn distill(
    student_log: Tensor<4>,
    teacher: Tensor<4>,
    valid: &Target,
) -> Result<Tensor<1>, LossError> {
    if student_log.dims() != teacher.dims() {
        return Err(LossError::Shape {
            what: "teacher probabilities",
            expected: student_log.dims().to_vec(),
            got: teacher.dims().to_vec(),
        });
    }
    let [b, _, h, w] = teacher.dims();
    if valid.dims() != [b, h, w] {
        return Err(LossError::Shape {
            what: "target",
            expected: vec![b, h, w],
            got: valid.dims().to_vec(),
        });
    }
    let per_pixel: Tensor<3> = (teacher * student_log).sum_dim(1).squeeze_dim::<3>(1);
    let weights = valid.valid_weights();
    Ok((per_pixel * weights.clone()).sum().neg() / weights.sum().clamp_min(1e-12))
}

/// Unbiased knowledge distillation (Eq. 11). `teacher` holds the frozen base model's softmax
/// `[B, old, H, W]` (background + base). The student's background merges its background and
/// every novel channel, so that a novel object the teacher calls background is not punished
/// for being novel; its base classes keep their own probabilities. Masked by `valid`.
pub fn unbiased_distillation(
    logits: Tensor<4>,
    teacher: Tensor<4>,
    valid: &Target,
    old: usize,
) -> Result<Tensor<1>, LossError> {
    let dims = logits.dims();
    check_split(dims, old)?;
    let all = logsumexp(logits.clone(), 0, dims[1]);
    let background = Tensor::cat(
        vec![
            logits.clone().narrow(1, 0, 1),
            logits.clone().narrow(1, old, dims[1] - old),
        ],
        1,
    );
    let background = logsumexp(background.clone(), 0, background.dims()[1]) - all.clone();
    let base = logits.narrow(1, 1, old - 1) - all;
    let student = Tensor::cat(vec![background, base], 1).clamp_min(LOG_PROB_FLOOR);
    distill(student, teacher, valid)
}

/// Plain knowledge distillation (LwF): the student's log-softmax over its old channels only
/// (background + base), against the teacher's softmax `[B, old, H, W]`. Masked by `valid`.
pub fn plain_distillation(
    logits: Tensor<4>,
    teacher: Tensor<4>,
    valid: &Target,
    old: usize,
) -> Result<Tensor<1>, LossError> {
    check_split(logits.dims(), old)?;
    let student = log_softmax(logits.narrow(1, 0, old), 1).clamp_min(LOG_PROB_FLOOR);
    distill(student, teacher, valid)
}

/// Lovasz-softmax over `[background, novel...]` with the unbiased probabilities, against
/// `target` in full channel indices.
pub fn novel_lovasz(
    logits: Tensor<4>,
    target: &Target,
    old: usize,
) -> Result<Tensor<1>, LossError> {
    let probs = unbiased_log_probs(logits, old)?.exp();
    lovasz_softmax(probs, &reduced_target(target, old)?)
}

/// The teacher's probabilities for distillation: the softmax of the frozen base model's
/// logits `[B, old, H, W]`, detached from any graph.
pub fn teacher_probabilities(teacher_logits: Tensor<4>) -> Tensor<4> {
    softmax(teacher_logits.detach(), 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Bool, Device, Distribution, Int, TensorData};

    /// Logits of one pixel per entry of `pixels` (each `K` values), as `[1, K, 1, P]`.
    fn logits_of(pixels: &[Vec<f32>], device: &Device) -> Tensor<4> {
        let k = pixels[0].len();
        let p = pixels.len();
        let mut data = vec![0f32; k * p];
        for (i, z) in pixels.iter().enumerate() {
            for (c, &v) in z.iter().enumerate() {
                data[c * p + i] = v;
            }
        }
        Tensor::from_data(TensorData::new(data, [1, k, 1, p]), device)
    }

    fn target_of(labels: &[i64], device: &Device) -> Target {
        let p = labels.len();
        Target::new(
            Tensor::<3, Int>::from_data(TensorData::new(labels.to_vec(), [1, 1, p]), device),
            Tensor::<3, Bool>::from_data(TensorData::new(vec![true; p], [1, 1, p]), device),
        )
        .unwrap()
    }

    fn scalar(t: Tensor<1>) -> f32 {
        t.into_scalar()
    }

    #[test]
    fn unbiased_ce_is_plain_ce_when_there_are_no_base_classes() {
        let d = Device::flex();
        // old = 1: only the background channel before the novel ones.
        let logits = Tensor::<4>::random([2, 4, 3, 5], Distribution::Normal(0.0, 2.0), &d);
        let labels = Tensor::<4>::random([2, 1, 3, 5], Distribution::Uniform(0.0, 3.99), &d)
            .int()
            .squeeze_dim::<3>(1);
        let target = Target::from_labels(labels, -1);
        let unbiased = scalar(unbiased_cross_entropy(logits.clone(), &target, 1, None).unwrap());
        let plain = scalar(plain_cross_entropy(logits.clone(), &target, None).unwrap());
        assert!((unbiased - plain).abs() < 1e-5, "{unbiased} vs {plain}");
        // ... with class weights too.
        let w = Tensor::<1>::from_floats([1.0, 4.0, 9.0, 0.5], &d);
        let unbiased =
            scalar(unbiased_cross_entropy(logits.clone(), &target, 1, Some(&w)).unwrap());
        let plain = scalar(plain_cross_entropy(logits, &target, Some(&w)).unwrap());
        assert!((unbiased - plain).abs() < 1e-5, "{unbiased} vs {plain}");
    }

    #[test]
    fn the_background_probability_is_the_sum_over_background_and_base() {
        let d = Device::flex();
        // K = 5: background, 2 base, 2 novel. Softmax of [0, ln 2, ln 3, ln 4, 0]:
        // exp = [1, 2, 3, 4, 1], total 11; p(bg) = (1 + 2 + 3) / 11, p(novel 0) = 4 / 11.
        let z = vec![0.0, 2f32.ln(), 3f32.ln(), 4f32.ln(), 0.0];
        let logits = logits_of(&[z], &d);
        let lp: Vec<f32> = unbiased_log_probs(logits.clone(), 3)
            .unwrap()
            .try_into_vec_as::<f32>()
            .unwrap();
        let want = [6.0f32 / 11.0, 4.0 / 11.0, 1.0 / 11.0];
        for (got, want) in lp.iter().zip(want) {
            assert!((got.exp() - want).abs() < 1e-6, "{} vs {want}", got.exp());
        }
        // Labelled background: -ln(6/11); labelled novel 0 (channel 3): -ln(4/11).
        let bg =
            scalar(unbiased_cross_entropy(logits.clone(), &target_of(&[0], &d), 3, None).unwrap());
        assert!((bg - (11.0f32 / 6.0).ln()).abs() < 1e-5, "{bg}");
        let novel = scalar(unbiased_cross_entropy(logits, &target_of(&[3], &d), 3, None).unwrap());
        assert!((novel - (11.0f32 / 4.0).ln()).abs() < 1e-5, "{novel}");
    }

    #[test]
    fn unbiased_kd_is_minimal_where_background_plus_novel_mass_matches_the_teacher() {
        let d = Device::flex();
        // Teacher over [background, base 1, base 2].
        let teacher =
            Tensor::<4>::from_data(TensorData::new(vec![0.5f32, 0.3, 0.2], [1, 3, 1, 1]), &d);
        let valid = target_of(&[0], &d);
        let loss = |z: Vec<f32>| {
            scalar(unbiased_distillation(logits_of(&[z], &d), teacher.clone(), &valid, 3).unwrap())
        };
        // Student [bg, base 1, base 2, novel]: exp = [0.2, 0.3, 0.2, 0.3] -> background +
        // novel = 0.5 and base = 0.3, 0.2: the teacher's distribution.
        let matched = vec![0.2f32.ln(), 0.3f32.ln(), 0.2f32.ln(), 0.3f32.ln()];
        let best = loss(matched.clone());
        // The minimum is the teacher's entropy (Eq. 10 sums over the teacher's classes).
        let entropy: f32 = [0.5f32, 0.3, 0.2].iter().map(|t| -t * t.ln()).sum();
        assert!((best - entropy).abs() < 1e-5, "{best} vs {entropy}");
        // Moving mass between background and novel changes nothing.
        let shifted = vec![0.45f32.ln(), 0.3f32.ln(), 0.2f32.ln(), 0.05f32.ln()];
        assert!((loss(shifted) - best).abs() < 1e-5);
        // Any other split of the mass costs more.
        for z in [
            vec![0.1f32.ln(), 0.4f32.ln(), 0.2f32.ln(), 0.3f32.ln()],
            vec![0.3f32.ln(), 0.3f32.ln(), 0.1f32.ln(), 0.3f32.ln()],
            vec![0.0, 0.0, 0.0, 0.0],
        ] {
            assert!(loss(z.clone()) > best + 1e-4, "{z:?}");
        }
        // Plain KD ignores the novel channel: it sees [0.2, 0.3, 0.2] renormalised, which is
        // not the teacher's, so it is not minimal there.
        let plain = scalar(
            plain_distillation(logits_of(&[matched], &d), teacher.clone(), &valid, 3).unwrap(),
        );
        assert!(plain > best + 1e-3, "{plain} vs {best}");
    }

    #[test]
    fn kd_terms_skip_invalid_pixels_and_have_finite_gradients() {
        let d = Device::flex().autodiff();
        let logits =
            Tensor::<4>::random([1, 6, 2, 3], Distribution::Normal(0.0, 30.0), &d).require_grad();
        let teacher = teacher_probabilities(Tensor::<4>::random(
            [1, 4, 2, 3],
            Distribution::Normal(0.0, 3.0),
            &d,
        ));
        let mask = Tensor::<3, Bool>::from_data(
            TensorData::new(vec![true, false, true, true, false, true], [1, 2, 3]),
            &d,
        );
        let target = Target::new(Tensor::<3, Int>::zeros([1, 2, 3], &d), mask).unwrap();
        let labels = Target::new(
            Tensor::<3, Int>::from_data(TensorData::new(vec![0i64, 4, 5, 0, 0, 4], [1, 2, 3]), &d),
            target.valid.clone(),
        )
        .unwrap();
        let loss = unbiased_distillation(logits.clone(), teacher.clone(), &target, 4).unwrap()
            + plain_distillation(logits.clone(), teacher, &target, 4).unwrap()
            + unbiased_cross_entropy(logits.clone(), &labels, 4, None).unwrap()
            + novel_lovasz(logits.clone(), &labels, 4).unwrap();
        let grads = loss.backward();
        let g: Vec<f32> = logits
            .grad(&grads)
            .unwrap()
            .try_into_vec_as::<f32>()
            .unwrap();
        assert!(g.iter().all(|v| v.is_finite()));
        // Pixels 1 and 4 are invalid: no gradient in any channel.
        for c in 0..6 {
            assert_eq!(g[c * 6 + 1], 0.0);
            assert_eq!(g[c * 6 + 4], 0.0);
        }
    }

    #[test]
    fn a_split_without_novel_channels_is_refused() {
        let d = Device::flex();
        let logits = Tensor::<4>::zeros([1, 3, 1, 1], &d);
        assert!(unbiased_log_probs(logits.clone(), 3).is_err());
        assert!(unbiased_log_probs(logits, 0).is_err());
    }
}
