//! Signed bundles: `manifest.sig` beside `manifest.toml` holds an Ed25519 signature of the
//! manifest's exact bytes and the public key that made it. The manifest lists the size and
//! sha256 of every other file, so the signature binds the whole bundle: whoever can write
//! into the bundle root can no longer have a model served that a trusted key did not sign.
//!
//! `lidarseg-export keygen` makes key pairs and `lidarseg-export sign` writes the file; the
//! runtime config lists the public keys it trusts ([`Trust`]).

use std::fmt;

use ed25519_dalek::{Signature, Signer, SigningKey, VerifyingKey};
use serde::Deserialize;

/// Name of the signature file inside a bundle directory.
pub const SIGNATURE_FILE: &str = "manifest.sig";

/// Most bytes of a signature file (today's are under 300).
pub const MAX_SIGNATURE_BYTES: u64 = 4096;

/// An Ed25519 public key, written as 64 lower-case hex digits (kept compressed: 32 bytes
/// known to decompress to a curve point).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct PublicKey([u8; 32]);

/// An Ed25519 secret key, written as 64 lower-case hex digits; only export signs.
pub struct SecretKey(SigningKey);

/// Why a key or a signature file could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// Not 64 (key) or 128 (signature) hex digits.
    #[error("`{text}` is not {digits} hex digits")]
    Hex {
        /// What was found (cut to 80 characters).
        text: String,
        /// Hex digits expected.
        digits: usize,
    },
    /// 32 bytes that are not a point of the curve.
    #[error("`{0}` is not an Ed25519 public key")]
    NotAKey(String),
    /// The signature file is not the TOML this module writes.
    #[error("{0}")]
    File(String),
}

/// Which bundles a runtime accepts.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Trust {
    /// Signatures are not looked at: offline tools that read the bundles they make.
    #[default]
    Unchecked,
    /// A signature by one of `keys` is required — unless `allow_unsigned` (development) and
    /// the bundle carries no signature at all. A signature that is present is always checked.
    Keys {
        /// The trusted public keys.
        keys: Vec<PublicKey>,
        /// Whether a bundle without `manifest.sig` is served.
        allow_unsigned: bool,
    },
}

/// What the signature check found on a bundle that passed it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signed {
    /// Not checked ([`Trust::Unchecked`]).
    Unchecked,
    /// No signature, and the policy allows that.
    Unsigned,
    /// Signed by this trusted key.
    By(PublicKey),
}

/// Why a signature check refused a bundle (wrapped with the bundle's path by the caller).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SignatureError {
    /// The bundle has no `manifest.sig` and unsigned bundles are not allowed.
    #[error(
        "it is not signed ({SIGNATURE_FILE} is missing) and the runtime serves only signed bundles"
    )]
    Unsigned,
    /// The signature file does not parse.
    #[error("{SIGNATURE_FILE}: {0}")]
    Malformed(KeyError),
    /// Signed by a key the runtime does not trust.
    #[error("it is signed by key {0}, which is not among the runtime's trusted_keys")]
    Untrusted(PublicKey),
    /// The signature does not match the manifest: one of them was changed after signing.
    #[error("the signature by key {0} does not match manifest.toml: it was changed after signing")]
    Mismatch(PublicKey),
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex<const N: usize>(text: &str) -> Result<[u8; N], KeyError> {
    let error = || KeyError::Hex {
        text: text.chars().take(80).collect(),
        digits: 2 * N,
    };
    let digits = text.as_bytes();
    if digits.len() != 2 * N || !digits.iter().all(|b| b.is_ascii_hexdigit()) {
        return Err(error());
    }
    let mut out = [0u8; N];
    for (byte, pair) in out.iter_mut().zip(digits.chunks_exact(2)) {
        let pair = std::str::from_utf8(pair).map_err(|_| error())?;
        *byte = u8::from_str_radix(pair, 16).map_err(|_| error())?;
    }
    Ok(out)
}

impl PublicKey {
    /// Parses 64 hex digits.
    pub fn parse(text: &str) -> Result<Self, KeyError> {
        let bytes = unhex::<32>(text.trim())?;
        VerifyingKey::from_bytes(&bytes)
            .map(|_| Self(bytes))
            .map_err(|_| KeyError::NotAKey(text.trim().to_string()))
    }

    /// Whether `signature` is this key's signature of `message` (strict Ed25519).
    fn verifies(&self, message: &[u8], signature: &[u8; 64]) -> bool {
        VerifyingKey::from_bytes(&self.0).is_ok_and(|key| {
            key.verify_strict(message, &Signature::from_bytes(signature))
                .is_ok()
        })
    }
}

impl fmt::Display for PublicKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&hex(&self.0))
    }
}

impl fmt::Debug for PublicKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PublicKey({self})")
    }
}

