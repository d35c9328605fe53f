//! `lidarseg serve`: serves a bundle over iceoryx2 until SIGINT / SIGTERM (or a scan limit).

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;

use lidarseg_runtime::bundle::open_full;
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::engine::segmenter::Segmenter;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::ipc::wire::stage;
use lidarseg_runtime::knn::KnnRefiner;
use lidarseg_runtime::runtime_config::RuntimeConfig;
use lidarseg_runtime::serve::{ServeConfig, Server};

use super::report::latency_table;

/// Arguments of `serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// The bundle directory to serve.
    #[arg(long)]
    bundle: PathBuf,
    /// The runtime config.
    #[arg(long, default_value = "configs/runtime.toml")]
    config: PathBuf,
    /// Service name prefix (overrides the config's).
    #[arg(long)]
    prefix: Option<String>,
    /// Stop after this many scans (benchmarks and tests).
    #[arg(long)]
    max_scans: Option<u64>,
}

/// Runs `serve`.
pub fn run(args: &ServeArgs) -> anyhow::Result<()> {
    let mut config = RuntimeConfig::load(&args.config)?;
    if let Some(prefix) = &args.prefix {
        config.prefix.clone_from(prefix);
        config.validate().map_err(|e| e.in_file(&args.config))?;
    }
    let classes = DatasetClasses::load(&config.classes)?;
    let ignore = classes.ignore_id();
    let loaded = open_full(&args.bundle, config.threads)?;
    let manifest = loaded.manifest.clone();
    let knn = config
        .knn
        .config()
        .map(KnnRefiner::new)
        .transpose()
        .map_err(|e| e.in_file(&args.config))?;
    let segmenter = Segmenter::new(loaded, knn, ignore)?;
    let budget = Duration::from_secs_f64(1.0 / f64::from(manifest.sensor.rate_hz));
    let serve = ServeConfig {
        names: ServiceNames::new(&config.prefix),
        budget,
        silence: config.silence(),
        max_scans: args.max_scans,
    };
    let mut server = Server::new(segmenter, serve)
        .with_context(|| format!("serving {}", args.bundle.display()))?;
    println!(
        "serving bundle `{}` version {} ({} classes, sensor `{}`) on `{}/scans`, budget {:.0} ms",
        manifest.bundle.id,
        manifest.bundle.version,
        manifest.classes.len(),
        manifest.sensor.name,
        config.prefix,
        budget.as_secs_f64() * 1e3
    );
    std::io::stdout().flush()?;
    let reason = server.run()?;
    let s = server.stats();
    println!(
        "stopped ({reason:?}): {} scans received, {} labels published, {} dropped, {} errors, {} late, {} send failures, {} silences",
        s.received, s.published, s.dropped, s.errors, s.late, s.send_failures, s.silences
    );
    let names = ["receive", "project", "backbone", "head", "post", "total"];
    let rows: Vec<(&str, &_)> = names
        .iter()
        .copied()
        .zip(s.stages.iter())
        .take(stage::COUNT)
        .chain([("scan age", &s.age)])
        .collect();
    latency_table("per-stage latency (runtime side)", &rows);
    Ok(())
}
