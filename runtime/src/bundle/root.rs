//! [`BundleRoot`]: the one directory the runtime loads bundles from at run time.
//!
//! A `load` request names a bundle by a path inside the root. Anything that could make the
//! runtime read outside it is refused before a byte of the bundle is read: `..` components,
//! absolute paths elsewhere, a bundle directory that is a symlink leading out, and symlinks
//! among the bundle's own entries (a bundle is plain files written by export).

use std::path::{Component, Path, PathBuf};

/// Why a requested bundle path was refused.
#[derive(Debug, thiserror::Error)]
pub enum RootError {
    /// The configured bundle root itself is not a readable directory.
    #[error("bundle root {root}: {source}")]
    Root {
        /// The configured root.
        root: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The request was empty.
    #[error("no bundle path given")]
    Empty,
    /// The path has a `..` component.
    #[error("bundle path `{path}` contains `..`; name a directory inside the bundle root")]
    ParentComponent {
        /// The requested path.
        path: PathBuf,
    },
    /// An absolute path outside the root.
    #[error("bundle path `{path}` is outside the bundle root {root}")]
    OutsideRoot {
        /// The requested path.
        path: PathBuf,
        /// The canonical root.
        root: PathBuf,
    },
    /// The path does not name an existing directory.
    #[error("bundle path `{path}` does not exist under the bundle root {root}: {source}")]
    NotFound {
        /// The requested path.
        path: PathBuf,
        /// The canonical root.
        root: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The path resolves, through a symlink, to somewhere outside the root.
    #[error(
        "bundle path `{path}` leads through a symlink to {target}, outside the bundle root {root}"
    )]
    SymlinkEscape {
        /// The requested path.
        path: PathBuf,
        /// Where it leads.
        target: PathBuf,
        /// The canonical root.
        root: PathBuf,
    },
    /// The path is not a directory.
    #[error("bundle path `{path}` is not a directory")]
    NotADirectory {
        /// The requested path.
        path: PathBuf,
    },
    /// An entry of the bundle directory is a symlink.
    #[error("bundle {bundle}: `{entry}` is a symlink; bundle files must be plain files")]
    SymlinkEntry {
        /// The bundle directory.
        bundle: PathBuf,
        /// The entry's name.
        entry: String,
    },
    /// The bundle directory could not be listed.
    #[error("bundle {bundle}: cannot list it: {source}")]
    List {
        /// The bundle directory.
        bundle: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
}

/// The bundle root, canonicalised once at start.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BundleRoot {
    root: PathBuf,
}

impl BundleRoot {
    /// The root at `dir`, which must be an existing directory.
    pub fn new(dir: &Path) -> Result<Self, RootError> {
        let root = dir.canonicalize().map_err(|source| RootError::Root {
            root: dir.to_path_buf(),
            source,
        })?;
        if !root.is_dir() {
            return Err(RootError::Root {
                root: dir.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::NotADirectory, "not a directory"),
            });
        }
        Ok(Self { root })
    }

    /// The canonical root directory.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// The canonical directory of the bundle `requested` names: relative to the root, or
    /// absolute inside it. Refused as [`RootError`] says.
    pub fn resolve(&self, requested: &Path) -> Result<PathBuf, RootError> {
        if requested.as_os_str().is_empty() {
            return Err(RootError::Empty);
        }
        if requested.components().any(|c| c == Component::ParentDir) {
            return Err(RootError::ParentComponent {
                path: requested.to_path_buf(),
            });
        }
        if requested.is_absolute() && !requested.starts_with(&self.root) {
            return Err(RootError::OutsideRoot {
                path: requested.to_path_buf(),
                root: self.root.clone(),
            });
        }
        let joined = self.root.join(requested);
        let target = joined
            .canonicalize()
            .map_err(|source| RootError::NotFound {
                path: requested.to_path_buf(),
                root: self.root.clone(),
                source,
            })?;
        if !target.starts_with(&self.root) {
            return Err(RootError::SymlinkEscape {
                path: requested.to_path_buf(),
                target,
                root: self.root.clone(),
            });
        }
        if !target.is_dir() {
            return Err(RootError::NotADirectory {
                path: requested.to_path_buf(),
            });
        }
        let list_error = |source| RootError::List {
            bundle: target.clone(),
            source,
        };
        for entry in std::fs::read_dir(&target).map_err(list_error)? {
            let entry = entry.map_err(list_error)?;
            let kind = entry.file_type().map_err(list_error)?;
            if kind.is_symlink() {
                return Err(RootError::SymlinkEntry {
                    bundle: target.clone(),
                    entry: entry.file_name().to_string_lossy().into_owned(),
                });
            }
        }
        Ok(target)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn root_with_bundle() -> (tempfile::TempDir, BundleRoot) {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("root/b1")).unwrap();
        std::fs::write(dir.path().join("root/b1/manifest.toml"), "x").unwrap();
        let root = BundleRoot::new(&dir.path().join("root")).unwrap();
        (dir, root)
    }

    #[test]
    fn bundles_inside_the_root_resolve_by_relative_or_absolute_path() {
        let (_dir, root) = root_with_bundle();
        let b1 = root.path().join("b1");
        assert_eq!(root.resolve(Path::new("b1")).unwrap(), b1);
        assert_eq!(root.resolve(&b1).unwrap(), b1);
        assert_eq!(root.resolve(Path::new("./b1/")).unwrap(), b1);
    }

    #[test]
    fn escapes_are_refused_with_their_reason() {
        let (dir, root) = root_with_bundle();
        std::fs::create_dir_all(dir.path().join("outside")).unwrap();
        assert!(matches!(
            root.resolve(Path::new("b1/../../outside")),
            Err(RootError::ParentComponent { .. })
        ));
        assert!(matches!(
            root.resolve(&dir.path().join("outside")),
            Err(RootError::OutsideRoot { .. })
        ));
        std::os::unix::fs::symlink(dir.path().join("outside"), root.path().join("link")).unwrap();
        let err = root.resolve(Path::new("link")).unwrap_err();
        assert!(matches!(err, RootError::SymlinkEscape { .. }), "{err}");
        assert!(err.to_string().contains("outside the bundle root"), "{err}");
        assert!(matches!(
            root.resolve(Path::new("missing")),
            Err(RootError::NotFound { .. })
        ));
        assert!(matches!(
            root.resolve(Path::new("b1/manifest.toml")),
            Err(RootError::NotADirectory { .. })
        ));
        assert!(matches!(root.resolve(Path::new("")), Err(RootError::Empty)));
    }

    #[test]
    fn a_symlinked_file_inside_a_bundle_is_refused() {
        let (dir, root) = root_with_bundle();
        std::fs::write(dir.path().join("secret"), "s").unwrap();
        std::os::unix::fs::symlink(dir.path().join("secret"), root.path().join("b1/head.onnx"))
            .unwrap();
        let err = root.resolve(Path::new("b1")).unwrap_err();
        assert!(
            matches!(&err, RootError::SymlinkEntry { entry, .. } if entry == "head.onnx"),
            "{err}"
        );
    }

    #[test]
    fn a_symlink_staying_inside_the_root_is_followed() {
        let (_dir, root) = root_with_bundle();
        std::os::unix::fs::symlink(root.path().join("b1"), root.path().join("current")).unwrap();
        assert_eq!(
            root.resolve(Path::new("current")).unwrap(),
            root.path().join("b1")
        );
    }
}
