//! The serving loop: scans in on `P/scans`, labels out on `P/labels`, the class table on
//! `P/classes` (see [`crate::ipc::wire`]).
//!
//! Hot-path contract: only [`Core::handle`] (receive -> publish) is time-critical. It
//! allocates nothing in our code, takes no lock, does no blocking I/O and logs nothing; it
//! updates counters and histograms that were sized at start. Everything else — opening
//! services, warming the networks, housekeeping on the interval tick, the end-of-run report —
//! is set-up and tear-down around it.
//!
//! Bounded latency: the `scans` service keeps one sample per subscriber and overwrites it
//! when a newer scan arrives unprocessed, so the runtime always works on the newest scan;
//! the overwritten ones are counted from the gaps in `sequence` and reported in the next
//! labels message. Every scan received ends as labels (possibly flagged late or error) or as
//! a counted drop.

use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::waitset::WaitSetRunResult;

use crate::engine::segmenter::{SegmentError, Segmenter};
use crate::ipc::services::{self, IpcError, ServiceNames, now_ns, port_error};
use crate::ipc::wire::{ClassesMessage, LabelsHeader, ScanHeader, errors, fixed_str, flags, stage};
use crate::point::Point;
use crate::stats::Histogram;

/// How the server runs.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Service names.
    pub names: ServiceNames,
    /// The latency budget of one scan (the sensor's period); labels published later than this
    /// after the scan's timestamp are flagged late.
    pub budget: Duration,
    /// After this long without a scan the publisher counts as silent: dead nodes are cleaned
    /// and the silence is counted.
    pub silence: Duration,
    /// Stop once this many scans are accounted for, received or counted as dropped (tests,
    /// benchmarks, the demo): the last scan of a sequence of that length is never dropped, so
    /// the run ends on it. `None` serves until SIGINT or SIGTERM.
    pub max_scans: Option<u64>,
}

/// Why serving could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// Services or ports could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The networks failed while warming up.
    #[error("warming up the networks: {0}")]
    Warm(#[from] SegmentError),
    /// The class table does not fit the `classes` message.
    #[error("the bundle's {0} classes exceed the wire capacity")]
    TooManyClasses(usize),
    /// Waiting for events failed.
    #[error("waiting for scans: {0}")]
    Wait(String),
}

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
}

/// Why [`Server::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT or SIGTERM.
    Signal,
    /// `max_scans` scans were accounted for.
    ScanLimit,
}

/// The state the hot path works on.
struct Core {
    segmenter: Segmenter,
    labels: Publisher<ipc::Service, [u8], LabelsHeader>,
    labels_event: Notifier<ipc::Service>,
    stats: ServeStats,
    last_sequence: Option<u64>,
    budget_ns: u64,
    bundle_id: [u8; 32],
    bundle_version: u32,
}

/// A runtime serving one bundle under one prefix.
pub struct Server {
    node: Node<ipc::Service>,
    scans: Subscriber<ipc::Service, [Point], ScanHeader>,
    scans_event: Listener<ipc::Service>,
    classes: Publisher<ipc::Service, ClassesMessage, ()>,
    core: Core,
    config: ServeConfig,
}

/// A refused runtime-side publisher: the single slot being taken means another runtime
/// serves the prefix.
fn publisher_error(names: &ServiceNames, service: &str, e: PublisherCreateError) -> IpcError {
    match e {
        PublisherCreateError::ExceedsMaxSupportedPublishers => IpcError::AlreadyServed {
            prefix: names.prefix.clone(),
            service: service.to_string(),
        },
        other => port_error(service, "publisher", other),
    }
}

