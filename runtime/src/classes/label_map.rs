//! Raw label id <-> train id mapping, as a dense lookup table so a scan maps in one pass
//! without allocating. Unknown raw ids are reported, never silently mapped to unlabeled.

/// A train id: the dense class index that training and metrics use (0 = ignored).
pub type TrainId = u8;

const UNKNOWN: u16 = u16::MAX;

/// A raw label that the dataset config does not list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "raw label id {first} (at point {first_index}) is not in the dataset's label map; {count} point(s) carry unknown ids"
)]
pub struct UnknownRawIds {
    /// The first unknown semantic id met.
    pub first: u32,
    /// Index of the point that carries it.
    pub first_index: usize,
    /// How many points carry an unknown id.
    pub count: usize,
}

/// Lookup from raw semantic ids (lower 16 bits of a label) to train ids and back.
#[derive(Debug, Clone)]
pub struct LabelMap {
    to_train: Box<[u16]>,
    to_raw: Vec<u32>,
}

impl LabelMap {
    /// Builds the map from `(raw id, train id)` pairs and the inverse table `to_raw`.
    /// Raw ids above 0xFFFF are ignored (the dataset config refuses them).
    pub fn new(pairs: impl IntoIterator<Item = (u32, TrainId)>, to_raw: Vec<u32>) -> Self {
        let mut to_train = vec![UNKNOWN; 1 << 16].into_boxed_slice();
        for (raw, train) in pairs {
            if let Some(slot) = to_train.get_mut(raw as usize) {
                *slot = u16::from(train);
            }
        }
        Self { to_train, to_raw }
    }

    /// The semantic part of a `.label` entry (its lower 16 bits).
    pub fn semantic(label: u32) -> u32 {
        label & 0xFFFF
    }

    /// The instance part of a `.label` entry (its upper 16 bits).
    pub fn instance(label: u32) -> u32 {
        label >> 16
    }

    /// The train id of a `.label` entry, or `None` if its semantic id is unknown.
    pub fn train_of(&self, label: u32) -> Option<TrainId> {
        match self.to_train[Self::semantic(label) as usize] {
            UNKNOWN => None,
            t => TrainId::try_from(t).ok(),
        }
    }

    /// The raw id written for train id `train`, or `None` outside the table.
    pub fn raw_of(&self, train: TrainId) -> Option<u32> {
        self.to_raw.get(usize::from(train)).copied()
    }

    /// Maps every entry of `labels` into `out` (cleared first; allocation-free once `out`
    /// has the capacity). Fails, naming the first unknown id and counting them all, if any
    /// semantic id is not in the map; `out` then holds 0 at the unknown points.
    pub fn map_into(&self, labels: &[u32], out: &mut Vec<TrainId>) -> Result<(), UnknownRawIds> {
        out.clear();
        let mut unknown: Option<UnknownRawIds> = None;
        for (i, &label) in labels.iter().enumerate() {
            match self.train_of(label) {
                Some(t) => out.push(t),
                None => {
                    out.push(0);
                    let u = unknown.get_or_insert(UnknownRawIds {
                        first: Self::semantic(label),
                        first_index: i,
                        count: 0,
                    });
                    u.count += 1;
                }
            }
        }
        unknown.map_or(Ok(()), Err)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classes::DatasetClasses;

    fn kitti() -> DatasetClasses {
        DatasetClasses::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../configs/semantic-kitti.toml"),
        )
        .unwrap()
    }

    #[test]
    fn every_raw_id_round_trips_through_its_train_id() {
        let classes = kitti();
        let map = classes.label_map();
        for raw in &classes.raw {
            let train = map.train_of(raw.id).unwrap();
            assert_eq!(train, raw.train, "raw {}", raw.id);
            let back = map.raw_of(train).unwrap();
            assert_eq!(
                map.train_of(back),
                Some(train),
                "raw {} -> {train} -> {back}",
                raw.id
            );
        }
        for t in 0..classes.num_train() as TrainId {
            let raw = map.raw_of(t).unwrap();
            assert_eq!(map.train_of(raw), Some(t));
        }
    }

    #[test]
    fn hand_checked_entries() {
        let map = kitti().label_map();
        assert_eq!(map.train_of(252), Some(1));
        assert_eq!(map.train_of(60), Some(9));
        assert_eq!(map.train_of(52), Some(0));
        assert_eq!(
            map.train_of((7 << 16) | 30),
            Some(6),
            "instance bits are ignored"
        );
        assert_eq!(map.train_of(2), None);
    }

    #[test]
    fn unknown_ids_are_reported_not_zeroed() {
        let map = kitti().label_map();
        let mut out = Vec::new();
        let err = map.map_into(&[10, 7, 40, 7, 500], &mut out).unwrap_err();
        assert_eq!(err.first, 7);
        assert_eq!(err.first_index, 1);
        assert_eq!(err.count, 3);
        assert!(err.to_string().contains("raw label id 7"));
        map.map_into(&[10, 40, 254], &mut out).unwrap();
        assert_eq!(out, vec![1, 9, 6]);
    }
}
