//! Deploying a bundle to a running runtime: verify it, copy it atomically into the runtime's
//! bundle root under a name that says what it is, and ask the runtime to `load` it.
//!
//! The copy is a new directory renamed into place ([`super::write`]), so the runtime never
//! sees a partial bundle; a name already taken by different bytes is refused rather than
//! overwritten, and one holding the same bundle is reused.

use std::path::{Path, PathBuf};
use std::time::Duration;

use lidarseg_runtime::bundle::manifest::MANIFEST_FILE;
use lidarseg_runtime::bundle::signature::SIGNATURE_FILE;
use lidarseg_runtime::bundle::verify::{BundleError, verify};
use lidarseg_runtime::ipc::control::{ControlClient, ControlError};
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::ipc::wire::ControlResponse;

use super::write::{WriteError, write_bundle_dir};

/// Why a bundle could not be deployed.
#[derive(Debug, thiserror::Error)]
pub enum DeployError {
    /// The bundle itself is broken; nothing was copied.
    #[error(transparent)]
    Verify(#[from] BundleError),
    /// The name in the root holds another bundle.
    #[error(
        "{0} already holds a different bundle; bundles in the root are not overwritten: choose another --name"
    )]
    NameTaken(PathBuf),
    /// Copying into the root failed (nothing is left half-written).
    #[error(transparent)]
    Write(#[from] WriteError),
    /// A file of the bundle could not be read for the copy.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The runtime could not be asked.
    #[error(transparent)]
    Control(#[from] ControlError),
}

/// Where and how to deploy.
#[derive(Debug, Clone)]
pub struct DeployOptions {
    /// The runtime's bundle root.
    pub root: PathBuf,
    /// The directory name inside the root (default `<id>-v<version>`).
    pub name: Option<String>,
    /// The runtime's service prefix.
    pub prefix: String,
    /// How long to wait for the runtime's answer (it builds and warms the model first).
    pub timeout: Duration,
}

/// The outcome of a deploy: where the bundle went and the runtime's answer.
#[derive(Debug, Clone)]
pub struct Deployed {
    /// The bundle's directory inside the root.
    pub dir: PathBuf,
    /// Whether the root already held this very bundle under that name.
    pub reused: bool,
    /// The runtime's answer to `load`.
    pub answer: ControlResponse,
}

/// The bundle's files as (name, bytes): the manifest, its signature when there is one, and
/// every file it lists.
fn files_of(
    bundle: &Path,
    listed: impl Iterator<Item = String>,
) -> Result<Vec<(String, Vec<u8>)>, DeployError> {
    let signature = bundle
        .join(SIGNATURE_FILE)
        .is_file()
        .then(|| SIGNATURE_FILE.to_string());
    std::iter::once(MANIFEST_FILE.to_string())
        .chain(signature)
        .chain(listed)
        .map(|name| {
            let path = bundle.join(&name);
            std::fs::read(&path)
                .map(|bytes| (name, bytes))
                .map_err(|source| DeployError::Read { path, source })
        })
        .collect()
}

/// Copies the bundle at `bundle` into `options.root` and asks the runtime to load it. The
/// runtime's refusal is an answer, not an error: see [`ControlResponse::is_ok`].
pub fn deploy(bundle: &Path, options: &DeployOptions) -> Result<Deployed, DeployError> {
    let verified = verify(bundle)?;
    let info = &verified.manifest.bundle;
    let name = options
        .name
        .clone()
        .unwrap_or_else(|| format!("{}-v{}", info.id, info.version));
    let dir = options.root.join(&name);
    let files = files_of(bundle, verified.manifest.files.keys().cloned())?;
    let reused = if dir.exists() {
        let present = verify(&dir).ok().map(|v| v.manifest);
        let signature = |d: &Path| std::fs::read(d.join(SIGNATURE_FILE)).ok();
        if present.as_ref() != Some(&verified.manifest) || signature(&dir) != signature(bundle) {
            return Err(DeployError::NameTaken(dir));
        }
        true
    } else {
        write_bundle_dir(&dir, &files)?;
        false
    };
    let client = ControlClient::new(
        &ServiceNames::new(&options.prefix),
        &format!("lidarseg-deploy-{}", std::process::id()),
    )?;
    let answer = client.load(&name, options.timeout)?;
    Ok(Deployed {
        dir,
        reused,
        answer,
    })
}
