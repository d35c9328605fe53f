//! Opening the runtime's iceoryx2 services with the settings both sides must agree on
//! (see [`super::wire`] for the table of services). The runtime and the vehicle-side
//! programs (`replay`, the tests, a client in another language) all open them this way.

use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::Builder;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::static_config::publish_subscribe::StaticConfig as PubSubConfig;

use crate::scan::point::Point;

use super::wire::{
    ClassesMessage, ControlRequest, ControlResponse, HealthMessage, LabelsHeader, ScanHeader,
};

/// The `scans` service.
pub type ScanService = PortFactory<ipc::Service, [Point], ScanHeader>;
/// The `labels` service.
pub type LabelsService = PortFactory<ipc::Service, [u8], LabelsHeader>;
/// The `classes` service.
pub type ClassesService = PortFactory<ipc::Service, ClassesMessage, ()>;
/// The `health` service.
pub type HealthService = PortFactory<ipc::Service, HealthMessage, ()>;
/// The `control` service.
pub type ControlService = iceoryx2::service::port_factory::request_response::PortFactory<
    ipc::Service,
    ControlRequest,
    (),
    ControlResponse,
    (),
>;
/// An event service (`scans/event`, `labels/event`, `control/event`).
pub type EventService = EventFactory<ipc::Service>;
/// A publish-subscribe service builder.
type PubSubBuilder<P, H> = Builder<P, H, ipc::Service>;

/// Why a node, service or port could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The iceoryx2 node could not be created.
    #[error("cannot create the iceoryx2 node `{name}`: {reason}")]
    Node {
        /// The node name.
        name: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// A service could not be opened or created, e.g. because another program opened it
    /// with incompatible types or settings.
    #[error("cannot open service `{service}`: {reason}")]
    Service {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// A port could not be created.
    #[error("cannot create a {port} on `{service}`: {reason}")]
    Port {
        /// The service name.
        service: String,
        /// `publisher`, `subscriber`, `notifier`, `listener`, `client` or `server`.
        port: &'static str,
        /// iceoryx2's reason.
        reason: String,
    },
    /// A service exists with other settings than the ones every side opens it with, e.g. a
    /// `scans` that another program created for more than one publisher.
    #[error(
        "service `{service}` exists with {setting} = {found}, but lidarseg opens it with {expected}; stop the program that created it"
    )]
    Settings {
        /// The service name.
        service: String,
        /// The setting that differs.
        setting: &'static str,
        /// The value lidarseg uses (1 = on for flags).
        expected: usize,
        /// The value the service has.
        found: usize,
    },
    /// Another runtime already publishes labels under this prefix.
    #[error(
        "another runtime already serves prefix `{prefix}` (its `{service}` publisher exists); stop it or choose another prefix"
    )]
    AlreadyServed {
        /// The prefix.
        prefix: String,
        /// The labels service name.
        service: String,
    },
}

/// An [`IpcError::Port`] for `port` on `service`, with iceoryx2's error `e`.
pub fn port_error(service: &str, port: &'static str, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Port {
        service: service.to_string(),
        port,
        reason: format!("{e:?}"),
    }
}

/// The service names under one prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// The prefix itself.
    pub prefix: String,
    /// `prefix/scans`.
    pub scans: String,
    /// `prefix/scans/event`.
    pub scans_event: String,
    /// `prefix/labels`.
    pub labels: String,
    /// `prefix/labels/event`.
    pub labels_event: String,
    /// `prefix/classes`.
    pub classes: String,
    /// `prefix/control`.
    pub control: String,
    /// `prefix/control/event`.
    pub control_event: String,
    /// `prefix/health`.
    pub health: String,
}

impl ServiceNames {
    /// The names under `prefix`.
    pub fn new(prefix: &str) -> Self {
        Self {
            prefix: prefix.to_string(),
            scans: format!("{prefix}/scans"),
            scans_event: format!("{prefix}/scans/event"),
            labels: format!("{prefix}/labels"),
            labels_event: format!("{prefix}/labels/event"),
            classes: format!("{prefix}/classes"),
            control: format!("{prefix}/control"),
            control_event: format!("{prefix}/control/event"),
            health: format!("{prefix}/health"),
        }
    }
}

