//! Loading of the project's TOML configuration files into typed structs.
//!
//! Every config file is parsed with unknown keys rejected, then validated; every error names
//! the file, the key and the reason so that a user can fix the file without reading code.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// Why a configuration file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read at all.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file that was asked for.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The file is not valid TOML for its schema: a syntax error, an unknown key, a missing
    /// key or a value of the wrong type. The message names the key and its line.
    #[error("config file {path}: {message}")]
    Parse {
        /// The file being parsed.
        path: PathBuf,
        /// The parser's description, naming the key and its position.
        message: String,
    },
    /// The file parsed, but a value is impossible.
    #[error("config file {path}: key `{key}`: {reason}")]
    Invalid {
        /// The file holding the value.
        path: PathBuf,
        /// Dotted path of the offending key, e.g. `image.width`.
        key: String,
        /// What is wrong and what was expected.
        reason: String,
    },
}

/// A value that fails validation, before the file it came from is known.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("key `{key}`: {reason}")]
pub struct InvalidValue {
    /// Dotted path of the offending key.
    pub key: String,
    /// What is wrong and what was expected.
    pub reason: String,
}

impl InvalidValue {
    /// A failure of `key` for `reason`.
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            reason: reason.into(),
        }
    }

    /// Attaches the file the value was read from.
    pub fn in_file(self, path: &Path) -> ConfigError {
        ConfigError::Invalid {
            path: path.to_path_buf(),
            key: self.key,
            reason: self.reason,
        }
    }
}

/// Reads and parses the TOML file at `path` into `T` (which should deny unknown fields).
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_toml(&text, path)
}

/// Parses TOML `text` that came from `origin` (used only to name it in errors).
pub fn parse_toml<T: DeserializeOwned>(text: &str, origin: &Path) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Parse {
        path: origin.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })
}
