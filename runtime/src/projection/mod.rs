//! Spherical range projection of a scan into the network's input image.
//!
//! For a point p = (x, y, z) with range r = |p|: yaw = -atan2(y, x), pitch = asin(z / r)
//! (both through [`crate::projection::angle::atan2`]),
//! u = floor(0.5 (yaw / pi + 1) W), v = floor((1 - (pitch - fov_down) / fov) H), both clamped
//! into the image. Of the points that fall on one pixel the closest wins (the first of equal
//! ranges). Every projected point keeps its pixel, so labels can be read back per point.
//! Points with a non-finite coordinate or remission, zero range, or a pitch outside the
//! vertical field of view are skipped and counted.
//!
//! The projector owns every buffer, sized once from the sensor's `max_points` and image
//! size; projecting a scan allocates nothing.
//!
//! The way back from pixels to points is [`unprojection`] and its [`knn`] refinement; training
//! and serving both call this code, so they agree by construction.

use serde::{Deserialize, Serialize};

use crate::scan::point::Point;
use crate::scan::sensor::{ImageSize, SensorConfig};
use crate::threads::fork::{Fork, Serial};
use angle::atan2;

pub mod angle;
pub mod knn;
pub mod remission;
pub mod unprojection;

/// Marks an empty pixel in [`RangeProjector::pixel_point`] and a skipped point in
/// [`RangeProjector::point_pixel`].
pub const EMPTY: u32 = u32::MAX;

/// Number of input channels.
pub const CHANNELS: usize = 5;

/// The input channels, in tensor order.
pub const CHANNEL_NAMES: [&str; CHANNELS] = ["range", "x", "y", "z", "remission"];

/// Per-channel normalisation `(c - mean) / std`, in the order of [`CHANNEL_NAMES`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    /// Channel means.
    pub means: [f32; CHANNELS],
    /// Channel standard deviations (all positive).
    pub stds: [f32; CHANNELS],
    /// Where set, each scan's remission is scaled so that the median over its image's
    /// pixels is this value (in units of the sensor's `remission_scale`) before the mean and
    /// std apply: a sensor calibrated otherwise, or a scan that is darker as a whole, gives the
    /// network the same input ([`remission::scan_gain`]). Absent in bundles made before it
    /// existed, which read remission as it comes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remission_reference: Option<f32>,
}

impl Normalization {
    /// Leaves every channel as it is.
    pub const fn identity() -> Self {
        Self {
            means: [0.0; CHANNELS],
            stds: [1.0; CHANNELS],
            remission_reference: None,
        }
    }

    /// The statistics of the real SemanticKITTI training set (RangeNet++/SalsaNext configs).
    pub const fn semantic_kitti() -> Self {
        Self {
            means: [12.12, 10.88, 0.23, -1.04, 0.21],
            stds: [12.32, 11.47, 6.91, 0.86, 0.16],
            remission_reference: None,
        }
    }

    /// Checks that every mean is finite, every std positive and finite, and the remission
    /// reference, where set, positive and finite.
    pub fn validate(&self) -> Result<(), crate::config::InvalidValue> {
        if let Some(r) = self.remission_reference
            && !(r.is_finite() && r > 0.0)
        {
            return Err(crate::config::InvalidValue::new(
                "remission_reference",
                format!("{r} must be a positive number"),
            ));
        }
        for c in 0..CHANNELS {
            if !self.means[c].is_finite() {
                return Err(crate::config::InvalidValue::new(
                    format!("means[{c}]"),
                    format!("{} is not finite", self.means[c]),
                ));
            }
            if !(self.stds[c].is_finite() && self.stds[c] > 0.0) {
                return Err(crate::config::InvalidValue::new(
                    format!("stds[{c}]"),
                    format!("{} must be a positive number", self.stds[c]),
                ));
            }
        }
        Ok(())
    }
}

/// The geometry of the projection, derived from a sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectionParams {
    /// Image size.
    pub image: ImageSize,
    /// Upper edge of the field of view, radians.
    pub fov_up: f32,
    /// Lower edge of the field of view, radians.
    pub fov_down: f32,
    /// Raw remission is divided by this.
    pub remission_scale: f32,
}

