//! Learning from part of a labelled scan and scoring the rest: a labelled dataset split by
//! azimuth into two datasets in the SemanticKITTI layout.
//!
//! With one real labelled scan, a model adapted on it can only be measured honestly on
//! points it never learned from. The *learn* dataset holds, per scan, only the points whose
//! azimuth lies in the chosen sector, with their labels: the network never sees the rest, not
//! even unlabelled. The *score* dataset holds every point of the scan, as the sensor gives
//! it to the runtime, with the learn sector's labels set to 0 (`unlabeled`, which every score
//! ignores), so that a score on it counts only the points outside the sector.
//!
//! Azimuth is measured in degrees counter-clockwise from the sensor's forward axis (+x, so
//! +90 is left), in [0, 360); a sector from `start` to `end` may wrap through 0.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use lidarseg_runtime::Point;
use lidarseg_runtime::scan::dataset::{Dataset, DatasetError, frame_file, sequence_dir};
use lidarseg_runtime::scan::file::{ScanFileError, ScanReader, write_labels, write_points};

/// The raw label every score and every loss ignores (SemanticKITTI's `unlabeled`).
const UNLABELED: u32 = 0;

/// A sector of azimuth, `[start, end)` degrees, wrapping through 0 where `end < start`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AzimuthSector {
    start: f32,
    end: f32,
}

/// Why a sector could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SectorError {
    /// The text is not `START:END`.
    #[error("azimuth sector `{0}`: expected START:END in degrees, e.g. 0:180")]
    Syntax(String),
    /// A bound lies outside [0, 360].
    #[error("azimuth sector `{text}`: {value} is outside [0, 360] degrees")]
    OutOfRange {
        /// The sector as given.
        text: String,
        /// The offending bound.
        value: f32,
    },
    /// Start and end are the same angle: the sector is empty or the whole circle.
    #[error("azimuth sector `{0}`: start and end are the same angle")]
    Empty(String),
}

impl AzimuthSector {
    /// The sector from `start` to `end` degrees.
    pub fn new(start: f32, end: f32) -> Result<Self, SectorError> {
        let text = format!("{start}:{end}");
        for value in [start, end] {
            if !(0.0..=360.0).contains(&value) {
                return Err(SectorError::OutOfRange { text, value });
            }
        }
        if start.rem_euclid(360.0) == end.rem_euclid(360.0) {
            return Err(SectorError::Empty(text));
        }
        Ok(Self { start, end })
    }

    /// True where `point`'s azimuth lies in the sector.
    pub fn contains(&self, point: &Point) -> bool {
        let azimuth = point.y.atan2(point.x).to_degrees().rem_euclid(360.0);
        let start = self.start.rem_euclid(360.0);
        let end = self.end.rem_euclid(360.0);
        if start < end {
            (start..end).contains(&azimuth)
        } else {
            azimuth >= start || azimuth < end
        }
    }
}

impl std::fmt::Display for AzimuthSector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.start, self.end)
    }
}

impl FromStr for AzimuthSector {
    type Err = SectorError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let syntax = || SectorError::Syntax(s.to_string());
        let (a, b) = s.split_once(':').ok_or_else(syntax)?;
        let start: f32 = a.trim().parse().map_err(|_| syntax())?;
        let end: f32 = b.trim().parse().map_err(|_| syntax())?;
        Self::new(start, end)
    }
}

/// One scan split by a sector.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SplitScan {
    /// The points inside the sector.
    pub learn_points: Vec<Point>,
    /// Their labels.
    pub learn_labels: Vec<u32>,
    /// Every point's label, [`UNLABELED`] inside the sector.
    pub score_labels: Vec<u32>,
}

/// Splits one labelled scan (`labels[i]` is `points[i]`'s) by `sector`.
pub fn split_scan(points: &[Point], labels: &[u32], sector: AzimuthSector) -> SplitScan {
    let mut out = SplitScan {
        score_labels: Vec::with_capacity(labels.len()),
        ..SplitScan::default()
    };
    for (p, &l) in points.iter().zip(labels) {
        if sector.contains(p) {
            out.learn_points.push(*p);
            out.learn_labels.push(l);
            out.score_labels.push(UNLABELED);
        } else {
            out.score_labels.push(l);
        }
    }
    out
}

