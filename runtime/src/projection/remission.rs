//! The per-scan remission gain: how much a scan's remission is scaled so that its median
//! over the image is a fixed reference.
//!
//! Remission is the one input channel whose scale depends on the sensor's calibration, the
//! weather and the surfaces in view, not on geometry: a model that reads it raw learns the
//! simulator's or one sensor's scale. Dividing by the scan's own median removes any overall
//! gain, so what the network sees is how bright a surface is against the rest of the scan.
//! Training and serving both call this through [`super::RangeProjector`], so they agree by
//! construction.
//!
//! The median is read from a fixed histogram on the stack: one pass over the pixels, no
//! allocation, within half a bin (1/4096 of the sensor's scale) of the exact median.

use crate::projection::EMPTY;
use crate::scan::point::Point;

/// Histogram bins over remission `[0, 1]` (in units of the sensor's scale).
const BINS: usize = 2048;

/// The smallest median the gain divides by: a scan that is almost all dark (no returns of
/// any strength, or a remission channel that is constant at 0) is scaled by at most
/// `reference / MIN_MEDIAN` instead of blowing its few bright points up without bound.
pub const MIN_MEDIAN: f32 = 0.02;

/// The factor that brings the median remission of the image's points (`pixel_point` indexes
/// `points`; [`EMPTY`] pixels are left out), each read as `remission * inv_scale` and
/// clamped into `[0, 1]`, to `reference`; 1 for an empty image.
pub fn scan_gain(pixel_point: &[u32], points: &[Point], inv_scale: f32, reference: f32) -> f32 {
    let mut histogram = [0u32; BINS];
    let mut count = 0u32;
    for &idx in pixel_point {
        if idx == EMPTY {
            continue;
        }
        let r = (points[idx as usize].remission * inv_scale).clamp(0.0, 1.0);
        // The truncating cast is the floor for r >= 0; r = 1 falls in the last bin.
        let bin = ((r * BINS as f32) as usize).min(BINS - 1);
        histogram[bin] += 1;
        count += 1;
    }
    if count == 0 {
        return 1.0;
    }
    let half = count.div_ceil(2);
    let mut seen = 0u32;
    let mut median_bin = BINS - 1;
    for (bin, &n) in histogram.iter().enumerate() {
        seen += n;
        if seen >= half {
            median_bin = bin;
            break;
        }
    }
    let median = (median_bin as f32 + 0.5) / BINS as f32;
    reference / median.max(MIN_MEDIAN)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn scan(remissions: &[f32]) -> (Vec<u32>, Vec<Point>) {
        let points: Vec<Point> = remissions
            .iter()
            .map(|&r| Point::new(1.0, 0.0, 0.0, r))
            .collect();
        let mut pixels: Vec<u32> = (0..points.len() as u32).collect();
        pixels.push(EMPTY);
        (pixels, points)
    }

    #[test]
    fn the_median_of_the_image_reaches_the_reference() {
        let (pixels, points) = scan(&[0.1, 0.2, 0.3, 0.9, 0.05]);
        let gain = scan_gain(&pixels, &points, 1.0, 0.25);
        assert!((0.2 * gain - 0.25).abs() < 1e-3, "gain {gain}");
    }

    #[test]
    fn empty_pixels_and_the_sensor_scale_are_honoured() {
        let (pixels, points) = scan(&[51.0, 51.0, 102.0]);
        let gain = scan_gain(&pixels, &points, 1.0 / 255.0, 0.4);
        assert!((0.2 * gain - 0.4).abs() < 1e-3, "gain {gain}");
        assert_eq!(scan_gain(&[EMPTY; 4], &points, 1.0, 0.4), 1.0);
    }

    #[test]
    fn a_dark_scan_is_scaled_by_at_most_reference_over_min_median() {
        let (pixels, points) = scan(&[0.0, 0.0, 0.0, 0.5]);
        assert_eq!(scan_gain(&pixels, &points, 1.0, 0.2), 0.2 / MIN_MEDIAN);
    }

    proptest! {
        /// A sensor with another overall gain gives the same scaled remission, to within
        /// the histogram's resolution, wherever no point is clipped.
        #[test]
        fn an_overall_gain_is_undone(
            remissions in proptest::collection::vec(0.08f32..0.45, 1..400),
            gain in 0.5f32..2.0,
        ) {
            let (pixels, points) = scan(&remissions);
            let brighter: Vec<f32> = remissions.iter().map(|r| r * gain).collect();
            let (_, bright_points) = scan(&brighter);
            let a = scan_gain(&pixels, &points, 1.0, 0.25);
            let b = scan_gain(&pixels, &bright_points, 1.0, 0.25);
            let ratio = (a / (b * gain)) as f64;
            prop_assert!((ratio - 1.0).abs() < 0.02, "ratio {ratio}");
        }
    }
}
