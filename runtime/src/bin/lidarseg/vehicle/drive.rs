//! The vehicle side of `replay`, `bench --ipc` and `demo`: publishes scans at a fixed rate
//! over iceoryx2 as a vehicle would, receives the runtime's labels, and tallies latency and
//! scores against the ground truth.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use lidarseg_runtime::Point;
use lidarseg_runtime::classes::{DatasetClasses, TrainId};
use lidarseg_runtime::ipc::services::{ServiceNames, now_ns};
use lidarseg_runtime::ipc::vehicle::{LabelsReceiver, LabelsSample, ScanSender};
use lidarseg_runtime::ipc::wire::{ClassesMessage, flags, read_fixed_str, stage};
use lidarseg_runtime::scan::predictions::PredictionWriter;
use lidarseg_runtime::stats::Histogram;
use lidarseg_runtime::tools::metrics::{ConfusionMatrix, Scores};

use super::scans::ScanSource;

/// How a drive runs.
#[derive(Debug, Clone)]
pub struct DriveOptions {
    /// The runtime's services.
    pub names: ServiceNames,
    /// Scans per second.
    pub rate: f64,
    /// Scans to send.
    pub scans: usize,
    /// The sensor's maximum points (sizes the scan loans).
    pub max_points: usize,
    /// How long to wait for the runtime's class table before the first scan.
    pub wait_for_runtime: Duration,
    /// Keep the points and labels of this scan of the source, each time it is labelled by
    /// another bundle version (for a picture before and after a swap).
    pub keep: Option<usize>,
    /// Print a progress line every second.
    pub progress: bool,
    /// Write the labels of every labelled dataset scan as a SemanticKITTI prediction under
    /// this root (`sequences/NN/predictions/XXXXXX.label`).
    pub save_predictions: Option<PathBuf>,
}

/// A scan the drive kept, with the labels the runtime gave it.
pub struct KeptScan {
    /// The scan's points.
    pub points: Vec<Point>,
    /// The runtime's label per point.
    pub labels: Vec<TrainId>,
}

/// What a drive saw.
pub struct DriveReport {
    /// Scans sent.
    pub sent: u64,
    /// Labels messages received for sent scans.
    pub labelled: u64,
    /// Of those, flagged late.
    pub late: u64,
    /// Of those, flagged as errors.
    pub errors: u64,
    /// Of those, with a label count other than the scan's point count.
    pub mismatched: u64,
    /// Scans the runtime reported as dropped (overwritten before processing).
    pub dropped: u64,
    /// Labels messages whose scan was not the newest one sent when processing started.
    pub stale: u64,
    /// Scan timestamp to labels received.
    pub end_to_end: Histogram,
    /// The runtime's per-stage times, indexed by [`stage`].
    pub stages: Vec<Histogram>,
    /// Point-wise confusion over the labelled scans.
    pub matrix: ConfusionMatrix,
    /// The same, per version of the bundle that labelled the scans.
    pub by_version: BTreeMap<u32, ConfusionMatrix>,
    /// The runtime's class table when the drive started.
    pub served: ClassesMessage,
    /// The scan asked for by [`DriveOptions::keep`], as the last time each bundle version
    /// labelled it.
    pub kept: BTreeMap<u32, KeptScan>,
    /// Every labels message received, in order.
    pub log: Vec<LabelledScan>,
    /// Prediction files written ([`DriveOptions::save_predictions`]).
    pub saved: u64,
}

/// One labels message as the vehicle received it.
#[derive(Debug, Clone, Copy)]
pub struct LabelledScan {
    /// The scan's timestamp (its send time), ns since the Unix epoch.
    pub timestamp_ns: u64,
    /// When its labels arrived, same clock.
    pub received_ns: u64,
    /// The version of the bundle that labelled it.
    pub bundle_version: u32,
    /// Scans dropped just before it.
    pub dropped_before: u32,
}

impl DriveReport {
    /// Scans neither labelled nor reported dropped: lost, which must never happen.
    pub fn unanswered(&self) -> u64 {
        self.sent.saturating_sub(self.labelled + self.dropped)
    }

    /// Fails naming how many scans were lost (neither labelled nor reported dropped).
    pub fn ensure_accounted(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.unanswered() == 0,
            "{} scans got neither labels nor a drop count",
            self.unanswered()
        );
        Ok(())
    }

    /// The bundle that labelled the scans, as `id version N`.
    pub fn bundle(&self) -> String {
        format!(
            "{} version {}",
            read_fixed_str(&self.served.bundle_id),
            self.served.bundle_version
        )
    }
}

