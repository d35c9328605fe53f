//! `lidarseg-export keygen` and `lidarseg-export sign`.

use std::path::PathBuf;

use anyhow::Context;
use lidarseg_export::bundle::sign::{keygen, read_secret_key, sign_bundle};

/// Arguments of `keygen`.
#[derive(Debug, clap::Args)]
pub struct KeygenArgs {
    /// Path and name of the pair without extension: writes OUT.key (secret, mode 0600) and
    /// OUT.pub; neither may exist.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `keygen`.
pub fn run_keygen(args: &KeygenArgs) -> anyhow::Result<()> {
    let public =
        keygen(&args.out).with_context(|| format!("making the key pair {}", args.out.display()))?;
    println!(
        "wrote {0}.key (secret: keep it off the vehicle) and {0}.pub",
        args.out.display()
    );
    println!("trust it in the runtime config with: trusted_keys = [\"{public}\"]");
    Ok(())
}

/// Arguments of `sign`.
#[derive(Debug, clap::Args)]
pub struct SignArgs {
    /// The secret key file (from `keygen`).
    #[arg(long)]
    key: PathBuf,
    /// The bundle directories to sign (each is verified first).
    #[arg(required = true)]
    bundles: Vec<PathBuf>,
}

/// Runs `sign`.
pub fn run_sign(args: &SignArgs) -> anyhow::Result<()> {
    let key = read_secret_key(&args.key)?;
    for bundle in &args.bundles {
        let public =
            sign_bundle(bundle, &key).with_context(|| format!("signing {}", bundle.display()))?;
        println!("signed {} with key {public}", bundle.display());
    }
    Ok(())
}
