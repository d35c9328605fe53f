//! `lidarseg demo`: the whole system in one command. `lidarseg-export synth` generates a
//! small labelled sequence, a `lidarseg serve` process serves the default bundle, and this
//! process drives the sequence through it in real time as the vehicle would, then prints the
//! latency table and the mIoU and draws one labelled scan into a PNG. With `--adapt`, the
//! export tool adapts the served bundle to the novel classes meanwhile and the new head is
//! deployed live ([`super::adapt`], which shares this module's set-up).

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use anyhow::Context;

use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::scan::dataset::sequence_dir;
use lidarseg_runtime::scan::sensor::SensorConfig;
use lidarseg_runtime::tools::render::{RenderOptions, render_train_ids};

use super::drive::{DriveOptions, KeptScan, drive};
use super::report::print_drive;
use super::scans::ScanSource;

/// The sequence the demo generates and replays (SemanticKITTI's validation sequence).
pub const SEQUENCE: u32 = 8;

/// Arguments of `demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// Where the generated data and the picture go.
    #[arg(long, default_value = "target/lidarseg-demo")]
    pub out: PathBuf,
    /// The bundle to serve.
    #[arg(long, default_value = "configs/bundles/synth-base")]
    pub bundle: PathBuf,
    /// The runtime config.
    #[arg(long, default_value = "configs/runtime.toml")]
    pub config: PathBuf,
    /// Scans to generate and replay.
    #[arg(long, default_value_t = 300)]
    pub frames: u32,
    /// Scans per second.
    #[arg(long, default_value_t = 10.0)]
    pub rate: f64,
    /// The sensor config.
    #[arg(long, default_value = "configs/sensors/hdl64.toml")]
    pub sensor: PathBuf,
    /// The dataset classes.
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    pub classes: PathBuf,
    /// The `lidarseg-export` binary (default: the one beside this binary).
    #[arg(long)]
    pub export_bin: Option<PathBuf>,
    /// Adapting the served bundle while it serves.
    #[command(flatten)]
    pub adapt: AdaptArgs,
}

impl DemoArgs {
    /// A drive of `scans` scans of `source` at the demo's rate to the runtime on `prefix`,
    /// keeping the middle scan of the source for a picture.
    pub fn drive_options(
        &self,
        prefix: &str,
        scans: usize,
        source: &ScanSource,
        sensor: &SensorConfig,
    ) -> DriveOptions {
        DriveOptions {
            names: ServiceNames::new(prefix),
            rate: self.rate,
            scans,
            max_points: sensor.max_points,
            wait_for_runtime: Duration::from_secs(60),
            keep: Some(source.distinct() / 2),
            progress: true,
            save_predictions: None,
        }
    }

    /// The `lidarseg-export` binary to run.
    pub fn export_bin(&self) -> anyhow::Result<PathBuf> {
        match &self.export_bin {
            Some(p) => Ok(p.clone()),
            None => sibling_binary("lidarseg-export"),
        }
    }
}

/// Arguments of `demo --adapt`.
#[derive(Debug, Clone, clap::Args)]
pub struct AdaptArgs {
    /// Adapt the served bundle to the novel classes while it serves, and deploy the new head
    /// live: the mission's story (generates a training sequence too).
    #[arg(long)]
    pub adapt: bool,
    /// With --adapt: labelled scans per novel class the export tool learns from.
    #[arg(long, default_value_t = 10)]
    pub shots: usize,
    /// With --adapt: scans to drive once the new head serves (they are scored against the
    /// scans before it).
    #[arg(long, default_value_t = 300)]
    pub after: usize,
    /// With --adapt: the few-shot schedule.
    #[arg(long, default_value = "configs/train/fewshot.toml")]
    pub fewshot_config: PathBuf,
    /// With --adapt: seconds to wait for the new head before giving up.
    #[arg(long, default_value_t = 900)]
    pub timeout: u64,
}

/// A child process that is killed if the demo ends early.
pub struct ChildGuard(pub Option<Child>);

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

