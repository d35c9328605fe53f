//! Rare-class crops over simulated scans: with the focus always on, a crop that holds any
//! pixel of a focus class was centred on one; with uniform crops that is not so; and a focus
//! that never fires leaves every batch exactly as uniform crops make it.

use std::sync::Arc;

use lidarseg_export::dataset::focus::FocusConfig;
use lidarseg_export::dataset::loader::{Batch, EpochBatches, LoaderConfig, SampleSource};
use lidarseg_runtime::classes::SplitName;
use lidarseg_runtime::classes::table::{ClassTable, TargetPolicy};
use lidarseg_runtime::projection::Normalization;
use lidarseg_runtime::scan::dataset::{Dataset, Frame};
use lidarseg_runtime::scan::sensor::SensorConfig;
use lidarseg_tests::dataset_classes;

use super::train_base::tiny_dataset;

const CROP: usize = 64;
const FOCUS: [&str; 6] = ["pole", "trunk", "traffic-sign", "fence", "truck", "bicycle"];

fn epoch(source: &SampleSource, frames: &Arc<[Frame]>, focus: Option<&FocusConfig>) -> Vec<Batch> {
    let loader = LoaderConfig {
        batch_size: 2,
        crop_width: Some(CROP),
        focus: focus.map(|f| f.resolve(&source.table).unwrap()),
        augment: None,
        shuffle: true,
        seed: 9,
        workers: 2,
        prefetch: 2,
    };
    EpochBatches::start(source, frames.clone(), 0, &loader)
        .collect::<Result<_, _>>()
        .unwrap()
}

/// Per sample of `batches`: (the crop holds a focus pixel, its centre column holds one).
fn focus_hits(batches: &[Batch], channels: &[u8]) -> Vec<(bool, bool)> {
    let mut hits = Vec::new();
    for b in batches {
        for s in 0..b.size {
            let t = &b.targets[s * b.height * b.width..(s + 1) * b.height * b.width];
            let anywhere = t.iter().any(|v| channels.contains(v));
            let centre = (0..b.height).any(|v| channels.contains(&t[v * b.width + b.width / 2]));
            hits.push((anywhere, centre));
        }
    }
    hits
}

#[test]
fn focused_crops_are_centred_on_a_focus_class_and_change_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    let (sensor, data) = tiny_dataset(dir.path(), 12, 21);
    let classes = dataset_classes();
    let table = ClassTable::base(&classes);
    let dataset = Dataset::open(&data).unwrap();
    let frames: Arc<[Frame]> = dataset
        .frames_of(&[0, 8], SplitName::Train)
        .unwrap()
        .into_iter()
        .cloned()
        .collect();
    let source = SampleSource {
        sensor: SensorConfig::load(&sensor).unwrap(),
        norm: Normalization::identity(),
        classes,
        table: table.clone(),
        policy: TargetPolicy::BaseNovelAsBackground,
    };
    let channels: Vec<u8> = FOCUS
        .iter()
        .map(|name| table.channels.iter().position(|c| c.name == *name).unwrap() as u8)
        .collect();

    let always = FocusConfig {
        classes: FOCUS.iter().map(|c| c.to_string()).collect(),
        probability: 1.0,
    };
    let focused = focus_hits(&epoch(&source, &frames, Some(&always)), &channels);
    let holding = focused.iter().filter(|h| h.0).count();
    assert!(
        holding >= 12,
        "only {holding} of {} crops hold a focus class",
        focused.len()
    );
    assert!(
        focused
            .iter()
            .all(|&(anywhere, centre)| !anywhere || centre),
        "a crop holding a focus class was not centred on one: {focused:?}"
    );

    let uniform = epoch(&source, &frames, None);
    let off_centre = focus_hits(&uniform, &channels)
        .iter()
        .filter(|&&(anywhere, centre)| anywhere && !centre)
        .count();
    assert!(
        off_centre > 0,
        "uniform crops should miss the centre sometimes"
    );

    let never = FocusConfig {
        probability: 0.0,
        ..always
    };
    assert_eq!(epoch(&source, &frames, Some(&never)), uniform);
}
