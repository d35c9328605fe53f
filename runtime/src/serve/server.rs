//! The serving loop: scans in on `P/scans`, labels out on `P/labels`, the class table on
//! `P/classes`, requests on `P/control` (see [`crate::ipc::wire`], [`crate::ipc::control`]).
//!
//! Hot-path contract: only the handling of one scan (receive -> publish,
//! [`super::hot_path`]) is time-critical. Everything else — opening
//! services, warming the networks, answering control requests, swapping in a model the
//! [loader](crate::swap::loader) made ready, housekeeping on the interval tick, the end-of-run
//! report — is set-up and tear-down around it, and happens between two scans. On the tick
//! the runtime also assesses its health ([`super::health`]) and publishes it on `P/health`.
//!
//! Control is never starved: after every scan the loop looks (without blocking) for control
//! requests and a model the loader made ready, so that under any scan rate — even when a new
//! scan is always waiting — a request is answered within one scan's processing plus its own
//! work. An emergency rollback is possible exactly when the runtime is overloaded.
//!
//! Bounded latency: the `scans` service keeps one sample per subscriber and overwrites it
//! when a newer scan arrives unprocessed, so the runtime always works on the newest scan;
//! the overwritten ones are counted from the gaps in `sequence` and reported in the next
//! labels message. Every scan received ends as labels (possibly flagged late or error) or as
//! a counted drop.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::server::Server as ControlServer;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

use super::control::Control;
use super::health::{HealthConfig, HealthMonitor};
use super::hot_path::{Core, ServeStats};
use super::sequence::Sequences;
use crate::engine::segmenter::{SegmentError, Segmenter};
use crate::ipc::services::{self, IpcError, ServiceNames, now_ns, port_error};
use crate::ipc::wire::{
    ClassesMessage, ControlRequest, ControlResponse, HealthMessage, LabelsHeader, ScanHeader,
    fixed_str, stage,
};
use crate::scan::point::Point;
use crate::stats::Histogram;
use crate::swap::SwapError;
use crate::swap::loader::{Loader, LoaderSettings};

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
    /// How health is judged.
    pub health: HealthConfig,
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

/// Why [`Server::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT or SIGTERM.
    Signal,
    /// `max_scans` scans were accounted for.
    ScanLimit,
}

