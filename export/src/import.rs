//! Scans of other datasets' files into the SemanticKITTI layout the rest of the project reads:
//! KITTI `.bin` (four floats per point: x, y, z, remission in [0, 1]) as they are, and nuScenes
//! `.pcd.bin` (five floats: x, y, z, intensity 0..255, ring index) with the ring dropped and
//! the intensity kept in the sensor's scale (served with `configs/sensors/hdl32.toml`, whose
//! `remission_scale` is 255). Each file becomes one unlabelled frame of one sequence.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use lidarseg_runtime::Point;
use lidarseg_runtime::scan::dataset::{frame_file, sequence_dir};
use lidarseg_runtime::scan::file::{ScanFileError, write_points};

/// The layout of a foreign scan file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScanFormat {
    /// KITTI / SemanticKITTI `.bin`: x, y, z, remission as little-endian `f32`.
    Kitti,
    /// nuScenes `.pcd.bin`: x, y, z, intensity, ring index as little-endian `f32`.
    Nuscenes,
}

impl ScanFormat {
    /// Floats per point.
    pub fn fields(self) -> usize {
        match self {
            Self::Kitti => 4,
            Self::Nuscenes => 5,
        }
    }
}

impl FromStr for ScanFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "kitti" => Ok(Self::Kitti),
            "nuscenes" => Ok(Self::Nuscenes),
            other => Err(format!(
                "unknown scan format `{other}`; expected kitti or nuscenes"
            )),
        }
    }
}

/// Why a scan could not be imported.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The file's size is not a whole number of points of its format.
    #[error(
        "{path}: {bytes} bytes are not a whole number of {fields}-float points ({format:?} format)"
    )]
    Layout {
        /// The file.
        path: PathBuf,
        /// Its size.
        bytes: usize,
        /// Floats per point the format has.
        fields: usize,
        /// The format.
        format: ScanFormat,
    },
    /// A point holds a value that is not a finite number.
    #[error("{path}: point {index} holds a non-finite coordinate or remission")]
    NotFinite {
        /// The file.
        path: PathBuf,
        /// The point.
        index: usize,
    },
    /// The sequence directory could not be created.
    #[error("{path}: creating the sequence directory: {source}")]
    Directory {
        /// The directory.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The frame could not be written.
    #[error(transparent)]
    Write(#[from] ScanFileError),
}

/// Reads the points of the `format` file at `path`.
pub fn read_foreign(path: &Path, format: ScanFormat) -> Result<Vec<Point>, ImportError> {
    let bytes = std::fs::read(path).map_err(|source| ImportError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let record = format.fields() * 4;
    if !bytes.len().is_multiple_of(record) {
        return Err(ImportError::Layout {
            path: path.to_path_buf(),
            bytes: bytes.len(),
            fields: format.fields(),
            format,
        });
    }
    let mut points = Vec::with_capacity(bytes.len() / record);
    for (index, c) in bytes.chunks_exact(record).enumerate() {
        let f = |i: usize| f32::from_le_bytes([c[4 * i], c[4 * i + 1], c[4 * i + 2], c[4 * i + 3]]);
        let p = Point::new(f(0), f(1), f(2), f(3));
        if !p.is_finite() {
            return Err(ImportError::NotFinite {
                path: path.to_path_buf(),
                index,
            });
        }
        points.push(p);
    }
    Ok(points)
}

/// Imports `files` (of `format`) as frames 0, 1, ... of sequence `sequence` under the dataset
/// root `out`, each written atomically; returns the frames written with their point counts.
pub fn import_scans(
    files: &[PathBuf],
    format: ScanFormat,
    out: &Path,
    sequence: u32,
) -> Result<Vec<(PathBuf, usize)>, ImportError> {
    let dir = sequence_dir(out, sequence).join("velodyne");
    std::fs::create_dir_all(&dir).map_err(|source| ImportError::Directory {
        path: dir.clone(),
        source,
    })?;
    let mut written = Vec::with_capacity(files.len());
    for (index, file) in files.iter().enumerate() {
        let points = read_foreign(file, format)?;
        let index = u32::try_from(index).unwrap_or(u32::MAX);
        let path = dir.join(frame_file(index, "bin"));
        write_points(&path, &points)?;
        written.push((path, points.len()));
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn floats(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn nuscenes_points_lose_their_ring_and_keep_their_intensity() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("scan.pcd.bin");
        std::fs::write(
            &file,
            floats(&[1.0, 2.0, 3.0, 40.0, 7.0, -4.0, 5.0, -6.0, 255.0, 31.0]),
        )
        .unwrap();
        let written = import_scans(&[file], ScanFormat::Nuscenes, dir.path(), 3).unwrap();
        assert_eq!(written[0].1, 2);
        let mut points = Vec::new();
        lidarseg_runtime::scan::file::ScanReader::new()
            .read_points(&written[0].0, 10, &mut points)
            .unwrap();
        assert_eq!(
            points,
            vec![
                Point::new(1.0, 2.0, 3.0, 40.0),
                Point::new(-4.0, 5.0, -6.0, 255.0)
            ]
        );
        assert!(written[0].0.ends_with("sequences/03/velodyne/000000.bin"));
    }

    #[test]
    fn a_file_of_the_wrong_layout_is_refused_naming_its_size() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("scan.bin");
        std::fs::write(&file, floats(&[1.0; 5])).unwrap();
        let err = read_foreign(&file, ScanFormat::Kitti).unwrap_err();
        assert!(
            err.to_string()
                .contains("20 bytes are not a whole number of 4-float"),
            "{err}"
        );
        std::fs::write(&file, floats(&[1.0, f32::NAN, 0.0, 0.0])).unwrap();
        let err = read_foreign(&file, ScanFormat::Kitti).unwrap_err();
        assert!(
            matches!(err, ImportError::NotFinite { index: 0, .. }),
            "{err}"
        );
    }
}
