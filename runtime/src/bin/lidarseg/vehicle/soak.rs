//! `lidarseg soak`: a long run of a real `lidarseg serve` process at the sensor's rate with a
//! model swap every so often (a load of a copy of the bundle, then a rollback, in turn),
//! sampling the runtime's memory, threads, open files, counters and latency. Fails when a
//! scan went unaccounted (neither labels nor a counted drop) or when memory, threads or open
//! files grew after the first swap; writes the samples as JSON and a plot as SVG.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;

use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::ipc::control::ControlClient;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::ipc::wire::{ControlRequest, ControlResponse};
use lidarseg_runtime::scan::sensor::SensorConfig;

use super::demo::{start_runtime, stop_runtime};
use super::drive::{DriveOptions, drive_until};
use super::scans::ScanSource;

/// Arguments of `soak`.
#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// The bundle to serve (a copy of it is what the swaps load).
    #[arg(long, default_value = "configs/bundles/synth-base")]
    bundle: PathBuf,
    /// The runtime config.
    #[arg(long, default_value = "configs/runtime.toml")]
    config: PathBuf,
    /// How long to run, minutes.
    #[arg(long, default_value_t = 60.0)]
    minutes: f64,
    /// Seconds between two swaps (a load, then a rollback, in turn).
    #[arg(long, default_value_t = 60.0)]
    swap_every: f64,
    /// Seconds between two samples.
    #[arg(long, default_value_t = 10.0)]
    sample_every: f64,
    /// Scans per second (the sensor's rate by default).
    #[arg(long)]
    rate: Option<f64>,
    /// Allowed growth of the runtime's memory after the first swap, percent.
    #[arg(long, default_value_t = 10.0)]
    growth: f64,
    /// Where the bundle root, `soak.json` and `soak.svg` go.
    #[arg(long, default_value = "target/lidarseg-soak")]
    out: PathBuf,
    /// The sensor config.
    #[arg(long, default_value = "configs/sensors/hdl64.toml")]
    sensor: PathBuf,
    /// The dataset classes.
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    classes: PathBuf,
}

/// One sample of the runtime process and its counters.
#[derive(Debug, Clone, Serialize)]
struct Sample {
    seconds: f64,
    rss_kib: u64,
    threads: u64,
    open_files: u64,
    received: u64,
    published: u64,
    dropped: u64,
    errors: u64,
    late: u64,
    swaps: u32,
    end_to_end_p99_ms: f64,
    health: &'static str,
}

/// One swap the soak asked for.
#[derive(Debug, Clone, Serialize)]
struct Swap {
    seconds: f64,
    request: &'static str,
    ok: bool,
    answered_ms: f64,
    message: String,
}

/// What a soak run found, as `soak.json` holds it.
#[derive(Debug, Serialize)]
struct SoakReport {
    minutes: f64,
    rate: f64,
    sent: u64,
    labelled: u64,
    dropped: u64,
    unanswered: u64,
    late: u64,
    samples: Vec<Sample>,
    swaps: Vec<Swap>,
    verdict: Vec<String>,
}

/// A field of `/proc/PID/status` in its unit (kB for memory).
fn proc_status(pid: u32, field: &str) -> anyhow::Result<u64> {
    let path = format!("/proc/{pid}/status");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {path}"))?;
    text.lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .with_context(|| format!("{path} has no `{field}`"))
}

fn sample(pid: u32, seconds: f64, status: &ControlResponse) -> anyhow::Result<Sample> {
    let fd_dir = format!("/proc/{pid}/fd");
    let open_files = std::fs::read_dir(&fd_dir)
        .with_context(|| format!("listing {fd_dir}"))?
        .count() as u64;
    Ok(Sample {
        seconds,
        rss_kib: proc_status(pid, "VmRSS")?,
        threads: proc_status(pid, "Threads")?,
        open_files,
        received: status.received,
        published: status.published,
        dropped: status.dropped,
        errors: status.errors,
        late: status.late,
        swaps: status.swaps,
        end_to_end_p99_ms: status.end_to_end.p99_ns as f64 / 1e6,
        health: status.health.level_name(),
    })
}

/// A copy of `bundle` at `root`/`alt` for the swaps to load (made once).
fn prepare_root(bundle: &Path, root: &Path) -> anyhow::Result<()> {
    let alt = root.join("alt");
    if alt.is_dir() {
        return Ok(());
    }
    std::fs::create_dir_all(&alt).with_context(|| format!("creating {}", alt.display()))?;
    for entry in
        std::fs::read_dir(bundle).with_context(|| format!("reading {}", bundle.display()))?
    {
        let entry = entry?;
        std::fs::copy(entry.path(), alt.join(entry.file_name()))
            .with_context(|| format!("copying {}", entry.path().display()))?;
    }
    Ok(())
}

