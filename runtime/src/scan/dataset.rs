//! Walking a dataset directory in the SemanticKITTI layout:
//! `sequences/NN/velodyne/XXXXXX.bin`, `sequences/NN/labels/XXXXXX.label`, plus `calib.txt`,
//! `poses.txt` and `times.txt` per sequence.

use std::path::{Path, PathBuf};

use crate::classes::{DatasetClasses, SplitName};

/// Why a dataset directory could not be walked.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The root has no `sequences` directory.
    #[error(
        "{root}: no `sequences` directory; expected the SemanticKITTI layout sequences/NN/velodyne/*.bin"
    )]
    NoSequences {
        /// The dataset root given.
        root: PathBuf,
    },
    /// A directory could not be listed.
    #[error("{path}: {source}")]
    Io {
        /// The directory.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A file in `velodyne/` is not named `NNNNNN.bin`.
    #[error("{path}: scan files must be named by frame number, e.g. 000042.bin")]
    BadFrameName {
        /// The offending file.
        path: PathBuf,
    },
    /// A sequence has a `labels` directory, but not a label file for one of its scans.
    #[error("{scan}: no label file, expected {expected}")]
    MissingLabels {
        /// The scan without labels.
        scan: PathBuf,
        /// The label file that should exist.
        expected: PathBuf,
    },
    /// A split names a sequence that the dataset does not hold.
    #[error("{root}: split `{split}` names sequence {sequence:02}, which is not under sequences/")]
    MissingSequence {
        /// The dataset root.
        root: PathBuf,
        /// The split.
        split: SplitName,
        /// The sequence it names.
        sequence: u32,
    },
}

/// One scan of a sequence.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Sequence number.
    pub sequence: u32,
    /// Frame number within the sequence.
    pub index: u32,
    /// The `.bin` file.
    pub scan: PathBuf,
    /// The `.label` file, where the sequence is labelled.
    pub labels: Option<PathBuf>,
}

/// One sequence directory and its frames in order.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// Sequence number (the directory name).
    pub id: u32,
    /// The `sequences/NN` directory.
    pub dir: PathBuf,
    /// Frames in increasing frame number.
    pub frames: Vec<Frame>,
}

/// A dataset on disk.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    sequences: Vec<Sequence>,
}

/// The directory of sequence `id` under a dataset root.
pub fn sequence_dir(root: &Path, id: u32) -> PathBuf {
    root.join("sequences").join(format!("{id:02}"))
}

/// The file name of frame `index` with extension `ext`.
pub fn frame_file(index: u32, ext: &str) -> String {
    format!("{index:06}.{ext}")
}

fn list_dir(path: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let io = |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut entries = Vec::new();
    for entry in std::fs::read_dir(path).map_err(io)? {
        entries.push(entry.map_err(io)?.path());
    }
    entries.sort();
    Ok(entries)
}

