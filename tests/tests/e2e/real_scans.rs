//! The shipped default bundle on real labelled scans (`../shared/data/real-labelled/` beside
//! the repository, or `LIDARSEG_REAL_LABELLED`): a change that makes its score on the real
//! SemanticKITTI scan collapse cannot land, whatever the synthetic validation says. Skipped,
//! with a line saying so, where the scans are not there (a clone without `shared/`).

use std::path::PathBuf;

use lidarseg_export::eval::subject::{FrameSelection, ModelSource, Subject};
use lidarseg_export::holdout::write_holdout;
use lidarseg_tests::repo;

/// The lowest mean IoU over the base classes present that the shipped bundle may score on the
/// real SemanticKITTI scan: version 9 scores 26.8 (`export/results/real-scans/`), and a change
/// that loses more than 3 points of it there does not land. Raise it with the bundle.
const REAL_SCAN_FLOOR: f64 = 24.0;

/// The real labelled scans, where they are.
fn real_labelled() -> Option<PathBuf> {
    let dir = std::env::var_os("LIDARSEG_REAL_LABELLED")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join("../shared/data/real-labelled"));
    if dir.join("semantic-kitti/sequences/00").is_dir() {
        Some(dir)
    } else {
        println!("skipped: no real labelled scans at {}", dir.display());
        None
    }
}

fn shipped_bundle() -> ModelSource {
    ModelSource::Bundle {
        dir: repo().join("configs/bundles/synth-base"),
        classes: None,
        sensor: None,
    }
}

#[test]
fn the_shipped_bundle_scores_above_its_floor_on_the_real_semantic_kitti_scan() {
    let Some(real) = real_labelled() else { return };
    let data = real.join("semantic-kitti");
    let mut subject = Subject::open(
        &shipped_bundle(),
        &data,
        &FrameSelection::Sequences(vec![0]),
    )
    .unwrap();
    let evaluation = subject.evaluate(true, None, &mut |_, _| {}).unwrap();
    let scores = &evaluation.scores;
    println!("{}", scores.to_markdown());
    let present = scores.classes.iter().filter(|c| c.points > 0).count();
    assert!(present >= 11, "{present} classes present in the real scan");
    assert!(
        scores.miou_base_present >= REAL_SCAN_FLOOR,
        "the shipped bundle scores {:.1} mean IoU over the base classes present on {}, below the floor of {REAL_SCAN_FLOOR}",
        scores.miou_base_present,
        data.display()
    );
}

#[test]
fn a_held_out_half_of_the_real_scan_is_scored_only_where_nothing_was_learned() {
    let Some(real) = real_labelled() else { return };
    let data = real.join("semantic-kitti");
    let tmp = tempfile::tempdir().unwrap();
    let (learn, score) = (tmp.path().join("learn"), tmp.path().join("score"));
    let counts = write_holdout(&data, "0:180".parse().unwrap(), &learn, &score).unwrap();
    assert_eq!(counts.len(), 1);
    assert!(
        counts[0].learn > 30_000 && counts[0].score > 30_000,
        "{counts:?}"
    );
    let selection = FrameSelection::Sequences(vec![0]);
    let mut whole = Subject::open(&shipped_bundle(), &data, &selection).unwrap();
    let mut held_out = Subject::open(&shipped_bundle(), &score, &selection).unwrap();
    let whole = whole.evaluate(true, None, &mut |_, _| {}).unwrap();
    let held_out = held_out.evaluate(true, None, &mut |_, _| {}).unwrap();
    // The score dataset keeps every point as input, and its labels only outside the sector.
    assert!(held_out.scores.points < whole.scores.points);
    assert!(held_out.scores.points <= counts[0].score as u64);
    assert!(held_out.scores.points > counts[0].score as u64 / 2);
}
