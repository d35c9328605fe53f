//! `lidarseg bench`: latency of a bundle on this machine, per stage, in-process (the engine
//! alone) or over iceoryx2 (a runtime thread serving a vehicle-side publisher and subscriber
//! in this process, through real shared memory); `--json` saves the figures and `--compare`
//! fails, naming each figure, when a run regressed against a saved one.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;

use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::engine::segmenter::StageTimes;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::ipc::wire::stage;
use lidarseg_runtime::scan::sensor::SensorConfig;
use lidarseg_runtime::serve::hot_path::ServeStats;
use lidarseg_runtime::serve::server::Server;
use lidarseg_runtime::stats::Histogram;

use report::{BenchReport, StageRow, compare};
use swap::{run_swaps, swap_table};

use crate::serving::serve::{apply_realtime, load_segmenter, serve_config};
use crate::vehicle::drive::{DriveOptions, drive};
use crate::vehicle::scans::ScanSource;

pub mod report;
pub mod swap;

/// Arguments of `bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// The bundle to time.
    #[arg(long, default_value = "configs/bundles/synth-base")]
    bundle: PathBuf,
    /// The runtime config (threads, kNN).
    #[arg(long, default_value = "configs/runtime.toml")]
    config: PathBuf,
    /// A dataset to take scans from (SemanticKITTI layout); without it, a traced street.
    #[arg(long)]
    data: Option<PathBuf>,
    /// The dataset sequence.
    #[arg(long, default_value_t = 8)]
    sequence: u32,
    /// Scans to time (the sequence is cycled when shorter).
    #[arg(long, default_value_t = 300)]
    scans: usize,
    /// Scans per second (the sensor's rate by default).
    #[arg(long)]
    rate: Option<f64>,
    /// Time the full loop over iceoryx2 instead of the engine alone.
    #[arg(long)]
    ipc: bool,
    /// Write the figures as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Compare against a saved run and fail when a figure regressed.
    #[arg(long)]
    compare: Option<PathBuf>,
    /// Allowed regression, in percent of the baseline figure.
    #[arg(long, default_value = "10%", value_parser = parse_percent)]
    tolerance: f64,
    /// The sensor config (scan buffers).
    #[arg(long, default_value = "configs/sensors/hdl64.toml")]
    sensor: PathBuf,
    /// The dataset classes.
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    classes: PathBuf,
    /// With `--ipc`: swap to this bundle (a path inside the bundle root) during the run, or
    /// `rollback`; repeatable, spread evenly over the run. Prints each swap's latency
    /// against steady state.
    #[arg(long)]
    swap: Vec<String>,
    /// The bundle root `--swap` paths are in (overrides the config's).
    #[arg(long)]
    bundle_root: Option<PathBuf>,
}

fn parse_percent(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim_end_matches('%')
        .parse()
        .map_err(|e| format!("`{s}` is not a percentage: {e}"))?;
    if v.is_finite() && v >= 0.0 {
        Ok(v / 100.0)
    } else {
        Err(format!("`{s}` must be a non-negative percentage"))
    }
}

/// The rows of the in-process table, in the order of [`stage_values`].
const IN_PROCESS: [&str; 7] = [
    "project",
    "backbone",
    "head",
    "argmax",
    "points/kNN",
    "own stages",
    "total",
];

/// One scan's value for each row of [`IN_PROCESS`].
fn stage_values(t: &StageTimes) -> [Duration; 7] {
    [
        t.project,
        t.backbone,
        t.head,
        t.argmax,
        t.points,
        t.project + t.argmax + t.points,
        t.total(),
    ]
}

/// Times the engine alone on `options.scans` scans at the given rate.
fn in_process(
    args: &BenchArgs,
    source: &mut ScanSource,
    sensor: &SensorConfig,
    rate: f64,
) -> anyhow::Result<BenchReport> {
    let (_, mut segmenter) = load_segmenter(&args.bundle, &args.config, None)?;
    segmenter.warm()?;
    let manifest = segmenter.manifest().clone();
    let budget = manifest.sensor.scan_period();
    let mut stages: [Histogram; 7] = std::array::from_fn(|_| Histogram::new());
    let mut labels = vec![0u8; segmenter.max_points()];
    let (mut points, mut truth) = (Vec::new(), Vec::new());
    let period = Duration::from_secs_f64(1.0 / rate);
    let mut misses = 0;
    let start = Instant::now();
    for i in 0..args.scans {
        source.read(i, sensor.max_points, &mut points, &mut truth)?;
        let due = start + period.mul_f64(i as f64);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        let outcome = segmenter.process(&points, &mut labels)?;
        for (h, d) in stages.iter_mut().zip(stage_values(&outcome.times)) {
            h.record(d);
        }
        if outcome.times.total() > budget {
            misses += 1;
        }
    }
    Ok(BenchReport::new(
        &manifest,
        "in-process",
        rate,
        args.scans as u64,
        IN_PROCESS
            .iter()
            .zip(&stages)
            .map(|(name, h)| StageRow::of(name, h))
            .collect(),
        misses,
        0,
        0,
    ))
}

