//! Rare-class crops: a share of the training crops is centred on a pixel of a class that the
//! scans hold little of, so that the losses meet those classes more often than uniform crops
//! would show them. Lovasz-softmax averages over the classes present in a crop, so a class
//! that is absent from most crops gets little of its gradient; weighting the cross-entropy
//! alone cannot make up for that.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use lidarseg_runtime::classes::table::{ChannelRole, ClassTable};
use lidarseg_runtime::config::InvalidValue;

/// `[data.focus]` of a training config: which base classes focused crops are centred on and
/// how often a crop is focused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FocusConfig {
    /// Base classes, by name, that a focused crop is centred on.
    pub classes: Vec<String>,
    /// Chance that a training crop is focused; a scan holding none of the classes keeps its
    /// uniform crop.
    pub probability: f64,
}

impl FocusConfig {
    /// Checks the probability lies in [0, 1] and the class list is non-empty and without
    /// repeats (which names are base classes is checked by [`Self::resolve`]).
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if !(0.0..=1.0).contains(&self.probability) {
            return Err(InvalidValue::new(
                "data.focus.probability",
                format!("{} must lie in [0, 1]", self.probability),
            ));
        }
        if self.classes.is_empty() {
            return Err(InvalidValue::new(
                "data.focus.classes",
                "must name at least one base class",
            ));
        }
        if let Some((i, name)) = self
            .classes
            .iter()
            .enumerate()
            .find(|(i, name)| self.classes[..*i].contains(name))
        {
            return Err(InvalidValue::new(
                "data.focus.classes",
                format!("`{name}` is named twice (entry {})", i + 1),
            ));
        }
        Ok(())
    }

    /// The target channels of the named classes in `table`; every name must be a base
    /// channel of it.
    pub fn resolve(&self, table: &ClassTable) -> Result<CropFocus, InvalidValue> {
        let base = table.channels_with(ChannelRole::Base);
        let name_of = |c: usize| table.channels[c].name.as_str();
        let channels = self
            .classes
            .iter()
            .map(|name| {
                base.iter()
                    .find(|&&c| name_of(c) == name)
                    .and_then(|&c| u8::try_from(c).ok())
                    .ok_or_else(|| {
                        let known: Vec<&str> = base.iter().map(|&c| name_of(c)).collect();
                        InvalidValue::new(
                            "data.focus.classes",
                            format!(
                                "`{name}` is not a base class of this run (base classes: {})",
                                known.join(", ")
                            ),
                        )
                    })
            })
            .collect::<Result<Vec<u8>, _>>()?;
        Ok(CropFocus::new(&channels, self.probability))
    }
}

/// Target channels that crops are centred on, and how often: the resolved [`FocusConfig`].
#[derive(Debug, Clone, PartialEq)]
pub struct CropFocus {
    /// Per target value, its index in the focus list, or `None`.
    slot: Box<[Option<usize>; 256]>,
    /// Number of focus channels.
    len: usize,
    probability: f64,
}

impl CropFocus {
    /// Focus on `channels` (target values) with `probability`; repeats count once.
    pub fn new(channels: &[u8], probability: f64) -> Self {
        let mut slot = Box::new([None; 256]);
        let mut len = 0;
        for &c in channels {
            if slot[usize::from(c)].is_none() {
                slot[usize::from(c)] = Some(len);
                len += 1;
            }
        }
        Self {
            slot,
            len,
            probability: probability.clamp(0.0, 1.0),
        }
    }

