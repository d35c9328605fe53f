//! The hot path: one scan message in, one labels message out.
//!
//! Contract: only [`Core::handle`] is time-critical. It allocates nothing in our code, takes
//! no lock, does no blocking I/O and logs nothing; it updates counters and histograms that
//! were sized when the server was built. Every scan it receives ends as a labels message
//! (possibly flagged late, out of order or error) or as a drop counted from the gaps in
//! `sequence`; a scan whose labels cannot be sent is counted in `send_failures`. Counters
//! saturate instead of wrapping.

use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use super::sequence::{Order, Sequences};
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
    /// Scans whose sequence was not above the previous one of the same publisher (repeated
    /// or backwards), flagged [`flags::OUT_OF_ORDER`]; no drop is counted for them.
    pub out_of_order: u64,
    /// Times a scan came from another publisher than the one before (a restarted sender):
    /// the sequence accounting starts again, with no drops counted across the change.
    pub publisher_changes: u64,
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
    /// The publisher and sequence of the last scan received.
    pub(super) sequences: Sequences<UniquePublisherId>,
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
        add(&mut self.stats.received, 1);
        let order = self.account_sequence(sample.header().publisher_id(), header.sequence);
        let age_ns = age(header.timestamp_ns);
        let (error, count) = self.admit(&header, points.len());
        let Ok(mut out) = self.labels.loan_slice(count) else {
            add(&mut self.stats.send_failures, 1);
            return;
        };
        let (error, times) = self.label(points, error, out.payload_mut());
        let mut bits = 0;
        if error != errors::NONE {
            bits |= flags::ERROR;
        }
        let dropped = match order {
            Order::Next { dropped } => dropped,
            Order::Backwards => {
                bits |= flags::OUT_OF_ORDER;
                0
            }
            Order::NewPublisher => 0,
        };
        if dropped > 0 {
            bits |= flags::DROPPED_BEFORE;
        }
        let total = start.elapsed();
        if age(header.timestamp_ns) > self.budget_ns {
            bits |= flags::LATE;
            add(&mut self.stats.late, 1);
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
            add(&mut self.stats.send_failures, 1);
            return;
        }
        let _ = self.labels_event.notify();
        let publish = start.elapsed().saturating_sub(total);
        self.record(header.timestamp_ns, age_ns, publish, &stage_ns);
    }

    /// Places `sequence` of `publisher` after the last scan received and counts what that
    /// says: the scans dropped in between, a repeated or backwards sequence, a new publisher.
    fn account_sequence(&mut self, publisher: UniquePublisherId, sequence: u64) -> Order {
        let order = self.sequences.place(publisher, sequence);
        match order {
            Order::Next { dropped } => add(&mut self.stats.dropped, dropped),
            Order::Backwards => add(&mut self.stats.out_of_order, 1),
            Order::NewPublisher if self.stats.received > 1 => {
                add(&mut self.stats.publisher_changes, 1);
            }
            Order::NewPublisher => {}
        }
        order
    }

    /// Whether a scan of `n` points with `header` can be labelled: the error code, and how
    /// many labels its message carries — one per point of the payload, or none when the
    /// payload is over the sensor's maximum (whatever its header says).
    fn admit(&self, header: &ScanHeader, n: usize) -> (u32, usize) {
        if n > self.segmenter.max_points() {
            (errors::TOO_MANY_POINTS, 0)
        } else if header.point_count as usize != n {
            (errors::COUNT_MISMATCH, n)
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
            add(&mut self.stats.errors, 1);
        }
        (error, times)
    }

    /// Records a published scan in the counters and histograms; the scan's age and end-to-end
    /// time only when it carries a timestamp.
    fn record(&mut self, timestamp_ns: u64, age_ns: u64, publish: Duration, stage_ns: &[u32]) {
        if timestamp_ns != NO_TIMESTAMP {
            self.stats
                .end_to_end
                .record(Duration::from_nanos(age(timestamp_ns)));
            self.stats.age.record(Duration::from_nanos(age_ns));
        }
        add(&mut self.stats.published, 1);
        self.stats.publish.record(publish);
        for (h, &v) in self.stats.stages.iter_mut().zip(stage_ns) {
            h.record(Duration::from_nanos(u64::from(v)));
        }
    }
}

/// A `timestamp_ns` that carries no time: the scan is never late and its age is not recorded.
const NO_TIMESTAMP: u64 = 0;

/// Nanoseconds since `timestamp_ns`: 0 for a scan without a timestamp or from a sender whose
/// clock is ahead.
fn age(timestamp_ns: u64) -> u64 {
    if timestamp_ns == NO_TIMESTAMP {
        0
    } else {
        now_ns().saturating_sub(timestamp_ns)
    }
}

/// Adds `n` to a counter, saturating at its maximum instead of wrapping.
fn add(counter: &mut u64, n: u64) {
    *counter = counter.saturating_add(n);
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