impl ProjectionParams {
    /// The projection of `sensor`.
    pub fn of(sensor: &SensorConfig) -> Self {
        Self {
            image: sensor.image,
            fov_up: sensor.fov_up_deg.to_radians(),
            fov_down: sensor.fov_down_deg.to_radians(),
            remission_scale: sensor.remission_scale,
        }
    }

    /// The column of a point with these coordinates, clamped into the image.
    #[inline]
    pub fn column(&self, x: f32, y: f32) -> usize {
        // For u >= 0 the truncating cast is the floor; below 0 both clamp to column 0.
        (self.u(x, y).max(0.0) as usize).min(self.image.width - 1)
    }

    /// The row of a point at `pitch` radians, clamped into the image.
    #[inline]
    pub fn row(&self, pitch: f32) -> usize {
        (self.v(pitch).max(0.0) as usize).min(self.image.height - 1)
    }

    /// The unclamped, unfloored column coordinate of a point with these coordinates.
    #[inline(always)]
    fn u(&self, x: f32, y: f32) -> f32 {
        let yaw = -atan2(y, x);
        0.5 * (yaw / std::f32::consts::PI + 1.0) * self.image.width as f32
    }

    /// The unclamped, unfloored row coordinate of a point at `pitch` radians.
    #[inline(always)]
    fn v(&self, pitch: f32) -> f32 {
        let fov = self.fov_up - self.fov_down;
        (1.0 - (pitch - self.fov_down) / fov) * self.image.height as f32
    }

    /// The pitch of `p` in radians: asin(z / r), as the angle of (horizontal range, z).
    #[inline(always)]
    fn pitch(p: &Point) -> f32 {
        atan2(p.z, (p.x * p.x + p.y * p.y).sqrt())
    }

    /// Where `p` projects: its pixel index `v * W + u` and range, or why it is skipped.
    #[inline]
    pub fn locate(&self, p: &Point) -> Result<(usize, f32), Skip> {
        if !(p.is_finite() && p.remission.is_finite()) {
            return Err(Skip::NonFinite);
        }
        let r = p.range();
        if !r.is_finite() {
            return Err(Skip::NonFinite);
        }
        if r <= 0.0 {
            return Err(Skip::ZeroRange);
        }
        let pitch = Self::pitch(p);
        if pitch < self.fov_down || pitch > self.fov_up {
            return Err(Skip::OutsideFov);
        }
        Ok((
            self.row(pitch) * self.image.width + self.column(p.x, p.y),
            r,
        ))
    }
}

/// Why a point was not projected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Skip {
    /// A coordinate or the remission is NaN or infinite.
    NonFinite,
    /// The point sits on the sensor origin.
    ZeroRange,
    /// Its pitch lies outside the sensor's vertical field of view.
    OutsideFov,
}

/// What happened to the points of one scan.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ProjectionStats {
    /// Points in the scan.
    pub points: usize,
    /// Points that won their pixel (= filled pixels).
    pub visible: usize,
    /// Points that fell on a pixel held by a closer point.
    pub occluded: usize,
    /// Points skipped for a non-finite value.
    pub non_finite: usize,
    /// Points skipped for zero range.
    pub zero_range: usize,
    /// Points skipped for lying outside the vertical field of view.
    pub outside_fov: usize,
}

impl ProjectionStats {
    /// Points that were not projected at all.
    pub fn skipped(&self) -> usize {
        self.non_finite + self.zero_range + self.outside_fov
    }
}

/// Locates each of `points` into `pixels` / `ranges` ([`EMPTY`] / 0 for a skipped point)
/// and counts the skipped ones: [`ProjectionParams::locate`] for every point, computed without
/// branches so that the compiler vectorises it, and compiled a second time for AVX2, taken
/// when the CPU has it. Both use the same IEEE operations in the same order (no fused
/// multiply-add), so every CPU projects a scan to the same bits.
fn locate_all(
    params: &ProjectionParams,
    points: &[Point],
    pixels: &mut [u32],
    ranges: &mut [f32],
) -> ProjectionStats {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { locate_all_avx2(params, points, pixels, ranges) };
    }
    locate_run(params, points, pixels, ranges)
}

/// [`locate_run`] compiled with AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn locate_all_avx2(
    params: &ProjectionParams,
    points: &[Point],
    pixels: &mut [u32],
    ranges: &mut [f32],
) -> ProjectionStats {
    locate_run(params, points, pixels, ranges)
}

