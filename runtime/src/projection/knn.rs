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
use crate::scan::sensor::ImageSize;
use crate::threads::fork::{Fork, Serial};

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
    /// Which points are refined.
    pub scope: KnnScope,
}

/// Which points the kNN refinement relabels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KnnScope {
    /// Every point, as SalsaNext does: occluded points get their surface's label and the
    /// labels of visible points are smoothed.
    All,
    /// Only points hidden behind another point of their pixel, the ones plain unprojection
    /// gets wrong; a visible point keeps its pixel's label. A fraction of the cost.
    Occluded,
}

impl Default for KnnConfig {
    /// The reference parameters: S = 5, k = 5, sigma = 1, cutoff 1 m, every point.
    fn default() -> Self {
        Self {
            window: 5,
            k: 5,
            sigma: 1.0,
            cutoff_m: 1.0,
            scope: KnnScope::All,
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
    /// `ignore`, which also never wins a vote. Allocates its scratch buffers; the serving
    /// path uses [`refine_on`](Self::refine_on) with buffers sized once.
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
        let mut scratch = KnnScratch::new(projector.image());
        self.refine_on(
            projector,
            pixel_labels,
            ignore,
            out,
            &mut scratch,
            &mut Serial,
        );
    }

    /// [`refine`](Self::refine) with reused `scratch` and the work split in two by `fork`;
    /// the labels are the same for every fork. A pixel whose whole window shows one label
    /// gives that label to its points without ranking neighbours: every neighbour that may
    /// vote carries it, and so does the fallback, so the result is the same as ranking.
    ///
    /// # Panics
    /// If `pixel_labels` is shorter than the image or `out` shorter than the scan.
    pub fn refine_on(
        &self,
        projector: &RangeProjector,
        pixel_labels: &[u8],
        ignore: u8,
        out: &mut [u8],
        scratch: &mut KnnScratch,
        fork: &mut impl Fork,
    ) {
        let image = projector.image();
        scratch.fit(image);
        // Only occluded points are ranked under `Occluded`: too few to pay for the map.
        if self.config.scope == KnnScope::All {
            uniform_windows(
                projector,
                self.config.window / 2,
                pixel_labels,
                scratch,
                fork,
            );
        }
        let uniform = &scratch.uniform;
        let point_pixel = projector.point_pixel();
        let n = point_pixel.len();
        let ctx = Neighbourhood {
            refiner: self,
            width: image.width as isize,
            height: image.height as isize,
            ranges: projector.range_image(),
            pixel_point: projector.pixel_point(),
            point_pixel,
            point_range: projector.point_range(),
            pixel_labels,
            uniform,
            ignore,
        };
        let mid = ctx.balanced_split(n);
        let (out_a, out_b) = out[..n].split_at_mut(mid);
        fork.join(|| ctx.label_run(0, out_a), || ctx.label_run(mid, out_b));
    }
}

/// Per-pixel buffers of [`KnnRefiner::refine_on`], sized for one image.
#[derive(Debug, Clone, Default)]
pub struct KnnScratch {
    lo: Vec<u8>,
    hi: Vec<u8>,
    uniform: Vec<bool>,
}

impl KnnScratch {
    /// Buffers for `image`.
    pub fn new(image: ImageSize) -> Self {
        let mut s = Self::default();
        s.fit(image);
        s
    }

