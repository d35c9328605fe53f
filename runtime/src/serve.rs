//! The serving loop: scans in on `P/scans`, labels out on `P/labels`, the class table on
//! `P/classes`, requests on `P/control` (see [`crate::ipc::wire`], [`crate::ipc::control`]).
//!
//! Hot-path contract: only the handling of one scan (receive -> publish) is time-critical. It
//! allocates nothing in our code, takes no lock, does no blocking I/O and logs nothing; it
//! updates counters and histograms that were sized at start. Everything else — opening
//! services, warming the networks, answering control requests, swapping in a model the
//! [loader](crate::swap::loader) made ready, housekeeping on the interval tick, the end-of-run
//! report — is set-up and tear-down around it, and happens between two scans.
//!
//! Bounded latency: the `scans` service keeps one sample per subscriber and overwrites it
//! when a newer scan arrives unprocessed, so the runtime always works on the newest scan;
//! the overwritten ones are counted from the gaps in `sequence` and reported in the next
//! labels message. Every scan received ends as labels (possibly flagged late or error) or as
//! a counted drop.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::server::Server as ControlServer;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::waitset::WaitSetRunResult;

use crate::engine::segmenter::{SegmentError, Segmenter};
use crate::ipc::control::{ControlRequest, ControlResponse, LatencySummary, answer, command};
use crate::ipc::services::{self, IpcError, ServiceNames, now_ns, port_error};
use crate::ipc::wire::{
    ClassesMessage, LabelsHeader, ScanHeader, errors, fixed_str, flags, read_fixed_str, stage,
};
use crate::point::Point;
use crate::stats::Histogram;
use crate::swap::loader::{Loader, LoaderSettings, Outcome};
use crate::swap::{Model, SwapError};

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
    /// The directory of the bundle served first (reported by `status`).
    pub bundle_dir: PathBuf,
    /// How `load` builds new models; `None` refuses every `load` (no bundle root).
    pub loader: Option<LoaderSettings>,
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
    /// The loader thread could not be started.
    #[error("starting the loader: {0}")]
    Loader(#[from] SwapError),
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
    /// Scan timestamp to labels handed over (the sender's and the runtime's clocks).
    pub end_to_end: Histogram,
    /// Models swapped in (loads and rollbacks).
    pub swaps: u32,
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

type ControlRequestIn = ActiveRequest<ipc::Service, ControlRequest, (), ControlResponse, ()>;

/// The `control` side of the server: requests, the loader, the swap in progress.
struct Control {
    server: ControlServer<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    loader: Option<Loader>,
    /// The `load` or `rollback` request waiting for the loader's outcome.
    pending: Option<ControlRequestIn>,
    /// The served bundle's directory.
    dir: PathBuf,
    /// Verifying, building and warming the model of the last swap.
    last_load: Duration,
}

/// A runtime serving one bundle under one prefix.
pub struct Server {
    node: Node<ipc::Service>,
    scans: Subscriber<ipc::Service, [Point], ScanHeader>,
    scans_event: Listener<ipc::Service>,
    classes: Publisher<ipc::Service, ClassesMessage, ()>,
    control_event: Listener<ipc::Service>,
    core: Core,
    control: Control,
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
    /// Opens the services under `config.names`, warms `segmenter`, publishes its class
    /// table and starts the loader. Refused when another runtime serves the same prefix.
    pub fn new(mut segmenter: Segmenter, mut config: ServeConfig) -> Result<Self, ServeError> {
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
        let control = services::control(&node, names)?
            .server_builder()
            .create()
            .map_err(|e| port_error(&names.control, "server", e))?;
        let control_event = services::event(&node, &names.control_event)?
            .listener_builder()
            .create()
            .map_err(|e| port_error(&names.control_event, "listener", e))?;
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
        let loader = match config.loader.take() {
            Some(settings) => {
                let wake_name = names.control_event.clone();
                let pid = std::process::id();
                Some(Loader::spawn(settings, &segmenter, move || {
                    let notifier =
                        services::node(&format!("lidarseg-loader-{pid}")).and_then(|node| {
                            let n = services::event(&node, &wake_name)?
                                .notifier_builder()
                                .create()
                                .map_err(|e| port_error(&wake_name, "notifier", e))?;
                            Ok((node, n))
                        });
                    if let Err(e) = &notifier {
                        log::error!(
                            "the loader cannot wake the serving thread: {e}; swaps wait for the next tick"
                        );
                    }
                    move || {
                        if let Ok((_, n)) = &notifier {
                            let _ = n.notify();
                        }
                    }
                })?)
            }
            None => None,
        };
        let control = Control {
            server: control,
            loader,
            pending: None,
            dir: config.bundle_dir.clone(),
            last_load: Duration::ZERO,
        };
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
            control_event,
            core,
            control,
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
            control_event,
            core,
            control,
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
        let control_guard = waitset
            .attach_notification(&*control_event)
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
            } else if id.has_event_from(&control_guard) {
                let _ = control_event.try_wait(|_| {});
                control.poll(core, classes);
            } else if id.has_event_from(&tick) {
                // Late joiners of `classes` get the table on the next connection update.
                let _ = classes.update_connections();
                // A swap whose wake-up was lost is still picked up.
                control.poll(core, classes);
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

impl Control {
    /// Between two scans: applies a ready model, then answers waiting requests.
    fn poll(&mut self, core: &mut Core, classes: &Publisher<ipc::Service, ClassesMessage, ()>) {
        if let Some(outcome) = self.loader.as_ref().and_then(Loader::try_outcome) {
            let (code, message) = self.finish(outcome, core, classes);
            if let Some(request) = self.pending.take() {
                let _ = request.send_copy(self.response(core, code, &message));
            }
        }
        while let Ok(Some(request)) = self.server.receive() {
            self.handle(request, core);
        }
    }

    /// Answers or starts one request.
    fn handle(&mut self, request: ControlRequestIn, core: &Core) {
        let payload = *request.payload();
        let start = |loader: &Loader| match payload.command {
            command::LOAD => loader.load(std::path::Path::new(&read_fixed_str(&payload.path))),
            _ => loader.rollback(),
        };
        let (code, message) = match payload.command {
            command::STATUS => (answer::OK, String::new()),
            command::LOAD | command::ROLLBACK => match (&self.loader, &self.pending) {
                (None, _) => (
                    answer::REFUSED,
                    "live swap is off: the runtime has no bundle root (`bundle_root` in its config)".to_string(),
                ),
                (Some(_), Some(_)) => (
                    answer::BUSY,
                    "another load or rollback is in progress".to_string(),
                ),
                (Some(loader), None) => match start(loader) {
                    Ok(()) => {
                        self.pending = Some(request);
                        return;
                    }
                    Err(e) => (answer::REFUSED, e.to_string()),
                },
            },
            other => (answer::BAD_REQUEST, format!("unknown command {other}")),
        };
        let _ = request.send_copy(self.response(core, code, &message));
    }

    /// Applies a loader outcome; returns the answer for the request that asked for it.
    fn finish(
        &mut self,
        outcome: Outcome,
        core: &mut Core,
        classes: &Publisher<ipc::Service, ClassesMessage, ()>,
    ) -> (u32, String) {
        let ready = match outcome {
            Ok(ready) => ready,
            Err(e) => return (answer::REFUSED, e.to_string()),
        };
        let kind = match (&ready.model, ready.rollback) {
            (_, true) => "rolled back to",
            (Model::Full(_), false) => "loaded",
            (Model::Head(_), false) => "swapped in the head of",
        };
        let replaced = ready.model.apply(&mut core.segmenter);
        let manifest = core.segmenter.manifest();
        core.bundle_id = fixed_str(&manifest.bundle.id);
        core.bundle_version = manifest.bundle.version;
        core.stats.swaps += 1;
        if let Some(table) = ClassesMessage::of(
            &manifest.classes,
            &manifest.bundle.id,
            manifest.bundle.version,
        ) {
            let _ = classes.send_copy(table);
        }
        let message = format!(
            "{kind} `{}` version {} ({} classes) from {}; built in {:.0} ms",
            manifest.bundle.id,
            manifest.bundle.version,
            manifest.classes.len(),
            ready.dir.display(),
            ready.took.as_secs_f64() * 1e3
        );
        log::info!("{message}");
        let old_dir = std::mem::replace(&mut self.dir, ready.dir);
        self.last_load = ready.took;
        if let Some(loader) = &self.loader {
            let _ = loader.retire(replaced, old_dir);
        }
        (answer::OK, message)
    }

    /// The answer `code` with `message` and the current state.
    fn response(&self, core: &Core, code: u32, message: &str) -> ControlResponse {
        let manifest = core.segmenter.manifest();
        let s = &core.stats;
        ControlResponse {
            answer: code,
            swaps: s.swaps,
            message: fixed_str(message),
            bundle_dir: fixed_str(&self.dir.to_string_lossy()),
            backbone_id: fixed_str(&manifest.bundle.backbone_id),
            received: s.received,
            published: s.published,
            dropped: s.dropped,
            errors: s.errors,
            late: s.late,
            total: LatencySummary::of(&s.stages[stage::TOTAL]),
            end_to_end: LatencySummary::of(&s.end_to_end),
            last_load_ns: u64::try_from(self.last_load.as_nanos()).unwrap_or(u64::MAX),
            classes: ClassesMessage::of(
                &manifest.classes,
                &manifest.bundle.id,
                manifest.bundle.version,
            )
            .unwrap_or_default(),
        }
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
        self.stats.end_to_end.record(Duration::from_nanos(
            now_ns().saturating_sub(header.timestamp_ns),
        ));
        self.stats.published += 1;
        self.stats.publish.record(publish);
        for (h, &v) in self.stats.stages.iter_mut().zip(&stage_ns) {
            h.record(Duration::from_nanos(u64::from(v)));
        }
        self.stats.age.record(Duration::from_nanos(age_ns));
    }
}
