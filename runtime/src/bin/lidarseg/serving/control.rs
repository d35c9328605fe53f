//! `lidarseg status`, `lidarseg load`, `lidarseg rollback`: requests on a running runtime's
//! `control` service, and the printout of its answer.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;

use lidarseg_runtime::ipc::control::ControlClient;
use lidarseg_runtime::ipc::services::{ServiceNames, now_ns};
use lidarseg_runtime::ipc::wire::{ControlRequest, ControlResponse, answer};
use lidarseg_runtime::ipc::wire::{MAX_CLASSES, read_fixed_str};
use lidarseg_runtime::serve::config::RuntimeConfig;

/// Where the runtime is and how long to wait for it.
#[derive(Debug, clap::Args)]
pub struct Target {
    /// The runtime config (for its prefix).
    #[arg(long, default_value = "configs/runtime.toml")]
    config: PathBuf,
    /// Service name prefix (overrides the config's).
    #[arg(long)]
    prefix: Option<String>,
    /// Seconds to wait for the answer (a load builds and warms the networks first).
    #[arg(long, default_value_t = 60.0)]
    timeout: f64,
}

/// Arguments of `load`.
#[derive(Debug, clap::Args)]
pub struct LoadArgs {
    /// The bundle directory, relative to the runtime's bundle root.
    bundle: String,
    #[command(flatten)]
    target: Target,
}

/// Arguments of `status` and `rollback`.
#[derive(Debug, clap::Args)]
pub struct TargetArgs {
    #[command(flatten)]
    target: Target,
}

fn ask(target: &Target, request: ControlRequest) -> anyhow::Result<ControlResponse> {
    let prefix = match &target.prefix {
        Some(p) => p.clone(),
        None => RuntimeConfig::load(&target.config)?.prefix,
    };
    anyhow::ensure!(
        target.timeout.is_finite() && target.timeout > 0.0,
        "--timeout {} must be a positive number of seconds",
        target.timeout
    );
    let names = ServiceNames::new(&prefix);
    let client = ControlClient::new(&names, &format!("lidarseg-control-{}", std::process::id()))?;
    let response = client
        .request(request, Duration::from_secs_f64(target.timeout))
        .with_context(|| format!("asking the runtime on prefix `{prefix}`"))?;
    Ok(response)
}

/// Prints `response` as a status report.
pub fn print_response(response: &ControlResponse) {
    let verdict = match response.answer {
        answer::OK => "ok",
        answer::REFUSED => "refused",
        answer::BUSY => "busy",
        _ => "bad request",
    };
    let message = response.message();
    if message.is_empty() {
        println!("{verdict}");
    } else {
        println!("{verdict}: {message}");
    }
    let classes = &response.classes;
    println!(
        "serving `{}` version {} from {} (backbone {}), {} swaps",
        response.bundle_id(),
        classes.bundle_version,
        response.bundle_dir(),
        response.backbone_id(),
        response.swaps
    );
    let names: Vec<String> = classes.classes[..(classes.count as usize).min(MAX_CLASSES)]
        .iter()
        .map(|c| {
            let role = if c.role == 2 { " (novel)" } else { "" };
            format!("{}{role}", read_fixed_str(&c.name))
        })
        .collect();
    println!("classes ({}): {}", classes.count, names.join(", "));
    println!(
        "scans: {} received, {} published, {} dropped, {} errors, {} late, {} send failures, {} out of order, {} publisher changes",
        response.received,
        response.published,
        response.dropped,
        response.errors,
        response.late,
        response.send_failures,
        response.out_of_order,
        response.publisher_changes
    );
    let health = &response.health;
    let ago = |ns: u64| (now_ns().saturating_sub(ns)) as f64 / 1e9;
    println!(
        "health: {} for {:.0} s ({}); serving this bundle for {:.0} s",
        health.level_name(),
        ago(health.level_since_ns),
        health.reason(),
        ago(health.serving_since_ns)
    );
    let ms = |ns: u64| ns as f64 / 1e6;
    for (name, l) in [
        ("processing", &response.total),
        ("end-to-end", &response.end_to_end),
    ] {
        println!(
            "{name:>10}: p50 {:.1} ms, p90 {:.1}, p99 {:.1}, max {:.1} ({} scans)",
            ms(l.p50_ns),
            ms(l.p90_ns),
            ms(l.p99_ns),
            ms(l.max_ns),
            l.count
        );
    }
    if response.last_load_ns > 0 {
        println!("last load built in {:.0} ms", ms(response.last_load_ns));
    }
}

fn finish(response: &ControlResponse) -> anyhow::Result<()> {
    print_response(response);
    anyhow::ensure!(
        response.is_ok(),
        "the runtime did not do it: {}",
        response.message()
    );
    Ok(())
}

/// Runs `status`.
pub fn status(args: &TargetArgs) -> anyhow::Result<()> {
    finish(&ask(&args.target, ControlRequest::status())?)
}

/// Runs `load`.
pub fn load(args: &LoadArgs) -> anyhow::Result<()> {
    let request = ControlRequest::load(&args.bundle)
        .with_context(|| format!("bundle path `{}` is too long for a request", args.bundle))?;
    finish(&ask(&args.target, request)?)
}

/// Runs `rollback`.
pub fn rollback(args: &TargetArgs) -> anyhow::Result<()> {
    finish(&ask(&args.target, ControlRequest::rollback())?)
}
