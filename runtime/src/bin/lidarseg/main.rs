//! `lidarseg`: the on-vehicle segmentation runtime.
//!
//! A thin binary over the `lidarseg_runtime` library: arguments are parsed here, validated
//! into the library's typed configs, and handed over; each subcommand has its own module.

mod inspect;
mod project;

use clap::{Parser, Subcommand};

/// Few-shot LiDAR semantic segmentation on the vehicle.
#[derive(Debug, Parser)]
#[command(name = "lidarseg", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Projects one scan with a sensor config and reports what happened to its points:
    /// the check to run when bringing up a new sensor or config.
    Project(project::ProjectArgs),
    /// Prints a bundle's manifest, classes, shapes, GFLOP and the state of its files, and
    /// loads its networks with tract; fails if anything would stop the runtime serving it.
    Inspect(inspect::InspectArgs),
}

fn main() -> anyhow::Result<()> {
    env_logger::init();
    let cli = Cli::parse();
    match &cli.command {
        Command::Project(args) => project::run(args),
        Command::Inspect(args) => inspect::run(args),
    }
}
