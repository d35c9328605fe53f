//! `lidarseg demo --adapt`: the mission's story in one command. The runtime serves the base
//! bundle while the vehicle side drives the demo sequence; meanwhile the export tool adapts
//! that very bundle to the novel classes (car, person, bicyclist, motorcyclist) with
//! `ours-head` from a few labelled synthetic scans, exports the new head and deploys it into
//! the running runtime. The drive goes on until the new head has labelled a set number of
//! scans, then the demo prints when the head arrived, the latency of the scans around the
//! swap and the per-class IoU before and after, and draws one scan as each model labelled it.
//!
//! The export tool runs at the lowest CPU priority, so the scans keep their share of the two
//! cores; it writes its output into a log file beside the demo's data.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;

use lidarseg_runtime::bundle::verify::verify;
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::scan::sensor::SensorConfig;
use lidarseg_runtime::tools::metrics::Scores;

use super::demo::{DemoArgs, SEQUENCE, draw, ensure_data, start_runtime, stop_runtime};
use super::drive::{DriveReport, LabelledScan, drive_until};
use super::report::print_drive;
use super::scans::ScanSource;

/// The training sequence the shots are drawn from.
const TRAIN_SEQUENCE: u32 = 0;

/// Scans either side of the swap whose latency is reported.
const AROUND_SWAP: usize = 20;

/// Where the adaptation stands, shared between the drive and the adapting thread.
const RUNNING: u8 = 0;
const SERVED: u8 = 1;
const FAILED: u8 = 2;

/// How long each step of the adaptation took.
struct Adapted {
    finetune: Duration,
    export: Duration,
    deploy: Duration,
    /// Since the drive started, when the runtime answered the deploy.
    answered: Duration,
}

/// Runs `export` with `args` at the lowest CPU priority, its output appended to `log`.
fn run_export(export: &Path, args: &[&std::ffi::OsStr], log: &Path) -> anyhow::Result<Duration> {
    let out = File::options()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    let err = out
        .try_clone()
        .with_context(|| format!("opening {}", log.display()))?;
    let started = Instant::now();
    let status = Command::new("nice")
        .args(["-n", "19"])
        .arg(export)
        .args(args)
        .stdout(Stdio::from(out))
        .stderr(Stdio::from(err))
        .status()
        .with_context(|| format!("running nice -n 19 {}", export.display()))?;
    anyhow::ensure!(
        status.success(),
        "{} {:?} failed ({status}); its output is in {}",
        export.display(),
        args.first(),
        log.display()
    );
    Ok(started.elapsed())
}

/// Where the export tool works and what it deploys to.
struct Plan {
    /// The `lidarseg-export` binary.
    export: PathBuf,
    /// The dataset with the training and the demo sequence.
    data: PathBuf,
    /// The directory for the run, the head bundle and the log.
    work: PathBuf,
    /// The runtime's bundle root.
    root: PathBuf,
    /// The runtime's service prefix.
    prefix: String,
    /// The head bundle's version.
    version: u32,
}

/// Fine-tunes the demo's bundle as `plan` says, exports the head and deploys it to the
/// runtime; `started` is when the drive began.
fn adapt_and_deploy(args: &DemoArgs, plan: &Plan, started: Instant) -> anyhow::Result<Adapted> {
    let Plan {
        export,
        data,
        work,
        root,
        prefix,
        version,
    } = plan;
    let log = work.join("export.log");
    let run = work.join("ours-head");
    let head = work.join("ours-head-bundle");
    let shots = args.adapt.shots.to_string();
    let version = version.to_string();
    println!(
        "adapting {} with ours-head from {shots} scans per novel class (lidarseg-export at nice 19; log: {})",
        args.bundle.display(),
        log.display()
    );
    let finetune = run_export(
        export,
        &[
            "finetune".as_ref(),
            "--base".as_ref(),
            args.bundle.as_os_str(),
            "--method".as_ref(),
            "ours-head".as_ref(),
            "--shots".as_ref(),
            shots.as_ref(),
            "--data".as_ref(),
            data.as_os_str(),
            "--config".as_ref(),
            args.adapt.fewshot_config.as_os_str(),
            "--out".as_ref(),
            run.as_os_str(),
        ],
        &log,
    )?;
    println!(
        "adapted in {:.0} s; exporting the head",
        finetune.as_secs_f64()
    );
    let export_time = run_export(
        export,
        &[
            "export".as_ref(),
            "--checkpoint".as_ref(),
            run.as_os_str(),
            "--head-only".as_ref(),
            "--id".as_ref(),
            "demo-ours-head".as_ref(),
            "--version".as_ref(),
            version.as_ref(),
            "--out".as_ref(),
            head.as_os_str(),
        ],
        &log,
    )?;
    let deploy = run_export(
        export,
        &[
            "deploy".as_ref(),
            "--bundle".as_ref(),
            head.as_os_str(),
            "--config".as_ref(),
            args.config.as_os_str(),
            "--root".as_ref(),
            root.as_os_str(),
            "--prefix".as_ref(),
            prefix.as_ref(),
        ],
        &log,
    )?;
    Ok(Adapted {
        finetune,
        export: export_time,
        deploy,
        answered: started.elapsed(),
    })
}

/// Scans labelled by another bundle version than the first.
fn after_swap(report: &DriveReport) -> usize {
    let first = report.served.bundle_version;
    report
        .log
        .iter()
        .filter(|l| l.bundle_version != first)
        .count()
}