    /// Resizes for `image` (nothing happens, and nothing is allocated, if it already fits).
    fn fit(&mut self, image: ImageSize) {
        let pixels = image.pixels();
        self.lo.resize(pixels, 0);
        self.hi.resize(pixels, 0);
        self.uniform.resize(pixels, false);
    }
}

/// Marks in `scratch.uniform` each pixel whose (2 half + 1)-square window, wrapping in
/// azimuth and cut at the top and bottom rows, shows a single label among its non-empty
/// pixels: the minimum and maximum label over the window agree. Rows first, then columns.
fn uniform_windows(
    projector: &RangeProjector,
    half: usize,
    labels: &[u8],
    scratch: &mut KnnScratch,
    fork: &mut impl Fork,
) {
    let image = projector.image();
    let pixel_point = projector.pixel_point();
    let (w, h) = (image.width, image.height);
    let rows_a = h / 2;
    let split = rows_a * w;
    {
        let (lo_a, lo_b) = scratch.lo.split_at_mut(split);
        let (hi_a, hi_b) = scratch.hi.split_at_mut(split);
        let rows = |range: std::ops::Range<usize>, lo, hi| {
            row_extremes(w, half, &pixel_point[range.clone()], &labels[range], lo, hi);
        };
        fork.join(
            || rows(0..split, lo_a, hi_a),
            || rows(split..pixel_point.len(), lo_b, hi_b),
        );
    }
    let (lo, hi) = (&scratch.lo, &scratch.hi);
    let (uni_a, uni_b) = scratch.uniform.split_at_mut(split);
    fork.join(
        || column_agreement(image, half, 0, lo, hi, uni_a),
        || column_agreement(image, half, rows_a, lo, hi, uni_b),
    );
}

/// Per pixel of whole rows: the smallest and largest label of the non-empty pixels within
/// `half` columns (wrapping); an all-empty run gives `lo = 255 > hi = 0`.
fn row_extremes(
    w: usize,
    half: usize,
    pixel_point: &[u32],
    labels: &[u8],
    lo: &mut [u8],
    hi: &mut [u8],
) {
    for ((points, labels), (lo, hi)) in pixel_point
        .chunks_exact(w)
        .zip(labels.chunks_exact(w))
        .zip(lo.chunks_exact_mut(w).zip(hi.chunks_exact_mut(w)))
    {
        for u in 0..w {
            (lo[u], hi[u]) = if u >= half && u + half < w {
                extremes(points, labels, u - half..=u + half)
            } else {
                extremes(
                    points,
                    labels,
                    (0..=2 * half).map(|d| (u + w + d - half) % w),
                )
            };
        }
    }
}

/// The smallest and largest label among the non-empty pixels of `columns` of one row.
fn extremes(points: &[u32], labels: &[u8], columns: impl Iterator<Item = usize>) -> (u8, u8) {
    let (mut l, mut m) = (u8::MAX, 0u8);
    for c in columns {
        if points[c] != EMPTY {
            l = l.min(labels[c]);
            m = m.max(labels[c]);
        }
    }
    (l, m)
}

/// Per pixel of the rows from `first_row` on (as many as `uniform` holds): whether the
/// row extremes within `half` rows agree.
fn column_agreement(
    image: ImageSize,
    half: usize,
    first_row: usize,
    lo: &[u8],
    hi: &[u8],
    uniform: &mut [bool],
) {
    let (w, h) = (image.width, image.height);
    for (r, row) in uniform.chunks_exact_mut(w).enumerate() {
        let v = first_row + r;
        let (top, bottom) = (v.saturating_sub(half), (v + half).min(h - 1));
        for (u, out) in row.iter_mut().enumerate() {
            let (mut l, mut m) = (u8::MAX, 0u8);
            for vv in top..=bottom {
                l = l.min(lo[vv * w + u]);
                m = m.max(hi[vv * w + u]);
            }
            *out = l == m;
        }
    }
}

/// What labelling one point looks at.
struct Neighbourhood<'a> {
    refiner: &'a KnnRefiner,
    width: isize,
    height: isize,
    /// Per pixel the range of its point, infinite where empty (so never within the cutoff).
    ranges: &'a [f32],
    pixel_point: &'a [u32],
    point_pixel: &'a [u32],
    point_range: &'a [f32],
    pixel_labels: &'a [u8],
    uniform: &'a [bool],
    ignore: u8,
}

/// Points of which [`Neighbourhood::balanced_split`] looks at one.
const SPLIT_STRIDE: usize = 32;

/// The cost of ranking a point's neighbours, in units of the cost of a point that needs none.
const RANKING_COST: usize = 16;

