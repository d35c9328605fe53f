//! [`ModelConfig`]: the widths and shape of the SalsaNext-family backbone.
//!
//! Every key is required and unknown keys are errors (the repository's config convention), so a
//! config file always says the whole model. Two named presets exist: [`ModelConfig::paper`]
//! (SalsaNext's own widths) and [`ModelConfig::small`] (the default, sized for the runtime's
//! latency budget on a 2-core CPU).

use serde::{Deserialize, Serialize};

/// Why a [`ModelConfig`] was refused: the offending key and the reason.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ModelConfigError {
    /// A key holds a value the model cannot be built from.
    #[error("model config key `{key}`: {reason}")]
    Invalid {
        /// The config key, e.g. `decoder_widths[2]`.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The TOML text did not parse into a [`ModelConfig`] (syntax, missing or unknown key).
    #[error("model config does not parse: {0}")]
    Parse(String),
    /// A preset name that [`ModelConfig::preset`] does not know.
    #[error("unknown model preset `{0}` (known: {known})", known = PRESETS.join(", "))]
    UnknownPreset(String),
    /// An input size the network cannot take.
    #[error("input {height}x{width}: {reason}")]
    InputSize {
        /// Image height (rows).
        height: usize,
        /// Image width (columns, azimuth).
        width: usize,
        /// Why it does not fit.
        reason: String,
    },
}

/// Names accepted by [`ModelConfig::preset`].
pub const PRESETS: [&str; 3] = ["small", "paper", "tiny"];

/// Shape of the backbone: widths per stage, stem stride, dropout.
///
/// Layout (SalsaNext without its uncertainty part):
/// - stem: `context_blocks` residual context blocks of width `context_width`; the first one's
///   shortcut convolution has kernel = stride = `stem_stride` (a "patchify" convolution), so
///   the whole network below it runs at `H / stem_stride[0] x W / stem_stride[1]`;
/// - encoder: `encoder_widths.len() - 1` residual blocks followed by dropout and 3x3/2 average
///   pooling (their pre-pool outputs are the skips), then one residual block without pooling;
/// - decoder: one up block per pooled encoder block, `decoder_widths[i]` wide, each pixel-shuffles
///   its input x2 and joins the matching skip (deepest first);
/// - tail, only when `stem_stride != [1, 1]`: nearest upsampling back to full resolution,
///   concatenation with the raw input, 1x1 conv to `tail_width` + LeakyReLU + BN.
///
/// The backbone's output has [`ModelConfig::feature_channels`] channels at full resolution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Channels of the network input (5: range, x, y, z, remission).
    pub in_channels: usize,
    /// Width of the context (stem) blocks.
    pub context_width: usize,
    /// Number of residual context blocks (SalsaNext: 3).
    pub context_blocks: usize,
    /// Widths of the encoder's residual blocks: all but the last are followed by pooling.
    pub encoder_widths: Vec<usize>,
    /// Widths of the decoder's up blocks, deepest first; one per pooled encoder block.
    pub decoder_widths: Vec<usize>,
    /// Stride of the stem's first convolution, `[rows, columns]`; `[1, 1]` is SalsaNext.
    pub stem_stride: [usize; 2],
    /// Output width of the full-resolution tail; used only when `stem_stride != [1, 1]`.
    pub tail_width: usize,
    /// Channel-dropout probability in the dropout-carrying blocks (SalsaNext: 0.2).
    pub dropout: f64,
}

impl Default for ModelConfig {
    /// The [`small`](ModelConfig::small) preset.
    fn default() -> Self {
        Self::small()
    }
}

impl ModelConfig {
    /// SalsaNext's own widths (32 / 64-128-256-256-256 / 128-128-64-32), full-resolution stem:
    /// about 6.7 M parameters and 125 GFLOP at 64 x 2048 with a 16-class head.
    pub fn paper() -> Self {
        Self {
            in_channels: 5,
            context_width: 32,
            context_blocks: 3,
            encoder_widths: vec![64, 128, 256, 256, 256],
            decoder_widths: vec![128, 128, 64, 32],
            stem_stride: [1, 1],
            tail_width: 32,
            dropout: 0.2,
        }
    }

