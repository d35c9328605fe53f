//! Training losses, all masked by a per-pixel validity mask.
//!
//! A [`Target`] pairs class indices `[B, H, W]` with a validity mask `[B, H, W]`: invalid pixels
//! (an empty range-image pixel, an ignored label) contribute nothing to any loss, neither value
//! nor gradient. Build it from a mask ([`Target::new`]), from a label value to ignore
//! ([`Target::from_labels`]), or both ([`Target::and_mask`]). The same type serves the base stage
//! (weighted CE + Lovasz-softmax, [`base_loss`]) and the few-shot stage, whose unbiased CE and
//! KD reuse [`cross_entropy::masked_nll`] on their own log-probabilities and
//! [`Target::valid_weights`] for per-pixel averaging.

pub mod cross_entropy;
pub mod fewshot;
pub mod lovasz;

use burn::tensor::{Bool, Int, Tensor};

pub use cross_entropy::{LOG_PROB_FLOOR, masked_nll, weighted_cross_entropy};
pub use lovasz::lovasz_softmax;

/// Errors of the loss functions: shapes that disagree, labels outside the class range, bad
/// class frequencies.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LossError {
    /// Two tensors that must agree in shape do not.
    #[error("{what}: expected shape {expected:?}, got {got:?}")]
    Shape {
        /// Which tensor.
        what: &'static str,
        /// The shape it must have.
        expected: Vec<usize>,
        /// The shape it has.
        got: Vec<usize>,
    },
    /// A valid pixel's label is not a class index of the logits.
    #[error("label {label} of a valid pixel is outside 0..{classes}")]
    LabelOutOfRange {
        /// The offending label.
        label: i64,
        /// Number of classes (channels of the logits).
        classes: usize,
    },
    /// A class frequency is negative or not finite.
    #[error("class frequency [{index}] = {value} is not a finite non-negative number")]
    Frequency {
        /// Class index.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// The class frequencies are empty or sum to zero over the non-ignored classes.
    #[error("class frequencies are empty or all zero")]
    NoFrequencies,
    /// An ignored class id is not an index of the frequency table.
    #[error("ignored class {index} is outside 0..{classes}")]
    IgnoredOutOfRange {
        /// The ignored id.
        index: usize,
        /// Length of the frequency table.
        classes: usize,
    },
    /// Reading a tensor back to the host failed.
    #[error("reading {what} back from the device: {reason}")]
    Read {
        /// Which tensor.
        what: &'static str,
        /// The backend's message.
        reason: String,
    },
}

/// Class indices with a validity mask; the argument of every loss here.
#[derive(Debug, Clone)]
pub struct Target {
    /// Class index per pixel, `[B, H, W]`; 0 wherever `valid` is false, so it can always index.
    pub labels: Tensor<3, Int>,
    /// Whether the pixel trains, `[B, H, W]`.
    pub valid: Tensor<3, Bool>,
}

impl Target {
    /// Labels with an explicit validity mask of the same shape. Labels of invalid pixels are
    /// replaced by 0 (any value is accepted there).
    pub fn new(labels: Tensor<3, Int>, valid: Tensor<3, Bool>) -> Result<Self, LossError> {
        if labels.dims() != valid.dims() {
            return Err(LossError::Shape {
                what: "validity mask",
                expected: labels.dims().to_vec(),
                got: valid.dims().to_vec(),
            });
        }
        let labels = labels.mask_fill(valid.clone().bool_not(), 0);
        Ok(Self { labels, valid })
    }

    /// Labels where the value `ignore` marks pixels that do not train.
    pub fn from_labels(labels: Tensor<3, Int>, ignore: i64) -> Self {
        let valid = labels.clone().not_equal_elem(ignore);
        let labels = labels.mask_fill(valid.clone().bool_not(), 0);
        Self { labels, valid }
    }

    /// Also invalidates every pixel where `mask` is false (e.g. empty range-image pixels).
    pub fn and_mask(self, mask: Tensor<3, Bool>) -> Result<Self, LossError> {
        if mask.dims() != self.valid.dims() {
            return Err(LossError::Shape {
                what: "extra mask",
                expected: self.valid.dims().to_vec(),
                got: mask.dims().to_vec(),
            });
        }
        Self::new(self.labels, self.valid.bool_and(mask))
    }