/// A runtime serving one bundle under one prefix.
pub struct Server {
    node: Node<ipc::Service>,
    scans: Subscriber<ipc::Service, [Point], ScanHeader>,
    scans_event: Listener<ipc::Service>,
    classes: Publisher<ipc::Service, ClassesMessage, ()>,
    health: Publisher<ipc::Service, HealthMessage, ()>,
    control_event: Listener<ipc::Service>,
    core: Core,
    control: Control,
    monitor: HealthMonitor,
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

/// The runtime's side of every service under one prefix, opened before anything is served.
struct Ports {
    node: Node<ipc::Service>,
    labels: Publisher<ipc::Service, [u8], LabelsHeader>,
    labels_event: Notifier<ipc::Service>,
    scans: Subscriber<ipc::Service, [Point], ScanHeader>,
    scans_event: Listener<ipc::Service>,
    classes: Publisher<ipc::Service, ClassesMessage, ()>,
    control: ControlServer<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    control_event: Listener<ipc::Service>,
    health: Publisher<ipc::Service, HealthMessage, ()>,
}

impl Ports {
    /// Opens the services of `names` with ports sized for scans of up to `max_points`.
    fn open(names: &ServiceNames, max_points: usize) -> Result<Self, IpcError> {
        let node = services::node(&format!("lidarseg-runtime-{}", std::process::id()))?;
        let labels = services::labels(&node, names)?
            .publisher_builder()
            .initial_max_slice_len(max_points)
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
        let health = services::health(&node, names)?
            .publisher_builder()
            .create()
            .map_err(|e| publisher_error(names, &names.health, e))?;
        Ok(Self {
            node,
            labels,
            labels_event,
            scans,
            scans_event,
            classes,
            control,
            control_event,
            health,
        })
    }
}

/// Starts the loader thread for `segmenter`'s successors; it wakes the serving thread on
/// `P/control/event` when a model is ready, through a node of its own.
fn spawn_loader(
    settings: LoaderSettings,
    segmenter: &Segmenter,
    names: &ServiceNames,
) -> Result<Loader, SwapError> {
    let wake_name = names.control_event.clone();
    let pid = std::process::id();
    Loader::spawn(settings, segmenter, move || {
        let notifier = services::node(&format!("lidarseg-loader-{pid}")).and_then(|node| {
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
    })
}

impl Server {
    /// Opens the services under `config.names`, warms `segmenter`, publishes its class
    /// table and starts the loader. Refused when another runtime serves the same prefix.
    pub fn new(mut segmenter: Segmenter, mut config: ServeConfig) -> Result<Self, ServeError> {
        let ports = Ports::open(&config.names, segmenter.max_points())?;
        segmenter.warm()?;
        let manifest = segmenter.manifest();
        let table = ClassesMessage::of(
            &manifest.classes,
            &manifest.bundle.id,
            manifest.bundle.version,
        )
        .ok_or(ServeError::TooManyClasses(manifest.classes.len()))?;
        ports
            .classes
            .send_copy(table)
            .map_err(|e| port_error(&config.names.classes, "publisher", e))?;
        let loader = match config.loader.take() {
            Some(settings) => Some(spawn_loader(settings, &segmenter, &config.names)?),
            None => None,
        };
        let control = Control {
            server: ports.control,
            loader,
            pending: None,
            dir: config.bundle_dir.clone(),
            last_load: Duration::ZERO,
            serving_since_ns: now_ns(),
            health: HealthMessage::default(),
        };
        let core = Core {
            bundle_id: fixed_str(&manifest.bundle.id),
            bundle_version: manifest.bundle.version,
            budget_ns: u64::try_from(config.budget.as_nanos()).unwrap_or(u64::MAX),
            segmenter,
            labels: ports.labels,
            labels_event: ports.labels_event,
            stats: ServeStats {
                stages: (0..stage::COUNT).map(|_| Histogram::new()).collect(),
                ..ServeStats::default()
            },
            sequences: Sequences::new(),
        };
        Ok(Self {
            node: ports.node,
            scans: ports.scans,
            scans_event: ports.scans_event,
            classes: ports.classes,
            health: ports.health,
            control_event: ports.control_event,
            core,
            control,
            monitor: HealthMonitor::new(config.health, config.silence, Instant::now()),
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
            health,
            control_event,
            core,
            control,
            monitor,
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
        let mut last_scan = None;
        let on_event = |id: WaitSetAttachmentId<ipc::Service>| {
            if id.has_event_from(&scan_guard) {
                let mut woke = Instant::now();
                // Drain the wake-ups; the samples themselves are taken below.
                let _ = scans_event.try_wait(|_| {});
                silent = false;
                while let Ok(Some(sample)) = scans.receive() {
                    core.handle(&sample, woke);
                    drop(sample);
                    last_scan = Some(woke);
                    // A scan that arrived while this one was processed waits from now,
                    // through the control work below.
                    woke = Instant::now();
                    // Between two scans: requests and ready models get their turn, and a
                    // SIGINT or SIGTERM stops the loop even when a new scan always waits.
                    control.poll(core, classes);
                    if node.wait(Duration::ZERO).is_err() {
                        stop = Some(StopReason::Signal);
                        return CallbackProgression::Stop;
                    }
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
                    core.stats.silences = core.stats.silences.saturating_add(1);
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
                let now = Instant::now();
                let assessment = monitor.assess(now, &core.stats, last_scan);
                control.health = assessment.message(
                    now,
                    now_ns(),
                    (core.bundle_id, core.bundle_version),
                    control.serving_since_ns,
                    config.silence,
                );
                let _ = health.send_copy(control.health);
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