impl Neighbourhood<'_> {
    /// Whether point `i` keeps its pixel's label (or the ignore label) without ranking.
    fn settled(&self, i: usize) -> bool {
        let pixel = self.point_pixel[i];
        if pixel == EMPTY {
            return true;
        }
        let pixel = pixel as usize;
        match self.refiner.config.scope {
            KnnScope::All => self.uniform[pixel],
            KnnScope::Occluded => self.pixel_point[pixel] as usize == i,
        }
    }

    /// The index that splits points `0..n` into two runs of about equal work, estimated
    /// from every [`SPLIT_STRIDE`]-th point. Scans are stored beam by beam, and how many
    /// points need ranking depends on the beam, so the middle index can leave one thread
    /// most of the work.
    fn balanced_split(&self, n: usize) -> usize {
        let cost = |i: usize| {
            if self.settled(i) { 1 } else { RANKING_COST }
        };
        let total: usize = (0..n).step_by(SPLIT_STRIDE).map(cost).sum();
        let mut seen = 0;
        for i in (0..n).step_by(SPLIT_STRIDE) {
            seen += cost(i);
            if 2 * seen >= total {
                return i;
            }
        }
        n / 2
    }

    /// Labels the points `first..first + out.len()`.
    fn label_run(&self, first: usize, out: &mut [u8]) {
        for (i, o) in (first..).zip(out.iter_mut()) {
            *o = self.label(i);
        }
    }

    /// The refined label of point `i`.
    fn label(&self, i: usize) -> u8 {
        let pixel = self.point_pixel[i];
        if pixel == EMPTY {
            return self.ignore;
        }
        let pixel = pixel as usize;
        if self.settled(i) {
            return self.pixel_labels[pixel];
        }
        let config = &self.refiner.config;
        let (width, height) = (self.width, self.height);
        let s = config.window as isize;
        let half = s / 2;
        let k = config.k;
        let v0 = (pixel / self.width as usize) as isize;
        let u0 = pixel as isize - v0 * width;
        let r = self.point_range[i];
        // The window's columns, wrapping around the seam.
        let mut columns = [0usize; MAX_WINDOW];
        for (du, c) in columns[..s as usize].iter_mut().enumerate() {
            let u = u0 + du as isize - half;
            *c = if u < 0 {
                u + width
            } else if u >= width {
                u - width
            } else {
                u
            } as usize;
        }
        // The neighbours that may vote, in window order: the window positions on the image
        // within the cutoff (an empty pixel's range is infinite). Written without branches
        // on the distance, which no predictor guesses: every position is stored at the next
        // free slot, which only a neighbour within the cutoff keeps.
        let mut dist = [0.0f32; MAX_WINDOW * MAX_WINDOW + 1];
        let mut label = [0u8; MAX_WINDOW * MAX_WINDOW + 1];
        let own = self.pixel_labels[pixel];
        let (mut lo, mut hi, mut within, mut same) = (u8::MAX, 0u8, 0usize, 0usize);
        for dv in 0..s {
            let v = v0 + dv - half;
            if v < 0 || v >= height {
                continue;
            }
            let row = (v * width) as usize;
            let at = (dv * s) as usize;
            let weights = &self.refiner.weights[at..at + s as usize];
            for (&column, &weight) in columns.iter().zip(weights) {
                let n = row + column;
                let d = (self.ranges[n] - r).abs() * weight;
                let l = self.pixel_labels[n];
                let keep = d <= config.cutoff_m;
                dist[within] = d;
                label[within] = l;
                lo = if keep { lo.min(l) } else { lo };
                hi = if keep { hi.max(l) } else { hi };
                within += usize::from(keep);
                same += usize::from(keep & (l == own));
            }
        }
        // All of them carry one label (common at a surface's edge, where the window holds
        // another label only beyond the cutoff): any k of them vote for it.
        if within > 0 && lo == hi && lo != self.ignore {
            return lo;
        }
        // Whichever `take` of them are the nearest, at least `take - others` carry the
        // pixel's own label: more than half when `take > 2 others`, a majority no order
        // can change.
        let take = k.min(within);
        let others = within - same;
        if own != self.ignore && take > 2 * others {
            return own;
        }
        let (dist, label) = (&mut dist[..within], &label[..within]);
        let mut nearest = [(0.0f32, 0u8); MAX_K];
        if within <= k {
            // All of them vote; the vote does not depend on their order.
            for (slot, (&d, &l)) in nearest.iter_mut().zip(dist.iter().zip(label)) {
                *slot = (d, l);
            }
            return vote(&nearest[..take], self.ignore).unwrap_or(own);
        }
        // The k nearest, the earlier in window order on equal distances.
        for slot in &mut nearest[..take] {
            // The running minimum stays in a register: no load waits on the last compare.
            let (mut best, mut least) = (0, dist[0]);
            for (j, &d) in dist.iter().enumerate().skip(1) {
                let closer = d < least;
                best = if closer { j } else { best };
                least = if closer { d } else { least };
            }
            *slot = (least, label[best]);
            dist[best] = f32::INFINITY;
        }
        vote(&nearest[..take], self.ignore).unwrap_or(own)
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
    use crate::projection::Normalization;
    use crate::scan::point::Point;
    use crate::scan::sensor::{ImageSize, SensorConfig};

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
        crate::projection::unprojection::unproject(&proj, &pixel_labels, 0, &mut plain);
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
        let occluded_only = KnnRefiner::new(KnnConfig {
            scope: KnnScope::Occluded,
            ..KnnConfig::default()
        })
        .unwrap();
        let mut refined_occluded = vec![0u8; points.len()];
        occluded_only.refine(&proj, &pixel_labels, 0, &mut refined_occluded);
        assert_eq!(refined_occluded, refined);
    }

    /// The refined labels of the last projected scan computed the plain way: per point, every
    /// window neighbour within the cutoff in window order, stably sorted by distance, the
    /// first k voting (a single label among all of them wins outright).
    fn brute_force(
        knn: &KnnRefiner,
        proj: &RangeProjector,
        pixel_labels: &[u8],
        ignore: u8,
    ) -> Vec<u8> {
        let c = knn.config;
        let (h, w) = (proj.image().height as isize, proj.image().width as isize);
        let s = c.window as isize;
        (0..proj.num_points())
            .map(|i| {
                let pixel = proj.point_pixel()[i];
                if pixel == EMPTY {
                    return ignore;
                }
                let pixel = pixel as usize;
                if c.scope == KnnScope::Occluded && proj.pixel_point()[pixel] as usize == i {
                    return pixel_labels[pixel];
                }
                let (u0, v0) = (pixel as isize % w, pixel as isize / w);
                let r = proj.point_range()[i];
                let mut near = Vec::new();
                for dv in 0..s {
                    for du in 0..s {
                        let v = v0 + dv - s / 2;
                        if v < 0 || v >= h {
                            continue;
                        }
                        let n = (v * w + (u0 + du - s / 2).rem_euclid(w)) as usize;
                        if proj.pixel_point()[n] == EMPTY {
                            continue;
                        }
                        let d =
                            (proj.range_image()[n] - r).abs() * knn.weights[(dv * s + du) as usize];
                        if d <= c.cutoff_m {
                            near.push((d, pixel_labels[n]));
                        }
                    }
                }
                if let Some(&(_, first)) = near.first()
                    && first != ignore
                    && near.iter().all(|&(_, l)| l == first)
                {
                    return first;
                }
                near.sort_by(|a, b| a.0.total_cmp(&b.0));
                near.truncate(c.k);
                vote(&near, ignore).unwrap_or(pixel_labels[pixel])
            })
            .collect()
    }

    proptest::proptest! {
        #[test]
        fn refined_labels_are_the_plain_k_nearest_vote_serially_and_on_a_helper(
            scan in proptest::collection::vec(
                ((-30.0f32..30.0, -30.0f32..30.0, -3.0f32..1.0), 0u8..4), 1..600),
            window in proptest::sample::select(vec![3usize, 5, 7]),
            k in 1usize..6,
            occluded_only in proptest::bool::ANY,
        ) {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../configs/sensors/hdl64.toml");
            let mut s = SensorConfig::load(&path).unwrap();
            s.image = ImageSize { height: 16, width: 64 };
            s.max_points = 600;
            let mut proj = RangeProjector::new(&s, Normalization::identity());
            let points: Vec<Point> =
                scan.iter().map(|&((x, y, z), _)| Point::new(x, y, z, 0.1)).collect();
            // Labels by region, so that windows of one label are common, with some noise.
            let labels: Vec<u8> = scan
                .iter()
                .map(|&((x, y, _), noise)| if noise == 0 { 3 } else { u8::from(x > 0.0) + u8::from(y > 0.0) })
                .collect();
            proj.project(&points).unwrap();
            let mut pixel_labels = vec![0u8; 16 * 64];
            proj.pixel_values(&labels, 0, &mut pixel_labels);
            let scope = if occluded_only { KnnScope::Occluded } else { KnnScope::All };
            let knn = KnnRefiner::new(KnnConfig { window, k, scope, ..KnnConfig::default() })
                .unwrap();
            let ignore = 2;
            let expected = brute_force(&knn, &proj, &pixel_labels, ignore);
            let mut serial = vec![0u8; points.len()];
            knn.refine(&proj, &pixel_labels, ignore, &mut serial);
            proptest::prop_assert_eq!(&serial, &expected);
            let mut helper = Some(crate::threads::fork::Helper::spawn("knn-test").unwrap());
            let mut scratch = KnnScratch::new(proj.image());
            let mut forked = vec![0u8; points.len()];
            knn.refine_on(&proj, &pixel_labels, ignore, &mut forked, &mut scratch, &mut helper);
            proptest::prop_assert_eq!(&forked, &expected);
        }
    }
}
