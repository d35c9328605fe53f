//! The dataset's classes: raw label ids, train ids with names and colours, the standard split
//! and the few-shot base/novel split, as `configs/semantic-kitti.toml` describes them
//! ([`DatasetClasses`]); the raw id <-> train id lookup ([`label_map`]); and the output
//! channels of a model and the targets it trains on ([`table`]).

use std::collections::BTreeSet;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, InvalidValue, read_toml};
use label_map::LabelMap;
pub use label_map::TrainId;

pub mod label_map;
pub mod table;

/// Everything a dataset config says about its classes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetClasses {
    /// Dataset name, e.g. `semantic-kitti`.
    pub name: String,
    /// Which sequences form the train, validation and test splits.
    pub split: Split,
    /// The paper's few-shot split.
    pub fewshot: FewShot,
    /// Train ids in order, 0 first.
    pub train: Vec<TrainClass>,
    /// Every raw label id that may appear in a `.label` file.
    pub raw: Vec<RawClass>,
    /// The raw id written for each train id.
    pub raw_of_train: Vec<u32>,
}

/// Sequence numbers of each split.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Split {
    /// Training sequences.
    pub train: Vec<u32>,
    /// Validation sequences.
    pub valid: Vec<u32>,
    /// Test sequences (labels may be absent).
    pub test: Vec<u32>,
}

/// Names one of the three splits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SplitName {
    /// The training split.
    Train,
    /// The validation split.
    Valid,
    /// The test split.
    Test,
}

impl SplitName {
    /// All splits in their usual order.
    pub const ALL: [SplitName; 3] = [SplitName::Train, SplitName::Valid, SplitName::Test];

    /// The split's name as written in configs and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            SplitName::Train => "train",
            SplitName::Valid => "valid",
            SplitName::Test => "test",
        }
    }
}

impl std::fmt::Display for SplitName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for SplitName {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "train" => Ok(SplitName::Train),
            "valid" | "val" => Ok(SplitName::Valid),
            "test" => Ok(SplitName::Test),
            other => Err(format!(
                "unknown split `{other}`, expected train, valid or test"
            )),
        }
    }
}

/// The few-shot split: which train ids are novel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FewShot {
    /// Train ids learnt from a few scans; every other non-ignored id is a base class.
    pub novel: Vec<TrainId>,
}

/// One train id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainClass {
    /// The train id; equals the entry's position in the list.
    pub id: TrainId,
    /// Class name.
    pub name: String,
    /// Display colour, blue-green-red as the dataset stores it.
    pub colour_bgr: [u8; 3],
    /// Share of points on the real dataset (reference only).
    pub frequency: f64,
    /// True for the id no loss or metric counts (unlabeled).
    #[serde(default)]
    pub ignore: bool,
}

/// One raw label id.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawClass {
    /// The raw id (the lower 16 bits of a `.label` entry).
    pub id: u32,
    /// Class name.
    pub name: String,
    /// The train id it maps to.
    pub train: TrainId,
}

/// The role a train id plays in few-shot learning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Not counted by losses or metrics.
    Ignored,
    /// Learnt in the base stage from abundant data.
    Base,
    /// Learnt in the adaptation stage from a few scans.
    Novel,
}

impl Role {
    /// The role's name as configs and reports write it.
    pub fn name(self) -> &'static str {
        match self {
            Role::Ignored => "ignored",
            Role::Base => "base",
            Role::Novel => "novel",
        }
    }
}

/// The text of the repository's `configs/semantic-kitti.toml`, built into the binaries so
/// that a command run from any directory has the dataset's classes without the file.
const SEMANTIC_KITTI: &str = include_str!("../../../configs/semantic-kitti.toml");

/// Where [`DatasetClasses::semantic_kitti`] says its classes came from, in errors.
const BUILT_IN_ORIGIN: &str = "<built-in configs/semantic-kitti.toml>";

impl DatasetClasses {
    /// SemanticKITTI's classes as the repository's `configs/semantic-kitti.toml` defines them,
    /// from the copy built into the binary.
    pub fn semantic_kitti() -> Result<Self, ConfigError> {
        let origin = Path::new(BUILT_IN_ORIGIN);
        let classes: Self = crate::config::parse_toml(SEMANTIC_KITTI, origin)?;
        classes.validate().map_err(|e| e.in_file(origin))?;
        Ok(classes)
    }