impl Server {
    /// Opens the services under `config.names`, warms `segmenter` and publishes its class
    /// table. Refused when another runtime serves the same prefix.
    pub fn new(mut segmenter: Segmenter, config: ServeConfig) -> Result<Self, ServeError> {
        let names = &config.names;
        let node = services::node(&format!("lidarseg-runtime-{}", std::process::id()))?;
        let labels = services::labels(&node, names)?
            .publisher_builder()
            .initial_max_slice_len(segmenter.max_points())
            .create()
            .map_err(|e| publisher_error(names, &names.labels, e))?;
        let labels_event = services::event(&node, &names.labels_event)?
            .notifier_builder()
            .create()
            .map_err(|e| port_error(&names.labels_event, "notifier", e))?;
        let scans = services::scans(&node, names)?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| port_error(&names.scans, "subscriber", e))?;
        let scans_event = services::event(&node, &names.scans_event)?
            .listener_builder()
            .create()
            .map_err(|e| port_error(&names.scans_event, "listener", e))?;
        let classes = services::classes(&node, names)?
            .publisher_builder()
            .create()
            .map_err(|e| publisher_error(names, &names.classes, e))?;
        segmenter.warm()?;
        let manifest = segmenter.manifest();
        let table = ClassesMessage::of(
            &manifest.classes,
            &manifest.bundle.id,
            manifest.bundle.version,
        )
        .ok_or(ServeError::TooManyClasses(manifest.classes.len()))?;
        classes
            .send_copy(table)
            .map_err(|e| port_error(&names.classes, "publisher", e))?;
        let core = Core {
            bundle_id: fixed_str(&manifest.bundle.id),
            bundle_version: manifest.bundle.version,
            budget_ns: u64::try_from(config.budget.as_nanos()).unwrap_or(u64::MAX),
            segmenter,
            labels,
            labels_event,
            stats: ServeStats {
                stages: (0..stage::COUNT).map(|_| Histogram::new()).collect(),
                ..ServeStats::default()
            },
            last_sequence: None,
        };
        Ok(Self {
            node,
            scans,
            scans_event,
            classes,
            core,
            config,
        })
    }

    /// The counters and histograms so far.
    pub fn stats(&self) -> &ServeStats {
        &self.core.stats
    }

    /// Serves until a signal or the scan limit.
    pub fn run(&mut self) -> Result<StopReason, ServeError> {
        let Self {
            node,
            scans,
            scans_event,
            classes,
            core,
            config,
        } = self;
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| ServeError::Wait(format!("{e:?}")))?;
        let scan_guard = waitset
            .attach_deadline(&*scans_event, config.silence)
            .map_err(|e| ServeError::Wait(format!("{e:?}")))?;
        let tick = waitset
            .attach_interval(Duration::from_millis(500))
            .map_err(|e| ServeError::Wait(format!("{e:?}")))?;
        let mut stop = None;
        let mut silent = false;
        let on_event = |id: WaitSetAttachmentId<ipc::Service>| {
            if id.has_event_from(&scan_guard) {
                let mut woke = Instant::now();
                // Drain the wake-ups; the samples themselves are taken below.
                let _ = scans_event.try_wait(|_| {});
                silent = false;
                while let Ok(Some(sample)) = scans.receive() {
                    core.handle(&sample, woke);
                    drop(sample);
                    // A scan that arrived while this one was processed waits from now.
                    woke = Instant::now();
                    if config
                        .max_scans
                        .is_some_and(|m| core.stats.received + core.stats.dropped >= m)
                    {
                        stop = Some(StopReason::ScanLimit);
                        return CallbackProgression::Stop;
                    }
                }
            } else if id.has_missed_deadline(&scan_guard) {
                if !silent {
                    silent = true;
                    core.stats.silences += 1;
                    log::warn!(
                        "no scan on `{}` for {:?}: cleaning up dead nodes",
                        config.names.scans,
                        config.silence
                    );
                }
                let _ = node.try_cleanup_dead_nodes();
            } else if id.has_event_from(&tick) {
                // Late joiners of `classes` get the table on the next connection update.
                let _ = classes.update_connections();
            }
            CallbackProgression::Continue
        };
        let result = waitset
            .wait_and_process(on_event)
            .map_err(|e| ServeError::Wait(format!("{e:?}")))?;
        Ok(stop.unwrap_or(match result {
            WaitSetRunResult::StopRequest => StopReason::ScanLimit,
            _ => StopReason::Signal,
        }))
    }
}

impl Core {
    /// The hot path: one scan to one labels message.
    fn handle(&mut self, sample: &Sample<ipc::Service, [Point], ScanHeader>, woke: Instant) {
        let start = Instant::now();
        let receive = start - woke;
        let header = *sample.user_header();
        let points = sample.payload();
        let n = points.len();
        self.stats.received += 1;
        let dropped = match self.last_sequence {
            Some(last) if header.sequence > last => header.sequence - last - 1,
            _ => 0,
        };
        self.last_sequence = Some(header.sequence);
        self.stats.dropped += dropped;
        let age_ns = now_ns().saturating_sub(header.timestamp_ns);
        let (mut error, count) = if header.point_count as usize != n {
            (errors::COUNT_MISMATCH, n)
        } else if n > self.segmenter.max_points() {
            (errors::TOO_MANY_POINTS, 0)
        } else {
            (errors::NONE, n)
        };
        let Ok(mut out) = self.labels.loan_slice(count) else {
            self.stats.send_failures += 1;
            return;
        };
        let mut times = Default::default();
        if error == errors::NONE {
            match self.segmenter.process(points, out.payload_mut()) {
                Ok(outcome) => {
                    times = outcome.times;
                    if n > 0 && outcome.projection.visible == 0 {
                        error = errors::NO_VALID_POINTS;
                    }
                }
                Err(_) => error = errors::INFERENCE,
            }
        }
        let mut bits = 0;
        if error != errors::NONE {
            out.payload_mut().fill(self.segmenter.ignore());
            self.stats.errors += 1;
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
        let ns = |d: Duration| u32::try_from(d.as_nanos()).unwrap_or(u32::MAX);
        let mut stage_ns = [0u32; stage::COUNT];
        stage_ns[stage::RECEIVE] = ns(receive);
        stage_ns[stage::PROJECT] = ns(times.project);
        stage_ns[stage::BACKBONE] = ns(times.backbone);
        stage_ns[stage::HEAD] = ns(times.head);
        stage_ns[stage::ARGMAX] = ns(times.argmax);
        stage_ns[stage::POINTS] = ns(times.points);
        stage_ns[stage::TOTAL] = ns(total);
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
        self.stats.published += 1;
        self.stats.publish.record(publish);
        for (h, &v) in self.stats.stages.iter_mut().zip(&stage_ns) {
            h.record(Duration::from_nanos(u64::from(v)));
        }
        self.stats.age.record(Duration::from_nanos(age_ns));
    }
}
