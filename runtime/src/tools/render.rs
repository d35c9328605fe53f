//! Pictures of a scan, so that a person can see what a dataset holds: the range image
//! coloured by class, the same image shaded by range and by remission, and a bird's-eye view
//! coloured by class, stacked into one PNG with the dataset's class colours. Export draws
//! datasets with it, the runtime's demo draws what the served model labelled.

use std::path::{Path, PathBuf};

use crate::Point;
use crate::classes::{DatasetClasses, TrainId};
use crate::projection::{EMPTY, Normalization, ProjectionError, RangeProjector};
use crate::scan::sensor::SensorConfig;

/// Why a picture could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The scan could not be projected.
    #[error(transparent)]
    Projection(#[from] ProjectionError),
    /// The PNG could not be written.
    #[error("{path}: {reason}")]
    Write {
        /// The PNG file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// Points and labels differ in number.
    #[error("{points} points but {labels} labels")]
    CountMismatch {
        /// Points given.
        points: usize,
        /// Labels given.
        labels: usize,
    },
}

/// Layout of the picture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Each range-image row is drawn this many pixels high.
    pub row_scale: usize,
    /// Side of the bird's-eye view in pixels.
    pub bev_pixels: usize,
    /// Half the side of the bird's-eye view in metres.
    pub bev_half_m: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            row_scale: 4,
            bev_pixels: 800,
            bev_half_m: 50.0,
        }
    }
}

/// An RGB image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major RGB bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    fn new(width: usize, height: usize, fill: u8) -> Self {
        Self {
            width,
            height,
            rgb: vec![fill; width * height * 3],
        }
    }

    fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = (y * self.width + x) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Writes the image as an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), RenderError> {
        let err = |reason: String| RenderError::Write {
            path: path.to_path_buf(),
            reason,
        };
        let file = std::fs::File::create(path).map_err(|e| err(e.to_string()))?;
        let w = u32::try_from(self.width).map_err(|e| err(e.to_string()))?;
        let h = u32::try_from(self.height).map_err(|e| err(e.to_string()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(|e| err(e.to_string()))?;
        writer
            .write_image_data(&self.rgb)
            .map_err(|e| err(e.to_string()))?;
        writer.finish().map_err(|e| err(e.to_string()))
    }
}

fn grey(v: f32) -> [u8; 3] {
    let g = (v.clamp(0.0, 1.0) * 255.0) as u8;
    [g, g, g]
}

/// Renders one labelled scan (raw label ids, as in a `.label` file) of `sensor` into a
/// picture: class range image, range shading, remission shading, and the bird's-eye view
/// below. Raw ids outside the label map are drawn as unlabelled.
pub fn render_scan(
    sensor: &SensorConfig,
    classes: &DatasetClasses,
    points: &[Point],
    labels: &[u32],
    opts: &RenderOptions,
) -> Result<Image, RenderError> {
    let map = classes.label_map();
    let train: Vec<TrainId> = labels
        .iter()
        .map(|&l| map.train_of(l).unwrap_or(0))
        .collect();
    render_train_ids(sensor, classes, points, &train, opts)
}

/// [`render_scan`] for labels given as train ids, as the runtime publishes them.
pub fn render_train_ids(
    sensor: &SensorConfig,
    classes: &DatasetClasses,
    points: &[Point],
    labels: &[TrainId],
    opts: &RenderOptions,
) -> Result<Image, RenderError> {
    if points.len() != labels.len() {
        return Err(RenderError::CountMismatch {
            points: points.len(),
            labels: labels.len(),
        });
    }
    let colour = |l: TrainId| classes.colour_rgb(l);
    let mut proj = RangeProjector::new(sensor, Normalization::identity());
    proj.project(points)?;
    let size = proj.image();
    let (h, w) = (size.height, size.width);
    let panel = h * opts.row_scale;
    let gap = 8;
    let width = w.max(opts.bev_pixels);
    let height = 3 * (panel + gap) + opts.bev_pixels;
    let mut img = Image::new(width, height, 24);
    let inv_scale = 1.0 / sensor.remission_scale;
    for v in 0..h {
        for u in 0..w {
            let idx = proj.pixel_point()[v * w + u];
            let (c_label, c_range, c_rem) = if idx == EMPTY {
                ([0, 0, 0], [0, 0, 0], [0, 0, 0])
            } else {
                let i = idx as usize;
                let r = proj.range_image()[v * w + u];
                (
                    colour(labels[i]),
                    grey(1.0 - (r / 60.0).sqrt() * 0.85),
                    grey(points[i].remission * inv_scale),
                )
            };
            for k in 0..opts.row_scale {
                let y = v * opts.row_scale + k;
                img.put(u, y, c_label);
                img.put(u, panel + gap + y, c_range);
                img.put(u, 2 * (panel + gap) + y, c_rem);
            }
        }
    }
    // Bird's-eye view, x forward = up, y left = left; higher points drawn last.
    let top = 3 * (panel + gap);
    let left = (width - opts.bev_pixels) / 2;
    let n = opts.bev_pixels as f32;
    let px_per_m = n / (2.0 * opts.bev_half_m);
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| points[a].z.total_cmp(&points[b].z));
    for i in order {
        let p = points[i];
        let col = (n * 0.5 - p.y * px_per_m).floor();
        let row = (n * 0.5 - p.x * px_per_m).floor();
        if col >= 0.0 && row >= 0.0 && col < n && row < n {
            img.put(left + col as usize, top + row as usize, colour(labels[i]));
        }
    }
    // The sensor position as a white cross.
    let (cx, cy) = (left + opts.bev_pixels / 2, top + opts.bev_pixels / 2);
    for d in 0..7 {
        img.put(cx + d - 3, cy, [255, 255, 255]);
        img.put(cx, cy + d - 3, [255, 255, 255]);
    }
    Ok(img)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mismatched_counts_are_refused() {
        let sensor = SensorConfig::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../configs/sensors/hdl64.toml"
        )))
        .unwrap();
        let classes = DatasetClasses::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../configs/semantic-kitti.toml"
        )))
        .unwrap();
        let pts = [Point::new(10.0, 0.0, -1.0, 0.3)];
        let err = render_scan(&sensor, &classes, &pts, &[], &RenderOptions::default());
        assert!(matches!(err, Err(RenderError::CountMismatch { .. })));
        let img = render_scan(&sensor, &classes, &pts, &[40], &RenderOptions::default()).unwrap();
        assert_eq!(img.width, 2048);
        // The road point is drawn in the road colour somewhere in the class range image.
        let road = classes.colour_rgb(9);
        assert!(img.rgb.chunks(3).any(|c| c == road));
    }
}
