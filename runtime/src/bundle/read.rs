//! Reading a bundle's files as outside input: only regular files (no FIFO, device, socket,
//! directory or symbolic link), never more bytes than a limit, and never blocking on an open
//! or a read, so that a hostile file refuses the bundle quickly instead of wedging the loader.

use std::fs::{File, OpenOptions};
use std::io::Read;
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::Path;

use super::error::BundleError;

/// Most bytes any one bundle file may have unless the runtime config says otherwise: far
/// above today's networks (a few MiB), far below what would strain a vehicle's memory.
pub const DEFAULT_MAX_FILE_BYTES: u64 = 256 * 1024 * 1024;

/// Most bytes of a manifest (today's are a few KiB).
pub const MAX_MANIFEST_BYTES: u64 = 1024 * 1024;

/// What a path inside a bundle is, when it is not a regular file.
fn kind_of(file_type: std::fs::FileType) -> Option<&'static str> {
    if file_type.is_file() {
        None
    } else if file_type.is_symlink() {
        Some("a symbolic link")
    } else if file_type.is_dir() {
        Some("a directory")
    } else if file_type.is_fifo() {
        Some("a FIFO")
    } else if file_type.is_socket() {
        Some("a socket")
    } else if file_type.is_block_device() || file_type.is_char_device() {
        Some("a device")
    } else {
        Some("not a regular file")
    }
}

/// Reads `file` of bundle `dir`: refused unless it is a regular file (checked before opening
/// and again on the opened file) of at most `limit` bytes, and of exactly `expected` bytes
/// when the manifest lists its size. The open never blocks (a FIFO swapped in between the
/// check and the open is caught on the opened file) and at most `limit` bytes are read.
pub fn read_file(
    dir: &Path,
    file: &str,
    limit: u64,
    expected: Option<u64>,
) -> Result<Vec<u8>, BundleError> {
    let path = dir.join(file);
    let io_error = |source: std::io::Error| {
        if source.kind() == std::io::ErrorKind::NotFound {
            BundleError::MissingFile {
                bundle: dir.to_path_buf(),
                file: file.to_string(),
            }
        } else {
            BundleError::Read {
                bundle: dir.to_path_buf(),
                file: file.to_string(),
                source,
            }
        }
    };
    let check = |metadata: std::fs::Metadata| -> Result<u64, BundleError> {
        if let Some(kind) = kind_of(metadata.file_type()) {
            return Err(BundleError::NotAFile {
                bundle: dir.to_path_buf(),
                file: file.to_string(),
                kind,
            });
        }
        let bytes = metadata.len();
        if bytes > limit {
            return Err(BundleError::TooLarge {
                bundle: dir.to_path_buf(),
                file: file.to_string(),
                bytes,
                limit,
            });
        }
        match expected {
            Some(listed) if listed != bytes => Err(BundleError::SizeMismatch {
                bundle: dir.to_path_buf(),
                file: file.to_string(),
                listed,
                bytes,
            }),
            _ => Ok(bytes),
        }
    };
    check(std::fs::symlink_metadata(&path).map_err(io_error)?)?;
    let handle: File = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOFOLLOW)
        .open(&path)
        .map_err(io_error)?;
    let bytes = check(handle.metadata().map_err(io_error)?)?;
    let mut out = Vec::with_capacity(usize::try_from(bytes).unwrap_or(0));
    handle
        .take(limit.saturating_add(1))
        .read_to_end(&mut out)
        .map_err(io_error)?;
    let read = out.len() as u64;
    if read > limit {
        return Err(BundleError::TooLarge {
            bundle: dir.to_path_buf(),
            file: file.to_string(),
            bytes: read,
            limit,
        });
    }
    if read != bytes {
        return Err(BundleError::Changed {
            bundle: dir.to_path_buf(),
            file: file.to_string(),
            before: bytes,
            read,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bundle_dir() -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("net.onnx"), [7u8; 100]).unwrap();
        dir
    }

    #[test]
    fn a_regular_file_within_its_limits_is_read_whole() {
        let dir = bundle_dir();
        let bytes = read_file(dir.path(), "net.onnx", 100, Some(100)).unwrap();
        assert_eq!(bytes, vec![7u8; 100]);
    }

    #[test]
    fn a_file_over_the_limit_or_of_another_size_than_listed_is_refused() {
        let dir = bundle_dir();
        let err = read_file(dir.path(), "net.onnx", 99, None).unwrap_err();
        assert!(
            matches!(
                err,
                BundleError::TooLarge {
                    bytes: 100,
                    limit: 99,
                    ..
                }
            ),
            "{err}"
        );
        let err = read_file(dir.path(), "net.onnx", 1000, Some(101)).unwrap_err();
        assert!(
            matches!(
                err,
                BundleError::SizeMismatch {
                    listed: 101,
                    bytes: 100,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("net.onnx"), "{err}");
    }

    #[test]
    fn fifos_links_and_directories_are_refused_without_blocking() {
        let dir = bundle_dir();
        let fifo = dir.path().join("fifo.onnx");
        let c_path = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid NUL-terminated path and a plain mode.
        assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
        std::os::unix::fs::symlink(dir.path().join("net.onnx"), dir.path().join("link.onnx"))
            .unwrap();
        std::fs::create_dir(dir.path().join("sub.onnx")).unwrap();
        for (file, kind) in [
            ("fifo.onnx", "a FIFO"),
            ("link.onnx", "a symbolic link"),
            ("sub.onnx", "a directory"),
        ] {
            let err = read_file(dir.path(), file, 1000, None).unwrap_err();
            assert!(
                matches!(err, BundleError::NotAFile { kind: k, .. } if k == kind),
                "{file}: {err}"
            );
        }
        let err = read_file(dir.path(), "absent.onnx", 1000, None).unwrap_err();
        assert!(matches!(err, BundleError::MissingFile { .. }), "{err}");
    }
}