/// The body of [`locate_all`].
#[inline(always)]
fn locate_run(
    params: &ProjectionParams,
    points: &[Point],
    pixels: &mut [u32],
    ranges: &mut [f32],
) -> ProjectionStats {
    let width = params.image.width;
    let (last_col, last_row) = (width as i32 - 1, params.image.height as i32 - 1);
    let (mut non_finite, mut zero_range, mut outside_fov) = (0u32, 0u32, 0u32);
    for ((p, pixel), range) in points.iter().zip(pixels).zip(ranges) {
        let r = p.range();
        let finite = p.x.is_finite()
            & p.y.is_finite()
            & p.z.is_finite()
            & p.remission.is_finite()
            & r.is_finite();
        let positive = r > 0.0;
        let pitch = ProjectionParams::pitch(p);
        let inside = (pitch >= params.fov_down) & (pitch <= params.fov_up);
        // As `column` and `row`, clamped in i32 (vector lanes).
        let col = (params.u(p.x, p.y).max(0.0) as i32).min(last_col);
        let row = (params.v(pitch).max(0.0) as i32).min(last_row);
        let ok = finite & positive & inside;
        *pixel = if ok {
            (row as u32) * width as u32 + col as u32
        } else {
            EMPTY
        };
        *range = if ok { r } else { 0.0 };
        non_finite += u32::from(!finite);
        zero_range += u32::from(finite & !positive);
        outside_fov += u32::from(finite & positive & !inside);
    }
    ProjectionStats {
        non_finite: non_finite as usize,
        zero_range: zero_range as usize,
        outside_fov: outside_fov as usize,
        ..ProjectionStats::default()
    }
}

/// Keeps, for each pixel `first..first + pixel_point.len()`, the closest of the points that
/// fell on it (the first of equal ranges); returns how many points won an empty pixel and
/// how many fell on a held one.
fn nearest_per_pixel(
    point_pixel: &[u32],
    point_range: &[f32],
    first: usize,
    pixel_point: &mut [u32],
    pixel_range: &mut [f32],
) -> (usize, usize) {
    let (mut visible, mut occluded) = (0, 0);
    let end = first + pixel_point.len();
    for (i, (&pixel, &r)) in point_pixel.iter().zip(point_range).enumerate() {
        let pixel = pixel as usize;
        // A skipped point's pixel (EMPTY) lies beyond every half.
        if pixel < first || pixel >= end {
            continue;
        }
        let p = pixel - first;
        if pixel_point[p] == EMPTY {
            visible += 1;
            pixel_point[p] = i as u32;
            pixel_range[p] = r;
        } else {
            occluded += 1;
            if r < pixel_range[p] {
                pixel_point[p] = i as u32;
                pixel_range[p] = r;
            }
        }
    }
    (visible, occluded)
}

/// How the normalised input channels are computed from the pixels' points.
struct InputValues<'a> {
    norm: Normalization,
    inv_scale: f32,
    points: &'a [Point],
}

impl InputValues<'_> {
    /// Fills the five channels of a run of pixels, given each pixel's point and range.
    fn fill(&self, pixel_point: &[u32], pixel_range: &[f32], channels: [&mut [f32]; CHANNELS]) {
        // Multiplications by the reciprocal: within a rounding of the division, and five
        // divisions per pixel were a measurable share of the stage.
        let means = self.norm.means;
        let inv = self.norm.stds.map(|s| 1.0 / s);
        let [range_ch, x_ch, y_ch, z_ch, rem_ch] = channels;
        for (pixel, (&idx, &r)) in pixel_point.iter().zip(pixel_range).enumerate() {
            if idx == EMPTY {
                range_ch[pixel] = 0.0;
                x_ch[pixel] = 0.0;
                y_ch[pixel] = 0.0;
                z_ch[pixel] = 0.0;
                rem_ch[pixel] = 0.0;
            } else {
                let p = &self.points[idx as usize];
                range_ch[pixel] = (r - means[0]) * inv[0];
                x_ch[pixel] = (p.x - means[1]) * inv[1];
                y_ch[pixel] = (p.y - means[2]) * inv[2];
                z_ch[pixel] = (p.z - means[3]) * inv[3];
                rem_ch[pixel] = (p.remission * self.inv_scale - means[4]) * inv[4];
            }
        }
    }
}

