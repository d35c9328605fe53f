//! `lidarseg-export deploy`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use lidarseg_export::bundle::deploy::{DeployOptions, deploy};
use lidarseg_runtime::serve::config::RuntimeConfig;

/// Arguments of `deploy`.
#[derive(Debug, clap::Args)]
pub struct DeployArgs {
    /// The bundle directory to deploy (as `export` wrote it).
    #[arg(long)]
    bundle: PathBuf,
    /// The runtime's config, for its bundle root and prefix.
    #[arg(long, default_value = "configs/runtime.toml")]
    config: PathBuf,
    /// The runtime's bundle root (overrides the config's).
    #[arg(long)]
    root: Option<PathBuf>,
    /// The runtime's service prefix (overrides the config's).
    #[arg(long)]
    prefix: Option<String>,
    /// Directory name inside the root (default `<id>-v<version>`).
    #[arg(long)]
    name: Option<String>,
    /// Seconds to wait for the runtime's answer.
    #[arg(long, default_value_t = 60.0)]
    timeout: f64,
}

/// Runs `deploy`.
pub fn run(args: &DeployArgs) -> anyhow::Result<()> {
    let config = RuntimeConfig::load(&args.config)?;
    anyhow::ensure!(
        args.timeout.is_finite() && args.timeout > 0.0,
        "--timeout {} must be a positive number of seconds",
        args.timeout
    );
    let options = DeployOptions {
        root: args.root.clone().unwrap_or(config.bundle_root),
        name: args.name.clone(),
        prefix: args.prefix.clone().unwrap_or(config.prefix),
        timeout: Duration::from_secs_f64(args.timeout),
    };
    let deployed = deploy(&args.bundle, &options)
        .with_context(|| format!("deploying {}", args.bundle.display()))?;
    println!(
        "{} {}",
        if deployed.reused {
            "already in the root:"
        } else {
            "copied to"
        },
        deployed.dir.display()
    );
    let answer = &deployed.answer;
    println!(
        "runtime: {}: {}",
        if answer.is_ok() { "ok" } else { "refused" },
        answer.message()
    );
    println!(
        "serving `{}` version {} ({} classes)",
        answer.bundle_id(),
        answer.classes.bundle_version,
        answer.classes.count
    );
    anyhow::ensure!(answer.is_ok(), "the runtime refused the bundle");
    Ok(())
}
