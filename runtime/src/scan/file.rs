//! Reading and writing SemanticKITTI `.bin` scans and `.label` files.
//!
//! `.bin`: little-endian `f32` x, y, z, remission per point. `.label`: little-endian `u32` per
//! point, semantic id in the lower 16 bits, instance id in the upper 16. A reader keeps its
//! byte buffer so that reading scan after scan allocates nothing once buffers have grown.

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::fs::{WriteError, write_atomic};
use crate::scan::point::Point;

/// Why a scan or label file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ScanFileError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The file's size is not a whole number of records: it is truncated or not this format.
    #[error(
        "{path}: {bytes} bytes is not a whole number of {record}-byte records ({whole} whole records and {stray} stray bytes; truncated?)"
    )]
    PartialRecord {
        /// The file.
        path: PathBuf,
        /// Its size.
        bytes: usize,
        /// The record size of its format.
        record: usize,
        /// Whole records it holds.
        whole: usize,
        /// Bytes past the last whole record.
        stray: usize,
    },
    /// The scan holds more points than the buffers are sized for.
    #[error("{path}: {points} points exceed the sensor's maximum of {max}")]
    TooManyPoints {
        /// The scan file.
        path: PathBuf,
        /// Points in the file.
        points: usize,
        /// The configured maximum.
        max: usize,
    },
    /// The label file does not have one entry per point of its scan.
    #[error("{labels_path} has {labels} labels but its scan {scan_path} has {points} points")]
    CountMismatch {
        /// The scan file.
        scan_path: PathBuf,
        /// Points in the scan.
        points: usize,
        /// The label file.
        labels_path: PathBuf,
        /// Entries in the label file.
        labels: usize,
    },
}

impl From<WriteError> for ScanFileError {
    fn from(e: WriteError) -> Self {
        Self::Io {
            path: e.path,
            source: e.source,
        }
    }
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> ScanFileError + '_ {
    move |source| ScanFileError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads scans and labels into caller-owned buffers, reusing its own byte buffer.
#[derive(Debug, Default)]
pub struct ScanReader {
    bytes: Vec<u8>,
}

impl ScanReader {
    /// A reader with an empty buffer.
    pub fn new() -> Self {
        Self::default()
    }

    fn read_records(&mut self, path: &Path, record: usize) -> Result<usize, ScanFileError> {
        self.bytes.clear();
        File::open(path)
            .and_then(|mut f| f.read_to_end(&mut self.bytes))
            .map_err(io_error(path))?;
        let bytes = self.bytes.len();
        if !bytes.is_multiple_of(record) {
            return Err(ScanFileError::PartialRecord {
                path: path.to_path_buf(),
                bytes,
                record,
                whole: bytes / record,
                stray: bytes % record,
            });
        }
        Ok(bytes / record)
    }

    /// Reads the `.bin` scan at `path` into `points` (cleared first), refusing more than
    /// `max_points`.
    pub fn read_points(
        &mut self,
        path: &Path,
        max_points: usize,
        points: &mut Vec<Point>,
    ) -> Result<(), ScanFileError> {
        let n = self.read_records(path, Point::BYTES)?;
        if n > max_points {
            return Err(ScanFileError::TooManyPoints {
                path: path.to_path_buf(),
                points: n,
                max: max_points,
            });
        }
        points.clear();
        points.extend(self.bytes.chunks_exact(Point::BYTES).map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            Point::new(f(0), f(4), f(8), f(12))
        }));
        Ok(())
    }

    /// Reads the `.label` file at `path` into `labels` (cleared first).
    pub fn read_labels(&mut self, path: &Path, labels: &mut Vec<u32>) -> Result<(), ScanFileError> {
        self.read_records(path, 4)?;
        labels.clear();
        labels.extend(
            self.bytes
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])),
        );
        Ok(())
    }

    /// Reads a scan and its labels, checking that there is one label per point.
    pub fn read_labelled(
        &mut self,
        scan_path: &Path,
        labels_path: &Path,
        max_points: usize,
        points: &mut Vec<Point>,
        labels: &mut Vec<u32>,
    ) -> Result<(), ScanFileError> {
        self.read_points(scan_path, max_points, points)?;
        self.read_labels(labels_path, labels)?;
        if labels.len() != points.len() {
            return Err(ScanFileError::CountMismatch {
                scan_path: scan_path.to_path_buf(),
                points: points.len(),
                labels_path: labels_path.to_path_buf(),
                labels: labels.len(),
            });
        }
        Ok(())
    }
}