    /// The column to centre a crop on, for a row-major target image `targets` of `width`
    /// columns: with the focus probability, a pixel of one of the focus channels the image
    /// holds, the channel drawn uniformly among those present (so the rarest is found as
    /// often as the commonest) and the pixel uniformly among that channel's. `None` when the
    /// crop is not focused or the image holds none of the channels.
    pub fn column<R: rand::Rng>(&self, targets: &[u8], width: usize, rng: &mut R) -> Option<usize> {
        if width == 0 || !rng.random_bool(self.probability) {
            return None;
        }
        let mut counts = vec![0usize; self.len];
        for &t in targets {
            if let Some(s) = self.slot[usize::from(t)] {
                counts[s] += 1;
            }
        }
        let present: Vec<usize> = (0..self.len).filter(|&s| counts[s] > 0).collect();
        if present.is_empty() {
            return None;
        }
        let chosen = present[rng.random_range(0..present.len())];
        let nth = rng.random_range(0..counts[chosen]);
        targets
            .iter()
            .enumerate()
            .filter(|&(_, &t)| self.slot[usize::from(t)] == Some(chosen))
            .nth(nth)
            .map(|(i, _)| i % width)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use lidarseg_runtime::classes::table::IGNORE_TARGET;

    fn config(classes: &[&str], probability: f64) -> FocusConfig {
        FocusConfig {
            classes: classes.iter().map(|c| c.to_string()).collect(),
            probability,
        }
    }

    #[test]
    fn validation_names_the_key_and_the_value() {
        let err = config(&["truck"], 1.5).validate().unwrap_err();
        assert_eq!(err.key, "data.focus.probability");
        assert!(err.reason.contains("1.5"), "{}", err.reason);
        assert_eq!(
            config(&[], 0.5).validate().unwrap_err().key,
            "data.focus.classes"
        );
        let err = config(&["truck", "pole", "truck"], 0.5)
            .validate()
            .unwrap_err();
        assert!(
            err.reason.contains("`truck` is named twice"),
            "{}",
            err.reason
        );
        config(&["truck", "pole"], 0.5).validate().unwrap();
    }

    #[test]
    fn resolve_maps_names_to_base_channels_and_refuses_others() {
        let table = ClassTable::base(&crate::test_support::semantic_kitti_classes());
        let focus = config(&["truck", "pole"], 1.0).resolve(&table).unwrap();
        let truck = table
            .channels
            .iter()
            .position(|c| c.name == "truck")
            .unwrap();
        let pole = table
            .channels
            .iter()
            .position(|c| c.name == "pole")
            .unwrap();
        assert_eq!(focus, CropFocus::new(&[truck as u8, pole as u8], 1.0));
        for novel_or_unknown in ["car", "background", "lorry"] {
            let err = config(&[novel_or_unknown], 1.0)
                .resolve(&table)
                .unwrap_err();
            assert_eq!(err.key, "data.focus.classes");
            assert!(
                err.reason
                    .contains(&format!("`{novel_or_unknown}` is not a base class")),
                "{}",
                err.reason
            );
            assert!(err.reason.contains("truck"), "{}", err.reason);
        }
    }

    #[test]
    fn a_focused_column_always_holds_a_focus_pixel() {
        let (h, w) = (4, 16);
        let mut targets = vec![1u8; h * w];
        targets[2 * w + 5] = 7;
        targets[3 * w + 11] = 9;
        targets[w + 11] = IGNORE_TARGET;
        let focus = CropFocus::new(&[7, 9], 1.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut seen = [0usize; 16];
        for _ in 0..400 {
            let u = focus.column(&targets, w, &mut rng).unwrap();
            seen[u] += 1;
        }
        assert_eq!(seen[5] + seen[11], 400, "{seen:?}");
        // One pixel each: the two classes are drawn equally often, not by pixel count.
        assert!((150..=250).contains(&seen[5]), "{seen:?}");
    }

    #[test]
    fn classes_are_drawn_uniformly_whatever_their_pixel_counts() {
        let (h, w) = (8, 32);
        let mut targets = vec![0u8; h * w];
        // Class 3 fills columns 0-15 of every row; class 4 holds one pixel at column 30.
        for v in 0..h {
            for u in 0..16 {
                targets[v * w + u] = 3;
            }
        }
        targets[5 * w + 30] = 4;
        let focus = CropFocus::new(&[3, 4], 1.0);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let rare = (0..1000)
            .filter(|_| focus.column(&targets, w, &mut rng) == Some(30))
            .count();
        assert!((430..=570).contains(&rare), "{rare} of 1000");
    }

    #[test]
    fn no_focus_without_the_classes_or_below_the_probability() {
        let (h, w) = (2, 8);
        let targets = vec![1u8; h * w];
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let focus = CropFocus::new(&[7], 1.0);
        assert_eq!(focus.column(&targets, w, &mut rng), None);
        let mut with_class = targets.clone();
        with_class[3] = 7;
        let never = CropFocus::new(&[7], 0.0);
        assert!((0..100).all(|_| never.column(&with_class, w, &mut rng).is_none()));
        let half = CropFocus::new(&[7], 0.5);
        let focused = (0..1000)
            .filter(|_| half.column(&with_class, w, &mut rng).is_some())
            .count();
        assert!((430..=570).contains(&focused), "{focused} of 1000");
    }
}
