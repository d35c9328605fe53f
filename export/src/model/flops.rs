//! Analytic cost of a [`ModelConfig`]: FLOPs and parameter counts, without building the model.
//!
//! FLOPs are `2 x` the multiply-adds of the convolutions (weights only). BatchNorm, LeakyReLU,
//! biases, additions, concatenations, pixel shuffles, upsampling and pooling are not counted:
//! they are memory-bound and together well under 5% of the multiply-adds here. This is the
//! convention of the "GFLOP" figures quoted for SalsaNext (62 GMAC = 125 GFLOP at 64 x 2048).

use super::config::ModelConfig;

/// Cost of one stage of the network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StageCost {
    /// Stage name, e.g. `encoder[2]`.
    pub name: String,
    /// Multiply-adds of its convolutions.
    pub macs: u64,
    /// Parameters (conv weights and biases, BN scale and shift).
    pub params: u64,
    /// BatchNorm channels (each also holds a running mean and variance, which burn's
    /// `Module::num_params` counts but which are not trained).
    pub bn_channels: u64,
}

/// Per-stage costs of the backbone and one head of `classes` outputs at `height x width`.
/// Sizes are taken as given (integer division at each pooling, as the network does); check
/// them with [`ModelConfig::check_input`] first.
pub fn stage_costs(
    config: &ModelConfig,
    height: usize,
    width: usize,
    classes: usize,
) -> Vec<StageCost> {
    let mut stages = Vec::new();
    let [sh, sw] = config.stem_stride;
    let (mut h, mut w) = (height / sh.max(1), width / sw.max(1));
    let cw = config.context_width;

    // conv: (cin, cout, kernel area, pixels) -> (macs, params incl. bias)
    let conv = |cin: usize, cout: usize, k: usize, px: usize| -> (u64, u64) {
        let weights = (cin * cout * k) as u64;
        (weights * px as u64, weights + cout as u64)
    };
    // BatchNorm channels of a stage; each has a trained scale and shift.
    let bn = |c: usize| c as u64;
    let mut push = |name: String, parts: &[(u64, u64)], bn_channels: u64| {
        stages.push(StageCost {
            name,
            macs: parts.iter().map(|p| p.0).sum(),
            params: parts.iter().map(|p| p.1).sum::<u64>() + 2 * bn_channels,
            bn_channels,
        });
    };

    for i in 0..config.context_blocks {
        let (cin, k) = if i == 0 {
            (config.in_channels, sh * sw)
        } else {
            (cw, 1)
        };
        let px = h * w;
        push(
            format!("context[{i}]"),
            &[
                conv(cin, cw, k, px),
                conv(cw, cw, 9, px),
                conv(cw, cw, 9, px),
            ],
            bn(cw) * 2,
        );
    }

    let pooled = config.pooled_blocks();
    let mut cin = cw;
    let mut skips = Vec::new();
    for (i, &c) in config.encoder_widths.iter().enumerate() {
        let px = h * w;
        push(
            format!("encoder[{i}]"),
            &[
                conv(cin, c, 1, px),
                conv(cin, c, 9, px),
                conv(c, c, 9, px),
                conv(c, c, 4, px),
                conv(3 * c, c, 1, px),
            ],
            bn(c) * 4,
        );
        if i < pooled {
            skips.push((c, h, w));
            // AvgPool 3x3, stride 2, pad 1: floor((n - 1) / 2) + 1.
            h = h.div_ceil(2);
            w = w.div_ceil(2);
        }
        cin = c;
    }

    for (i, &c) in config.decoder_widths.iter().enumerate() {
        let Some((skip, sh_, sw_)) = skips.pop() else {
            break;
        };
        let px = sh_ * sw_;
        push(
            format!("decoder[{i}]"),
            &[
                conv(cin / 4 + skip, c, 9, px),
                conv(c, c, 9, px),
                conv(c, c, 4, px),
                conv(3 * c, c, 1, px),
            ],
            bn(c) * 4,
        );
        cin = c;
    }

    let full = height * width;
    if config.has_tail() {
        push(
            "tail".to_string(),
            &[conv(cin + config.in_channels, config.tail_width, 1, full)],
            bn(config.tail_width),
        );
        cin = config.tail_width;
    }
    push("head".to_string(), &[conv(cin, classes, 1, full)], 0);
    stages
}

