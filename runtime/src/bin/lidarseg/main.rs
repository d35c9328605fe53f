//! `lidarseg`: the on-vehicle segmentation runtime.
//!
//! A thin binary over the `lidarseg_runtime` library: arguments are parsed here, validated
//! into the library's typed configs, and handed over; each subcommand has its own module,
//! grouped as the runtime's own commands ([`serving`]), the vehicle side's drivers
//! ([`vehicle`]) and the latency benchmark ([`bench`]).

mod bench;
mod serving;
mod table;
mod vehicle;

use clap::{Parser, Subcommand};

use serving::{control, inspect, project, serve};
use vehicle::{adapt, demo, replay, soak};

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
    /// Serves a bundle: scans in over iceoryx2, per-point labels out, until SIGINT/SIGTERM.
    Serve(serve::ServeArgs),
    /// Publishes a dataset sequence in real time as the vehicle would, receives the labels,
    /// and prints latency percentiles and the running mIoU against the ground truth.
    Replay(replay::ReplayArgs),
    /// Times a bundle per stage, in-process or over iceoryx2, and compares against a saved
    /// run: the command a latency regression job runs.
    Bench(bench::BenchArgs),
    /// The whole system in one command: generates a small labelled sequence, serves the
    /// default bundle to a real-time replay of it, prints latency and mIoU, draws a PNG.
    Demo(demo::DemoArgs),
    /// Asks a running runtime for its bundle, class table, counters and latency.
    Status(control::TargetArgs),
    /// Asks a running runtime to swap in a bundle from its bundle root (a head-only bundle
    /// replaces just the head); prints the answer.
    Load(control::LoadArgs),
    /// Asks a running runtime to go back to the bundle it served before the last swap.
    Rollback(control::TargetArgs),
    /// Serves for a long time at the sensor's rate with a swap every minute, sampling the
    /// runtime's memory, threads, open files and counters; fails on growth or on a scan
    /// that went unaccounted.
    Soak(soak::SoakArgs),
}

fn main() -> anyhow::Result<()> {
    env_logger::init();
    // What one scan frees stays for the next, instead of being faulted in again.
    if let Err(e) = lidarseg_runtime::heap::retain_freed_memory() {
        log::warn!("{e}: running under the C library's default heap policy");
    }
    // iceoryx2 logs to stderr on its own; keep it to errors unless IOX2_LOG_LEVEL says more.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    match &cli.command {
        Command::Project(args) => project::run(args),
        Command::Inspect(args) => inspect::run(args),
        Command::Serve(args) => serve::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Demo(args) if args.adapt.adapt => adapt::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Status(args) => control::status(args),
        Command::Load(args) => control::load(args),
        Command::Rollback(args) => control::rollback(args),
        Command::Soak(args) => soak::run(args),
    }
}
