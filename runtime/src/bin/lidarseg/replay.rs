//! `lidarseg replay`: the vehicle side for a dataset sequence — publishes its scans in real
//! time over iceoryx2, receives the runtime's labels, and prints live latency percentiles and
//! the running mIoU against the ground truth.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;

use lidarseg_runtime::classes::{DatasetClasses, TrainId};
use lidarseg_runtime::dataset::Dataset;
use lidarseg_runtime::ipc::services::{ServiceNames, now_ns};
use lidarseg_runtime::ipc::vehicle::{LabelsReceiver, LabelsSample, ScanSender};
use lidarseg_runtime::ipc::wire::{flags, stage};
use lidarseg_runtime::metrics::{ConfusionMatrix, Scores};
use lidarseg_runtime::scanfile::ScanReader;
use lidarseg_runtime::sensor::SensorConfig;
use lidarseg_runtime::stats::Histogram;

use super::report::latency_table;

/// Arguments of `replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The dataset root (SemanticKITTI layout).
    #[arg(long)]
    data: PathBuf,
    /// The sequence to replay.
    #[arg(long, default_value_t = 8)]
    sequence: u32,
    /// Scans per second.
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
    /// Replay at most this many scans.
    #[arg(long)]
    frames: Option<usize>,
    /// Service name prefix.
    #[arg(long, default_value = "lidarseg")]
    prefix: String,
    /// The sensor config (sizes the scan buffers).
    #[arg(long, default_value = "configs/sensors/hdl64.toml")]
    sensor: PathBuf,
    /// The dataset classes (label map, names).
    #[arg(long, default_value = "configs/semantic-kitti.toml")]
    classes: PathBuf,
}

/// What the replay has seen so far.
struct Tally {
    matrix: ConfusionMatrix,
    pending: HashMap<u64, Vec<TrainId>>,
    end_to_end: Histogram,
    stages: Vec<Histogram>,
    labelled: u64,
    late: u64,
    errors: u64,
    mismatched: u64,
}

impl Tally {
    fn take(&mut self, sample: &LabelsSample) {
        let received = now_ns();
        let h = *sample.user_header();
        let Some(truth) = self.pending.remove(&h.sequence) else {
            return;
        };
        self.labelled += 1;
        self.end_to_end.record(Duration::from_nanos(
            received.saturating_sub(h.timestamp_ns),
        ));
        for (hist, &ns) in self.stages.iter_mut().zip(&h.stage_ns) {
            hist.record(Duration::from_nanos(u64::from(ns)));
        }
        if h.flags & flags::LATE != 0 {
            self.late += 1;
        }
        if h.flags & flags::ERROR != 0 {
            self.errors += 1;
            return;
        }
        let labels = sample.payload();
        if labels.len() != truth.len() {
            self.mismatched += 1;
            return;
        }
        self.matrix.add(&truth, labels);
    }
}

fn drain(receiver: &LabelsReceiver, tally: &mut Tally, until: Instant) -> anyhow::Result<()> {
    loop {
        let now = Instant::now();
        if now >= until {
            return Ok(());
        }
        if let Some(sample) = receiver.receive(until - now)? {
            tally.take(&sample);
        }
    }
}

/// Runs `replay`.
pub fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.rate.is_finite() && args.rate > 0.0,
        "--rate {} must be a positive number of scans per second",
        args.rate
    );
    let dataset = Dataset::open(&args.data)?;
    let sequence = dataset
        .sequence(args.sequence)
        .with_context(|| format!("{}: no sequence {:02}", args.data.display(), args.sequence))?;
    let sensor = SensorConfig::load(&args.sensor)?;
    let classes = DatasetClasses::load(&args.classes)?;
    let label_map = classes.label_map();
    let names = ServiceNames::new(&args.prefix);
    let pid = std::process::id();
    let mut sender = ScanSender::new(
        &names,
        &format!("lidarseg-replay-{pid}"),
        sensor.max_points,
        0,
    )?;
    let receiver = LabelsReceiver::new(&names, &format!("lidarseg-replay-rx-{pid}"))?;
    let period = Duration::from_secs_f64(1.0 / args.rate);
    let frames: Vec<_> = sequence
        .frames
        .iter()
        .take(args.frames.unwrap_or(usize::MAX))
        .collect();
    let mut tally = Tally {
        matrix: ConfusionMatrix::new(classes.num_train(), classes.ignore_id()),
        pending: HashMap::new(),
        end_to_end: Histogram::new(),
        stages: (0..stage::COUNT).map(|_| Histogram::new()).collect(),
        labelled: 0,
        late: 0,
        errors: 0,
        mismatched: 0,
    };
    let mut reader = ScanReader::new();
    let (mut points, mut raw, mut truth) = (Vec::new(), Vec::new(), Vec::new());
    println!(
        "replaying {} scans of sequence {:02} at {} Hz on `{}/scans`",
        frames.len(),
        args.sequence,
        args.rate,
        args.prefix
    );
    let start = Instant::now();
    let mut last_print = start;
    for (i, frame) in frames.iter().enumerate() {
        let due = start + period.mul_f64(i as f64);
        drain(&receiver, &mut tally, due)?;
        match &frame.labels {
            Some(l) => {
                reader.read_labelled(&frame.scan, l, sensor.max_points, &mut points, &mut raw)?;
                label_map
                    .map_into(&raw, &mut truth)
                    .with_context(|| l.display().to_string())?;
            }
            None => {
                reader.read_points(&frame.scan, sensor.max_points, &mut points)?;
                truth.clear();
                truth.resize(points.len(), classes.ignore_id());
            }
        }
        let header = sender.send(&points, 0)?;
        tally.pending.insert(header.sequence, truth.clone());
        if last_print.elapsed() >= Duration::from_secs(1) {
            last_print = Instant::now();
            let (p50, p99, max) = tally.end_to_end.summary_ms();
            let scores = Scores::of(&tally.matrix, &classes);
            println!(
                "sent {:>4}  labelled {:>4}  end-to-end p50 {p50:6.1} ms  p99 {p99:6.1}  max {max:6.1}  mIoU {:5.1}",
                i + 1,
                tally.labelled,
                scores.miou
            );
        }
    }
    drain(
        &receiver,
        &mut tally,
        Instant::now() + Duration::from_secs(2),
    )?;
    let sent = frames.len() as u64;
    println!(
        "sent {sent} scans: {} labelled ({} late, {} errors, {} with a wrong label count), {} without labels (dropped by the runtime as older than the newest)",
        tally.labelled,
        tally.late,
        tally.errors,
        tally.mismatched,
        tally.pending.len()
    );
    let names = ["receive", "project", "backbone", "head", "post", "total"];
    let mut rows: Vec<(&str, &Histogram)> =
        names.iter().copied().zip(tally.stages.iter()).collect();
    rows.push(("end-to-end", &tally.end_to_end));
    latency_table(
        "latency (stages as the runtime measured them; end-to-end from scan timestamp to labels received)",
        &rows,
    );
    let scores = Scores::of(&tally.matrix, &classes);
    println!("{}", scores.to_markdown());
    Ok(())
}