impl SecretKey {
    /// A key from 32 secret bytes (e.g. from the operating system's random source).
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        Self(SigningKey::from_bytes(&bytes))
    }

    /// Parses 64 hex digits.
    pub fn parse(text: &str) -> Result<Self, KeyError> {
        unhex::<32>(text.trim()).map(Self::from_bytes)
    }

    /// The key as 64 hex digits, for its key file.
    pub fn to_hex(&self) -> String {
        hex(self.0.as_bytes())
    }

    /// The public half.
    pub fn public(&self) -> PublicKey {
        PublicKey(self.0.verifying_key().to_bytes())
    }

    /// The text of `manifest.sig` for a manifest of these exact bytes.
    pub fn sign(&self, manifest: &[u8]) -> String {
        let signature = self.0.sign(manifest);
        format!(
            "# Ed25519 signature of manifest.toml's exact bytes (lidarseg-export sign).\nkey = \"{}\"\nsignature = \"{}\"\n",
            self.public(),
            hex(&signature.to_bytes())
        )
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SignatureText {
    key: String,
    signature: String,
}

/// Checks `manifest` (its exact bytes) against the signature file's text `signature`
/// (`None` when the bundle has none) under `trust`.
pub fn check(
    manifest: &[u8],
    signature: Option<&str>,
    trust: &Trust,
) -> Result<Signed, SignatureError> {
    let (keys, allow_unsigned) = match trust {
        Trust::Unchecked => return Ok(Signed::Unchecked),
        Trust::Keys {
            keys,
            allow_unsigned,
        } => (keys, *allow_unsigned),
    };
    let Some(text) = signature else {
        return if allow_unsigned {
            Ok(Signed::Unsigned)
        } else {
            Err(SignatureError::Unsigned)
        };
    };
    let parsed: SignatureText = toml::from_str(text)
        .map_err(|e| SignatureError::Malformed(KeyError::File(e.message().to_string())))?;
    let key = PublicKey::parse(&parsed.key).map_err(SignatureError::Malformed)?;
    let bytes = unhex::<64>(parsed.signature.trim()).map_err(SignatureError::Malformed)?;
    if !keys.contains(&key) {
        return Err(SignatureError::Untrusted(key));
    }
    if !key.verifies(manifest, &bytes) {
        return Err(SignatureError::Mismatch(key));
    }
    Ok(Signed::By(key))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(seed: u8) -> SecretKey {
        SecretKey::from_bytes([seed; 32])
    }

    fn trusting(keys: &[&SecretKey], allow_unsigned: bool) -> Trust {
        Trust::Keys {
            keys: keys.iter().map(|k| k.public()).collect(),
            allow_unsigned,
        }
    }

    #[test]
    fn a_signature_by_a_trusted_key_passes_and_keys_round_trip_as_hex() {
        let k = key(1);
        let sig = k.sign(b"manifest");
        assert_eq!(
            check(b"manifest", Some(&sig), &trusting(&[&k], false)),
            Ok(Signed::By(k.public()))
        );
        assert_eq!(PublicKey::parse(&k.public().to_string()), Ok(k.public()));
        assert_eq!(SecretKey::parse(&k.to_hex()).unwrap().public(), k.public());
    }

    #[test]
    fn unsigned_untrusted_and_tampered_bundles_are_refused() {
        let (k, other) = (key(1), key(2));
        let sig = k.sign(b"manifest");
        let strict = trusting(&[&k], false);
        assert_eq!(
            check(b"manifest", None, &strict),
            Err(SignatureError::Unsigned)
        );
        assert_eq!(
            check(b"manifest", None, &trusting(&[&k], true)),
            Ok(Signed::Unsigned)
        );
        assert_eq!(
            check(b"manifest", Some(&other.sign(b"manifest")), &strict),
            Err(SignatureError::Untrusted(other.public()))
        );
        assert_eq!(
            check(b"manifest!", Some(&sig), &strict),
            Err(SignatureError::Mismatch(k.public()))
        );
        // A signature present is checked even where unsigned bundles are allowed.
        assert_eq!(
            check(b"manifest!", Some(&sig), &trusting(&[&k], true)),
            Err(SignatureError::Mismatch(k.public()))
        );
        assert_eq!(
            check(b"x", Some("junk"), &Trust::Unchecked),
            Ok(Signed::Unchecked)
        );
    }

    #[test]
    fn malformed_signature_files_and_keys_name_what_is_wrong() {
        let strict = trusting(&[&key(1)], false);
        for text in [
            "",
            "key = 1",
            "key = \"ab\"\nsignature = \"cd\"",
            "other = 1",
        ] {
            assert!(
                matches!(
                    check(b"m", Some(text), &strict),
                    Err(SignatureError::Malformed(_))
                ),
                "{text:?}"
            );
        }
        let err = PublicKey::parse("zz").unwrap_err();
        assert!(err.to_string().contains("64 hex digits"), "{err}");
    }
}