impl Dataset {
    /// Walks the dataset at `root`: every `sequences/NN` directory with a `velodyne`
    /// subdirectory. Directories with other names are skipped.
    pub fn open(root: &Path) -> Result<Self, DatasetError> {
        let seq_root = root.join("sequences");
        if !seq_root.is_dir() {
            return Err(DatasetError::NoSequences {
                root: root.to_path_buf(),
            });
        }
        let mut sequences = Vec::new();
        for dir in list_dir(&seq_root)? {
            let Some(id) = dir
                .file_name()
                .and_then(|n| n.to_str())
                .filter(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
                .and_then(|n| n.parse::<u32>().ok())
            else {
                continue;
            };
            if dir.join("velodyne").is_dir() {
                sequences.push(Self::open_sequence(id, dir)?);
            }
        }
        sequences.sort_by_key(|s| s.id);
        Ok(Self {
            root: root.to_path_buf(),
            sequences,
        })
    }

    fn open_sequence(id: u32, dir: PathBuf) -> Result<Sequence, DatasetError> {
        let label_dir = dir.join("labels");
        let labelled = label_dir.is_dir();
        let mut frames = Vec::new();
        for scan in list_dir(&dir.join("velodyne"))? {
            if scan.extension().and_then(|e| e.to_str()) != Some("bin") {
                continue;
            }
            let index = scan
                .file_stem()
                .and_then(|s| s.to_str())
                .filter(|s| s.bytes().all(|b| b.is_ascii_digit()))
                .and_then(|s| s.parse::<u32>().ok())
                .ok_or_else(|| DatasetError::BadFrameName { path: scan.clone() })?;
            let labels = if labelled {
                let expected = label_dir.join(frame_file(index, "label"));
                if !expected.is_file() {
                    return Err(DatasetError::MissingLabels { scan, expected });
                }
                Some(expected)
            } else {
                None
            };
            frames.push(Frame {
                sequence: id,
                index,
                scan,
                labels,
            });
        }
        frames.sort_by_key(|f| f.index);
        Ok(Sequence { id, dir, frames })
    }

    /// The dataset root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// All sequences found, in increasing number.
    pub fn sequences(&self) -> &[Sequence] {
        &self.sequences
    }

    /// Sequence `id`, if present.
    pub fn sequence(&self, id: u32) -> Option<&Sequence> {
        self.sequences.iter().find(|s| s.id == id)
    }

    /// The frames of `split` in sequence order. Sequences of the split that are absent are an
    /// error, so that a mistyped path never silently trains on nothing.
    pub fn split_frames(
        &self,
        classes: &DatasetClasses,
        split: SplitName,
    ) -> Result<Vec<&Frame>, DatasetError> {
        self.frames_of(classes.split_sequences(split), split)
    }

    /// The frames of the sequences `ids` (reported as belonging to `split` in errors).
    pub fn frames_of(&self, ids: &[u32], split: SplitName) -> Result<Vec<&Frame>, DatasetError> {
        let mut frames = Vec::new();
        for &id in ids {
            let seq = self
                .sequence(id)
                .ok_or_else(|| DatasetError::MissingSequence {
                    root: self.root.clone(),
                    split,
                    sequence: id,
                })?;
            frames.extend(seq.frames.iter());
        }
        Ok(frames)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(path: &Path) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, []).unwrap();
    }

    #[test]
    fn walks_sequences_and_frames_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        for (seq, frames, labelled) in [(8u32, 3u32, true), (0, 2, true), (11, 1, false)] {
            let sd = sequence_dir(root, seq);
            for f in (0..frames).rev() {
                touch(&sd.join("velodyne").join(frame_file(f, "bin")));
                if labelled {
                    touch(&sd.join("labels").join(frame_file(f, "label")));
                }
            }
        }
        std::fs::create_dir_all(root.join("sequences/notes")).unwrap();
        let ds = Dataset::open(root).unwrap();
        let ids: Vec<u32> = ds.sequences().iter().map(|s| s.id).collect();
        assert_eq!(ids, vec![0, 8, 11]);
        let s8 = ds.sequence(8).unwrap();
        assert_eq!(
            s8.frames.iter().map(|f| f.index).collect::<Vec<_>>(),
            vec![0, 1, 2]
        );
        assert!(
            s8.frames[2]
                .labels
                .as_ref()
                .unwrap()
                .ends_with("08/labels/000002.label")
        );
        assert!(ds.sequence(11).unwrap().frames[0].labels.is_none());
        let frames = ds.frames_of(&[0, 8], SplitName::Train).unwrap();
        assert_eq!(frames.len(), 5);
        let err = ds
            .frames_of(&[0, 5], SplitName::Train)
            .unwrap_err()
            .to_string();
        assert!(err.contains("sequence 05"), "{err}");
    }

    #[test]
    fn missing_label_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let sd = sequence_dir(dir.path(), 3);
        touch(&sd.join("velodyne/000000.bin"));
        touch(&sd.join("velodyne/000001.bin"));
        touch(&sd.join("labels/000000.label"));
        let err = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains("000001.bin") && err.contains("labels/000001.label"),
            "{err}"
        );
    }

    #[test]
    fn missing_root_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let err = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(err.contains("no `sequences` directory"), "{err}");
    }
}