/// Encodes `points` as a `.bin` file's bytes.
pub fn encode_points(points: &[Point]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(points.len() * Point::BYTES);
    for p in points {
        for v in [p.x, p.y, p.z, p.remission] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    bytes
}

/// Encodes `labels` as a `.label` file's bytes.
pub fn encode_labels(labels: &[u32]) -> Vec<u8> {
    labels.iter().flat_map(|l| l.to_le_bytes()).collect()
}

/// Writes `points` as a `.bin` scan at `path`, atomically.
pub fn write_points(path: &Path, points: &[Point]) -> Result<(), ScanFileError> {
    Ok(write_atomic(path, &encode_points(points))?)
}

/// Writes `labels` as a `.label` file at `path`, atomically.
pub fn write_labels(path: &Path, labels: &[u32]) -> Result<(), ScanFileError> {
    Ok(write_atomic(path, &encode_labels(labels))?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<Point> {
        vec![
            Point::new(1.0, 2.0, 3.0, 0.5),
            Point::new(-4.5, 0.25, -1.0, 0.0),
            Point::new(f32::MAX, f32::MIN_POSITIVE, 0.0, 1.0),
        ]
    }

    #[test]
    fn points_and_labels_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let (bin, label) = (
            dir.path().join("000000.bin"),
            dir.path().join("000000.label"),
        );
        write_points(&bin, &sample()).unwrap();
        write_labels(&label, &[10, (3 << 16) | 30, 40]).unwrap();
        assert_eq!(std::fs::metadata(&bin).unwrap().len(), 48);
        let mut reader = ScanReader::new();
        let (mut points, mut labels) = (Vec::new(), Vec::new());
        reader
            .read_labelled(&bin, &label, 10, &mut points, &mut labels)
            .unwrap();
        assert_eq!(points, sample());
        assert_eq!(labels, vec![10, (3 << 16) | 30, 40]);
    }

    #[test]
    fn truncated_scan_names_file_and_sizes() {
        let dir = tempfile::tempdir().unwrap();
        let bin = dir.path().join("000001.bin");
        std::fs::write(&bin, &encode_points(&sample())[..40]).unwrap();
        let err = ScanReader::new()
            .read_points(&bin, 10, &mut Vec::new())
            .unwrap_err()
            .to_string();
        assert!(err.contains("000001.bin"), "{err}");
        assert!(err.contains("40 bytes"), "{err}");
        assert!(err.contains("16-byte"), "{err}");
        assert!(err.contains("2 whole records and 8 stray bytes"), "{err}");
    }

    #[test]
    fn partial_label_record_names_file_and_sizes() {
        let dir = tempfile::tempdir().unwrap();
        let label = dir.path().join("000002.label");
        std::fs::write(&label, [1u8, 0, 0, 0, 9, 9]).unwrap();
        let err = ScanReader::new()
            .read_labels(&label, &mut Vec::new())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("000002.label") && err.contains("6 bytes") && err.contains("4-byte"),
            "{err}"
        );
    }

    #[test]
    fn label_count_mismatch_names_both_files_and_counts() {
        let dir = tempfile::tempdir().unwrap();
        let (bin, label) = (
            dir.path().join("000003.bin"),
            dir.path().join("000003.label"),
        );
        write_points(&bin, &sample()).unwrap();
        write_labels(&label, &[10, 40]).unwrap();
        let err = ScanReader::new()
            .read_labelled(&bin, &label, 10, &mut Vec::new(), &mut Vec::new())
            .unwrap_err()
            .to_string();
        assert!(err.contains("000003.label has 2 labels"), "{err}");
        assert!(err.contains("000003.bin has 3 points"), "{err}");
    }

    #[test]
    fn too_many_points_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let bin = dir.path().join("000004.bin");
        write_points(&bin, &sample()).unwrap();
        let err = ScanReader::new()
            .read_points(&bin, 2, &mut Vec::new())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("3 points exceed the sensor's maximum of 2"),
            "{err}"
        );
    }

    #[test]
    fn missing_file_is_named() {
        let err = ScanReader::new()
            .read_points(Path::new("/nonexistent/000005.bin"), 2, &mut Vec::new())
            .unwrap_err()
            .to_string();
        assert!(err.contains("/nonexistent/000005.bin"), "{err}");
    }
}
