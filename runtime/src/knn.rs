//! kNN refinement of unprojected labels (RangeNet++ / SalsaNext post-processing).
//!
//! Unprojection gives an occluded point the label of the point in front of it. For each
//! point, the S x S window around its pixel is searched; a neighbour's distance is the
//! absolute range difference weighted by one minus a normalised Gaussian (sigma) over the
//! window; the k nearest vote, neighbours farther than the cutoff do not; the majority among
//! real classes (never the ignore label) wins, ties going to the lower class id. Unlike the
//! reference code, the window wraps around the 360-degree seam, skips empty pixels
//! explicitly, and a point with no valid vote keeps its unprojected label instead of
//! falling to class 1.

use serde::{Deserialize, Serialize};

use crate::config::InvalidValue;
use crate::projection::{EMPTY, RangeProjector};

/// The largest window side supported.
pub const MAX_WINDOW: usize = 9;

/// The most neighbours that may vote.
pub const MAX_K: usize = 16;

/// kNN parameters, as configured under `[knn]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnnConfig {
    /// Window side S (odd, at most [`MAX_WINDOW`]).
    pub window: usize,
    /// Neighbours that vote.
    pub k: usize,
    /// Sigma of the Gaussian over the window, in pixels.
    pub sigma: f32,
    /// Neighbours whose weighted distance exceeds this (metres) do not vote.
    pub cutoff_m: f32,
}

impl Default for KnnConfig {
    /// The reference parameters: S = 5, k = 5, sigma = 1, cutoff 1 m.
    fn default() -> Self {
        Self {
            window: 5,
            k: 5,
            sigma: 1.0,
            cutoff_m: 1.0,
        }
    }
}

impl KnnConfig {
    /// Checks the window is odd and fits, k is within it and sigma and cutoff are positive.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if self.window.is_multiple_of(2) || self.window > MAX_WINDOW {
            return Err(InvalidValue::new(
                "knn.window",
                format!("{} must be odd and at most {MAX_WINDOW}", self.window),
            ));
        }
        let most = MAX_K.min(self.window * self.window);
        if self.k == 0 || self.k > most {
            return Err(InvalidValue::new(
                "knn.k",
                format!("{} must lie in 1..={most}", self.k),
            ));
        }
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(InvalidValue::new(
                "knn.sigma",
                format!("{} must be a positive number", self.sigma),
            ));
        }
        if !(self.cutoff_m.is_finite() && self.cutoff_m > 0.0) {
            return Err(InvalidValue::new(
                "knn.cutoff_m",
                format!("{} must be a positive number", self.cutoff_m),
            ));
        }
        Ok(())
    }
}

/// Refines unprojected labels; holds the window weights, computed once.
#[derive(Debug, Clone)]
pub struct KnnRefiner {
    config: KnnConfig,
    weights: [f32; MAX_WINDOW * MAX_WINDOW],
}

impl KnnRefiner {
    /// A refiner with `config`, refused if the config is invalid.
    pub fn new(config: KnnConfig) -> Result<Self, InvalidValue> {
        config.validate()?;
        let s = config.window;
        let mean = (s as f32 - 1.0) / 2.0;
        let var = config.sigma * config.sigma;
        let mut weights = [0.0f32; MAX_WINDOW * MAX_WINDOW];
        let mut sum = 0.0f32;
        for dv in 0..s {
            for du in 0..s {
                let d2 = (dv as f32 - mean).powi(2) + (du as f32 - mean).powi(2);
                let g = (-d2 / (2.0 * var)).exp();
                weights[dv * s + du] = g;
                sum += g;
            }
        }
        for w in &mut weights[..s * s] {
            *w = 1.0 - *w / sum;
        }
        Ok(Self { config, weights })
    }

    /// The parameters in use.
    pub fn config(&self) -> &KnnConfig {
        &self.config
    }