/// Generates `sequences` (the demo sequence last) under `data` unless they are there.
pub fn ensure_data(args: &DemoArgs, data: &Path, sequences: &[u32]) -> anyhow::Result<()> {
    let have =
        |s: u32| std::fs::read_dir(sequence_dir(data, s).join("velodyne")).map_or(0, |d| d.count());
    if sequences.iter().all(|&s| have(s) >= args.frames as usize) {
        println!("using the scans generated in {}", data.display());
        return Ok(());
    }
    let export = args.export_bin()?;
    let list: Vec<String> = sequences.iter().map(u32::to_string).collect();
    println!(
        "generating {} scans of sequences {} into {} with {}",
        args.frames,
        list.join(", "),
        data.display(),
        export.display()
    );
    let status = Command::new(&export)
        .args(["synth", "--force", "--sequences", &list.join(",")])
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

/// Starts `lidarseg serve` with the runtime config `config` on `bundle` under `prefix`: stopping by itself after `max_scans`
/// scans when given, taking `load` requests from `root` when given.
pub fn start_runtime(
    config: &Path,
    bundle: &Path,
    prefix: &str,
    max_scans: Option<usize>,
    root: Option<&Path>,
) -> anyhow::Result<ChildGuard> {
    println!("starting `lidarseg serve` on prefix `{prefix}`");
    let mut command = Command::new(std::env::current_exe().context("locating this binary")?);
    command
        .arg("serve")
        .arg("--bundle")
        .arg(bundle)
        .arg("--config")
        .arg(config)
        .args(["--prefix", prefix]);
    if let Some(n) = max_scans {
        command.args(["--max-scans", &n.to_string()]);
    }
    if let Some(root) = root {
        command.arg("--bundle-root").arg(root);
    }
    let runtime = command.spawn().context("starting `lidarseg serve`")?;
    Ok(ChildGuard(Some(runtime)))
}

/// Waits up to ten seconds for the runtime to stop by itself (it prints its own table), then
/// kills it.
pub fn wait_for_runtime_exit(runtime: &mut ChildGuard) -> anyhow::Result<()> {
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
    Ok(())
}

/// Asks the runtime to stop (SIGINT, as an operator would) and waits for it.
pub fn stop_runtime(runtime: &mut ChildGuard) -> anyhow::Result<()> {
    if let Some(child) = &runtime.0 {
        let pid = libc::pid_t::try_from(child.id()).context("the runtime's process id")?;
        // SAFETY: kill(2) with a valid signal on a child this process spawned and has not
        // reaped; it touches no memory of ours.
        unsafe {
            libc::kill(pid, libc::SIGINT);
        }
    }
    wait_for_runtime_exit(runtime)
}

/// Draws `kept` into `png`.
pub fn draw(
    sensor: &SensorConfig,
    classes: &DatasetClasses,
    kept: &KeptScan,
    png: &Path,
) -> anyhow::Result<()> {
    render_train_ids(
        sensor,
        classes,
        &kept.points,
        &kept.labels,
        &RenderOptions::default(),
    )?
    .write_png(png)?;
    Ok(())
}

/// Runs `demo` (without `--adapt`: [`super::adapt::run`] runs that).
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let sensor = SensorConfig::load(&args.sensor)?;
    let classes = DatasetClasses::load(&args.classes)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let data = args.out.join("data");
    ensure_data(args, &data, &[SEQUENCE])?;
    let mut source = ScanSource::dataset(&data, SEQUENCE, Some(args.frames as usize), &classes)?;

    let prefix = format!("lidarseg-demo-{}", std::process::id());
    let scans = source.distinct();
    let mut runtime = start_runtime(&args.config, &args.bundle, &prefix, Some(scans), None)?;
    let options = args.drive_options(&prefix, scans, &source, &sensor);
    let report = drive(&mut source, &classes, &options)?;
    wait_for_runtime_exit(&mut runtime)?;
    println!();
    print_drive(&report, &classes);
    report.ensure_accounted()?;
    let kept = report
        .kept
        .values()
        .next()
        .context("the scan kept for the picture was not labelled")?;
    let png = args.out.join("labels.png");
    draw(&sensor, &classes, kept, &png)?;
    println!(
        "labelled scan {} drawn into {} (range image by class, range, remission, bird's-eye view)",
        scans / 2,
        png.display()
    );
    Ok(())
}
