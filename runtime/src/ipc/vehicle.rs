//! The vehicle side of the services, in Rust: a [`ScanSender`] that loans, fills and sends
//! scans and wakes the runtime, and a [`LabelsReceiver`] that waits for labels. `replay`,
//! the tests and any Rust client use these; clients in other languages follow
//! [`super::wire`].

use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use crate::scan::point::Point;

use super::services::{self, IpcError, ServiceNames, now_ns, port_error};
use super::wire::{ClassesMessage, LabelsHeader, ScanHeader};

/// How often [`LabelsReceiver::wait_for_classes`] looks for the class table.
const CLASSES_POLL: Duration = Duration::from_millis(20);

/// Why a scan could not be sent or labels not received.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    /// Setting up failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The scan has more points than the sender was sized for.
    #[error("scan of {points} points exceeds the sender's maximum of {max}")]
    TooManyPoints {
        /// Points in the scan.
        points: usize,
        /// The maximum the sender was created with.
        max: usize,
    },
    /// iceoryx2 refused a loan, send, receive or wait.
    #[error("{what}: {reason}")]
    Transfer {
        /// Which operation.
        what: &'static str,
        /// iceoryx2's reason.
        reason: String,
    },
}

fn transfer(what: &'static str) -> impl FnOnce(String) -> VehicleError {
    move |reason| VehicleError::Transfer { what, reason }
}

/// Publishes scans on `P/scans` and wakes the runtime on `P/scans/event`.
pub struct ScanSender {
    _node: Node<ipc::Service>,
    publisher: Publisher<ipc::Service, [Point], ScanHeader>,
    notifier: Notifier<ipc::Service>,
    max_points: usize,
    sequence: u64,
}

impl ScanSender {
    /// A sender of scans of at most `max_points` points under `names`, its node named
    /// `node_name`; the first scan gets sequence `first_sequence`.
    pub fn new(
        names: &ServiceNames,
        node_name: &str,
        max_points: usize,
        first_sequence: u64,
    ) -> Result<Self, VehicleError> {
        let node = services::node(node_name)?;
        let publisher = services::scans(&node, names)?
            .publisher_builder()
            .initial_max_slice_len(max_points.max(1))
            .create()
            .map_err(|e| port_error(&names.scans, "publisher", e))?;
        let notifier = services::event(&node, &names.scans_event)?
            .notifier_builder()
            .create()
            .map_err(|e| port_error(&names.scans_event, "notifier", e))?;
        Ok(Self {
            _node: node,
            publisher,
            notifier,
            max_points,
            sequence: first_sequence,
        })
    }

    /// Sends `points` with the current time as timestamp; returns the scan's header.
    pub fn send(&mut self, points: &[Point], sensor_id: u32) -> Result<ScanHeader, VehicleError> {
        let header = ScanHeader {
            sequence: self.sequence,
            timestamp_ns: now_ns(),
            point_count: u32::try_from(points.len()).unwrap_or(u32::MAX),
            sensor_id,
        };
        self.send_with_header(points, header)?;
        Ok(header)
    }

    /// Sends `points` under an arbitrary `header` (which may disagree with the payload, to
    /// test the runtime's checks); the next [`send`](Self::send) continues after its sequence.
    pub fn send_with_header(
        &mut self,
        points: &[Point],
        header: ScanHeader,
    ) -> Result<(), VehicleError> {
        if points.len() > self.max_points {
            return Err(VehicleError::TooManyPoints {
                points: points.len(),
                max: self.max_points,
            });
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(points.len())
            .map_err(|e| transfer("loaning a scan")(format!("{e:?}")))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(points);
        sample
            .send()
            .map_err(|e| transfer("sending a scan")(format!("{e:?}")))?;
        self.sequence = header.sequence.saturating_add(1);
        self.notifier
            .notify()
            .map_err(|e| transfer("notifying the runtime")(format!("{e:?}")))?;
        Ok(())
    }
}

/// Receives labels from `P/labels` (and the class table from `P/classes`).
pub struct LabelsReceiver {
    _node: Node<ipc::Service>,
    subscriber: Subscriber<ipc::Service, [u8], LabelsHeader>,
    listener: Listener<ipc::Service>,
    classes: Subscriber<ipc::Service, ClassesMessage, ()>,
}

/// One received labels message.
pub type LabelsSample = Sample<ipc::Service, [u8], LabelsHeader>;

impl LabelsReceiver {
    /// A receiver under `names`, its node named `node_name`.
    pub fn new(names: &ServiceNames, node_name: &str) -> Result<Self, VehicleError> {
        let node = services::node(node_name)?;
        let subscriber = services::labels(&node, names)?
            .subscriber_builder()
            .buffer_size(2)
            .create()
            .map_err(|e| port_error(&names.labels, "subscriber", e))?;
        let listener = services::event(&node, &names.labels_event)?
            .listener_builder()
            .create()
            .map_err(|e| port_error(&names.labels_event, "listener", e))?;
        let classes = services::classes(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| port_error(&names.classes, "subscriber", e))?;
        Ok(Self {
            _node: node,
            subscriber,
            listener,
            classes,
        })
    }

    /// The next labels message, waiting at most `timeout` for one.
    pub fn receive(&self, timeout: Duration) -> Result<Option<LabelsSample>, VehicleError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_receive()? {
                return Ok(Some(s));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // A wake-up may be left over from a sample already taken: wait again until the
            // deadline rather than report nothing early.
            self.listener
                .timed_wait(|_| {}, left)
                .map_err(|e| transfer("waiting for labels")(format!("{e:?}")))?;
        }
    }

    /// The next labels message if one is waiting.
    pub fn try_receive(&self) -> Result<Option<LabelsSample>, VehicleError> {
        self.subscriber
            .receive()
            .map_err(|e| transfer("receiving labels")(format!("{e:?}")))
    }

    /// The latest class table, if one has arrived.
    pub fn classes(&self) -> Result<Option<ClassesMessage>, VehicleError> {
        let mut latest = None;
        while let Some(s) = self
            .classes
            .receive()
            .map_err(|e| transfer("receiving classes")(format!("{e:?}")))?
        {
            latest = Some(*s.payload());
        }
        Ok(latest)
    }

    /// The latest class table, waiting up to `timeout` for one; `None` if none arrived. A
    /// receiver that joins after the runtime published its table gets it at the runtime's next
    /// connection update (its housekeeping tick, every 500 ms), not at once.
    pub fn wait_for_classes(
        &self,
        timeout: Duration,
    ) -> Result<Option<ClassesMessage>, VehicleError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(table) = self.classes()? {
                return Ok(Some(table));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(CLASSES_POLL);
        }
    }
}
