//! Key pairs and bundle signatures: `lidarseg-export keygen` and `lidarseg-export sign`.
//!
//! A key pair is two small TOML files: `NAME.key` (`secret_key`, 64 hex digits, readable by
//! its owner only) and `NAME.pub` (`public_key`, for the runtime config's `trusted_keys`);
//! the key names keep one from being taken for the other.
//! Signing writes the bundle's `manifest.sig` atomically; the bundle is verified first, so
//! nothing broken gets signed.

use std::fs::OpenOptions;
use std::io::{Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use lidarseg_runtime::bundle::manifest::MANIFEST_FILE;
use lidarseg_runtime::bundle::signature::{KeyError, PublicKey, SIGNATURE_FILE, SecretKey};
use lidarseg_runtime::bundle::verify::{BundleError, verify};
use lidarseg_runtime::fs::{WriteError, write_atomic};

/// Why a key pair could not be made or a bundle signed.
#[derive(Debug, thiserror::Error)]
pub enum SignError {
    /// A key file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A key file does not hold a key.
    #[error("{path}: {source}")]
    Key {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        source: KeyError,
    },
    /// The bundle does not verify; it was not signed.
    #[error(transparent)]
    Verify(#[from] BundleError),
    /// The signature file could not be written (the bundle keeps its old one, if any).
    #[error(transparent)]
    Write(#[from] WriteError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SignError + '_ {
    move |source| SignError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// `stem` with `extension` appended (`keys/release` -> `keys/release.key`).
fn with_extension(stem: &Path, extension: &str) -> PathBuf {
    let mut name = stem.as_os_str().to_os_string();
    name.push(".");
    name.push(extension);
    PathBuf::from(name)
}

/// Writes `text` to a new file at `path` with `mode`; an existing file is never replaced.
fn create_new(path: &Path, text: &str, mode: u32) -> Result<(), SignError> {
    let mut file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .map_err(io(path))?;
    file.write_all(text.as_bytes())
        .and_then(|()| file.sync_all())
        .map_err(io(path))
}

/// Makes a new key pair from the operating system's random source: `stem.key` (mode 0600)
/// and `stem.pub`. Refused when either exists. Returns the public key.
pub fn keygen(stem: &Path) -> Result<PublicKey, SignError> {
    let random = Path::new("/dev/urandom");
    let mut bytes = [0u8; 32];
    std::fs::File::open(random)
        .and_then(|mut f| f.read_exact(&mut bytes))
        .map_err(io(random))?;
    let secret = SecretKey::from_bytes(bytes);
    bytes.fill(0);
    let public = secret.public();
    if let Some(dir) = stem.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    let (key_path, pub_path) = (with_extension(stem, "key"), with_extension(stem, "pub"));
    if pub_path.exists() {
        return Err(io(&pub_path)(std::io::ErrorKind::AlreadyExists.into()));
    }
    let secret_text = format!(
        "# lidarseg bundle signing key (Ed25519, secret): keep it off the vehicle.\nsecret_key = \"{}\"\n",
        secret.to_hex()
    );
    let public_text = format!(
        "# lidarseg bundle signing key (Ed25519, public), for `trusted_keys` in the runtime config.\npublic_key = \"{public}\"\n"
    );
    create_new(&key_path, &secret_text, 0o600)?;
    create_new(&pub_path, &public_text, 0o644)?;
    Ok(public)
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SecretKeyFile {
    secret_key: String,
}

/// Reads the secret key file at `path` (a public key file is refused by name).
pub fn read_secret_key(path: &Path) -> Result<SecretKey, SignError> {
    let key_error = |source| SignError::Key {
        path: path.to_path_buf(),
        source,
    };
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let file: SecretKeyFile = toml::from_str(&text).map_err(|e| {
        key_error(KeyError::File(format!(
            "not a secret key file (`secret_key = \"...\"`, from `lidarseg-export keygen`): {}",
            e.message()
        )))
    })?;
    SecretKey::parse(&file.secret_key).map_err(key_error)
}

/// Verifies the bundle at `dir` and writes its `manifest.sig` signed with `key`, replacing
/// an older signature atomically. Returns the signing key's public half.
pub fn sign_bundle(dir: &Path, key: &SecretKey) -> Result<PublicKey, SignError> {
    verify(dir)?;
    let manifest_path = dir.join(MANIFEST_FILE);
    let manifest = std::fs::read(&manifest_path).map_err(io(&manifest_path))?;
    write_atomic(&dir.join(SIGNATURE_FILE), key.sign(&manifest).as_bytes())?;
    Ok(key.public())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn keygen_writes_a_private_key_file_and_never_overwrites() {
        let dir = tempfile::tempdir().unwrap();
        let stem = dir.path().join("keys/release");
        let public = keygen(&stem).unwrap();
        let key_path = dir.path().join("keys/release.key");
        let mode = std::fs::metadata(&key_path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert_eq!(read_secret_key(&key_path).unwrap().public(), public);
        let pub_path = dir.path().join("keys/release.pub");
        let text: toml::Table = std::fs::read_to_string(&pub_path).unwrap().parse().unwrap();
        let listed = PublicKey::parse(text["public_key"].as_str().unwrap()).unwrap();
        assert_eq!(listed, public);
        let err = read_secret_key(&pub_path).err().unwrap().to_string();
        assert!(err.contains("not a secret key file"), "{err}");
        assert!(matches!(keygen(&stem), Err(SignError::Io { .. })));
        assert_ne!(keygen(&dir.path().join("other")).unwrap(), public);
    }

    #[test]
    fn a_key_file_without_a_key_is_refused_by_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.key");
        std::fs::write(&path, "not a key").unwrap();
        let err = read_secret_key(&path).err().unwrap();
        assert!(err.to_string().contains("bad.key"), "{err}");
    }
}