    /// Writes into `out[i]` the refined label of point `i` of the scan last projected by
    /// `projector`, given the per-pixel predictions `pixel_labels`. Skipped points get
    /// `ignore`, which also never wins a vote.
    ///
    /// # Panics
    /// If `pixel_labels` is shorter than the image or `out` shorter than the scan.
    pub fn refine(
        &self,
        projector: &RangeProjector,
        pixel_labels: &[u8],
        ignore: u8,
        out: &mut [u8],
    ) {
        let image = projector.image();
        let (height, width) = (image.height as isize, image.width as isize);
        let s = self.config.window as isize;
        let half = s / 2;
        let k = self.config.k;
        let cutoff = self.config.cutoff_m;
        let pixel_point = projector.pixel_point();
        let ranges = projector.range_image();
        let point_pixel = projector.point_pixel();
        let point_range = projector.point_range();
        for (i, o) in out[..point_pixel.len()].iter_mut().enumerate() {
            let pixel = point_pixel[i];
            if pixel == EMPTY {
                *o = ignore;
                continue;
            }
            let (u0, v0) = ((pixel as isize) % width, (pixel as isize) / width);
            let r = point_range[i];
            // Neighbours within the cutoff; the k nearest of them are the k nearest of all
            // neighbours that may vote, so the others need not be ranked.
            let mut near = [(0.0f32, 0u8); MAX_WINDOW * MAX_WINDOW];
            let mut found = 0usize;
            // Whether every neighbour found carries the same label (the common case inside
            // a surface): then any k of them vote for it, and ranking can be skipped.
            let mut first_label = None;
            let mut uniform = true;
            for dv in 0..s {
                let v = v0 + dv - half;
                if v < 0 || v >= height {
                    continue;
                }
                let row = (v * width) as usize;
                let weights = &self.weights[(dv * s) as usize..((dv + 1) * s) as usize];
                for (du, &weight) in weights.iter().enumerate() {
                    let mut u = u0 + du as isize - half;
                    if u < 0 {
                        u += width;
                    } else if u >= width {
                        u -= width;
                    }
                    let n = row + u as usize;
                    let d = (ranges[n] - r).abs() * weight;
                    if pixel_point[n] != EMPTY && d <= cutoff {
                        let label = pixel_labels[n];
                        uniform &= *first_label.get_or_insert(label) == label;
                        near[found] = (d, label);
                        found += 1;
                    }
                }
            }
            if let (true, Some(label)) = (uniform, first_label)
                && label != ignore
            {
                *o = label;
                continue;
            }
            let near = &mut near[..found];
            if found > k {
                // Stable partial selection: the k smallest distances, earlier first on ties.
                for slot in 0..k {
                    let mut best = slot;
                    for j in slot + 1..found {
                        if near[j].0 < near[best].0 {
                            best = j;
                        }
                    }
                    near[slot..=best].rotate_right(1);
                }
            }
            *o = vote(&near[..found.min(k)], ignore).unwrap_or(pixel_labels[pixel as usize]);
        }
    }
}