    /// Shape `[B, H, W]`.
    pub fn dims(&self) -> [usize; 3] {
        self.labels.dims()
    }

    /// The mask as floats (1 valid, 0 not), `[B, H, W]`: multiply a per-pixel loss by it and
    /// divide by [`valid_count`](Self::valid_count) for a masked mean.
    pub fn valid_weights(&self) -> Tensor<3> {
        self.valid.clone().float()
    }

    /// Number of valid pixels (reads one scalar back from the device).
    pub fn valid_count(&self) -> Result<usize, LossError> {
        let n: i64 = self
            .valid
            .clone()
            .int()
            .sum()
            .try_into_scalar()
            .map_err(|e| LossError::Read {
                what: "valid count",
                reason: format!("{e:?}"),
            })?;
        Ok(n.max(0) as usize)
    }

    /// Checks that this target fits logits `[B, K, H, W]`: same `B, H, W` and every valid
    /// label below `K` (reads one scalar back from the device).
    pub fn check_logits(&self, dims: [usize; 4]) -> Result<(), LossError> {
        let [b, k, h, w] = dims;
        if self.dims() != [b, h, w] {
            return Err(LossError::Shape {
                what: "target",
                expected: vec![b, h, w],
                got: self.dims().to_vec(),
            });
        }
        let max: i64 =
            self.labels
                .clone()
                .max()
                .try_into_scalar()
                .map_err(|e| LossError::Read {
                    what: "labels",
                    reason: format!("{e:?}"),
                })?;
        let min: i64 =
            self.labels
                .clone()
                .min()
                .try_into_scalar()
                .map_err(|e| LossError::Read {
                    what: "labels",
                    reason: format!("{e:?}"),
                })?;
        for label in [min, max] {
            if label < 0 || label as usize >= k {
                return Err(LossError::LabelOutOfRange { label, classes: k });
            }
        }
        Ok(())
    }
}

/// Class weights `w_c = (1 / (f_c + 0.001))^power` with `f` the class frequencies normalised to
/// sum to 1 (so counts or fractions both work), and `w_c = 0` for ignored ids. `power = 1` is
/// SalsaNext's weighting; a smaller power softens it where rare classes are extremely rare.
pub fn class_weights(freqs: &[f64], ignored: &[usize], power: f64) -> Result<Vec<f32>, LossError> {
    /// SalsaNext's `epsilon_w`.
    const EPSILON_W: f64 = 0.001;
    if let Some((index, &value)) = freqs
        .iter()
        .enumerate()
        .find(|(_, f)| !f.is_finite() || **f < 0.0)
    {
        return Err(LossError::Frequency { index, value });
    }
    if let Some(&index) = ignored.iter().find(|&&i| i >= freqs.len()) {
        return Err(LossError::IgnoredOutOfRange {
            index,
            classes: freqs.len(),
        });
    }
    let total: f64 = freqs.iter().sum();
    if freqs.is_empty() || total <= 0.0 {
        return Err(LossError::NoFrequencies);
    }
    Ok(freqs
        .iter()
        .enumerate()
        .map(|(i, f)| {
            if ignored.contains(&i) {
                0.0
            } else {
                (1.0 / (f / total + EPSILON_W)).powf(power) as f32
            }
        })
        .collect())
}

/// The base-stage loss L1 = weighted CE (on logits) + Lovasz-softmax (on their softmax).
/// `weights` are per class (see [`class_weights`]); `None` is the unweighted CE.
pub fn base_loss(
    logits: Tensor<4>,
    target: &Target,
    weights: Option<&Tensor<1>>,
) -> Result<Tensor<1>, LossError> {
    let ce = weighted_cross_entropy(logits.clone(), target, weights)?;
    Ok(ce + softmax_lovasz(logits, target)?)
}