    /// The default: SalsaNext's topology at about 1/85 of its cost (1.48 GFLOP and 0.92 M
    /// parameters at 64 x 2048 with a 20-class head; 54-55 ms median for backbone + head in
    /// tract on one core of the 2-core development machine). The stem's patchify convolution
    /// takes 2 rows x 4 columns at a time, so the network below it runs at 32 x 512: an HDL-64
    /// scan's columns (0.18 degrees apart) are much denser than its rows (0.44 on average), so a
    /// pole, a bicycle or a motorcycle keeps twice the columns it kept under the 1 x 8 stem
    /// this replaced, for the same pixel count and therefore the same tract time (tract's cost
    /// here goes with pixels more than with multiply-adds). Against that stem, at the same
    /// widths and the same 40 epochs: mIoU_b 54.5 against 53.9 on the 600-scan validation
    /// sequence of the generator before the motorcycle rebalancing (pole 39.0 against 26.2,
    /// trunk and fence up 3-4; the ground classes, which live in the rows, down 1-4), and 91
    /// minutes of training against 95. Widening the deep stages instead (2.5 M parameters,
    /// 67 ms) fitted no faster. A full-resolution tail that sees the raw input again restores
    /// per-pixel detail for the 12-channel features.
    pub fn small() -> Self {
        Self {
            in_channels: 5,
            context_width: 16,
            context_blocks: 1,
            encoder_widths: vec![16, 32, 64, 96, 128],
            decoder_widths: vec![64, 32, 16, 16],
            stem_stride: [2, 4],
            tail_width: 12,
            dropout: 0.2,
        }
    }

    /// The smallest network of this topology (two pooled blocks, about 4k parameters): for
    /// tests and smoke runs that must train in seconds, never for serving.
    pub fn tiny() -> Self {
        Self {
            in_channels: 5,
            context_width: 4,
            context_blocks: 1,
            encoder_widths: vec![4, 8, 8],
            decoder_widths: vec![8, 4],
            stem_stride: [1, 2],
            tail_width: 6,
            dropout: 0.2,
        }
    }

    /// A named preset (see [`PRESETS`]).
    pub fn preset(name: &str) -> Result<Self, ModelConfigError> {
        match name {
            "small" | "default" => Ok(Self::small()),
            "paper" => Ok(Self::paper()),
            "tiny" => Ok(Self::tiny()),
            other => Err(ModelConfigError::UnknownPreset(other.to_string())),
        }
    }

