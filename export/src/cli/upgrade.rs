//! `lidarseg-export upgrade`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::bundle::upgrade::upgrade;

/// Arguments of `upgrade`.
#[derive(Debug, clap::Args)]
pub struct UpgradeArgs {
    /// The full bundle to write again.
    #[arg(long)]
    bundle: PathBuf,
    /// Where to write the new bundle (must not exist).
    #[arg(long)]
    out: PathBuf,
    /// The new bundle's version (default: the bundle's + 1).
    #[arg(long)]
    version: Option<u32>,
}

/// Runs `upgrade`.
pub fn run(args: &UpgradeArgs) -> anyhow::Result<()> {
    let upgraded = upgrade(&args.bundle, &args.out, args.version).with_context(|| {
        format!(
            "upgrading {} to {}",
            args.bundle.display(),
            args.out.display()
        )
    })?;
    let m = &upgraded.manifest;
    println!(
        "wrote `{}` version {} to {} (tail {:?} -> {:?}); tract: features differ by {:.1e}, \
         logits by {:.1e} (relative); backbone {}",
        m.bundle.id,
        m.bundle.version,
        args.out.display(),
        upgraded.old_layout,
        lidarseg_export::onnx::model::TailLayout::CURRENT,
        upgraded.features,
        upgraded.logits,
        m.bundle.backbone_id
    );
    Ok(())
}