/// A scan in flight: its ground truth, its dataset frame (sequence, index) if it has one,
/// and, when kept, its points.
struct Pending {
    truth: Vec<TrainId>,
    frame: Option<(u32, u32)>,
    points: Option<Vec<Point>>,
}

struct Tally {
    report: DriveReport,
    writer: Option<PredictionWriter>,
    pending: HashMap<u64, Pending>,
    /// Each scan's sequence and the time its send completed (when it was surely available).
    sent_log: Vec<(u64, u64)>,
}

impl Tally {
    /// Nothing received yet from the runtime that serves `served`.
    fn new(classes: &DatasetClasses, served: ClassesMessage, options: &DriveOptions) -> Self {
        Tally {
            report: DriveReport {
                sent: 0,
                labelled: 0,
                late: 0,
                errors: 0,
                mismatched: 0,
                dropped: 0,
                stale: 0,
                end_to_end: Histogram::new(),
                stages: (0..stage::COUNT).map(|_| Histogram::new()).collect(),
                matrix: ConfusionMatrix::new(classes.num_train(), classes.ignore_id()),
                by_version: BTreeMap::new(),
                served,
                kept: BTreeMap::new(),
                log: Vec::with_capacity(options.scans),
                saved: 0,
            },
            writer: options
                .save_predictions
                .as_deref()
                .map(|root| PredictionWriter::new(root, classes)),
            pending: HashMap::new(),
            sent_log: Vec::with_capacity(options.scans),
        }
    }

    fn take(&mut self, sample: &LabelsSample) -> anyhow::Result<()> {
        let received = now_ns();
        let h = *sample.user_header();
        let Some(pending) = self.pending.remove(&h.sequence) else {
            return Ok(());
        };
        // Older scans still waiting were dropped: the runtime only takes the newest.
        self.pending.retain(|&sequence, _| sequence > h.sequence);
        let r = &mut self.report;
        r.log.push(LabelledScan {
            timestamp_ns: h.timestamp_ns,
            received_ns: received,
            bundle_version: h.bundle_version,
            dropped_before: h.dropped_before,
        });
        r.labelled += 1;
        r.dropped += u64::from(h.dropped_before);
        r.end_to_end.record(Duration::from_nanos(
            received.saturating_sub(h.timestamp_ns),
        ));
        for (hist, &ns) in r.stages.iter_mut().zip(&h.stage_ns) {
            hist.record(Duration::from_nanos(u64::from(ns)));
        }
        // Processing started at timestamp + age; a newer scan sent before then was waiting.
        let started = h.timestamp_ns + h.age_ns;
        let newest_then = self
            .sent_log
            .iter()
            .rev()
            .find(|&&(_, at)| at <= started)
            .map(|&(seq, _)| seq);
        if newest_then.is_some_and(|seq| seq > h.sequence) {
            r.stale += 1;
        }
        if h.flags & flags::LATE != 0 {
            r.late += 1;
        }
        if h.flags & flags::ERROR != 0 {
            r.errors += 1;
            return Ok(());
        }
        let labels = sample.payload();
        if labels.len() != pending.truth.len() {
            r.mismatched += 1;
            return Ok(());
        }
        r.matrix.add(&pending.truth, labels);
        r.by_version
            .entry(h.bundle_version)
            .or_insert_with(|| r.matrix.empty_like())
            .add(&pending.truth, labels);
        if let (Some(writer), Some((sequence, index))) = (&mut self.writer, pending.frame) {
            writer.write(sequence, index, labels)?;
            r.saved += 1;
        }
        if let Some(points) = pending.points {
            r.kept.insert(
                h.bundle_version,
                KeptScan {
                    points,
                    labels: labels.to_vec(),
                },
            );
        }
        Ok(())
    }
}

/// How long before a scan is due the vehicle reads it at the latest.
const READ_AHEAD: Duration = Duration::from_millis(20);

/// Takes labels until those of scan `sequence` are in (or it was dropped), or until `until`.
fn drain_until_answered(
    receiver: &LabelsReceiver,
    tally: &mut Tally,
    sequence: u64,
    until: Instant,
) -> anyhow::Result<()> {
    drain_while(receiver, tally, until, |t| {
        t.pending.contains_key(&sequence)
    })
}

/// Takes labels until `until`.
fn drain(receiver: &LabelsReceiver, tally: &mut Tally, until: Instant) -> anyhow::Result<()> {
    drain_while(receiver, tally, until, |_| true)
}

