//! Predictions in the SemanticKITTI benchmark's layout: a bundle's labels, written as
//! `predict` writes them and scored back from disk, give exactly the in-memory evaluation; a
//! missing or short prediction file is refused naming the file; a perturbed evaluation scores
//! the perturbed scan.

use lidarseg_export::dataset::perturb::Perturbation;
use lidarseg_export::eval::saved::score_saved;
use lidarseg_export::eval::subject::{FrameSelection, ModelSource, Subject};
use lidarseg_runtime::classes::SplitName;
use lidarseg_runtime::scan::dataset::Frame;
use lidarseg_runtime::scan::predictions::{PredictionWriter, prediction_file};
use lidarseg_tests::scratch_base_bundle;

use super::train_base::tiny_dataset;

#[test]
fn saved_predictions_score_exactly_as_the_in_memory_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let (_sensor, data) = tiny_dataset(dir.path(), 3, 9);
    let (_bundle_dir, _model, bundle) = scratch_base_bundle();
    let model = ModelSource::Bundle {
        dir: bundle,
        classes: None,
        sensor: None,
    };
    let valid = FrameSelection::Split(SplitName::Valid);
    let mut subject = Subject::open(&model, &data, &valid).unwrap();
    assert_eq!(subject.frames().len(), 3);
    let in_memory = subject.evaluate(true, None, &mut |_, _| {}).unwrap();
    assert!(in_memory.matrix.total() > 0);

    let out = dir.path().join("predictions");
    let mut writer = PredictionWriter::new(&out, subject.classes());
    subject
        .label(true, &mut |frame, _, predicted| {
            writer.write(frame.sequence, frame.index, predicted)?;
            Ok(())
        })
        .unwrap();
    let frames: Vec<&Frame> = subject.frames().iter().collect();
    let classes = subject.classes().clone();
    let saved = score_saved(&out, &classes, &frames, &mut |_, _| {}).unwrap();
    assert_eq!(saved.matrix, in_memory.matrix);
    assert_eq!(saved.scores, in_memory.scores);

    let victim = prediction_file(&out, frames[1].sequence, frames[1].index);
    std::fs::remove_file(&victim).unwrap();
    let err = score_saved(&out, &classes, &frames, &mut |_, _| {}).unwrap_err();
    assert!(
        err.to_string().contains(&victim.display().to_string()),
        "{err}"
    );
    assert!(err.to_string().contains("no prediction"), "{err}");
    std::fs::write(&victim, [0u8; 8]).unwrap();
    let err = score_saved(&out, &classes, &frames, &mut |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("2 predictions for the"), "{err}");

    let dropout = Some(Perturbation::BeamDropout(0.5));
    let perturbed = subject.evaluate(true, dropout, &mut |_, _| {}).unwrap();
    assert!(perturbed.matrix.total() < in_memory.matrix.total());
}
