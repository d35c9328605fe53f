//! The model's output classes: which logit channel stands for which dataset class.
//!
//! A base model's head outputs channel 0 = background (everything that is not a base class)
//! followed by the base classes in increasing train id. Few-shot adaptation appends the novel
//! classes after them, so the served logits are `[background, base..., novel...]`. The same
//! table maps training labels to target channels and served channels back to train ids, so
//! export and runtime agree by construction.

use serde::{Deserialize, Serialize};

use crate::classes::{DatasetClasses, Role, TrainId};
use crate::config::InvalidValue;

/// Target value of a pixel that no loss counts (ignored label or empty pixel).
pub const IGNORE_TARGET: u8 = u8::MAX;

/// What an output channel stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ChannelRole {
    /// Everything the model has no class for; published as the ignore train id.
    Background,
    /// A class learnt in the base stage.
    Base,
    /// A class learnt by few-shot adaptation.
    Novel,
}

/// One output channel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputClass {
    /// The dataset train id published for this channel (the ignore id for background).
    pub train_id: TrainId,
    /// The raw label id written for this channel in `.label` files.
    pub raw_id: u32,
    /// Class name.
    pub name: String,
    /// Display colour, blue-green-red.
    pub colour_bgr: [u8; 3],
    /// What the channel stands for.
    pub role: ChannelRole,
}

/// How the labels of one training stage become target channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetPolicy {
    /// Base stage, as the paper's text says: novel classes are trained as background.
    BaseNovelAsBackground,
    /// Base stage, as the authors' later code does: novel points are ignored.
    BaseNovelIgnored,
    /// Few-shot stage: novel classes are foreground, every other labelled point background.
    NovelForeground,
    /// Every class of the table is its own target (evaluation-style, all classes known).
    AllClasses,
}

/// The ordered output channels of a model.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassTable {
    /// Channels in logit order.
    pub channels: Vec<OutputClass>,
}

impl ClassTable {
    fn entry(classes: &DatasetClasses, id: TrainId, role: ChannelRole) -> OutputClass {
        let train = &classes.train[usize::from(id)];
        OutputClass {
            train_id: id,
            raw_id: classes.raw_of_train[usize::from(id)],
            name: if role == ChannelRole::Background {
                "background".to_string()
            } else {
                train.name.clone()
            },
            colour_bgr: train.colour_bgr,
            role,
        }
    }

    /// The base model's channels: background, then the base classes.
    pub fn base(classes: &DatasetClasses) -> Self {
        let mut channels = vec![Self::entry(
            classes,
            classes.ignore_id(),
            ChannelRole::Background,
        )];
        channels.extend(
            classes
                .base_ids()
                .into_iter()
                .map(|id| Self::entry(classes, id, ChannelRole::Base)),
        );
        Self { channels }
    }

    /// The adapted model's channels: the base table followed by the novel classes.
    pub fn with_novel(classes: &DatasetClasses) -> Self {
        let mut table = Self::base(classes);
        table.channels.extend(
            classes
                .novel_ids()
                .into_iter()
                .map(|id| Self::entry(classes, id, ChannelRole::Novel)),
        );
        table
    }

    /// Number of channels.
    pub fn len(&self) -> usize {
        self.channels.len()
    }

    /// True if the table has no channel.
    pub fn is_empty(&self) -> bool {
        self.channels.is_empty()
    }

    /// Channels with `role`, in logit order.
    pub fn channels_with(&self, role: ChannelRole) -> Vec<usize> {
        (0..self.channels.len())
            .filter(|&c| self.channels[c].role == role)
            .collect()
    }

    /// Per channel, the train id to publish: `channel_to_train()[c]`.
    pub fn channel_to_train(&self) -> Vec<TrainId> {
        self.channels.iter().map(|c| c.train_id).collect()
    }