/// Creates an iceoryx2 node named `name`.
pub fn node(name: &str) -> Result<Node<ipc::Service>, IpcError> {
    let node_error = |reason: String| IpcError::Node {
        name: name.to_string(),
        reason,
    };
    let node_name: NodeName = name.try_into().map_err(|e| node_error(format!("{e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .create::<ipc::Service>()
        .map_err(|e| node_error(format!("{e:?}")))
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    name.try_into().map_err(|e| IpcError::Service {
        service: name.to_string(),
        reason: format!("invalid name: {e:?}"),
    })
}

fn service_error(name: &str) -> impl FnOnce(String) -> IpcError + '_ {
    move |reason| IpcError::Service {
        service: name.to_string(),
        reason,
    }
}

/// The settings of one publish-subscribe service that every side must open it with. A
/// service another program created with other values is refused with the setting named
/// (iceoryx2 itself accepts an existing service whose limits are only larger).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct PubSubSettings {
    max_publishers: usize,
    max_subscribers: usize,
    subscriber_max_buffer_size: usize,
    history_size: usize,
}

/// `scans`: one publisher (the vehicle), newest sample only, overwritten when not taken.
const SCANS: PubSubSettings = PubSubSettings {
    max_publishers: 1,
    max_subscribers: 4,
    subscriber_max_buffer_size: 1,
    history_size: 0,
};

/// `labels`: one publisher (the runtime), newest samples only for each subscriber.
const LABELS: PubSubSettings = PubSubSettings {
    max_publishers: 1,
    max_subscribers: 8,
    subscriber_max_buffer_size: 2,
    history_size: 0,
};

/// `classes`: the served class table, kept (history 1) for late joiners.
const CLASSES: PubSubSettings = PubSubSettings {
    max_publishers: 1,
    max_subscribers: 8,
    subscriber_max_buffer_size: 1,
    history_size: 1,
};

/// `health`: the last assessment (history 1) for late joiners.
const HEALTH: PubSubSettings = PubSubSettings {
    max_publishers: 1,
    max_subscribers: 8,
    subscriber_max_buffer_size: 1,
    history_size: 1,
};

impl PubSubSettings {
    /// Whether `found` (the opened service's settings) are these, with safe overflow on;
    /// the first that differs is named.
    fn check(&self, service: &str, found: &PubSubConfig) -> Result<(), IpcError> {
        let settings = [
            (
                "max_publishers",
                self.max_publishers,
                found.max_publishers(),
            ),
            (
                "max_subscribers",
                self.max_subscribers,
                found.max_subscribers(),
            ),
            (
                "subscriber_max_buffer_size",
                self.subscriber_max_buffer_size,
                found.subscriber_max_buffer_size(),
            ),
            ("history_size", self.history_size, found.history_size()),
            (
                "enable_safe_overflow",
                1,
                usize::from(found.has_safe_overflow()),
            ),
        ];
        match settings.into_iter().find(|(_, want, got)| want != got) {
            None => Ok(()),
            Some((setting, expected, found)) => Err(IpcError::Settings {
                service: service.to_string(),
                setting,
                expected,
                found,
            }),
        }
    }

    /// `builder` with these settings and safe overflow.
    fn apply<P, H>(&self, builder: PubSubBuilder<P, H>) -> PubSubBuilder<P, H>
    where
        P: std::fmt::Debug + IceoryxSend + ?Sized,
        H: std::fmt::Debug + ZeroCopySend,
    {
        builder
            .max_publishers(self.max_publishers)
            .max_subscribers(self.max_subscribers)
            .subscriber_max_buffer_size(self.subscriber_max_buffer_size)
            .history_size(self.history_size)
            .enable_safe_overflow(true)
    }
}

/// `scans`: one publisher (the vehicle), newest sample only, overwritten when not taken.
pub fn scans(node: &Node<ipc::Service>, names: &ServiceNames) -> Result<ScanService, IpcError> {
    let name = &names.scans;
    let builder = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<[Point]>()
        .user_header::<ScanHeader>();
    let service = SCANS
        .apply(builder)
        .open_or_create()
        .map_err(|e| service_error(name)(format!("{e:?}")))?;
    SCANS.check(name, service.static_config())?;
    Ok(service)
}

/// `labels`: one publisher (the runtime), newest samples only for each subscriber.
pub fn labels(node: &Node<ipc::Service>, names: &ServiceNames) -> Result<LabelsService, IpcError> {
    let name = &names.labels;
    let builder = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<LabelsHeader>();
    let service = LABELS
        .apply(builder)
        .open_or_create()
        .map_err(|e| service_error(name)(format!("{e:?}")))?;
    LABELS.check(name, service.static_config())?;
    Ok(service)
}

/// `classes`: the served class table, kept (history 1) for late joiners.
pub fn classes(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<ClassesService, IpcError> {
    let name = &names.classes;
    let builder = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<ClassesMessage>();
    let service = CLASSES
        .apply(builder)
        .open_or_create()
        .map_err(|e| service_error(name)(format!("{e:?}")))?;
    CLASSES.check(name, service.static_config())?;
    Ok(service)
}

/// `health`: the runtime's last health assessment, kept (history 1) for late joiners.
pub fn health(node: &Node<ipc::Service>, names: &ServiceNames) -> Result<HealthService, IpcError> {
    let name = &names.health;
    let builder = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<HealthMessage>();
    let service = HEALTH
        .apply(builder)
        .open_or_create()
        .map_err(|e| service_error(name)(format!("{e:?}")))?;
    HEALTH.check(name, service.static_config())?;
    Ok(service)
}

/// `control`: one server (the runtime), a few clients, each with one request in flight.
pub fn control(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<ControlService, IpcError> {
    node.service_builder(&service_name(&names.control)?)
        .request_response::<ControlRequest, ControlResponse>()
        .max_servers(1)
        .max_clients(8)
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2)
        .open_or_create()
        .map_err(|e| service_error(&names.control)(format!("{e:?}")))
}

/// An event service used to wake the other side after a send.
pub fn event(node: &Node<ipc::Service>, name: &str) -> Result<EventService, IpcError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(8)
        .max_listeners(8)
        .open_or_create()
        .map_err(|e| service_error(name)(format!("{e:?}")))
}

/// Nanoseconds since the Unix epoch, the clock of `timestamp_ns` fields.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}
