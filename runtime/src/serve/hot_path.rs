//! The hot path: one scan message in, one labels message out.
//!
//! Contract: only [`Core::handle`] is time-critical. It allocates nothing in our code, takes
//! no lock, does no blocking I/O and logs nothing; it updates counters and histograms that
//! were sized when the server was built. Every scan it receives ends as a labels message
//! (possibly flagged late or error) or as a drop counted from the gaps in `sequence`.

use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use crate::engine::segmenter::{Segmenter, StageTimes};
use crate::ipc::services::now_ns;
use crate::ipc::wire::{LabelsHeader, ScanHeader, errors, flags, stage};
use crate::scan::point::Point;
use crate::stats::Histogram;

/// Counters and histograms of a serving run.
#[derive(Debug, Clone, Default)]
pub struct ServeStats {
    /// Scans taken from the `scans` service.
    pub received: u64,
    /// Labels messages published.
    pub published: u64,
    /// Scans overwritten before they were processed (sequence gaps).
    pub dropped: u64,
    /// Scans answered with an error flag.
    pub errors: u64,
    /// Labels published after the budget.
    pub late: u64,
    /// Labels that could not be loaned or sent.
    pub send_failures: u64,
    /// Times the publisher fell silent for the configured silence period.
    pub silences: u64,
    /// Per-stage times, indexed by [`stage`].
    pub stages: Vec<Histogram>,
    /// Scan age at processing start (receive time minus the scan's timestamp).
    pub age: Histogram,
    /// Handing the labels to iceoryx2 and notifying the vehicle (after `total`).
    pub publish: Histogram,
    /// Scan timestamp to labels handed over (the sender's and the runtime's clocks).
    pub end_to_end: Histogram,
    /// Models swapped in (loads and rollbacks).
    pub swaps: u32,
}

/// The state the hot path works on.
pub(super) struct Core {
    pub(super) segmenter: Segmenter,
    pub(super) labels: Publisher<ipc::Service, [u8], LabelsHeader>,
    pub(super) labels_event: Notifier<ipc::Service>,
    pub(super) stats: ServeStats,
    pub(super) last_sequence: Option<u64>,
    pub(super) budget_ns: u64,
    pub(super) bundle_id: [u8; 32],
    pub(super) bundle_version: u32,
}

impl Core {
    /// The hot path: one scan to one labels message (or a counted send failure).
    pub(super) fn handle(
        &mut self,
        sample: &Sample<ipc::Service, [Point], ScanHeader>,
        woke: Instant,
    ) {
        let start = Instant::now();
        let receive = start - woke;
        let header = *sample.user_header();
        let points = sample.payload();
        self.stats.received += 1;
        let dropped = self.account_sequence(header.sequence);
        let age_ns = now_ns().saturating_sub(header.timestamp_ns);
        let (error, count) = self.admit(&header, points.len());
        let Ok(mut out) = self.labels.loan_slice(count) else {
            self.stats.send_failures += 1;
            return;
        };
        let (error, times) = self.label(points, error, out.payload_mut());
        let mut bits = 0;
        if error != errors::NONE {
            bits |= flags::ERROR;
        }
        if dropped > 0 {
            bits |= flags::DROPPED_BEFORE;
        }
        let total = start.elapsed();
        if now_ns().saturating_sub(header.timestamp_ns) > self.budget_ns {
            bits |= flags::LATE;
            self.stats.late += 1;
        }
        let stage_ns = stage_times(receive, &times, total);
        *out.user_header_mut() = LabelsHeader {
            sequence: header.sequence,
            timestamp_ns: header.timestamp_ns,
            age_ns,
            bundle_version: self.bundle_version,
            point_count: count as u32,
            flags: bits,
            dropped_before: u32::try_from(dropped).unwrap_or(u32::MAX),
            stage_ns,
            error,
            bundle_id: self.bundle_id,
        };
        if out.send().is_err() {
            self.stats.send_failures += 1;
            return;
        }
        let _ = self.labels_event.notify();
        let publish = start.elapsed().saturating_sub(total);
        self.record(header.timestamp_ns, age_ns, publish, &stage_ns);
    }

    /// Counts the scans the sender published since the last one received (overwritten
    /// unprocessed in the one-sample buffer) and remembers `sequence`.
    fn account_sequence(&mut self, sequence: u64) -> u64 {
        let dropped = match self.last_sequence {
            Some(last) if sequence > last => sequence - last - 1,
            _ => 0,
        };
        self.last_sequence = Some(sequence);
        self.stats.dropped += dropped;
        dropped
    }

    /// Whether a scan of `n` points with `header` can be labelled: the error code, and how
    /// many labels its message carries.
    fn admit(&self, header: &ScanHeader, n: usize) -> (u32, usize) {
        if header.point_count as usize != n {
            (errors::COUNT_MISMATCH, n)
        } else if n > self.segmenter.max_points() {
            (errors::TOO_MANY_POINTS, 0)
        } else {
            (errors::NONE, n)
        }
    }

    /// Labels `points` into `out` unless `error` already refused them; a scan that fails
    /// gets the ignore label on every point and is counted as an error.
    fn label(&mut self, points: &[Point], mut error: u32, out: &mut [u8]) -> (u32, StageTimes) {
        let mut times = StageTimes::default();
        if error == errors::NONE {
            match self.segmenter.process(points, out) {
                Ok(outcome) => {
                    times = outcome.times;
                    if !points.is_empty() && outcome.projection.visible == 0 {
                        error = errors::NO_VALID_POINTS;
                    }
                }
                Err(_) => error = errors::INFERENCE,
            }
        }
        if error != errors::NONE {
            out.fill(self.segmenter.ignore());
            self.stats.errors += 1;
        }
        (error, times)
    }

    /// Records a published scan in the counters and histograms.
    fn record(&mut self, timestamp_ns: u64, age_ns: u64, publish: Duration, stage_ns: &[u32]) {
        self.stats
            .end_to_end
            .record(Duration::from_nanos(now_ns().saturating_sub(timestamp_ns)));
        self.stats.published += 1;
        self.stats.publish.record(publish);
        for (h, &v) in self.stats.stages.iter_mut().zip(stage_ns) {
            h.record(Duration::from_nanos(u64::from(v)));
        }
        self.stats.age.record(Duration::from_nanos(age_ns));
    }
}

/// The per-stage times of one scan as the labels header carries them, in nanoseconds.
fn stage_times(receive: Duration, times: &StageTimes, total: Duration) -> [u32; stage::COUNT] {
    let ns = |d: Duration| u32::try_from(d.as_nanos()).unwrap_or(u32::MAX);
    let mut stage_ns = [0u32; stage::COUNT];
    stage_ns[stage::RECEIVE] = ns(receive);
    stage_ns[stage::PROJECT] = ns(times.project);
    stage_ns[stage::BACKBONE] = ns(times.backbone);
    stage_ns[stage::HEAD] = ns(times.head);
    stage_ns[stage::ARGMAX] = ns(times.argmax);
    stage_ns[stage::POINTS] = ns(times.points);
    stage_ns[stage::TOTAL] = ns(total);
    stage_ns
}