/// Why a scan could not be projected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ProjectionError {
    /// The scan has more points than the buffers were sized for.
    #[error("scan has {points} points, more than the sensor's maximum of {max}")]
    TooManyPoints {
        /// Points in the scan.
        points: usize,
        /// The sensor's `max_points`.
        max: usize,
    },
    /// The input buffer given to [`RangeProjector::project_into`] has the wrong length.
    #[error("input buffer holds {len} values, the image needs {expected}")]
    InputSize {
        /// Its length.
        len: usize,
        /// `CHANNELS * H * W`.
        expected: usize,
    },
}

/// Projects scans into range images, reusing its buffers from scan to scan.
#[derive(Debug, Clone)]
pub struct RangeProjector {
    params: ProjectionParams,
    norm: Normalization,
    max_points: usize,
    points: usize,
    pixel_point: Vec<u32>,
    pixel_range: Vec<f32>,
    point_pixel: Vec<u32>,
    point_range: Vec<f32>,
    input: Vec<f32>,
}

impl RangeProjector {
    /// A projector for `sensor`'s image that normalises its input with `norm`.
    pub fn new(sensor: &SensorConfig, norm: Normalization) -> Self {
        let params = ProjectionParams::of(sensor);
        let pixels = params.image.pixels();
        Self {
            params,
            norm,
            max_points: sensor.max_points,
            points: 0,
            pixel_point: vec![EMPTY; pixels],
            pixel_range: vec![f32::INFINITY; pixels],
            point_pixel: vec![EMPTY; sensor.max_points],
            point_range: vec![0.0; sensor.max_points],
            input: vec![0.0; CHANNELS * pixels],
        }
    }

    /// The projection geometry.
    pub fn params(&self) -> &ProjectionParams {
        &self.params
    }

    /// The image size.
    pub fn image(&self) -> ImageSize {
        self.params.image
    }

    /// The normalisation applied to the input.
    pub fn normalization(&self) -> &Normalization {
        &self.norm
    }

    /// Projects `points`, replacing the previous scan's images.
    pub fn project(&mut self, points: &[Point]) -> Result<ProjectionStats, ProjectionError> {
        self.project_on(points, &mut Serial)
    }

    /// [`project`](Self::project) with the per-point and per-pixel work split in two by
    /// `fork`; the result is the same for every fork.
    pub fn project_on(
        &mut self,
        points: &[Point],
        fork: &mut impl Fork,
    ) -> Result<ProjectionStats, ProjectionError> {
        let stats = self.place(points, fork)?;
        let mut input = std::mem::take(&mut self.input);
        self.fill_channels(points, fork, &mut input);
        self.input = input;
        Ok(stats)
    }

    /// Locates every point and keeps the nearest per pixel.
    fn place(
        &mut self,
        points: &[Point],
        fork: &mut impl Fork,
    ) -> Result<ProjectionStats, ProjectionError> {
        let n = points.len();
        if n > self.max_points {
            return Err(ProjectionError::TooManyPoints {
                points: n,
                max: self.max_points,
            });
        }
        self.points = n;
        let params = self.params;
        let mid = n / 2;
        let (points_a, points_b) = points.split_at(mid);
        let (pixel_a, pixel_b) = self.point_pixel[..n].split_at_mut(mid);
        let (range_a, range_b) = self.point_range[..n].split_at_mut(mid);
        let (pixel_point, pixel_range) = (&mut self.pixel_point, &mut self.pixel_range);
        let mut stats_b = ProjectionStats::default();
        let mut stats = fork.join(
            || {
                pixel_point.fill(EMPTY);
                locate_all(&params, points_a, pixel_a, range_a)
            },
            || {
                pixel_range.fill(f32::INFINITY);
                stats_b = locate_all(&params, points_b, pixel_b, range_b);
            },
        );
        stats.points = n;
        stats.non_finite += stats_b.non_finite;
        stats.zero_range += stats_b.zero_range;
        stats.outside_fov += stats_b.outside_fov;
        // The closest point of each pixel wins, the first of equal ranges: each half of the
        // image goes through the points in order and keeps the pixels that are its own.
        let split = self.pixel_point.len() / 2;
        let (pp_a, pp_b) = self.pixel_point.split_at_mut(split);
        let (pr_a, pr_b) = self.pixel_range.split_at_mut(split);
        let (point_pixel, point_range) = (&self.point_pixel[..n], &self.point_range[..n]);
        let mut held_b = (0, 0);
        let (visible, occluded) = fork.join(
            || nearest_per_pixel(point_pixel, point_range, 0, pp_a, pr_a),
            || held_b = nearest_per_pixel(point_pixel, point_range, split, pp_b, pr_b),
        );
        stats.visible = visible + held_b.0;
        stats.occluded = occluded + held_b.1;
        Ok(stats)
    }