/// Times the full loop: a runtime thread serving this process's vehicle side over iceoryx2.
fn over_ipc(
    args: &BenchArgs,
    source: &mut ScanSource,
    sensor: &SensorConfig,
    classes: &DatasetClasses,
    rate: f64,
) -> anyhow::Result<BenchReport> {
    let prefix = format!("lidarseg-bench-{}", std::process::id());
    let (config, segmenter) = load_segmenter(&args.bundle, &args.config, Some(&prefix))?;
    let manifest = segmenter.manifest().clone();
    let root = args.bundle_root.as_ref().unwrap_or(&config.bundle_root);
    let serve = serve_config(
        &config,
        &args.config,
        &segmenter,
        &args.bundle,
        root,
        Some(args.scans as u64),
    )?;
    let runtime = std::thread::Builder::new()
        .name("lidarseg-serve".to_string())
        .spawn(move || -> anyhow::Result<ServeStats> {
            let mut server = Server::new(segmenter, serve)?;
            apply_realtime(&config.realtime);
            server.run()?;
            Ok(server.stats().clone())
        })
        .context("starting the serving thread")?;
    let options = DriveOptions {
        names: ServiceNames::new(&prefix),
        rate,
        scans: args.scans,
        max_points: sensor.max_points,
        wait_for_runtime: Duration::from_secs(60),
        keep: None,
        progress: false,
        save_predictions: None,
    };
    let swaps = (!args.swap.is_empty()).then(|| {
        let (names, specs) = (ServiceNames::new(&prefix), args.swap.clone());
        let duration = Duration::from_secs_f64(args.scans as f64 / rate);
        std::thread::spawn(move || run_swaps(&names, &specs, duration))
    });
    let report = drive(source, classes, &options)?;
    if let Some(swaps) = swaps {
        let ops = swaps
            .join()
            .map_err(|_| anyhow::anyhow!("the swapping thread panicked"))??;
        print!("{}", swap_table(&report.log, &ops));
    }
    let served = runtime
        .join()
        .map_err(|_| anyhow::anyhow!("the serving thread panicked"))??;
    let mut rows: Vec<StageRow> = stage::NAMES
        .iter()
        .zip(&report.stages)
        .map(|(name, h)| StageRow::of(name, h))
        .collect();
    rows.push(StageRow::of("publish", &served.publish));
    rows.push(StageRow::of("end-to-end", &report.end_to_end));
    report.ensure_accounted()?;
    Ok(BenchReport::new(
        &manifest,
        "ipc",
        rate,
        report.sent,
        rows,
        report.late,
        report.dropped,
        report.stale,
    ))
}

/// Runs `bench`.
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let sensor = SensorConfig::load(&args.sensor)?;
    let classes = DatasetClasses::load(&args.classes)?;
    anyhow::ensure!(args.scans > 0, "--scans must be at least 1");
    let rate = args.rate.unwrap_or(f64::from(sensor.rate_hz));
    anyhow::ensure!(
        rate.is_finite() && rate > 0.0,
        "--rate {rate} must be a positive number of scans per second"
    );
    let mut source = match &args.data {
        Some(root) => ScanSource::dataset(root, args.sequence, None, &classes)?,
        None => ScanSource::street(&sensor, &classes),
    };
    anyhow::ensure!(
        args.swap.is_empty() || args.ipc,
        "--swap needs --ipc: swaps go through the runtime's control service"
    );
    let report = if args.ipc {
        over_ipc(args, &mut source, &sensor, &classes, rate)?
    } else {
        in_process(args, &mut source, &sensor, rate)?
    };
    print!("{}", report.table());
    if let Some(path) = &args.json {
        report.save(path)?;
        println!("figures written to {}", path.display());
    }
    if let Some(path) = &args.compare {
        compare_with(&report, path, args.tolerance)?;
    }
    Ok(())
}

fn compare_with(report: &BenchReport, baseline: &Path, tolerance: f64) -> anyhow::Result<()> {
    let base = BenchReport::load(baseline)?;
    let regressions = compare(&base, report, tolerance);
    if regressions.is_empty() {
        println!(
            "no figure regressed by more than {:.0}% against {}",
            tolerance * 100.0,
            baseline.display()
        );
        return Ok(());
    }
    for r in &regressions {
        println!("REGRESSION {r}");
    }
    anyhow::bail!(
        "{} figures regressed by more than {:.0}% against {}",
        regressions.len(),
        tolerance * 100.0,
        baseline.display()
    )
}