/// Samples every `args.sample_every` and swaps every `args.swap_every` until `done`.
fn watch(
    args: &SoakArgs,
    names: &ServiceNames,
    pid: u32,
    done: &AtomicBool,
) -> anyhow::Result<(Vec<Sample>, Vec<Swap>)> {
    let client = ControlClient::new(names, &format!("lidarseg-soak-{}", std::process::id()))?;
    // The runtime is still warming up when the soak starts.
    let ready = Instant::now() + Duration::from_secs(60);
    while let Err(e) = client.request(ControlRequest::status(), Duration::from_secs(5)) {
        anyhow::ensure!(
            Instant::now() < ready,
            "the runtime did not answer within 60 s: {e}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let start = Instant::now();
    let (sample_every, swap_every) = (
        Duration::from_secs_f64(args.sample_every),
        Duration::from_secs_f64(args.swap_every),
    );
    let (mut samples, mut swaps) = (Vec::new(), Vec::new());
    let (mut next_sample, mut next_swap) = (Duration::ZERO, swap_every);
    while !done.load(Ordering::SeqCst) {
        let now = start.elapsed();
        if now >= next_swap {
            let (request, what) = if swaps.len() % 2 == 0 {
                (ControlRequest::load("alt"), "load alt")
            } else {
                (Some(ControlRequest::rollback()), "rollback")
            };
            let request = request.context("the swap request")?;
            let asked = Instant::now();
            let r = client.request(request, Duration::from_secs(60))?;
            swaps.push(Swap {
                seconds: now.as_secs_f64(),
                request: what,
                ok: r.is_ok(),
                answered_ms: asked.elapsed().as_secs_f64() * 1e3,
                message: r.message(),
            });
            next_swap += swap_every;
        }
        if now >= next_sample {
            let status = client.request(ControlRequest::status(), Duration::from_secs(60))?;
            let s = sample(pid, now.as_secs_f64(), &status)?;
            println!(
                "{:>7.1} s: rss {:.1} MiB, {} threads, {} open files, {} received, {} dropped, {} late, {} swaps, e2e p99 {:.1} ms, health {}",
                s.seconds,
                s.rss_kib as f64 / 1024.0,
                s.threads,
                s.open_files,
                s.received,
                s.dropped,
                s.late,
                s.swaps,
                s.end_to_end_p99_ms,
                s.health
            );
            samples.push(s);
            next_sample += sample_every;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok((samples, swaps))
}

/// What failed: unaccounted scans, refused swaps, growth after the first swap: the peak of
/// memory, and the lowest count of threads and of open files, in the second half against
/// the first.
fn verdict(report: &SoakReport, args: &SoakArgs) -> Vec<String> {
    let mut failures = Vec::new();
    if report.unanswered > 0 {
        failures.push(format!(
            "{} scans got neither labels nor a drop count",
            report.unanswered
        ));
    }
    for s in report.swaps.iter().filter(|s| !s.ok) {
        failures.push(format!(
            "the {} at {:.0} s was refused: {}",
            s.request, s.seconds, s.message
        ));
    }
    let first_swap = report.swaps.first().map_or(f64::INFINITY, |s| s.seconds);
    let after: Vec<&Sample> = report
        .samples
        .iter()
        .filter(|s| s.seconds > first_swap)
        .collect();
    // The first half after the first swap against the second: a leak raises the second's
    // peak, whatever phase of the load / rollback cycle the samples fall on.
    let (early, late) = after.split_at(after.len() / 2);
    if early.len() < 2 {
        failures.push(format!(
            "too short to judge growth: {} samples after the first swap",
            after.len()
        ));
        return failures;
    }
    let peak =
        |half: &[&Sample], f: fn(&Sample) -> u64| half.iter().map(|s| f(s)).max().unwrap_or(0);
    let (rss_early, rss_late) = (peak(early, |s| s.rss_kib), peak(late, |s| s.rss_kib));
    let limit = rss_early as f64 * (1.0 + args.growth / 100.0);
    if rss_late as f64 > limit {
        failures.push(format!(
            "memory grew: peak {rss_early} KiB in the first half after the first swap, {rss_late} KiB in the second (limit {limit:.0} KiB)"
        ));
    }
    // A thread or open file that stays raises the lowest count; the highest also catches a
    // model being swapped (its build and helper threads), which is no growth.
    let low =
        |half: &[&Sample], f: fn(&Sample) -> u64| half.iter().map(|s| f(s)).min().unwrap_or(0);
    for (what, f) in [
        ("threads", (|s: &Sample| s.threads) as fn(&Sample) -> u64),
        ("open files", |s: &Sample| s.open_files),
    ] {
        let (a, b) = (low(early, f), low(late, f));
        if b > a {
            failures.push(format!(
                "{what} grew: at least {a} in the first half after the first swap, at least {b} in the second"
            ));
        }
    }
    failures
}

/// A plot of memory (MiB, left) and threads (right) over minutes, swaps as ticks.
fn plot(report: &SoakReport) -> String {
    let (w, h, pad) = (720.0, 320.0, 48.0);
    let t_max = report.samples.last().map_or(1.0, |s| s.seconds.max(1.0));
    let rss_max = report.samples.iter().map(|s| s.rss_kib).max().unwrap_or(1) as f64 / 1024.0 * 1.2;
    let thr_max = report.samples.iter().map(|s| s.threads).max().unwrap_or(1) as f64 * 1.2;
    let x = |t: f64| pad + (w - 2.0 * pad) * t / t_max;
    let y = |v: f64, max: f64| h - pad - (h - 2.0 * pad) * v / max;
    let line = |f: &dyn Fn(&Sample) -> f64, max: f64| {
        report
            .samples
            .iter()
            .map(|s| format!("{:.1},{:.1}", x(s.seconds), y(f(s), max)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    svg += &format!(
        "<text x=\"{pad}\" y=\"20\">lidarseg soak: {:.0} min at {:.0} Hz, {} swaps; RSS MiB (blue, 0-{rss_max:.0}), threads (orange, 0-{thr_max:.0})</text>\n",
        report.minutes,
        report.rate,
        report.swaps.len()
    );
    svg += &format!(
        "<line x1=\"{pad}\" y1=\"{0}\" x2=\"{1}\" y2=\"{0}\" stroke=\"black\"/>\n<text x=\"{1}\" y=\"{2}\" text-anchor=\"end\">{3:.0} min</text>\n",
        h - pad,
        w - pad,
        h - pad + 16.0,
        t_max / 60.0
    );
    for s in &report.swaps {
        svg += &format!(
            "<line x1=\"{0:.1}\" y1=\"{1}\" x2=\"{0:.1}\" y2=\"{2}\" stroke=\"#bbb\"/>\n",
            x(s.seconds),
            h - pad,
            h - pad - 6.0
        );
    }
    svg += &format!(
        "<polyline fill=\"none\" stroke=\"#1f77b4\" stroke-width=\"2\" points=\"{}\"/>\n",
        line(&|s| s.rss_kib as f64 / 1024.0, rss_max)
    );
    svg += &format!(
        "<polyline fill=\"none\" stroke=\"#ff7f0e\" stroke-width=\"2\" points=\"{}\"/>\n</svg>\n",
        line(&|s| s.threads as f64, thr_max)
    );
    svg
}

/// Runs `soak`.
pub fn run(args: &SoakArgs) -> anyhow::Result<()> {
    let sensor = SensorConfig::load(&args.sensor)?;
    let classes = DatasetClasses::load(&args.classes)?;
    let rate = args.rate.unwrap_or(f64::from(sensor.rate_hz));
    for (name, v) in [
        ("--minutes", args.minutes),
        ("--swap-every", args.swap_every),
        ("--sample-every", args.sample_every),
        ("--rate", rate),
        ("--growth", args.growth),
    ] {
        anyhow::ensure!(
            v.is_finite() && v > 0.0,
            "{name} {v} must be a positive number"
        );
    }
    let root = args.out.join("root");
    prepare_root(&args.bundle, &root)?;
    let prefix = format!("lidarseg-soak-{}", std::process::id());
    let mut runtime = start_runtime(&args.config, &args.bundle, &prefix, None, Some(&root))?;
    let pid = runtime
        .0
        .as_ref()
        .map(std::process::Child::id)
        .context("the runtime process")?;
    let names = ServiceNames::new(&prefix);
    let scans = (args.minutes * 60.0 * rate).round() as usize;
    let options = DriveOptions {
        names: names.clone(),
        rate,
        scans,
        max_points: sensor.max_points,
        wait_for_runtime: Duration::from_secs(60),
        keep: None,
        progress: false,
        save_predictions: None,
    };
    let mut source = ScanSource::street(&sensor, &classes);
    let done = AtomicBool::new(false);
    let (drive, watched) = std::thread::scope(|scope| {
        let watcher = scope.spawn(|| watch(args, &names, pid, &done));
        let drive = drive_until(&mut source, &classes, &options, &|_| false);
        done.store(true, Ordering::SeqCst);
        (drive, watcher.join())
    });
    stop_runtime(&mut runtime)?;
    let drive = drive?;
    let (samples, swaps) =
        watched.map_err(|_| anyhow::anyhow!("the watching thread panicked"))??;
    let mut report = SoakReport {
        minutes: args.minutes,
        rate,
        sent: drive.sent,
        labelled: drive.labelled,
        dropped: drive.dropped,
        unanswered: drive.unanswered(),
        late: drive.late,
        samples,
        swaps,
        verdict: Vec::new(),
    };
    report.verdict = verdict(&report, args);
    let json = args.out.join("soak.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", json.display()))?;
    let svg = args.out.join("soak.svg");
    std::fs::write(&svg, plot(&report)).with_context(|| format!("writing {}", svg.display()))?;
    println!(
        "soak: {} scans sent, {} labelled, {} dropped, {} unaccounted, {} late; {} swaps; samples in {}, plot in {}",
        report.sent,
        report.labelled,
        report.dropped,
        report.unanswered,
        report.late,
        report.swaps.len(),
        json.display(),
        svg.display()
    );
    anyhow::ensure!(
        report.verdict.is_empty(),
        "soak failed: {}",
        report.verdict.join("; ")
    );
    Ok(())
}