    /// [`project_on`](Self::project_on) writing the normalised input into `input` (the
    /// network's input tensor, `[CHANNELS, H, W]`) instead of the projector's own buffer,
    /// which keeps the previous scan's: the serving path saves a copy of the image.
    pub fn project_into(
        &mut self,
        points: &[Point],
        fork: &mut impl Fork,
        input: &mut [f32],
    ) -> Result<ProjectionStats, ProjectionError> {
        let expected = CHANNELS * self.params.image.pixels();
        if input.len() != expected {
            return Err(ProjectionError::InputSize {
                len: input.len(),
                expected,
            });
        }
        let stats = self.place(points, fork)?;
        self.fill_channels(points, fork, input);
        Ok(stats)
    }

    fn fill_channels(&self, points: &[Point], fork: &mut impl Fork, input: &mut [f32]) {
        let pixels = self.params.image.pixels();
        let inv_scale = 1.0 / self.params.remission_scale;
        let gain = self.norm.remission_reference.map_or(1.0, |reference| {
            remission::scan_gain(&self.pixel_point, points, inv_scale, reference)
        });
        let values = InputValues {
            norm: self.norm,
            inv_scale: inv_scale * gain,
            points,
        };
        let mid = pixels / 2;
        let (range_ch, rest) = input.split_at_mut(pixels);
        let (x_ch, rest) = rest.split_at_mut(pixels);
        let (y_ch, rest) = rest.split_at_mut(pixels);
        let (z_ch, rem_ch) = rest.split_at_mut(pixels);
        let (r_a, r_b) = range_ch.split_at_mut(mid);
        let (x_a, x_b) = x_ch.split_at_mut(mid);
        let (y_a, y_b) = y_ch.split_at_mut(mid);
        let (z_a, z_b) = z_ch.split_at_mut(mid);
        let (m_a, m_b) = rem_ch.split_at_mut(mid);
        let (pp_a, pp_b) = self.pixel_point.split_at(mid);
        let (pr_a, pr_b) = self.pixel_range.split_at(mid);
        fork.join(
            || values.fill(pp_a, pr_a, [r_a, x_a, y_a, z_a, m_a]),
            || values.fill(pp_b, pr_b, [r_b, x_b, y_b, z_b, m_b]),
        );
    }

    /// The most points a scan may have.
    pub fn max_points(&self) -> usize {
        self.max_points
    }

    /// Points in the last scan.
    pub fn num_points(&self) -> usize {
        self.points
    }

    /// Per pixel `v * W + u`: the index of the point it shows, or [`EMPTY`].
    pub fn pixel_point(&self) -> &[u32] {
        &self.pixel_point
    }

    /// Per pixel: the range of the point it shows, infinite where empty (nothing was seen
    /// up to any range; the kNN refinement relies on it).
    pub fn range_image(&self) -> &[f32] {
        &self.pixel_range
    }

    /// Per point of the last scan: its pixel, or [`EMPTY`] if it was skipped.
    pub fn point_pixel(&self) -> &[u32] {
        &self.point_pixel[..self.points]
    }

    /// Per point of the last scan: its range, 0 if it was skipped.
    pub fn point_range(&self) -> &[f32] {
        &self.point_range[..self.points]
    }

    /// The normalised input `[CHANNELS, H, W]`, zero at empty pixels.
    pub fn input(&self) -> &[f32] {
        &self.input
    }