impl ModelConfig {
    /// FLOPs (2 x conv multiply-adds) of the backbone at `height x width`.
    pub fn backbone_flops(&self, height: usize, width: usize) -> u64 {
        stage_costs(self, height, width, 0)
            .iter()
            .filter(|s| s.name != "head")
            .map(|s| 2 * s.macs)
            .sum()
    }

    /// FLOPs of a head of `classes` outputs at `height x width`.
    pub fn head_flops(&self, height: usize, width: usize, classes: usize) -> u64 {
        2 * (self.feature_channels() * classes * height * width) as u64
    }

    /// FLOPs of backbone plus a head of `classes` outputs at `height x width`.
    pub fn flops(&self, height: usize, width: usize, classes: usize) -> u64 {
        self.backbone_flops(height, width) + self.head_flops(height, width, classes)
    }

    /// Trainable parameters of the backbone (conv weights and biases, BN scale and shift;
    /// BN running statistics are not parameters).
    pub fn backbone_params(&self) -> u64 {
        stage_costs(self, 0, 0, 0)
            .iter()
            .filter(|s| s.name != "head")
            .map(|s| s.params)
            .sum()
    }

    /// BatchNorm running-statistic values (mean and variance per BN channel): not trained,
    /// but counted by burn's `Module::num_params`, which equals
    /// `num_params(classes) + running_stats()`.
    pub fn running_stats(&self) -> u64 {
        stage_costs(self, 0, 0, 0)
            .iter()
            .map(|s| 2 * s.bn_channels)
            .sum()
    }

    /// Parameters of backbone plus a head of `classes` outputs.
    pub fn num_params(&self, classes: usize) -> u64 {
        self.backbone_params() + (self.feature_channels() * classes + classes) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::SegmentationModel;
    use burn::module::Module;
    use burn::tensor::Device;

    #[test]
    fn paper_preset_matches_salsanext() {
        let paper = ModelConfig::paper();
        // SalsaNext: ~62 GMAC per 64 x 2048 scan, 6.7 M parameters (facts.md, Speed anchors).
        let gflop = paper.flops(64, 2048, 20) as f64 / 1e9;
        assert!((120.0..130.0).contains(&gflop), "{gflop}");
        let mparams = paper.num_params(20) as f64 / 1e6;
        assert!((6.6..6.8).contains(&mparams), "{mparams}");
    }

    /// Prints the per-stage cost of both presets (`cargo test -- --nocapture presets_cost`).
    #[test]
    fn presets_cost() {
        for (name, config) in [
            ("small", ModelConfig::small()),
            ("paper", ModelConfig::paper()),
        ] {
            println!(
                "{name}: {:.4} M params, backbone {:.3} GFLOP + 16-class head {:.3} GFLOP at 64x2048",
                config.num_params(16) as f64 / 1e6,
                config.backbone_flops(64, 2048) as f64 / 1e9,
                config.head_flops(64, 2048, 16) as f64 / 1e9,
            );
            for s in stage_costs(&config, 64, 2048, 16) {
                println!(
                    "  {:<11} {:8.3} GFLOP {:9} params",
                    s.name,
                    2.0 * s.macs as f64 / 1e9,
                    s.params
                );
            }
        }
    }

    #[test]
    fn small_preset_meets_the_latency_budget() {
        let gflop = ModelConfig::small().flops(64, 2048, 16) as f64 / 1e9;
        assert!(gflop <= 2.0, "{gflop}");
    }

    #[test]
    fn analytic_params_match_the_built_model() {
        let d = Device::flex();
        for config in [ModelConfig::small(), ModelConfig::paper()] {
            let model = SegmentationModel::new(&config, 16, &d).unwrap();
            assert_eq!(
                model.num_params() as u64,
                config.num_params(16) + config.running_stats()
            );
        }
    }
}
