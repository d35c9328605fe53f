//! Writing a bundle directory atomically: every file goes into a temporary sibling
//! directory, is flushed to disk, and the directory is renamed into place last, so a reader
//! (the runtime's loader thread) sees either no bundle or the whole bundle, never a part.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Why a bundle directory could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The destination already exists; bundles are never overwritten in place.
    #[error("{0} already exists: bundles are not overwritten; remove it or choose another --out")]
    Exists(PathBuf),
    /// A file or directory operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The path the operation was on.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The destination has no file name to build a temporary sibling from.
    #[error("{0}: not a directory path a bundle can be written to")]
    BadPath(PathBuf),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> WriteError + '_ {
    move |source| WriteError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `files` (name, bytes) as the directory `out`, atomically. `out` must not exist;
/// on any failure nothing is left at `out` and the temporary directory is removed.
pub fn write_bundle_dir(out: &Path, files: &[(String, Vec<u8>)]) -> Result<(), WriteError> {
    if out.exists() {
        return Err(WriteError::Exists(out.to_path_buf()));
    }
    let name = out
        .file_name()
        .ok_or_else(|| WriteError::BadPath(out.to_path_buf()))?;
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(io(&parent))?;
    let tmp = parent.join(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    let result = fill(&tmp, files).and_then(|()| {
        std::fs::rename(&tmp, out).map_err(io(out))?;
        File::open(&parent)
            .and_then(|d| d.sync_all())
            .map_err(io(&parent))
    });
    if result.is_err() {
        // Best effort: the error being returned is the one that matters.
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

fn fill(tmp: &Path, files: &[(String, Vec<u8>)]) -> Result<(), WriteError> {
    std::fs::create_dir(tmp).map_err(io(tmp))?;
    for (name, bytes) in files {
        let path = tmp.join(name);
        let mut f = File::create(&path).map_err(io(&path))?;
        f.write_all(bytes).map_err(io(&path))?;
        f.sync_all().map_err(io(&path))?;
    }
    File::open(tmp).and_then(|d| d.sync_all()).map_err(io(tmp))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_all_files_and_refuses_to_overwrite() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("bundles/b1");
        let files = vec![
            ("a.onnx".to_string(), vec![1, 2, 3]),
            ("manifest.toml".to_string(), b"x = 1\n".to_vec()),
        ];
        write_bundle_dir(&out, &files).unwrap();
        assert_eq!(std::fs::read(out.join("a.onnx")).unwrap(), vec![1, 2, 3]);
        let err = write_bundle_dir(&out, &files).unwrap_err();
        assert!(matches!(err, WriteError::Exists(_)), "{err}");
        // The refused write left the bundle and no temporary directory behind.
        assert_eq!(std::fs::read(out.join("a.onnx")).unwrap(), vec![1, 2, 3]);
        let names: Vec<_> = std::fs::read_dir(dir.path().join("bundles"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("b1")]);
    }

    #[test]
    fn a_failed_write_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("b2");
        // A file name with a directory separator cannot be created inside the temp dir.
        let files = vec![("missing/sub.onnx".to_string(), vec![0])];
        assert!(write_bundle_dir(&out, &files).is_err());
        assert!(!out.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
