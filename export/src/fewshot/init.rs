//! MiB's initialisation of the novel head.
//!
//! Each novel class starts as a copy of the background classifier, and the background bias
//! and every novel bias become `b_bg - ln(N + 1)`. The `N + 1` channels that share the old
//! background logit then split its probability exactly: at step 0 the summed probability of
//! background + novel equals the base model's background probability, and every base class
//! keeps its probability. Fine-tuning starts from the base model's predictions instead of
//! from a random head that would first have to be unlearned.

use burn::module::Param;
use burn::tensor::Tensor;

use crate::model::{Head, ModelError, SegmentationModel};

/// `base` (one head whose channel 0 is the background) with a novel head of `novel` classes
/// appended, initialised the MiB way (see the module docs).
pub fn with_mib_novel_head(
    mut base: SegmentationModel,
    novel: usize,
) -> Result<SegmentationModel, ModelError> {
    if base.heads.len() != 1 {
        return Err(ModelError::NotABaseModel("it must have exactly one head"));
    }
    let head = &mut base.heads[0];
    let device = head.conv.weight.val().device();
    let bias = head
        .conv
        .bias
        .as_ref()
        .ok_or(ModelError::NotABaseModel("its head has no bias"))?
        .val();
    let old = bias.dims()[0];
    let shift = ((novel + 1) as f64).ln();
    let background_bias = bias.clone().narrow(0, 0, 1).sub_scalar(shift);
    let background_weight = head.conv.weight.val().narrow(0, 0, 1);
    // New parameters are leaves: cut them from the computation that made them.
    head.conv.bias = Some(Param::from_tensor(
        Tensor::cat(vec![background_bias.clone(), bias.narrow(0, 1, old - 1)], 0).detach(),
    ));
    let mut novel_head = Head::new(head.features(), novel, &device)?;
    novel_head.conv.weight = Param::from_tensor(background_weight.repeat_dim(0, novel).detach());
    novel_head.conv.bias = Some(Param::from_tensor(
        background_bias.repeat_dim(0, novel).detach(),
    ));
    base.push_head(novel_head)?;
    Ok(base)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelConfig;
    use burn::module::Module;
    use burn::tensor::activation::softmax;
    use burn::tensor::{Device, Distribution};

    #[test]
    fn at_step_0_base_predictions_are_the_base_models() {
        let d = Device::flex();
        let base = SegmentationModel::new(&ModelConfig::tiny(), 16, &d)
            .unwrap()
            .valid();
        let tuned = with_mib_novel_head(base.clone(), 4).unwrap();
        assert_eq!(tuned.classes(), 20);
        let x = Tensor::<4>::random([1, 5, 16, 64], Distribution::Normal(0.0, 2.0), &d);
        let p_base: Vec<f32> = softmax(base.forward(x.clone()), 1)
            .try_into_vec_as::<f32>()
            .unwrap();
        let p_tuned: Vec<f32> = softmax(tuned.forward(x), 1)
            .try_into_vec_as::<f32>()
            .unwrap();
        let pixels = 16 * 64;
        for p in 0..pixels {
            // Base classes keep their probabilities.
            for c in 1..16 {
                let (a, b) = (p_base[c * pixels + p], p_tuned[c * pixels + p]);
                assert!((a - b).abs() < 1e-5, "pixel {p} class {c}: {a} vs {b}");
            }
            // Background + novel share the old background probability equally.
            let merged: f32 = [0, 16, 17, 18, 19]
                .iter()
                .map(|&c| p_tuned[c * pixels + p])
                .sum();
            let bg = p_base[p];
            assert!((merged - bg).abs() < 1e-5, "pixel {p}: {merged} vs {bg}");
            assert!((p_tuned[16 * pixels + p] - bg / 5.0).abs() < 1e-5);
        }
        // Hence the arg-max over the base classes is unchanged wherever a base class wins.
        for p in 0..pixels {
            let best = |probs: &[f32], from: usize| {
                (from..16)
                    .max_by(|&a, &b| probs[a * pixels + p].total_cmp(&probs[b * pixels + p]))
                    .unwrap()
            };
            assert_eq!(best(&p_base, 1), best(&p_tuned, 1));
        }
    }
}
