//! `lidarseg-export`: the offline companion of the lidarseg runtime.
//!
//! A thin binary over the `lidarseg_export` library: each subcommand lives in its own module
//! under `cli/`, which parses arguments into the library's typed configs and calls it.

mod cli;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    // Evaluation runs the engine scan after scan: what one frees stays for the next.
    if let Err(e) = lidarseg_runtime::heap::retain_freed_memory() {
        log::warn!("{e}: running under the C library's default heap policy");
    }
    let args = cli::Cli::parse();
    cli::run(args)
}
