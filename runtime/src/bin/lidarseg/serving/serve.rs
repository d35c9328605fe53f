//! `lidarseg serve`: serves a bundle over iceoryx2 until SIGINT / SIGTERM (or a scan limit).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use lidarseg_runtime::bundle::root::BundleRoot;
use lidarseg_runtime::bundle::verify::verify_with;
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::engine::load::load_full_with;
use lidarseg_runtime::engine::segmenter::Segmenter;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::ipc::wire::{MAX_CLASSES, stage};
use lidarseg_runtime::projection::knn::KnnRefiner;
use lidarseg_runtime::serve::config::RuntimeConfig;
use lidarseg_runtime::serve::server::{ServeConfig, Server};
use lidarseg_runtime::swap::loader::LoaderSettings;
use lidarseg_runtime::threads::realtime::RealtimeConfig;

use crate::table::latency_table;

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
    /// Stop once this many scans were received or counted as dropped (benchmarks, tests).
    #[arg(long)]
    max_scans: Option<u64>,
    /// The directory `load` requests take bundles from (overrides the config's).
    #[arg(long)]
    bundle_root: Option<PathBuf>,
}

/// The runtime config at `config_path` (its prefix replaced by `prefix` when given) and a
/// segmenter over the bundle at `bundle` configured by it.
pub fn load_segmenter(
    bundle: &Path,
    config_path: &Path,
    prefix: Option<&str>,
) -> anyhow::Result<(RuntimeConfig, Segmenter)> {
    let mut config = RuntimeConfig::load(config_path)?;
    if let Some(prefix) = prefix {
        config.prefix = prefix.to_string();
        config.validate().map_err(|e| e.in_file(config_path))?;
    }
    let classes = DatasetClasses::load(&config.classes)?;
    let verified = verify_with(bundle, &config.policy())?;
    let loaded = load_full_with(&verified, config.threads, config.convolutions)?;
    let knn = knn_of(&config, config_path)?;
    let segmenter = Segmenter::new(loaded, knn, classes.ignore_id(), config.helper_thread)?;
    Ok((config, segmenter))
}

/// The kNN refiner `config` (read from `config_path`) asks for, if any.
fn knn_of(config: &RuntimeConfig, config_path: &Path) -> anyhow::Result<Option<KnnRefiner>> {
    Ok(config
        .knn
        .config()
        .map(KnnRefiner::new)
        .transpose()
        .map_err(|e| e.in_file(config_path))?)
}

/// How a runtime configured by `config` (read from `config_path`) serves `segmenter`, built
/// from the bundle at `bundle`: new bundles come from `root` (created when missing).
pub fn serve_config(
    config: &RuntimeConfig,
    config_path: &Path,
    segmenter: &Segmenter,
    bundle: &Path,
    root: &Path,
    max_scans: Option<u64>,
) -> anyhow::Result<ServeConfig> {
    std::fs::create_dir_all(root)
        .with_context(|| format!("creating the bundle root {}", root.display()))?;
    let knn = knn_of(config, config_path)?;
    Ok(ServeConfig {
        names: ServiceNames::new(&config.prefix),
        budget: segmenter.manifest().sensor.scan_period(),
        silence: config.silence(),
        max_scans,
        bundle_dir: bundle.to_path_buf(),
        loader: Some(LoaderSettings {
            root: BundleRoot::new(root)?,
            threads: config.threads,
            convolutions: config.convolutions,
            knn,
            ignore: segmenter.ignore(),
            helper: config.helper_thread,
            max_classes: MAX_CLASSES,
            policy: config.policy(),
        }),
        health: config.health,
    })
}

/// Applies the configured real-time settings to the calling (serving) thread and says what
/// the OS refused; serving goes on either way.
pub fn apply_realtime(realtime: &RealtimeConfig) {
    if *realtime == RealtimeConfig::default() {
        return;
    }
    let refused = realtime.apply_to_current_thread();
    for r in &refused {
        log::warn!("{r}; serving without it");
        println!("real-time: {r}; serving without it");
    }
    if refused.is_empty() {
        println!("real-time: {realtime:?} applied to the serving thread");
    }
}

/// Runs `serve`.
pub fn run(args: &ServeArgs) -> anyhow::Result<()> {
    let (config, segmenter) = load_segmenter(&args.bundle, &args.config, args.prefix.as_deref())?;
    let manifest = segmenter.manifest().clone();
    let budget = manifest.sensor.scan_period();
    let root = args.bundle_root.as_ref().unwrap_or(&config.bundle_root);
    let serve = serve_config(
        &config,
        &args.config,
        &segmenter,
        &args.bundle,
        root,
        args.max_scans,
    )?;
    let mut server = Server::new(segmenter, serve)
        .with_context(|| format!("serving {}", args.bundle.display()))?;
    println!(
        "serving bundle `{}` version {} ({} classes, sensor `{}`) on `{}/scans`, budget {:.0} ms; bundles load from {}",
        manifest.bundle.id,
        manifest.bundle.version,
        manifest.classes.len(),
        manifest.sensor.name,
        config.prefix,
        budget.as_secs_f64() * 1e3,
        root.display()
    );
    apply_realtime(&config.realtime);
    std::io::stdout().flush()?;
    let reason = server.run()?;
    let s = server.stats();
    println!(
        "stopped ({reason:?}): {} scans received, {} labels published, {} dropped, {} errors, {} late, {} send failures, {} out of order, {} publisher changes, {} silences, {} swaps",
        s.received,
        s.published,
        s.dropped,
        s.errors,
        s.late,
        s.send_failures,
        s.out_of_order,
        s.publisher_changes,
        s.silences,
        s.swaps
    );
    let rows: Vec<(&str, &_)> = stage::NAMES
        .iter()
        .copied()
        .zip(s.stages.iter())
        .chain([("publish", &s.publish), ("scan age", &s.age)])
        .collect();
    latency_table("per-stage latency (runtime side)", &rows);
    Ok(())
}