    /// The classes of the file at `path`, or SemanticKITTI's built-in ones where none is
    /// given.
    pub fn load_or_built_in(path: Option<&Path>) -> Result<Self, ConfigError> {
        path.map_or_else(Self::semantic_kitti, Self::load)
    }

    /// Reads and validates the dataset config at `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let classes: Self = read_toml(path)?;
        classes.validate().map_err(|e| e.in_file(path))?;
        Ok(classes)
    }

    /// Checks the internal consistency of the tables.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        self.validate_train()?;
        self.validate_raw()?;
        self.validate_novel()?;
        self.validate_splits()
    }

    /// Train ids: 1 to 256 of them, listed in order, exactly one ignored.
    fn validate_train(&self) -> Result<(), InvalidValue> {
        if self.train.is_empty() || self.train.len() > 256 {
            return Err(InvalidValue::new(
                "train",
                format!("lists {} train ids, expected 1 to 256", self.train.len()),
            ));
        }
        for (i, c) in self.train.iter().enumerate() {
            if usize::from(c.id) != i {
                return Err(InvalidValue::new(
                    format!("train[{i}].id"),
                    format!(
                        "is {} but train ids must be listed in order 0, 1, 2, ...",
                        c.id
                    ),
                ));
            }
        }
        let ignored: Vec<_> = self.train.iter().filter(|c| c.ignore).collect();
        if ignored.len() != 1 {
            return Err(InvalidValue::new(
                "train",
                format!(
                    "{} train ids are marked `ignore`, expected exactly one",
                    ignored.len()
                ),
            ));
        }
        Ok(())
    }

    /// Raw ids: 16-bit, unique, mapping to train ids; one raw id per train id back.
    fn validate_raw(&self) -> Result<(), InvalidValue> {
        let n = self.train.len();
        let mut seen = BTreeSet::new();
        for (i, r) in self.raw.iter().enumerate() {
            if r.id > 0xFFFF {
                return Err(InvalidValue::new(
                    format!("raw[{i}].id"),
                    format!("{} does not fit the 16 bits of a semantic label", r.id),
                ));
            }
            if !seen.insert(r.id) {
                return Err(InvalidValue::new(
                    format!("raw[{i}].id"),
                    format!("raw id {} is listed twice", r.id),
                ));
            }
            if usize::from(r.train) >= n {
                return Err(InvalidValue::new(
                    format!("raw[{i}].train"),
                    format!("{} is not a train id (0..{n})", r.train),
                ));
            }
        }
        if self.raw_of_train.len() != n {
            return Err(InvalidValue::new(
                "raw_of_train",
                format!(
                    "lists {} raw ids, expected one per train id ({n})",
                    self.raw_of_train.len()
                ),
            ));
        }
        for (t, &raw) in self.raw_of_train.iter().enumerate() {
            match self.raw.iter().find(|r| r.id == raw) {
                Some(r) if usize::from(r.train) == t => {}
                Some(r) => {
                    return Err(InvalidValue::new(
                        format!("raw_of_train[{t}]"),
                        format!("raw id {raw} maps to train id {}, not {t}", r.train),
                    ));
                }
                None => {
                    return Err(InvalidValue::new(
                        format!("raw_of_train[{t}]"),
                        format!("raw id {raw} is not listed under [[raw]]"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Novel classes: train ids other than the ignored one, each once.
    fn validate_novel(&self) -> Result<(), InvalidValue> {
        let mut novel = BTreeSet::new();
        for (i, &id) in self.fewshot.novel.iter().enumerate() {
            let key = format!("fewshot.novel[{i}]");
            match self.train.get(usize::from(id)) {
                None => return Err(InvalidValue::new(key, format!("{id} is not a train id"))),
                Some(c) if c.ignore => {
                    return Err(InvalidValue::new(
                        key,
                        format!("{id} is the ignored id and cannot be novel"),
                    ));
                }
                Some(_) => {}
            }
            if !novel.insert(id) {
                return Err(InvalidValue::new(key, format!("{id} is listed twice")));
            }
        }
        Ok(())
    }

    /// Splits: no sequence in two of them.
    fn validate_splits(&self) -> Result<(), InvalidValue> {
        let mut sequences = BTreeSet::new();
        for split in SplitName::ALL {
            for &s in self.split_sequences(split) {
                if !sequences.insert(s) {
                    return Err(InvalidValue::new(
                        format!("split.{split}"),
                        format!("sequence {s} is in more than one split"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Number of train ids, the ignored one included.
    pub fn num_train(&self) -> usize {
        self.train.len()
    }

    /// The train id that losses and metrics ignore.
    pub fn ignore_id(&self) -> TrainId {
        self.train.iter().find(|c| c.ignore).map_or(0, |c| c.id)
    }

    /// The role of `id` in the few-shot split.
    pub fn role(&self, id: TrainId) -> Role {
        if self.train.get(usize::from(id)).is_some_and(|c| c.ignore) {
            Role::Ignored
        } else if self.fewshot.novel.contains(&id) {
            Role::Novel
        } else {
            Role::Base
        }
    }

    /// Base train ids in increasing order.
    pub fn base_ids(&self) -> Vec<TrainId> {
        self.ids_with(Role::Base)
    }

    /// Novel train ids in increasing order.
    pub fn novel_ids(&self) -> Vec<TrainId> {
        self.ids_with(Role::Novel)
    }

    fn ids_with(&self, role: Role) -> Vec<TrainId> {
        self.train
            .iter()
            .map(|c| c.id)
            .filter(|&id| self.role(id) == role)
            .collect()
    }

    /// Name of train id `id`, or `?` for an id outside the table.
    pub fn name(&self, id: TrainId) -> &str {
        self.train.get(usize::from(id)).map_or("?", |c| &c.name)
    }

    /// Colour of train id `id` as red-green-blue.
    pub fn colour_rgb(&self, id: TrainId) -> [u8; 3] {
        self.train.get(usize::from(id)).map_or([0, 0, 0], |c| {
            [c.colour_bgr[2], c.colour_bgr[1], c.colour_bgr[0]]
        })
    }

    /// The sequences of `split`.
    pub fn split_sequences(&self, split: SplitName) -> &[u32] {
        match split {
            SplitName::Train => &self.split.train,
            SplitName::Valid => &self.split.valid,
            SplitName::Test => &self.split.test,
        }
    }

    /// The split `sequence` belongs to, if any.
    pub fn split_of(&self, sequence: u32) -> Option<SplitName> {
        SplitName::ALL
            .into_iter()
            .find(|&s| self.split_sequences(s).contains(&sequence))
    }

    /// The raw id -> train id lookup built from the `[[raw]]` table.
    pub fn label_map(&self) -> LabelMap {
        LabelMap::new(
            self.raw.iter().map(|r| (r.id, r.train)),
            self.raw_of_train.clone(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn kitti_path() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/semantic-kitti.toml")
    }

    fn load_text(text: &str) -> Result<DatasetClasses, ConfigError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("classes.toml");
        std::fs::write(&path, text).unwrap();
        DatasetClasses::load(&path)
    }

    #[test]
    fn semantic_kitti_loads_with_the_paper_split() {
        let c = DatasetClasses::load(&kitti_path()).unwrap();
        assert_eq!(c.num_train(), 20);
        assert_eq!(c.raw.len(), 34);
        assert_eq!(c.novel_ids(), vec![1, 6, 7, 8]);
        assert_eq!(c.base_ids().len(), 15);
        assert_eq!(c.ignore_id(), 0);
        assert_eq!(c.split_of(8), Some(SplitName::Valid));
        assert_eq!(c.split_of(3), Some(SplitName::Train));
        assert_eq!(c.split_of(15), Some(SplitName::Test));
        assert_eq!(c.name(15), "vegetation");
        assert_eq!(c.colour_rgb(1), [100, 150, 245]);
    }

    #[test]
    fn unknown_key_is_refused() {
        let text = std::fs::read_to_string(kitti_path())
            .unwrap()
            .replace("[fewshot]\n", "[fewshot]\nnovels = [2]\n");
        let err = load_text(&text).unwrap_err().to_string();
        assert!(
            err.contains("classes.toml") && err.contains("novels"),
            "{err}"
        );
    }

    #[test]
    fn raw_id_mapping_to_a_missing_train_id_is_refused() {
        let text = std::fs::read_to_string(kitti_path()).unwrap().replace(
            "id = 99\nname = \"other-object\"\ntrain = 0",
            "id = 99\nname = \"other-object\"\ntrain = 40",
        );
        let err = load_text(&text).unwrap_err().to_string();
        assert!(
            err.contains("`raw[25].train`") && err.contains("40"),
            "{err}"
        );
    }

    #[test]
    fn sequence_in_two_splits_is_refused() {
        let text = std::fs::read_to_string(kitti_path())
            .unwrap()
            .replace("valid = [8]", "valid = [8, 3]");
        let err = load_text(&text).unwrap_err().to_string();
        assert!(err.contains("sequence 3"), "{err}");
    }
}