    /// A lookup from train id to target channel for a training stage; the ignore id (and,
    /// by policy, other ids) maps to [`IGNORE_TARGET`].
    pub fn target_map(&self, classes: &DatasetClasses, policy: TargetPolicy) -> [u8; 256] {
        let mut map = [IGNORE_TARGET; 256];
        let background = self
            .channels
            .iter()
            .position(|c| c.role == ChannelRole::Background);
        for class in &classes.train {
            let own = self
                .channels
                .iter()
                .position(|c| c.role != ChannelRole::Background && c.train_id == class.id);
            let role = classes.role(class.id);
            let target = match (role, policy) {
                (Role::Ignored, _) => None,
                (_, TargetPolicy::AllClasses) => own.or(background),
                (Role::Base, TargetPolicy::NovelForeground) => background,
                (Role::Novel, TargetPolicy::BaseNovelIgnored) => None,
                (Role::Novel, TargetPolicy::BaseNovelAsBackground) => background,
                _ => own.or(background),
            };
            if let Some(t) = target {
                map[usize::from(class.id)] = t as u8;
            }
        }
        map
    }

    /// Checks the table's structure: one background channel, first; no class twice; at
    /// most 254 channels (so a channel index fits a target byte beside [`IGNORE_TARGET`]).
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if self.channels.is_empty() || self.channels.len() >= usize::from(IGNORE_TARGET) {
            return Err(InvalidValue::new(
                "classes.channels",
                format!("{} channels, expected 1 to 254", self.channels.len()),
            ));
        }
        if self.channels[0].role != ChannelRole::Background {
            return Err(InvalidValue::new(
                "classes.channels[0].role",
                "channel 0 must be the background",
            ));
        }
        for (i, c) in self.channels.iter().enumerate().skip(1) {
            let key = format!("classes.channels[{i}]");
            if c.role == ChannelRole::Background {
                return Err(InvalidValue::new(
                    format!("{key}.role"),
                    "only channel 0 may be the background",
                ));
            }
            if self.channels[1..i].iter().any(|o| o.train_id == c.train_id) {
                return Err(InvalidValue::new(
                    format!("{key}.train_id"),
                    format!("train id {} has two channels", c.train_id),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kitti() -> DatasetClasses {
        DatasetClasses::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../configs/semantic-kitti.toml"),
        )
        .unwrap()
    }

    #[test]
    fn base_and_adapted_tables_have_the_papers_layout() {
        let classes = kitti();
        let base = ClassTable::base(&classes);
        assert_eq!(base.len(), 16);
        assert_eq!(base.channels[0].role, ChannelRole::Background);
        assert_eq!(base.channels[0].train_id, 0);
        assert_eq!(base.channels[1].name, "bicycle");
        let full = ClassTable::with_novel(&classes);
        assert_eq!(full.len(), 20);
        assert_eq!(
            full.channel_to_train()[16..].to_vec(),
            vec![1, 6, 7, 8],
            "novel channels follow the base ones"
        );
        full.validate().unwrap();
    }

    #[test]
    fn target_maps_follow_each_stage() {
        let classes = kitti();
        let base = ClassTable::base(&classes);
        let full = ClassTable::with_novel(&classes);
        let bg = base.target_map(&classes, TargetPolicy::BaseNovelAsBackground);
        assert_eq!(bg[0], IGNORE_TARGET);
        assert_eq!(bg[1], 0, "car is background in the base stage");
        assert_eq!(bg[2], 1, "bicycle is base channel 1");
        assert_eq!(bg[19], 15);
        let ig = base.target_map(&classes, TargetPolicy::BaseNovelIgnored);
        assert_eq!(ig[1], IGNORE_TARGET);
        assert_eq!(ig[2], 1);
        let fs = full.target_map(&classes, TargetPolicy::NovelForeground);
        assert_eq!(
            fs[2], 0,
            "base classes are background in the few-shot stage"
        );
        assert_eq!(fs[1], 16);
        assert_eq!(fs[8], 19);
        let all = full.target_map(&classes, TargetPolicy::AllClasses);
        assert_eq!((all[1], all[2], all[0]), (16, 1, IGNORE_TARGET));
    }

    #[test]
    fn duplicate_class_is_refused() {
        let classes = kitti();
        let mut table = ClassTable::with_novel(&classes);
        table.channels[17].train_id = 1;
        let err = table.validate().unwrap_err();
        assert_eq!(err.key, "classes.channels[17].train_id");
    }
}
