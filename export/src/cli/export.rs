//! `lidarseg-export export`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::bundle::run::{ExportOptions, export_run};
use lidarseg_export::bundle::sign::{read_secret_key, sign_bundle};
use lidarseg_runtime::bundle::manifest::BundleKind;

/// Arguments of `export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The training run directory whose latest checkpoint is exported.
    #[arg(long)]
    checkpoint: PathBuf,
    /// The bundle directory to write; must not exist.
    #[arg(long)]
    out: PathBuf,
    /// Write only the head, for swapping onto the backbone it was trained with.
    #[arg(long)]
    head_only: bool,
    /// Bundle id (default: the run directory's name).
    #[arg(long)]
    id: Option<String>,
    /// Bundle version, carried in every labels message served with it.
    #[arg(long, default_value_t = 1)]
    version: u32,
    /// Serve another sensor than the run was trained on (e.g. configs/sensors/hdl32.toml):
    /// its image size, field of view and remission scale go into the manifest.
    #[arg(long)]
    sensor: Option<PathBuf>,
    /// Sign the bundle with this secret key file (from `keygen`) for runtimes that serve only
    /// signed bundles.
    #[arg(long)]
    sign_key: Option<PathBuf>,
}

/// Runs `export`.
pub fn run(args: &ExportArgs) -> anyhow::Result<()> {
    let key = args.sign_key.as_deref().map(read_secret_key).transpose()?;
    let options = ExportOptions {
        id: args.id.clone(),
        version: args.version,
        kind: if args.head_only {
            BundleKind::HeadOnly
        } else {
            BundleKind::Full
        },
        sensor: args.sensor.clone(),
    };
    let manifest = export_run(&args.checkpoint, &args.out, &options).with_context(|| {
        format!(
            "exporting {} to {}",
            args.checkpoint.display(),
            args.out.display()
        )
    })?;
    let flops = manifest.head.flops + manifest.backbone.as_ref().map_or(0, |b| b.flops);
    println!(
        "wrote {} bundle `{}` version {} to {}: {} classes, {:.3} GFLOP per scan, backbone {}",
        if args.head_only { "head-only" } else { "full" },
        manifest.bundle.id,
        manifest.bundle.version,
        args.out.display(),
        manifest.classes.len(),
        flops as f64 / 1e9,
        manifest.bundle.backbone_id
    );
    if let Some(key) = &key {
        let public = sign_bundle(&args.out, key)
            .with_context(|| format!("signing {}", args.out.display()))?;
        println!("signed it with key {public}");
    }
    Ok(())
}