    /// Parses and validates a TOML document holding exactly the keys of this struct.
    pub fn from_toml_str(text: &str) -> Result<Self, ModelConfigError> {
        let config: Self =
            toml::from_str(text).map_err(|e| ModelConfigError::Parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Number of pooled encoder blocks (SalsaNext: 4).
    pub fn pooled_blocks(&self) -> usize {
        self.encoder_widths.len().saturating_sub(1)
    }

    /// Whether the stem is strided, and therefore a full-resolution tail exists.
    pub fn has_tail(&self) -> bool {
        self.stem_stride != [1, 1]
    }

    /// Channels of the backbone's output features (the heads' input).
    pub fn feature_channels(&self) -> usize {
        if self.has_tail() {
            self.tail_width
        } else {
            self.decoder_widths
                .last()
                .copied()
                .unwrap_or(self.context_width)
        }
    }

    /// Factor `[rows, columns]` that the input height and width must be divisible by:
    /// the stem stride times 2 per pooled block.
    pub fn downsampling(&self) -> [usize; 2] {
        let pool = 1usize << self.pooled_blocks();
        [self.stem_stride[0] * pool, self.stem_stride[1] * pool]
    }

    /// Checks that an input of `height x width` fits [`downsampling`](Self::downsampling).
    pub fn check_input(&self, height: usize, width: usize) -> Result<(), ModelConfigError> {
        let [dh, dw] = self.downsampling();
        if height == 0 || width == 0 || !height.is_multiple_of(dh) || !width.is_multiple_of(dw) {
            return Err(ModelConfigError::InputSize {
                height,
                width,
                reason: format!("height and width must be positive multiples of {dh} and {dw}"),
            });
        }
        Ok(())
    }

    /// Checks every key; the error names the first offending key.
    pub fn validate(&self) -> Result<(), ModelConfigError> {
        let bad = |key: &str, reason: String| {
            Err(ModelConfigError::Invalid {
                key: key.to_string(),
                reason,
            })
        };
        if self.in_channels == 0 {
            return bad("in_channels", "must be at least 1".into());
        }
        if self.context_width == 0 {
            return bad("context_width", "must be at least 1".into());
        }
        if self.context_blocks == 0 {
            return bad("context_blocks", "must be at least 1".into());
        }
        if self.encoder_widths.len() < 2 {
            return bad(
                "encoder_widths",
                format!(
                    "needs at least one pooled block and the final unpooled one, got {} widths",
                    self.encoder_widths.len()
                ),
            );
        }
        if let Some(i) = self.encoder_widths.iter().position(|&w| w == 0) {
            return bad(&format!("encoder_widths[{i}]"), "must be at least 1".into());
        }
        if self.decoder_widths.len() != self.pooled_blocks() {
            return bad(
                "decoder_widths",
                format!(
                    "needs one width per pooled encoder block ({}), got {}",
                    self.pooled_blocks(),
                    self.decoder_widths.len()
                ),
            );
        }
        // Each up block pixel-shuffles its input x2, so that input's width must divide by 4.
        let mut below = self.encoder_widths[self.encoder_widths.len() - 1];
        for (i, &w) in self.decoder_widths.iter().enumerate() {
            if w == 0 {
                return bad(&format!("decoder_widths[{i}]"), "must be at least 1".into());
            }
            if !below.is_multiple_of(4) {
                let key = if i == 0 {
                    format!("encoder_widths[{}]", self.encoder_widths.len() - 1)
                } else {
                    format!("decoder_widths[{}]", i - 1)
                };
                return bad(
                    &key,
                    format!("{below} feeds a x2 pixel shuffle and must be a multiple of 4"),
                );
            }
            below = w;
        }
        if self.stem_stride.contains(&0) {
            return bad("stem_stride", "strides must be at least 1".into());
        }
        if self.stem_stride.iter().any(|&s| s > 8) {
            return bad("stem_stride", "strides above 8 are not supported".into());
        }
        if self.tail_width == 0 {
            return bad("tail_width", "must be at least 1".into());
        }
        if !self.dropout.is_finite() || !(0.0..1.0).contains(&self.dropout) {
            return bad("dropout", format!("{} is not in [0, 1)", self.dropout));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_downsample() {
        let paper = ModelConfig::paper();
        paper.validate().unwrap();
        assert_eq!(paper.downsampling(), [16, 16]);
        assert_eq!(paper.feature_channels(), 32);
        let small = ModelConfig::small();
        small.validate().unwrap();
        assert_eq!(small.downsampling(), [32, 64]);
        assert_eq!(small.feature_channels(), 12);
        assert!(small.check_input(64, 2048).is_ok());
        assert!(small.check_input(64, 2040).is_err());
        assert_eq!(ModelConfig::preset("default").unwrap(), small);
        assert!(matches!(
            ModelConfig::preset("huge"),
            Err(ModelConfigError::UnknownPreset(_))
        ));
    }

    #[test]
    fn toml_round_trip_and_unknown_keys() {
        let text = toml::to_string(&ModelConfig::small()).unwrap();
        assert_eq!(
            ModelConfig::from_toml_str(&text).unwrap(),
            ModelConfig::small()
        );
        let extra = format!("{text}\nwidth_multiplier = 2.0\n");
        assert!(matches!(
            ModelConfig::from_toml_str(&extra),
            Err(ModelConfigError::Parse(_))
        ));
        let missing = text.replace("dropout = 0.2", "");
        assert!(matches!(
            ModelConfig::from_toml_str(&missing),
            Err(ModelConfigError::Parse(_))
        ));
    }

    #[test]
    fn validation_names_the_key() {
        let mut c = ModelConfig::small();
        c.decoder_widths.pop();
        let err = c.validate().unwrap_err();
        assert!(err.to_string().contains("`decoder_widths`"), "{err}");

        let mut c = ModelConfig::small();
        c.decoder_widths[1] = 10; // feeds the next pixel shuffle: 10 % 4 != 0
        let err = c.validate().unwrap_err();
        assert!(err.to_string().contains("`decoder_widths[1]`"), "{err}");

        let mut c = ModelConfig::small();
        c.dropout = 1.0;
        let err = c.validate().unwrap_err();
        assert!(err.to_string().contains("`dropout`"), "{err}");
    }
}
