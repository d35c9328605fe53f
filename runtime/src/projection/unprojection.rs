//! Per-point labels from a per-pixel label image: every projected point takes the label of
//! the pixel it fell on, and a point that was skipped by the projection gets the ignore
//! label. Occluded points thereby take the label of the point in front of them; the kNN
//! refinement in [`crate::projection::knn`] corrects that.

use crate::classes::TrainId;
use crate::classes::table::IGNORE_TARGET;
use crate::projection::knn::{KnnRefiner, KnnScratch};
use crate::projection::{EMPTY, RangeProjector};
use crate::scan::sensor::ImageSize;
use crate::threads::fork::Fork;

/// Writes into `out[i]` the label of point `i` of the last projected scan, read from
/// `pixel_labels` (one per pixel), or `ignore` for a skipped point.
///
/// # Panics
/// If `pixel_labels` is shorter than the image or `out` shorter than the scan; both are
/// sized by the caller from the same sensor.
pub fn unproject(projector: &RangeProjector, pixel_labels: &[u8], ignore: u8, out: &mut [u8]) {
    let point_pixel = projector.point_pixel();
    for (o, &pixel) in out[..point_pixel.len()].iter_mut().zip(point_pixel) {
        *o = if pixel == EMPTY {
            ignore
        } else {
            pixel_labels[pixel as usize]
        };
    }
}

/// Buffers of [`label_points`], sized once for a sensor.
#[derive(Debug, Clone)]
pub struct LabelScratch {
    channels: Vec<u8>,
    knn: KnnScratch,
}

impl LabelScratch {
    /// Buffers for scans of up to `max_points` points on `image`.
    pub fn new(max_points: usize, image: ImageSize) -> Self {
        Self {
            channels: vec![IGNORE_TARGET; max_points],
            knn: KnnScratch::new(image),
        }
    }
}

/// Writes into `out[..n]` the train id of each of the `n` points of the last projected scan,
/// given the per-pixel output channels `pixel_channels`: refined by `knn` when given, else by
/// plain unprojection, then looked up in `channel_to_train`. Votes run on channels, so
/// "background" is a class like any other; skipped points and unknown channels get `ignore`.
/// The per-point work is split in two by `fork`; the labels are the same for every fork.
///
/// This is how the runtime labels points and how export evaluates them: one implementation.
///
/// # Panics
/// If `pixel_channels` is shorter than the image, or `scratch` or `out` shorter than the
/// scan.
#[allow(clippy::too_many_arguments)]
pub fn label_points(
    projector: &RangeProjector,
    pixel_channels: &[u8],
    knn: Option<&KnnRefiner>,
    channel_to_train: &[TrainId],
    ignore: TrainId,
    scratch: &mut LabelScratch,
    out: &mut [TrainId],
    fork: &mut impl Fork,
) {
    let n = projector.num_points();
    let channels = &mut scratch.channels[..n];
    match knn {
        Some(knn) => knn.refine_on(
            projector,
            pixel_channels,
            IGNORE_TARGET,
            channels,
            &mut scratch.knn,
            fork,
        ),
        None => unproject(projector, pixel_channels, IGNORE_TARGET, channels),
    }
    for (label, &c) in out[..n].iter_mut().zip(channels.iter()) {
        *label = channel_to_train
            .get(usize::from(c))
            .copied()
            .unwrap_or(ignore);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::projection::Normalization;
    use crate::scan::point::Point;
    use crate::scan::sensor::{ImageSize, SensorConfig};
    use proptest::prelude::*;

    fn projector(height: usize, width: usize) -> RangeProjector {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sensors/hdl64.toml");
        let mut s = SensorConfig::load(&path).unwrap();
        s.image = ImageSize { height, width };
        s.max_points = 500;
        RangeProjector::new(&s, Normalization::identity())
    }

    #[test]
    fn skipped_points_get_the_ignore_label() {
        let mut proj = projector(64, 2048);
        let points = [
            Point::new(10.0, 0.0, 0.0, 0.0),
            Point::new(f32::NAN, 0.0, 0.0, 0.0),
            Point::new(0.0, 0.0, 10.0, 0.0),
        ];
        proj.project(&points).unwrap();
        let pixel_labels = vec![7u8; 64 * 2048];
        let mut out = [99u8; 3];
        unproject(&proj, &pixel_labels, 0, &mut out);
        assert_eq!(out, [7, 0, 0]);
    }

    proptest! {
        #[test]
        fn unprojecting_the_projected_labels_returns_each_visible_points_label(
            scan in prop::collection::vec(
                ((-60.0f32..60.0, -60.0f32..60.0, -8.0f32..2.0), 1u8..20), 1..500),
        ) {
            let mut proj = projector(32, 256);
            let points: Vec<Point> =
                scan.iter().map(|&((x, y, z), _)| Point::new(x, y, z, 0.3)).collect();
            let labels: Vec<u8> = scan.iter().map(|&(_, l)| l).collect();
            proj.project(&points).unwrap();
            let mut pixel_labels = vec![0u8; 32 * 256];
            proj.pixel_values(&labels, 0, &mut pixel_labels);
            let mut out = vec![0u8; points.len()];
            unproject(&proj, &pixel_labels, 0, &mut out);
            for (i, &pixel) in proj.point_pixel().iter().enumerate() {
                if pixel != EMPTY && proj.pixel_point()[pixel as usize] as usize == i {
                    prop_assert_eq!(out[i], labels[i]);
                }
            }
        }
    }
}