/// Lovasz-softmax over every channel of `logits`' softmax: the base stage's second term.
pub fn softmax_lovasz(logits: Tensor<4>, target: &Target) -> Result<Tensor<1>, LossError> {
    lovasz_softmax(burn::tensor::activation::softmax(logits, 1), target)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn class_weights_match_salsanext() {
        let w = class_weights(&[0.5, 0.25, 0.25, 0.0], &[0], 1.0).unwrap();
        assert_eq!(w[0], 0.0);
        assert!((w[1] - 1.0 / 0.251).abs() < 1e-4);
        assert!((w[3] - 1000.0).abs() < 1e-2);
        // Counts give the same weights as fractions.
        assert_eq!(
            class_weights(&[50.0, 25.0, 25.0, 0.0], &[0], 1.0).unwrap(),
            w
        );
        assert!(matches!(
            class_weights(&[0.5, -1.0], &[], 1.0),
            Err(LossError::Frequency { index: 1, .. })
        ));
        assert!(class_weights(&[0.5], &[3], 1.0).is_err());
        assert!(class_weights(&[], &[], 1.0).is_err());
    }

    #[test]
    fn the_weight_power_softens_the_ratio_of_rare_to_common() {
        let freqs = [0.999, 0.001];
        let full = class_weights(&freqs, &[], 1.0).unwrap();
        let sqrt = class_weights(&freqs, &[], 0.5).unwrap();
        assert!((sqrt[0] - full[0].sqrt()).abs() < 1e-5);
        assert!((sqrt[1] - full[1].sqrt()).abs() < 1e-3);
        assert!(sqrt[1] / sqrt[0] < full[1] / full[0]);
    }

    #[test]
    fn base_loss_gradients_are_finite_and_masked() {
        use burn::tensor::Distribution;
        let d = Device::flex().autodiff();
        let (b, k, h, w) = (2, 5, 4, 8);
        let logits =
            Tensor::<4>::random([b, k, h, w], Distribution::Normal(0.0, 3.0), &d).require_grad();
        // Labels 0..k, with 0 ignored, plus an "empty pixel" mask on column 0.
        let labels: Vec<i64> = (0..b * h * w)
            .map(|i| ((i * 7 + i / 3) % k) as i64)
            .collect();
        let labels = Tensor::<3, Int>::from_data(TensorData::new(labels.clone(), [b, h, w]), &d);
        let filled: Vec<bool> = (0..b * h * w).map(|i| i % w != 0).collect();
        let filled = Tensor::<3, Bool>::from_data(TensorData::new(filled, [b, h, w]), &d);
        let target = Target::from_labels(labels, 0).and_mask(filled).unwrap();
        let weights = Tensor::<1>::from_floats([0.0, 1.0, 2.0, 3.0, 4.0], &d);
        let loss = base_loss(logits.clone(), &target, Some(&weights)).unwrap();
        let value: f32 = loss.clone().into_scalar();
        assert!(value.is_finite() && value > 0.0, "{value}");
        let grads = loss.backward();
        let g = logits.grad(&grads).unwrap();
        let host = g.clone().try_into_vec_as::<f32>().unwrap();
        assert!(host.iter().all(|v| v.is_finite()));
        assert!(host.iter().any(|v| *v != 0.0));
        // Invalid pixels get no gradient in any channel.
        let invalid = target
            .valid
            .clone()
            .bool_not()
            .float()
            .unsqueeze_dim::<4>(1);
        let leaked: f32 = (g.abs() * invalid.inner()).sum().into_scalar();
        assert_eq!(leaked, 0.0);
    }

    #[test]
    fn target_masks_combine() {
        let d = Device::flex();
        let labels =
            Tensor::<3, Int>::from_data(TensorData::new(vec![0i64, 3, 2, 1], [1, 2, 2]), &d);
        let t = Target::from_labels(labels, 0);
        assert_eq!(t.valid_count().unwrap(), 3);
        let empty = Tensor::<3, Bool>::from_data(
            TensorData::new(vec![true, true, false, true], [1, 2, 2]),
            &d,
        );
        let t = t.and_mask(empty).unwrap();
        assert_eq!(t.valid_count().unwrap(), 2);
        assert_eq!(
            t.labels.clone().try_into_vec_as::<i64>().unwrap(),
            vec![0, 3, 0, 1]
        );
        assert!(t.check_logits([1, 4, 2, 2]).is_ok());
        assert!(matches!(
            t.check_logits([1, 3, 2, 2]),
            Err(LossError::LabelOutOfRange { label: 3, .. })
        ));
        assert!(t.check_logits([1, 4, 2, 3]).is_err());
    }
}
