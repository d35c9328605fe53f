//! The runtime's scan-to-labels path on a real bundle: the [`Segmenter`]'s labels equal an
//! independent computation (burn's forward of the same model, argmax, unprojection), and a
//! scan it cannot take is an error after which it keeps serving, and any scan at all — NaN,
//! infinite, zero-range or out-of-view points among ordinary ones — gets one label per point.

use burn::tensor::{Device, Tensor, TensorData};
use proptest::prelude::*;

use lidarseg_runtime::Point;
use lidarseg_runtime::classes::table::{ClassTable, IGNORE_TARGET};
use lidarseg_runtime::engine::load::open_full;
use lidarseg_runtime::engine::segmenter::{SegmentError, Segmenter};
use lidarseg_runtime::projection::unprojection::unproject;
use lidarseg_runtime::projection::{CHANNELS, RangeProjector};
use lidarseg_tests::{H, W, dataset_classes, hostile_scan, scratch_base_bundle, tiny_meta};

/// `n` points spread over the VLP-16's field of view, 2-60 m away, deterministic.
fn scan(n: usize, seed: u64) -> Vec<Point> {
    let mut s = seed | 1;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    };
    (0..n)
        .map(|_| {
            let azimuth = next() * std::f32::consts::TAU;
            let elevation = (next() * 30.0 - 15.0).to_radians();
            let range = 2.0 + next() * 58.0;
            Point {
                x: range * elevation.cos() * azimuth.cos(),
                y: range * elevation.cos() * azimuth.sin(),
                z: range * elevation.sin(),
                remission: next() * 255.0,
            }
        })
        .collect()
}

#[test]
fn labels_equal_burns_forward_through_the_same_projection() {
    let (_dir, model, bundle) = scratch_base_bundle();
    let classes = dataset_classes();
    let ignore = classes.ignore_id();
    let mut segmenter = Segmenter::new(open_full(&bundle, 1).unwrap(), None, ignore, true).unwrap();
    segmenter.warm().unwrap();

    let meta = tiny_meta("reference", ClassTable::base(&classes));
    let mut projector = RangeProjector::new(&meta.sensor, meta.normalization);
    let to_train = meta.classes.channel_to_train();
    for seed in [1, 2, 3] {
        let points = scan(3000, seed);
        let mut labels = vec![0u8; points.len()];
        let outcome = segmenter.process(&points, &mut labels).unwrap();
        assert_eq!(outcome.projection.points, points.len());

        projector.project(&points).unwrap();
        let x = Tensor::<4>::from_data(
            TensorData::new(projector.input().to_vec(), [1, CHANNELS, H, W]),
            &Device::flex(),
        );
        let pixel: Vec<u8> = model
            .forward(x)
            .argmax(1)
            .try_into_vec_as::<i64>()
            .unwrap()
            .into_iter()
            .map(|c| c as u8)
            .collect();
        let mut channels = vec![IGNORE_TARGET; points.len()];
        unproject(&projector, &pixel, IGNORE_TARGET, &mut channels);
        let want: Vec<u8> = channels
            .iter()
            .map(|&c| to_train.get(usize::from(c)).copied().unwrap_or(ignore))
            .collect();
        let differ = labels.iter().zip(&want).filter(|(a, b)| a != b).count();
        println!("seed {seed}: {differ} of {} labels differ", points.len());
        assert!(differ * 1000 <= points.len(), "{differ} labels differ");
        assert!(labels.iter().any(|&l| l != ignore), "all points background");
    }
}

#[test]
fn a_scan_it_cannot_take_is_an_error_and_serving_goes_on() {
    let (_dir, _, bundle) = scratch_base_bundle();
    let mut segmenter = Segmenter::new(open_full(&bundle, 1).unwrap(), None, 0, false).unwrap();
    let max = segmenter.max_points();

    let too_many = scan(max + 1, 4);
    let mut labels = vec![0u8; too_many.len()];
    let err = segmenter.process(&too_many, &mut labels).unwrap_err();
    assert!(matches!(err, SegmentError::Projection(_)), "{err}");
    assert!(
        err.to_string().contains("more than the sensor's maximum"),
        "{err}"
    );

    let points = scan(100, 5);
    let err = segmenter.process(&points, &mut labels[..10]).unwrap_err();
    assert!(err.to_string().contains("label buffer holds 10"), "{err}");

    let mut first = vec![0u8; points.len()];
    segmenter.process(&points, &mut first).unwrap();
    let mut again = vec![0u8; points.len()];
    segmenter.process(&points, &mut again).unwrap();
    assert_eq!(first, again, "the same scan gets the same labels");
    // An empty scan is valid: nothing to label.
    segmenter.process(&[], &mut []).unwrap();
}

#[test]
fn any_scan_gets_one_train_id_per_point() {
    let (_dir, _, bundle) = scratch_base_bundle();
    let classes = dataset_classes();
    let ignore = classes.ignore_id();
    let segmenter = Segmenter::new(open_full(&bundle, 1).unwrap(), None, ignore, true).unwrap();
    let labels = vec![0u8; segmenter.max_points()];
    let num_train = u8::try_from(classes.num_train()).unwrap();
    // proptest's body is a `Fn`: the segmenter and its label buffer are borrowed per case.
    let state = std::cell::RefCell::new((segmenter, labels));
    proptest!(ProptestConfig::with_cases(48), |(points in hostile_scan(4000))| {
        let (segmenter, labels) = &mut *state.borrow_mut();
        let outcome = segmenter.process(&points, &mut labels[..points.len()]).unwrap();
        prop_assert_eq!(outcome.projection.points, points.len());
        prop_assert!(outcome.projection.visible <= points.len());
        for (i, p) in points.iter().enumerate() {
            let label = labels[i];
            prop_assert!(label < num_train, "point {} got label {}", i, label);
            let finite = [p.x, p.y, p.z, p.remission].iter().all(|v| v.is_finite());
            if !finite {
                prop_assert_eq!(label, ignore, "non-finite point {} ({:?}) was labelled", i, p);
            }
        }
    });
}
