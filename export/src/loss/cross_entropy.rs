//! Masked, class-weighted cross-entropy.
//!
//! Reduction: the sum over valid pixels of `-w_y * log p_y` divided by the sum over valid pixels
//! of `w_y`, which is what PyTorch's `nn.NLLLoss(weight=w)` (mean reduction) computes and what
//! the reference trainers (SalsaNext, the paper's code) use. Without weights it is the mean over
//! valid pixels. Like the reference, which takes `log(softmax(z).clamp(min=1e-8))`, the
//! log-probabilities are floored at `ln(1e-8)` ([`LOG_PROB_FLOOR`]): a pixel already predicted
//! with probability under 1e-8 adds at most 18.4 and no gradient.

use burn::tensor::Tensor;
use burn::tensor::activation::log_softmax;

use super::{LossError, Target};

/// Floor of the log-probabilities, `ln(1e-8)`, as the reference clamps its probabilities.
pub const LOG_PROB_FLOOR: f64 = -18.420_680_743_952_367;

/// Weighted negative log-likelihood of log-probabilities `[B, K, H, W]` over the valid pixels
/// of `target`, normalised by the summed weights of the valid pixels' targets (see the module
/// docs). `weights` is `[K]`; `None` weighs every class 1. A batch without valid pixels gives 0.
///
/// The few-shot stage's unbiased CE is this function applied to its background-merged
/// log-probabilities.
pub fn masked_nll(
    log_probs: Tensor<4>,
    target: &Target,
    weights: Option<&Tensor<1>>,
) -> Result<Tensor<1>, LossError> {
    let dims = log_probs.dims();
    target.check_logits(dims)?;
    let [b, k, h, w] = dims;
    let picked: Tensor<3> = log_probs
        .gather(1, target.labels.clone().unsqueeze_dim::<4>(1))
        .squeeze_dim::<3>(1);
    let mut pixel_weight = target.valid_weights();
    if let Some(class_weight) = weights {
        if class_weight.dims() != [k] {
            return Err(LossError::Shape {
                what: "class weights",
                expected: vec![k],
                got: class_weight.dims().to_vec(),
            });
        }
        let per_pixel = class_weight
            .clone()
            .select(0, target.labels.clone().reshape([b * h * w]))
            .reshape([b, h, w]);
        pixel_weight = pixel_weight * per_pixel;
    }
    let total = (picked.neg() * pixel_weight.clone()).sum();
    // Zero weight in total means zero loss in total: 0 / tiny = 0.
    Ok(total / pixel_weight.sum().clamp_min(1e-12))
}

/// Weighted cross-entropy of logits `[B, K, H, W]`: [`masked_nll`] of
/// `max(log_softmax(z), ln 1e-8)`.
pub fn weighted_cross_entropy(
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

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Bool, Device, Int, TensorData};

    /// Four pixels `[1, 2, 2]`, three classes, weights `w = [1, 2, 0.5]`:
    /// - p0: logits `[0, 0, 0]`, label 0: `p = 1/3`, `-ln p = 1.0986123`, weight 1;
    /// - p1: logits `[0, ln 2, 0]`, label 1: `p = 2/4`, `-ln p = 0.6931472`, weight 2;
    /// - p2: logits `[1, 2, 3]`, label 2 but invalid: not counted;
    /// - p3: logits `[ln 3, 0, 0]`, label 2: `p = 1/5`, `-ln p = 1.6094379`, weight 0.5.
    ///
    /// Weighted: `(1.0986123 + 2 * 0.6931472 + 0.5 * 1.6094379) / (1 + 2 + 0.5)
    ///            = 3.2896257 / 3.5 = 0.9398930`.
    /// Unweighted: `(1.0986123 + 0.6931472 + 1.6094379) / 3 = 1.1337325`.
    /// Gradient at p0, channel 0: `w (p - 1) / 3.5 = (1/3 - 1) / 3.5 = -0.1904762`;
    /// channel 1: `(1/3) / 3.5 = 0.0952381`; at p2: 0.
    fn example(device: &Device) -> (Tensor<4>, Target, Tensor<1>) {
        let ln2 = 2f32.ln();
        let ln3 = 3f32.ln();
        // [B=1, K=3, H=2, W=2], channel-major: channel c holds the 4 pixels' logits.
        let pixels = [
            [0.0, 0.0, 0.0],
            [0.0, ln2, 0.0],
            [1.0, 2.0, 3.0],
            [ln3, 0.0, 0.0],
        ];
        let mut data = vec![0f32; 12];
        for (p, logits) in pixels.iter().enumerate() {
            for (c, &z) in logits.iter().enumerate() {
                data[c * 4 + p] = z;
            }
        }
        let logits = Tensor::<4>::from_data(TensorData::new(data, [1, 3, 2, 2]), device);
        let labels =
            Tensor::<3, Int>::from_data(TensorData::new(vec![0i64, 1, 2, 2], [1, 2, 2]), device);
        let valid = Tensor::<3, Bool>::from_data(
            TensorData::new(vec![true, true, false, true], [1, 2, 2]),
            device,
        );
        let target = Target::new(labels, valid).unwrap();
        let weights = Tensor::<1>::from_floats([1.0, 2.0, 0.5], device);
        (logits, target, weights)
    }

    #[test]
    fn weighted_ce_hand_example() {
        let d = Device::flex();
        let (logits, target, weights) = example(&d);
        let weighted: f32 = weighted_cross_entropy(logits.clone(), &target, Some(&weights))
            .unwrap()
            .into_scalar();
        assert!((weighted - 0.939_893).abs() < 1e-5, "{weighted}");
        let plain: f32 = weighted_cross_entropy(logits, &target, None)
            .unwrap()
            .into_scalar();
        assert!((plain - 1.133_732_5).abs() < 1e-5, "{plain}");
    }

    #[test]
    fn weighted_ce_hand_gradient() {
        let d = Device::flex().autodiff();
        let (logits, target, weights) = example(&d);
        let logits = logits.require_grad();
        let loss = weighted_cross_entropy(logits.clone(), &target, Some(&weights)).unwrap();
        let grads = loss.backward();
        let g = logits
            .grad(&grads)
            .unwrap()
            .try_into_vec_as::<f32>()
            .unwrap();
        // Layout [c * 4 + pixel].
        assert!((g[0] + 0.190_476_2).abs() < 1e-5, "{}", g[0]);
        assert!((g[4] - 0.095_238_1).abs() < 1e-5, "{}", g[4]);
        for c in 0..3 {
            assert_eq!(g[c * 4 + 2], 0.0, "invalid pixel has gradient");
        }
    }

    #[test]
    fn no_valid_pixels_gives_zero() {
        let d = Device::flex();
        let (logits, target, weights) = example(&d);
        let nothing = Tensor::<3, Bool>::from_data(TensorData::new(vec![false; 4], [1, 2, 2]), &d);
        let none = Target::new(target.labels, nothing).unwrap();
        let loss: f32 = weighted_cross_entropy(logits, &none, Some(&weights))
            .unwrap()
            .into_scalar();
        assert_eq!(loss, 0.0);
    }

    #[test]
    fn wrong_weight_shape_is_an_error() {
        let d = Device::flex();
        let (logits, target, _) = example(&d);
        let weights = Tensor::<1>::from_floats([1.0, 2.0], &d);
        assert!(matches!(
            weighted_cross_entropy(logits, &target, Some(&weights)),
            Err(LossError::Shape { .. })
        ));
    }
}
