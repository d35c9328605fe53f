//! [`RuntimeConfig`]: `configs/runtime.toml`, how the on-vehicle runtime serves.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::health::HealthConfig;
use crate::bundle::read::DEFAULT_MAX_FILE_BYTES;
use crate::bundle::signature::{PublicKey, Trust};
use crate::bundle::verify::Policy;
use crate::config::{ConfigError, InvalidValue, read_toml};
use crate::engine::network::Convolutions;
use crate::projection::knn::{KnnConfig, KnnScope};
use crate::threads::realtime::RealtimeConfig;

/// kNN refinement settings: on or off, and its parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KnnSettings {
    /// Whether labels are refined by kNN (otherwise plain unprojection).
    pub enabled: bool,
    /// Window side S.
    pub window: usize,
    /// Neighbours that vote.
    pub k: usize,
    /// Gaussian sigma over the window, pixels.
    pub sigma: f32,
    /// Neighbours farther than this (metres) do not vote.
    pub cutoff_m: f32,
    /// `all` points (SalsaNext) or only `occluded` ones.
    pub scope: KnnScope,
}

impl KnnSettings {
    /// The kNN parameters, when enabled.
    pub fn config(&self) -> Option<KnnConfig> {
        self.enabled.then_some(KnnConfig {
            window: self.window,
            k: self.k,
            sigma: self.sigma,
            cutoff_m: self.cutoff_m,
            scope: self.scope,
        })
    }
}

/// How the runtime serves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuntimeConfig {
    /// Service name prefix.
    pub prefix: String,
    /// tract threads per network.
    pub threads: usize,
    /// Which code runs the networks' convolutions: `direct` (our kernel for this CPU, tract's
    /// where it has none; the default), `avx512` or `avx2` (that kernel; refused on a CPU
    /// without it), or `tract` (tract's own: the way back without a rebuild).
    #[serde(default)]
    pub convolutions: Convolutions,
    /// Whether a helper thread takes half of our own per-scan stages (projection, argmax,
    /// kNN): the second core, which tract barely uses for this model.
    pub helper_thread: bool,
    /// Silence (milliseconds without a scan) after which dead nodes are cleaned up.
    pub silence_ms: u64,
    /// The dataset classes file.
    pub classes: PathBuf,
    /// The only directory `load` requests may take bundles from (created at start when
    /// missing); `lidarseg-export deploy` copies bundles into it.
    pub bundle_root: PathBuf,
    /// Most bytes of any one bundle file (a network); a larger file is refused before it is
    /// read, as is one of another size than its manifest lists.
    #[serde(default = "default_max_bundle_file_bytes")]
    pub max_bundle_file_bytes: u64,
    /// The Ed25519 public keys (64 hex digits each, from `lidarseg-export keygen`) whose
    /// signature a bundle must carry to be served.
    #[serde(default)]
    pub trusted_keys: Vec<String>,
    /// Whether a bundle without a signature is served (development); a signature that is
    /// present is checked either way.
    #[serde(default)]
    pub allow_unsigned: bool,
    /// kNN refinement.
    pub knn: KnnSettings,
    /// How health (`status`, `P/health`) is judged.
    #[serde(default)]
    pub health: HealthConfig,
    /// Real-time placement of the serving thread (all keys optional; absent = off).
    #[serde(default)]
    pub realtime: RealtimeConfig,
}

fn default_max_bundle_file_bytes() -> u64 {
    DEFAULT_MAX_FILE_BYTES
}