/// Takes labels while `waiting` holds for the tally, until `until`.
fn drain_while(
    receiver: &LabelsReceiver,
    tally: &mut Tally,
    until: Instant,
    waiting: impl Fn(&Tally) -> bool,
) -> anyhow::Result<()> {
    while waiting(tally) {
        let now = Instant::now();
        if now >= until {
            break;
        }
        if let Some(sample) = receiver.receive(until - now)? {
            tally.take(&sample)?;
        }
    }
    Ok(())
}

/// Waits up to `timeout` for a runtime to publish its class table under `names`.
fn wait_for_runtime(
    receiver: &LabelsReceiver,
    names: &ServiceNames,
    timeout: Duration,
) -> anyhow::Result<ClassesMessage> {
    receiver.wait_for_classes(timeout)?.ok_or_else(|| {
        anyhow::anyhow!(
            "no runtime serves prefix `{}`: no class table on `{}` within {:?}",
            names.prefix,
            names.classes,
            timeout
        )
    })
}

/// Sends `options.scans` scans from `source` at `options.rate` and collects the labels.
pub fn drive(
    source: &mut ScanSource,
    classes: &DatasetClasses,
    options: &DriveOptions,
) -> anyhow::Result<DriveReport> {
    drive_until(source, classes, options, &|_| false)
}

/// [`drive`], sending no further scan once `stop` holds for what was received so far.
pub fn drive_until(
    source: &mut ScanSource,
    classes: &DatasetClasses,
    options: &DriveOptions,
    stop: &dyn Fn(&DriveReport) -> bool,
) -> anyhow::Result<DriveReport> {
    anyhow::ensure!(
        options.rate.is_finite() && options.rate > 0.0,
        "--rate {} must be a positive number of scans per second",
        options.rate
    );
    let names = &options.names;
    let pid = std::process::id();
    let receiver = LabelsReceiver::new(names, &format!("lidarseg-vehicle-rx-{pid}"))?;
    let served = wait_for_runtime(&receiver, names, options.wait_for_runtime)?;
    let mut sender = ScanSender::new(
        names,
        &format!("lidarseg-vehicle-{pid}"),
        options.max_points,
        0,
    )?;
    let mut tally = Tally::new(classes, served, options);
    let (mut points, mut truth) = (Vec::new(), Vec::new());
    let period = Duration::from_secs_f64(1.0 / options.rate);
    let start = Instant::now();
    let mut last_print = start;
    let mut last_sent = None;
    let distinct = source.distinct().max(1);
    for i in 0..options.scans {
        if stop(&tally.report) {
            break;
        }
        let due = start + period.mul_f64(i as f64);
        // A sensor driver has its next scan ready; this one reads it from disk. It does so
        // once the runtime has answered the last scan (or shortly before this one is due),
        // so that the reading does not take a core from the scan being processed.
        if let Some(sequence) = last_sent {
            let latest = due.checked_sub(READ_AHEAD).unwrap_or(due);
            drain_until_answered(&receiver, &mut tally, sequence, latest)?;
        }
        source.read(i, options.max_points, &mut points, &mut truth)?;
        drain(&receiver, &mut tally, due)?;
        let header = sender.send(&points, 0)?;
        tally.sent_log.push((header.sequence, now_ns()));
        last_sent = Some(header.sequence);
        tally.report.sent += 1;
        tally.pending.insert(
            header.sequence,
            Pending {
                truth: truth.clone(),
                frame: source.frame_id(i),
                points: (options.keep == Some(i % distinct)).then(|| points.clone()),
            },
        );
        if options.progress && last_print.elapsed() >= Duration::from_secs(1) {
            last_print = Instant::now();
            let r = &tally.report;
            let (p50, p99, max) = r.end_to_end.summary_ms();
            println!(
                "sent {:>5}  labelled {:>5}  dropped {:>4}  end-to-end p50 {p50:6.1} ms  p99 {p99:6.1}  max {max:6.1}  mIoU {:5.1}",
                r.sent,
                r.labelled,
                r.dropped,
                Scores::of(&r.matrix, classes).miou
            );
        }
    }
    // The last labels arrive within a processing time; stop waiting once all are in.
    let deadline = Instant::now() + Duration::from_secs(5);
    while tally.report.labelled + tally.report.dropped < tally.report.sent
        && Instant::now() < deadline
    {
        drain(
            &receiver,
            &mut tally,
            Instant::now() + Duration::from_millis(50),
        )?;
    }
    Ok(tally.report)
}
