//! The engine's direct convolutions in the shipped bundles' plans: every convolution but the
//! strided stem is taken by each kernel this CPU runs (AVX-512, AVX2; none elsewhere), and the
//! logits agree with tract's own convolutions on a projected street scan, on one network
//! thread and on two.

use std::path::Path;

use lidarseg_runtime::bundle::verify::verify;
use lidarseg_runtime::engine::direct_conv::Kernel;
use lidarseg_runtime::engine::load::load_full_with;
use lidarseg_runtime::engine::network::{Convolutions, profile_pair, relative_difference};
use lidarseg_runtime::projection::{CHANNELS, RangeProjector};
use lidarseg_runtime::tools::street::street_scan;
use tract_onnx::prelude::*;

fn logits(bundle: &Path, threads: usize, how: Convolutions) -> (Vec<f32>, usize) {
    let verified = verify(bundle).expect("the bundle verifies");
    let mut loaded = load_full_with(&verified, threads, how).expect("the bundle loads");
    let sensor = verified.manifest.sensor.clone();
    let mut points = Vec::new();
    street_scan(&sensor, 3, sensor.max_points, &mut points);
    let mut projector = RangeProjector::new(&sensor, verified.manifest.input.normalization);
    projector.project(&points).expect("the street projects");
    let (h, w) = (sensor.image.height, sensor.image.width);
    let input =
        tract_ndarray::Array4::from_shape_vec((1, CHANNELS, h, w), projector.input().to_vec())
            .expect("the input has the image's shape")
            .into_tensor();
    let nodes = profile_pair(&mut loaded.backbone, &mut loaded.head, input.clone().into())
        .expect("the networks run");
    let direct = nodes.iter().filter(|n| n.op == "DirectConv").count();
    let features = loaded
        .backbone
        .run(input.into())
        .expect("the backbone runs");
    let logits = loaded.head.run(features).expect("the head runs");
    let values = logits
        .try_as_plain_ram()
        .and_then(|view| view.as_slice::<f32>().map(<[f32]>::to_vec))
        .expect("f32 logits");
    (values, direct)
}

#[test]
fn direct_convolutions_give_tracts_logits() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for bundle in [
        "configs/bundles/synth-base",
        "configs/bundles/synth-base-hdl32",
    ] {
        let bundle = root.join(bundle);
        for threads in [1, 2] {
            let (reference, none) = logits(&bundle, threads, Convolutions::Tract);
            assert_eq!(none, 0, "{}", bundle.display());
            for kernel in [Kernel::Avx512, Kernel::Avx2] {
                let (direct, taken) = logits(&bundle, threads, kernel.into());
                // 45 of the backbone's 46 convolutions (not the strided stem) and the head's.
                let expected = if kernel.available() { 46 } else { 0 };
                assert_eq!(taken, expected, "{} {kernel:?}", bundle.display());
                let relative = relative_difference(&direct, &reference);
                assert!(
                    relative <= 1e-5,
                    "{} {kernel:?} on {threads} threads: logits {relative:e} apart (relative)",
                    bundle.display()
                );
            }
        }
    }
}