/// Why a dataset could not be split.
#[derive(Debug, thiserror::Error)]
pub enum HoldoutError {
    /// The dataset could not be walked.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A scan or label file could not be read or written.
    #[error(transparent)]
    File(#[from] ScanFileError),
    /// A scan has no labels: there is nothing to learn or score.
    #[error("{0}: no label file; only labelled scans can be split")]
    Unlabelled(PathBuf),
    /// The dataset holds no scan.
    #[error("{0}: no scans (expected sequences/NN/velodyne/*.bin with labels/*.label beside)")]
    NoScans(PathBuf),
    /// An output directory could not be created.
    #[error("{path}: creating the directory: {source}")]
    Directory {
        /// The directory.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// An output dataset would be written into the input.
    #[error("{0}: the output lies inside the dataset it splits")]
    Overlap(PathBuf),
}

/// What [`write_holdout`] wrote for one scan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitCounts {
    /// Sequence and frame.
    pub sequence: u32,
    /// Frame number.
    pub index: u32,
    /// Points in the learn sector.
    pub learn: usize,
    /// Points outside it.
    pub score: usize,
}

/// Splits every labelled scan under `data` by `sector`: the learn dataset under `learn`, the
/// score dataset under `score` (see the module docs). Each file is written atomically; the
/// inputs are not touched.
pub fn write_holdout(
    data: &Path,
    sector: AzimuthSector,
    learn: &Path,
    score: &Path,
) -> Result<Vec<SplitCounts>, HoldoutError> {
    let dataset = Dataset::open(data)?;
    let root = data.canonicalize().unwrap_or_else(|_| data.to_path_buf());
    for out in [learn, score] {
        let out_abs = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
        if out_abs.starts_with(&root) {
            return Err(HoldoutError::Overlap(out.to_path_buf()));
        }
    }
    let mut reader = ScanReader::new();
    let (mut points, mut labels) = (Vec::new(), Vec::new());
    let mut written = Vec::new();
    for frame in dataset.sequences().iter().flat_map(|s| &s.frames) {
        let label_path = frame
            .labels
            .as_ref()
            .ok_or_else(|| HoldoutError::Unlabelled(frame.scan.clone()))?;
        reader.read_labelled(
            &frame.scan,
            label_path,
            usize::MAX,
            &mut points,
            &mut labels,
        )?;
        let split = split_scan(&points, &labels, sector);
        let write = |root: &Path, pts: &[Point], lbl: &[u32]| -> Result<(), HoldoutError> {
            let dir = sequence_dir(root, frame.sequence);
            for sub in ["velodyne", "labels"] {
                let path = dir.join(sub);
                std::fs::create_dir_all(&path)
                    .map_err(|source| HoldoutError::Directory { path, source })?;
            }
            write_points(
                &dir.join("velodyne").join(frame_file(frame.index, "bin")),
                pts,
            )?;
            write_labels(
                &dir.join("labels").join(frame_file(frame.index, "label")),
                lbl,
            )?;
            Ok(())
        };
        write(learn, &split.learn_points, &split.learn_labels)?;
        write(score, &points, &split.score_labels)?;
        written.push(SplitCounts {
            sequence: frame.sequence,
            index: frame.index,
            learn: split.learn_points.len(),
            score: points.len() - split.learn_points.len(),
        });
    }
    if written.is_empty() {
        return Err(HoldoutError::NoScans(data.to_path_buf()));
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn at(deg: f32) -> Point {
        let r = deg.to_radians();
        Point::new(10.0 * r.cos(), 10.0 * r.sin(), -1.0, 0.3)
    }

    #[test]
    fn sectors_parse_and_refuse_with_the_reason() {
        let s: AzimuthSector = "0:180".parse().expect("parses");
        assert!(s.contains(&at(90.0)) && !s.contains(&at(270.0)));
        assert!(s.contains(&at(0.0)) && !s.contains(&at(180.0)));
        let wrap: AzimuthSector = "270:90".parse().expect("parses");
        assert!(wrap.contains(&at(0.0)) && wrap.contains(&at(300.0)) && !wrap.contains(&at(180.0)));
        assert!(matches!(
            "90".parse::<AzimuthSector>(),
            Err(SectorError::Syntax(_))
        ));
        assert!(matches!(
            "0:400".parse::<AzimuthSector>(),
            Err(SectorError::OutOfRange { value, .. }) if value == 400.0
        ));
        assert!(matches!(
            "0:360".parse::<AzimuthSector>(),
            Err(SectorError::Empty(_))
        ));
    }

    proptest! {
        #[test]
        fn a_sector_and_its_complement_partition_the_circle(
            start in 0.0f32..360.0, width in 1.0f32..359.0, deg in 0.0f32..360.0,
        ) {
            let end = (start + width) % 360.0;
            let inside = AzimuthSector::new(start, end).expect("valid").contains(&at(deg));
            let outside = AzimuthSector::new(end, start).expect("valid").contains(&at(deg));
            prop_assert!(inside != outside, "{deg} in both or neither of {start}:{end}");
        }

        #[test]
        fn every_labelled_point_is_learned_or_scored_once(
            degs in proptest::collection::vec(0.0f32..360.0, 1..200), start in 0.0f32..359.0,
        ) {
            let points: Vec<Point> = degs.iter().map(|&d| at(d)).collect();
            let labels: Vec<u32> = (1..=points.len() as u32).collect();
            let sector = AzimuthSector::new(start, (start + 180.0) % 360.0).expect("valid");
            let split = split_scan(&points, &labels, sector);
            prop_assert_eq!(split.score_labels.len(), points.len());
            let scored: Vec<u32> = split.score_labels.iter().copied().filter(|&l| l != 0).collect();
            let mut all: Vec<u32> = scored.iter().chain(&split.learn_labels).copied().collect();
            all.sort_unstable();
            prop_assert_eq!(all, labels);
            for (p, l) in split.learn_points.iter().zip(&split.learn_labels) {
                prop_assert!(sector.contains(p));
                prop_assert_eq!(split.score_labels[*l as usize - 1], 0);
            }
        }
    }

    #[test]
    fn a_dataset_is_written_as_a_learn_and_a_score_dataset() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let data = tmp.path().join("data");
        let seq = sequence_dir(&data, 0);
        std::fs::create_dir_all(seq.join("velodyne")).expect("mkdir");
        std::fs::create_dir_all(seq.join("labels")).expect("mkdir");
        let points = vec![at(10.0), at(200.0), at(100.0)];
        write_points(&seq.join("velodyne/000007.bin"), &points).expect("write");
        write_labels(&seq.join("labels/000007.label"), &[40, 50, 70]).expect("write");
        let (learn, score) = (tmp.path().join("learn"), tmp.path().join("score"));
        let sector = "0:180".parse().expect("sector");
        let counts = write_holdout(&data, sector, &learn, &score).expect("split");
        assert_eq!((counts[0].learn, counts[0].score), (2, 1));
        let read = |root: &Path| {
            let seq = sequence_dir(root, 0);
            let (mut p, mut l) = (Vec::new(), Vec::new());
            ScanReader::new()
                .read_labelled(
                    &seq.join("velodyne/000007.bin"),
                    &seq.join("labels/000007.label"),
                    10,
                    &mut p,
                    &mut l,
                )
                .expect("written scan");
            (p, l)
        };
        assert_eq!(read(&learn), (vec![at(10.0), at(100.0)], vec![40, 70]));
        assert_eq!(read(&score), (points, vec![0, 50, 0]));
        assert!(matches!(
            write_holdout(&data, sector, &data.join("inside"), &score),
            Err(HoldoutError::Overlap(_))
        ));
    }
}
