//! `lidarseg demo`: the whole system in one command. `lidarseg-export synth` generates a
//! small labelled sequence, a `lidarseg serve` process serves the default bundle, and this
//! process drives the sequence through it in real time as the vehicle would, then prints the
//! latency table and the mIoU and draws one labelled scan into a PNG.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::Context;

use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::scan::dataset::sequence_dir;
use lidarseg_runtime::scan::sensor::SensorConfig;
use lidarseg_runtime::tools::render::{RenderOptions, render_train_ids};

use super::drive::{DriveOptions, drive};
use super::report::print_drive;
use super::scans::ScanSource;

/// The sequence the demo generates and replays (SemanticKITTI's validation sequence).
const SEQUENCE: u32 = 8;

/// Arguments of `demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Where the generated data and the picture go.
    #[arg(long, default_value = "target/lidarseg-demo")]
    out: PathBuf,
    /// The bundle to serve.
    #[arg(long, default_value = "configs/bundles/synth-base")]
    bundle: PathBuf,
    /// The runtime config.
    #[arg(long, default_value = "configs/runtime.toml")]
    config: PathBuf,
    /// Scans to generate and replay.
    #[arg(long, default_value_t = 300)]
    frames: u32,
    /// Scans per second.
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
    /// The sensor config.
    #[arg(long, default_value = "configs/sensors/hdl64.toml")]
    sensor: PathBuf,
    /// The dataset classes.
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    classes: PathBuf,
    /// The `lidarseg-export` binary (default: the one beside this binary).
    #[arg(long)]
    export_bin: Option<PathBuf>,
}

/// A child process that is killed if the demo ends early.
struct ChildGuard(Option<Child>);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(child) = &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn sibling_binary(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating this binary")?;
    let dir = exe
        .parent()
        .with_context(|| format!("{} has no parent directory", exe.display()))?;
    Ok(dir.join(name))
}

/// Generates the demo sequence under `data` unless it is already there.
fn ensure_data(args: &DemoArgs, data: &Path) -> anyhow::Result<()> {
    let velodyne = sequence_dir(data, SEQUENCE).join("velodyne");
    let have = std::fs::read_dir(&velodyne).map_or(0, |d| d.count());
    if have >= args.frames as usize {
        println!("using the {have} generated scans in {}", velodyne.display());
        return Ok(());
    }
    let export = match &args.export_bin {
        Some(p) => p.clone(),
        None => sibling_binary("lidarseg-export")?,
    };
    println!(
        "generating {} scans of sequence {SEQUENCE:02} into {} with {}",
        args.frames,
        data.display(),
        export.display()
    );
    let status = Command::new(&export)
        .args(["synth", "--force", "--sequences", &SEQUENCE.to_string()])
        .arg("--frames")
        .arg(args.frames.to_string())
        .arg("--out")
        .arg(data)
        .arg("--sensor")
        .arg(&args.sensor)
        .arg("--classes")
        .arg(&args.classes)
        .status()
        .with_context(|| {
            format!(
                "running {} (build it with `cargo build --release --workspace`, or pass --export-bin)",
                export.display()
            )
        })?;
    anyhow::ensure!(
        status.success(),
        "{} synth failed: {status}",
        export.display()
    );
    Ok(())
}

/// Runs `demo`.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let sensor = SensorConfig::load(&args.sensor)?;
    let classes = DatasetClasses::load(&args.classes)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let data = args.out.join("data");
    ensure_data(args, &data)?;
    let mut source = ScanSource::dataset(&data, SEQUENCE, Some(args.frames as usize), &classes)?;

    let prefix = format!("lidarseg-demo-{}", std::process::id());
    let scans = source.distinct();
    println!("starting `lidarseg serve` on prefix `{prefix}`");
    let runtime = Command::new(std::env::current_exe().context("locating this binary")?)
        .arg("serve")
        .arg("--bundle")
        .arg(&args.bundle)
        .arg("--config")
        .arg(&args.config)
        .args(["--prefix", &prefix, "--max-scans", &scans.to_string()])
        .spawn()
        .context("starting `lidarseg serve`")?;
    let mut runtime = ChildGuard(Some(runtime));
    let options = DriveOptions {
        names: ServiceNames::new(&prefix),
        rate: args.rate,
        scans,
        max_points: sensor.max_points,
        wait_for_runtime: Duration::from_secs(60),
        keep: Some(scans / 2),
        progress: true,
        save_predictions: None,
    };
    let report = drive(&mut source, &classes, &options)?;
    // The runtime stops by itself once every scan is accounted for, and prints its own table.
    if let Some(mut child) = runtime.0.take() {
        let deadline = Instant::now() + Duration::from_secs(10);
        while child.try_wait()?.is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
        }
        if child.try_wait()?.is_none() {
            log::warn!("the runtime did not stop by itself; killing it");
            let _ = child.kill();
            let _ = child.wait();
        }
    }
    println!();
    print_drive(&report, &classes);
    anyhow::ensure!(
        report.unanswered() == 0,
        "{} scans got neither labels nor a drop count",
        report.unanswered()
    );
    let kept = report
        .kept
        .as_ref()
        .context("the scan kept for the picture was not labelled")?;
    let png = args.out.join("labels.png");
    render_train_ids(
        &sensor,
        &classes,
        &kept.points,
        &kept.labels,
        &RenderOptions::default(),
    )?
    .write_png(&png)?;
    println!(
        "labelled scan {} drawn into {} (range image by class, range, remission, bird's-eye view)",
        scans / 2,
        png.display()
    );
    Ok(())
}