/// The worst end-to-end latency (ms) of the scans within [`AROUND_SWAP`] of the first one the
/// new head labelled, and that scan's index in the log.
fn around_swap(log: &[LabelledScan], first_version: u32) -> Option<(usize, f64)> {
    let swap = log.iter().position(|l| l.bundle_version != first_version)?;
    let window = &log[swap.saturating_sub(AROUND_SWAP)..(swap + AROUND_SWAP).min(log.len())];
    let worst = window
        .iter()
        .map(|l| l.received_ns.saturating_sub(l.timestamp_ns) as f64 / 1e6)
        .fold(0.0, f64::max);
    Some((swap, worst))
}

/// Prints each class's IoU before and after the swap.
fn print_before_after(before: &Scores, after: &Scores) {
    println!("| class | role | IoU before | IoU after |");
    println!("|---|---|---:|---:|");
    let cell = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.1}"));
    for (b, a) in before.classes.iter().zip(&after.classes) {
        println!(
            "| {} | {} | {} | {} |",
            b.name,
            b.role.name(),
            cell(b.iou),
            cell(a.iou)
        );
    }
    for (name, b, a) in [
        ("mIoU_b", before.miou_base, after.miou_base),
        ("mIoU_n", before.miou_novel, after.miou_novel),
        ("mIoU", before.miou, after.miou),
    ] {
        println!("| **{name}** | | **{b:.1}** | **{a:.1}** |");
    }
}

/// Runs `demo --adapt`.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let demo_started = Instant::now();
    let sensor = SensorConfig::load(&args.sensor)?;
    let classes = DatasetClasses::load(&args.classes)?;
    let data = args.out.join("adapt-data");
    std::fs::create_dir_all(&data).with_context(|| format!("creating {}", data.display()))?;
    ensure_data(args, &data, &[TRAIN_SEQUENCE, SEQUENCE])?;
    let work = args.out.join("adapt");
    if work.exists() {
        std::fs::remove_dir_all(&work).with_context(|| format!("clearing {}", work.display()))?;
    }
    let root = work.join("bundles");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let version = verify(&args.bundle)?.manifest.bundle.version + 1;

    let mut source = ScanSource::dataset(&data, SEQUENCE, Some(args.frames as usize), &classes)?;
    let prefix = format!("lidarseg-demo-{}", std::process::id());
    let mut runtime = start_runtime(&args.config, &args.bundle, &prefix, None, Some(&root))?;
    let state = Arc::new(AtomicU8::new(RUNNING));
    let drive_started = Instant::now();
    let plan = Plan {
        export: args.export_bin()?,
        data: data.clone(),
        work: work.clone(),
        root: root.clone(),
        prefix: prefix.clone(),
        version,
    };
    let adapting = {
        let state = Arc::clone(&state);
        let args = args.clone();
        std::thread::spawn(move || {
            let result = adapt_and_deploy(&args, &plan, drive_started);
            state.store(
                if result.is_ok() { SERVED } else { FAILED },
                Ordering::SeqCst,
            );
            result
        })
    };
    let after = args.adapt.after;
    let scans = (args.rate * args.adapt.timeout as f64) as usize + after;
    let options = args.drive_options(&prefix, scans, &source, &sensor);
    let stop = |r: &DriveReport| state.load(Ordering::SeqCst) == FAILED || after_swap(r) >= after;
    let report = drive_until(&mut source, &classes, &options, &stop);
    stop_runtime(&mut runtime)?;
    // A drive that failed leaves the adaptation to finish on its own; its error comes first.
    let report = report?;
    let adapted = adapting
        .join()
        .map_err(|_| anyhow::anyhow!("the adapting thread panicked"))??;
    println!();
    print_drive(&report, &classes);
    report.ensure_accounted()?;
    let first = report.served.bundle_version;
    let (before, after) = match (
        report.by_version.get(&first),
        report.by_version.get(&version),
    ) {
        (Some(b), Some(a)) => (Scores::of(b, &classes), Scores::of(a, &classes)),
        _ => anyhow::bail!("the new head labelled no scan within --timeout"),
    };
    println!(
        "adaptation: fine-tuned in {:.0} s, head exported in {:.2} s, deployed (copy, load, answer) in {:.2} s; the new head was served {:.0} s into the drive",
        adapted.finetune.as_secs_f64(),
        adapted.export.as_secs_f64(),
        adapted.deploy.as_secs_f64(),
        adapted.answered.as_secs_f64()
    );
    if let Some((swap, worst)) = around_swap(&report.log, first) {
        println!(
            "first scan labelled by the new head: scan {swap} of the drive; worst end-to-end latency within {AROUND_SWAP} scans of it: {worst:.1} ms"
        );
    }
    println!("per-class IoU before the swap (base bundle) and after it (new head):");
    print_before_after(&before, &after);
    for (name, kept) in [
        ("before", report.kept.get(&first)),
        ("after", report.kept.get(&version)),
    ] {
        let Some(kept) = kept else { continue };
        let png = args.out.join(format!("labels-{name}.png"));
        draw(&sensor, &classes, kept, &png)?;
        println!(
            "scan {} as labelled {name} the swap: {}",
            options.keep.unwrap_or(0),
            png.display()
        );
    }
    println!("demo took {:.0} s", demo_started.elapsed().as_secs_f64());
    Ok(())
}
