//! `lidarseg inspect BUNDLE`: what a bundle holds and whether the runtime would serve it.

use std::path::PathBuf;

use lidarseg_runtime::bundle::manifest::{Manifest, NetworkSpec};
use lidarseg_runtime::engine::inspect::{FileStatus, Inspection, inspect};

/// Arguments of `inspect`.
#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// The bundle directory.
    bundle: PathBuf,
}

fn network_line(spec: &NetworkSpec) -> String {
    format!(
        "{:<14} {} {:?} -> {} {:?}, {:.3} GFLOP",
        spec.file,
        spec.input_name,
        spec.input_shape,
        spec.output_name,
        spec.output_shape,
        spec.flops as f64 / 1e9
    )
}

fn print_manifest(m: &Manifest) {
    let b = &m.bundle;
    println!(
        "bundle       `{}` version {}, {:?}, manifest format {}",
        b.id, b.version, b.kind, m.format_version
    );
    println!("backbone id  {}", b.backbone_id);
    let t = &m.training;
    let metrics: Vec<String> = t
        .metrics
        .iter()
        .map(|(k, v)| format!("{k} {v:.1}"))
        .collect();
    println!(
        "trained by   method `{}`, {} shots, seed {}, run {}",
        t.method, t.shots, t.seed, t.run
    );
    if !metrics.is_empty() {
        println!("metrics      {}", metrics.join(", "));
    }
    let s = &m.sensor;
    println!(
        "sensor       `{}` ({}), {} beams, fov {:+.1}/{:+.1} deg, image {} x {}, {} Hz",
        s.name,
        s.model,
        s.beams,
        s.fov_up_deg,
        s.fov_down_deg,
        s.image.height,
        s.image.width,
        s.rate_hz
    );
    let n = &m.input.normalization;
    println!("input        channels {:?}", m.input.channels);
    println!("             means {:?}", n.means);
    println!("             stds  {:?}", n.stds);
    match n.remission_reference {
        Some(r) => println!("             remission scaled per scan to a median of {r}"),
        None => println!("             remission as it comes"),
    }
    let mut flops = m.head.flops;
    if let Some(backbone) = &m.backbone {
        println!("network      {}", network_line(backbone));
        flops += backbone.flops;
    }
    println!("network      {}", network_line(&m.head));
    println!("total        {:.3} GFLOP per scan", flops as f64 / 1e9);
    println!("classes      {} output channels:", m.classes.len());
    println!("  ch  train id  raw id  role        name");
    for (i, c) in m.classes.channels.iter().enumerate() {
        println!(
            "  {i:>2}  {:>8}  {:>6}  {:<10}  {}",
            c.train_id,
            c.raw_id,
            format!("{:?}", c.role).to_lowercase(),
            c.name
        );
    }
}

fn print_files(report: &Inspection) {
    for f in &report.files {
        let status = match &f.status {
            FileStatus::Ok => "ok".to_string(),
            FileStatus::Missing => "MISSING".to_string(),
            FileStatus::Mismatch { actual } => format!("MISMATCH (file has {actual})"),
            FileStatus::Unreadable(e) => format!("UNREADABLE ({e})"),
        };
        println!(
            "file         {:<14} sha256 {}  {status}",
            f.name, f.expected
        );
    }
}

/// Runs `inspect`.
pub fn run(args: &InspectArgs) -> anyhow::Result<()> {
    let report = inspect(&args.bundle);
    println!("{}", args.bundle.display());
    match &report.manifest {
        Ok(m) => print_manifest(m),
        Err(e) => println!("manifest     REFUSED: {e}"),
    }
    print_files(&report);
    match &report.load {
        Some(Ok(())) => println!("tract        both networks load; shapes match the manifest"),
        Some(Err(e)) => println!("tract        REFUSED: {e}"),
        None => {}
    }
    if report.is_sound() {
        Ok(())
    } else {
        anyhow::bail!(
            "{}: the runtime would refuse this bundle",
            args.bundle.display()
        )
    }
}