/// The majority label among `neighbours`, never `ignore`; ties go to the lower label.
/// `None` if no neighbour may vote.
fn vote(neighbours: &[(f32, u8)], ignore: u8) -> Option<u8> {
    let valid = |&&(_, l): &&(f32, u8)| l != ignore;
    let mut best: Option<(usize, u8)> = None;
    for &(_, label) in neighbours.iter().filter(valid) {
        let count = neighbours
            .iter()
            .filter(valid)
            .filter(|&&(_, l)| l == label)
            .count();
        best = match best {
            Some((c, l)) if c > count || (c == count && l <= label) => Some((c, l)),
            _ => Some((count, label)),
        };
    }
    best.map(|(_, l)| l)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::point::Point;
    use crate::projection::Normalization;
    use crate::sensor::{ImageSize, SensorConfig};

    fn projector(height: usize, width: usize) -> RangeProjector {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sensors/hdl64.toml");
        let mut s = SensorConfig::load(&path).unwrap();
        s.image = ImageSize { height, width };
        s.max_points = 100;
        RangeProjector::new(&s, Normalization::identity())
    }

    #[test]
    fn vote_takes_the_majority_and_breaks_ties_low() {
        assert_eq!(vote(&[(0.1, 3), (0.2, 5), (0.3, 5)], 0), Some(5));
        assert_eq!(vote(&[(0.1, 5), (0.2, 3)], 0), Some(3));
        assert_eq!(vote(&[(0.1, 0), (0.2, 0), (0.3, 4)], 0), Some(4));
        assert_eq!(vote(&[(0.1, 0)], 0), None);
        assert_eq!(vote(&[], 0), None);
    }

    #[test]
    fn invalid_configs_are_refused_with_their_key() {
        for (cfg, key) in [
            (
                KnnConfig {
                    window: 4,
                    ..KnnConfig::default()
                },
                "knn.window",
            ),
            (
                KnnConfig {
                    window: 11,
                    ..KnnConfig::default()
                },
                "knn.window",
            ),
            (
                KnnConfig {
                    k: 0,
                    ..KnnConfig::default()
                },
                "knn.k",
            ),
            (
                KnnConfig {
                    window: 3,
                    k: 10,
                    ..KnnConfig::default()
                },
                "knn.k",
            ),
            (
                KnnConfig {
                    sigma: 0.0,
                    ..KnnConfig::default()
                },
                "knn.sigma",
            ),
            (
                KnnConfig {
                    cutoff_m: -1.0,
                    ..KnnConfig::default()
                },
                "knn.cutoff_m",
            ),
        ] {
            assert_eq!(KnnRefiner::new(cfg).unwrap_err().key, key);
        }
    }

    #[test]
    fn weights_are_lowest_at_the_centre() {
        let knn = KnnRefiner::new(KnnConfig::default()).unwrap();
        let centre = knn.weights[12];
        assert!(knn.weights[..25].iter().all(|&w| w >= centre && w < 1.0));
        let g_sum: f32 = knn.weights[..25].iter().map(|w| 1.0 - w).sum();
        assert!((g_sum - 1.0).abs() < 1e-5);
    }

    /// An occluded point behind a wall of one class takes the class of the surface around it
    /// at its own range, found across the 360-degree seam.
    #[test]
    fn occluded_point_takes_the_label_of_neighbours_at_its_range_across_the_seam() {
        let (h, w) = (64, 64);
        let mut proj = projector(h, w);
        let p = *proj.params();
        // Points behind the sensor on both sides of the seam, at 20 m, in row 6.
        let row_pitch = |v: usize| {
            let fov = p.fov_up - p.fov_down;
            p.fov_up - (v as f32 + 0.5) / h as f32 * fov
        };
        let col_yaw = |u: usize| ((u as f32 + 0.5) / w as f32 * 2.0 - 1.0) * std::f32::consts::PI;
        let point = |u: usize, v: usize, r: f32| {
            let (yaw, pitch) = (col_yaw(u), row_pitch(v));
            Point::new(
                r * pitch.cos() * yaw.cos(),
                -r * pitch.cos() * yaw.sin(),
                r * pitch.sin(),
                0.0,
            )
        };
        let mut points = vec![point(0, 6, 5.0)]; // the occluder, label 1
        let mut labels = vec![1u8];
        for (u, v) in [(62, 6), (63, 6), (63, 5), (62, 7), (1, 6)] {
            points.push(point(u, v, 20.0)); // the surface behind, label 9
            labels.push(9);
        }
        points.push(point(0, 6, 20.1)); // occluded by the occluder
        labels.push(9);
        proj.project(&points).unwrap();
        assert_eq!(proj.point_pixel()[0], proj.point_pixel()[points.len() - 1]);
        let mut pixel_labels = vec![0u8; h * w];
        proj.pixel_values(&labels, 0, &mut pixel_labels);
        let mut plain = vec![0u8; points.len()];
        crate::unprojection::unproject(&proj, &pixel_labels, 0, &mut plain);
        assert_eq!(
            plain[points.len() - 1],
            1,
            "unprojection alone mislabels it"
        );
        let knn = KnnRefiner::new(KnnConfig::default()).unwrap();
        let mut refined = vec![0u8; points.len()];
        knn.refine(&proj, &pixel_labels, 0, &mut refined);
        assert_eq!(refined[points.len() - 1], 9);
        assert_eq!(refined[0], 1, "the occluder keeps its own label");
        assert_eq!(&refined[1..6], &[9; 5]);
    }
}