    /// Writes per pixel the value of the point it shows, `empty` where it shows none; the
    /// label image for training is `pixel_values(point_labels, ignore, out)`.
    pub fn pixel_values<T: Copy>(&self, per_point: &[T], empty: T, out: &mut [T]) {
        for (o, &idx) in out.iter_mut().zip(&self.pixel_point) {
            *o = if idx == EMPTY {
                empty
            } else {
                per_point[idx as usize]
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sensor(height: usize, width: usize, max_points: usize) -> SensorConfig {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sensors/hdl64.toml");
        let mut s = SensorConfig::load(&path).unwrap();
        s.image = ImageSize { height, width };
        s.max_points = max_points;
        s
    }

    fn at(deg_yaw: f32, deg_pitch: f32, r: f32) -> Point {
        // yaw as the projection defines it: -atan2(y, x).
        let (yaw, pitch) = (deg_yaw.to_radians(), deg_pitch.to_radians());
        Point::new(
            r * pitch.cos() * yaw.cos(),
            -r * pitch.cos() * yaw.sin(),
            r * pitch.sin(),
            0.5,
        )
    }

    fn uv(proj: &RangeProjector, i: usize) -> (usize, usize) {
        let p = proj.point_pixel()[i] as usize;
        let w = proj.image().width;
        (p % w, p / w)
    }

    #[test]
    fn hand_computed_pixels() {
        let mut proj = RangeProjector::new(&sensor(64, 2048, 100), Normalization::identity());
        let points = [
            Point::new(10.0, 0.0, 0.0, 0.1), // ahead: u = 1024, v = floor((1 - 25/28) 64) = 6
            Point::new(0.0, 10.0, 0.0, 0.1), // left: yaw = -pi/2, u = 512
            Point::new(0.0, -10.0, 0.0, 0.1), // right: yaw = pi/2, u = 1536
            Point::new(-10.0, 1e-3, 0.0, 0.1), // behind, just left of the seam: u = 0
            Point::new(-10.0, -1e-3, 0.0, 0.1), // behind, just right of the seam: u = 2047
            Point::new(-10.0, -0.0, 0.0, 0.1), // on the seam: yaw = pi, u = 2048 clamped
            at(0.0, 2.99, 10.0),             // top edge: v = floor(0.0229) = 0
            at(0.0, -24.99, 10.0),           // bottom edge: v = floor(63.977) = 63
            at(0.0, -11.0, 10.0),            // v = floor((1 - 14/28) 64) = 32
        ];
        let stats = proj.project(&points).unwrap();
        assert_eq!(stats.skipped(), 0);
        assert_eq!(uv(&proj, 0), (1024, 6));
        assert_eq!(uv(&proj, 1), (512, 6));
        assert_eq!(uv(&proj, 2), (1536, 6));
        assert_eq!(uv(&proj, 3), (0, 6));
        assert_eq!(uv(&proj, 4), (2047, 6));
        assert_eq!(uv(&proj, 5), (2047, 6));
        assert_eq!(uv(&proj, 6), (1024, 0));
        assert_eq!(uv(&proj, 7), (1024, 63));
        assert_eq!(uv(&proj, 8), (1024, 32));
    }

    #[test]
    fn closer_point_wins_its_pixel_in_either_order() {
        let mut proj = RangeProjector::new(&sensor(64, 2048, 10), Normalization::identity());
        for points in [
            [
                Point::new(20.0, 0.0, 0.0, 0.9),
                Point::new(10.0, 0.0, 0.0, 0.1),
            ],
            [
                Point::new(10.0, 0.0, 0.0, 0.1),
                Point::new(20.0, 0.0, 0.0, 0.9),
            ],
        ] {
            let stats = proj.project(&points).unwrap();
            assert_eq!((stats.visible, stats.occluded), (1, 1));
            let pixel = proj.point_pixel()[0] as usize;
            assert_eq!(
                proj.point_pixel()[1] as usize,
                pixel,
                "both keep their pixel"
            );
            let winner = proj.pixel_point()[pixel] as usize;
            assert_eq!(points[winner].x, 10.0);
            assert_eq!(proj.range_image()[pixel], 10.0);
            let pixels = proj.image().pixels();
            assert_eq!(proj.input()[pixel], 10.0);
            assert_eq!(
                proj.input()[4 * pixels + pixel],
                0.1,
                "remission of the winner"
            );
        }
    }

    #[test]
    fn input_is_normalised_and_zero_where_empty() {
        let mut s = sensor(64, 2048, 10);
        s.remission_scale = 255.0;
        let norm = Normalization::semantic_kitti();
        let mut proj = RangeProjector::new(&s, norm);
        proj.project(&[Point::new(3.0, 4.0, 0.0, 127.5)]).unwrap();
        let pixel = proj.point_pixel()[0] as usize;
        let pixels = proj.image().pixels();
        let ch = |c: usize| proj.input()[c * pixels + pixel];
        assert!((ch(0) - (5.0 - 12.12) / 12.32).abs() < 1e-6);
        assert!((ch(1) - (3.0 - 10.88) / 11.47).abs() < 1e-6);
        assert!((ch(2) - (4.0 - 0.23) / 6.91).abs() < 1e-6);
        assert!((ch(3) - (0.0 + 1.04) / 0.86).abs() < 1e-6);
        assert!((ch(4) - (0.5 - 0.21) / 0.16).abs() < 1e-6);
        let filled = proj.input().iter().filter(|v| **v != 0.0).count();
        assert_eq!(filled, 5);
    }

    #[test]
    fn a_remission_reference_scales_each_scan_to_its_median() {
        let norm = Normalization {
            remission_reference: Some(0.25),
            ..Normalization::identity()
        };
        let mut proj = RangeProjector::new(&sensor(64, 2048, 10), norm);
        let scan = |gain: f32| {
            [0.1f32, 0.2, 0.4]
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    let p = at(10.0 * i as f32, 0.0, 5.0 + i as f32);
                    Point::new(p.x, p.y, p.z, r * gain)
                })
                .collect::<Vec<_>>()
        };
        let remission = |proj: &RangeProjector| {
            let pixels = proj.image().pixels();
            let pixel = proj.point_pixel()[2] as usize;
            proj.input()[4 * pixels + pixel]
        };
        proj.project(&scan(1.0)).unwrap();
        let plain = remission(&proj);
        assert!((plain - 0.4 * 0.25 / 0.2).abs() < 1e-3, "{plain}");
        proj.project(&scan(2.0)).unwrap();
        assert!((remission(&proj) - plain).abs() < 2e-3);
    }

    #[test]
    fn a_remission_reference_must_be_positive() {
        for bad in [0.0, -0.2, f32::NAN, f32::INFINITY] {
            let norm = Normalization {
                remission_reference: Some(bad),
                ..Normalization::identity()
            };
            let err = norm.validate().unwrap_err();
            assert_eq!(err.key, "remission_reference");
        }
    }

    #[test]
    fn too_many_points_is_an_error() {
        let mut proj = RangeProjector::new(&sensor(64, 2048, 2), Normalization::identity());
        let err = proj
            .project(&[Point::new(1.0, 0.0, 0.0, 0.0); 3])
            .unwrap_err();
        assert_eq!(err, ProjectionError::TooManyPoints { points: 3, max: 2 });
    }

    fn finite_point() -> impl Strategy<Value = Point> {
        (-80.0f32..80.0, -80.0f32..80.0, -10.0f32..3.0, 0.0f32..1.0)
            .prop_map(|(x, y, z, r)| Point::new(x, y, z, r))
    }

    fn any_point() -> impl Strategy<Value = Point> {
        let special = prop_oneof![
            Just(f32::NAN),
            Just(f32::INFINITY),
            Just(f32::NEG_INFINITY),
            Just(0.0f32),
            Just(f32::MAX),
            -100.0f32..100.0
        ];
        (special.clone(), special.clone(), special.clone(), special)
            .prop_map(|(x, y, z, r)| Point::new(x, y, z, r))
    }

    proptest! {
        #[test]
        fn projecting_on_a_helper_thread_gives_the_same_images(
            scan in prop::collection::vec(
                (-60.0f32..60.0, -60.0f32..60.0, -8.0f32..4.0, 0.0f32..1.0), 0..800),
        ) {
            let points: Vec<Point> =
                scan.iter().map(|&(x, y, z, r)| Point::new(x, y, z, r)).collect();
            let s = sensor(16, 128, 800);
            let mut serial = RangeProjector::new(&s, Normalization::semantic_kitti());
            let mut forked = serial.clone();
            let a = serial.project(&points).unwrap();
            let mut helper = Some(crate::threads::fork::Helper::spawn("projection-test").unwrap());
            let b = forked.project_on(&points, &mut helper).unwrap();
            prop_assert_eq!(a, b);
            prop_assert_eq!(serial.point_pixel(), forked.point_pixel());
            prop_assert_eq!(serial.point_range(), forked.point_range());
            prop_assert_eq!(serial.pixel_point(), forked.pixel_point());
            prop_assert_eq!(serial.range_image(), forked.range_image());
            prop_assert_eq!(serial.input(), forked.input());
            let mut tensor = vec![f32::NAN; serial.input().len()];
            let c = forked.project_into(&points, &mut helper, &mut tensor).unwrap();
            prop_assert_eq!(c, a);
            prop_assert_eq!(serial.input(), &tensor[..]);
            let mut short = vec![0.0; 3];
            prop_assert!(forked.project_into(&points, &mut helper, &mut short).is_err());
        }
    }

    proptest! {
        #[test]
        fn every_projected_point_lands_inside_the_image(
            points in prop::collection::vec(finite_point(), 0..400),
            h in 1usize..80, w in 1usize..600,
        ) {
            let mut proj = RangeProjector::new(&sensor(h, w, 400), Normalization::identity());
            let stats = proj.project(&points).unwrap();
            prop_assert_eq!(stats.visible + stats.occluded + stats.skipped(), points.len());
            let filled = proj.pixel_point().iter().filter(|&&p| p != EMPTY).count();
            prop_assert_eq!(filled, stats.visible);
            for (i, &pixel) in proj.point_pixel().iter().enumerate() {
                if pixel != EMPTY {
                    prop_assert!((pixel as usize) < h * w);
                    // The pixel's winner is never farther than this point.
                    let winner = proj.pixel_point()[pixel as usize] as usize;
                    prop_assert!(proj.point_range()[winner] <= proj.point_range()[i]);
                } else {
                    let p = points[i];
                    // Within the arctangent's error of the library's asin.
                    let pitch = (p.z / p.range()).asin();
                    let params = proj.params();
                    prop_assert!(p.range() == 0.0 || pitch < params.fov_down + 1e-6 || pitch > params.fov_up - 1e-6);
                }
            }
        }

        #[test]
        fn the_vectorised_loop_locates_every_point_as_locate_does(
            points in prop::collection::vec(prop_oneof![any_point(), finite_point()], 0..300),
            h in 1usize..80, w in 1usize..3000,
        ) {
            let params = ProjectionParams::of(&sensor(h, w, 300));
            let (mut pixels, mut ranges) = (vec![0u32; points.len()], vec![0f32; points.len()]);
            let stats = locate_all(&params, &points, &mut pixels, &mut ranges);
            let (mut generic_pixels, mut generic_ranges) = (pixels.clone(), ranges.clone());
            let generic = locate_run(&params, &points, &mut generic_pixels, &mut generic_ranges);
            prop_assert_eq!(stats, generic, "the AVX2 and the generic loop agree");
            prop_assert_eq!(&pixels, &generic_pixels);
            prop_assert_eq!(&ranges, &generic_ranges);
            let mut expected = ProjectionStats::default();
            for (i, p) in points.iter().enumerate() {
                match params.locate(p) {
                    Ok((pixel, r)) => {
                        prop_assert_eq!(pixels[i] as usize, pixel, "point {:?}", p);
                        prop_assert_eq!(ranges[i], r);
                    }
                    Err(skip) => {
                        prop_assert_eq!(pixels[i], EMPTY, "point {:?} skipped as {:?}", p, skip);
                        match skip {
                            Skip::NonFinite => expected.non_finite += 1,
                            Skip::ZeroRange => expected.zero_range += 1,
                            Skip::OutsideFov => expected.outside_fov += 1,
                        }
                    }
                }
            }
            prop_assert_eq!(stats, expected);
        }

        #[test]
        fn bad_points_never_panic_and_are_counted_exactly(
            points in prop::collection::vec(any_point(), 0..300),
        ) {
            let mut proj = RangeProjector::new(&sensor(64, 512, 300), Normalization::identity());
            let stats = proj.project(&points).unwrap();
            let non_finite = points.iter().filter(|p| {
                !(p.is_finite() && p.remission.is_finite() && p.range().is_finite())
            }).count();
            let zero = points.iter().filter(|p| {
                p.is_finite() && p.remission.is_finite() && p.range() == 0.0
            }).count();
            prop_assert_eq!(stats.non_finite, non_finite);
            prop_assert_eq!(stats.zero_range, zero);
            prop_assert_eq!(stats.points, points.len());
            prop_assert_eq!(stats.visible + stats.occluded + stats.skipped(), points.len());
            prop_assert!(proj.input().iter().all(|v| v.is_finite()));
        }
    }
}