impl RuntimeConfig {
    /// Loads and validates the config at `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let config: Self = read_toml(path)?;
        config.validate().map_err(|e| e.in_file(path))?;
        Ok(config)
    }

    /// Checks every key.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if self.prefix.is_empty() || self.prefix.len() > 200 {
            return Err(InvalidValue::new(
                "prefix",
                format!("`{}` must be 1 to 200 characters", self.prefix),
            ));
        }
        if !(1..=16).contains(&self.threads) {
            return Err(InvalidValue::new(
                "threads",
                format!("{} is not in 1..=16", self.threads),
            ));
        }
        if !self.convolutions.runs_here() {
            return Err(InvalidValue::new(
                "convolutions",
                format!(
                    "`{}`: this CPU lacks that kernel's instruction set; `direct` picks the fastest it has, `tract` runs tract's own",
                    format!("{:?}", self.convolutions).to_lowercase()
                ),
            ));
        }
        if self.bundle_root.as_os_str().is_empty() {
            return Err(InvalidValue::new("bundle_root", "must name a directory"));
        }
        if self.max_bundle_file_bytes == 0 {
            return Err(InvalidValue::new(
                "max_bundle_file_bytes",
                "must be positive",
            ));
        }
        self.keys()?;
        if self.trusted_keys.is_empty() && !self.allow_unsigned {
            return Err(InvalidValue::new(
                "trusted_keys",
                "is empty and allow_unsigned is false: no bundle could be served",
            ));
        }
        if self.silence_ms == 0 {
            return Err(InvalidValue::new("silence_ms", "must be positive"));
        }
        if let Some(knn) = self.knn.config() {
            knn.validate()?;
        }
        self.health.validate()?;
        self.realtime.validate()?;
        Ok(())
    }

    /// The trusted keys, parsed.
    fn keys(&self) -> Result<Vec<PublicKey>, InvalidValue> {
        self.trusted_keys
            .iter()
            .enumerate()
            .map(|(i, text)| {
                PublicKey::parse(text)
                    .map_err(|e| InvalidValue::new(format!("trusted_keys[{i}]"), e.to_string()))
            })
            .collect()
    }

    /// What bundles must satisfy to be served (the config was validated: keys parse).
    pub fn policy(&self) -> Policy {
        Policy {
            max_file_bytes: self.max_bundle_file_bytes,
            trust: Trust::Keys {
                keys: self.keys().unwrap_or_default(),
                allow_unsigned: self.allow_unsigned,
            },
        }
    }

    /// The silence period.
    pub fn silence(&self) -> Duration {
        Duration::from_millis(self.silence_ms)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_repository_config_loads_and_bad_values_name_their_key() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/runtime.toml");
        let config = RuntimeConfig::load(&path).unwrap();
        assert_eq!(config.prefix, "lidarseg");
        let mut bad = config.clone();
        bad.threads = 0;
        assert_eq!(bad.validate().unwrap_err().key, "threads");
        let mut bad = config;
        bad.knn.window = 4;
        assert_eq!(bad.validate().unwrap_err().key, "knn.window");
    }

    #[test]
    fn convolutions_name_a_kernel_this_cpu_runs_or_are_refused() {
        use crate::engine::direct_conv::Kernel;
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/runtime.toml");
        let config = RuntimeConfig::load(&path).unwrap();
        assert_eq!(config.convolutions, Convolutions::Direct);
        for choice in [Convolutions::Direct, Convolutions::Tract] {
            let mut ok = config.clone();
            ok.convolutions = choice;
            assert!(ok.validate().is_ok(), "{choice:?}");
        }
        for kernel in [Kernel::Avx512, Kernel::Avx2] {
            let mut named = config.clone();
            named.convolutions = kernel.into();
            match named.validate() {
                Ok(()) => assert!(kernel.available(), "{kernel:?}"),
                Err(e) => {
                    assert!(!kernel.available(), "{kernel:?}");
                    assert_eq!(e.key, "convolutions");
                }
            }
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let tract: RuntimeConfig = toml::from_str(
            &text.replace(r#"convolutions = "direct""#, r#"convolutions = "tract""#),
        )
        .unwrap();
        assert_eq!(tract.convolutions, Convolutions::Tract);
        let unknown = toml::from_str::<RuntimeConfig>(
            &text.replace(r#"convolutions = "direct""#, r#"convolutions = "fast""#),
        )
        .unwrap_err();
        assert!(unknown.to_string().contains("fast"), "{unknown}");
    }
}
