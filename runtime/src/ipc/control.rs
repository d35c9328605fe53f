//! The `P/control` request-response service: load a bundle, roll back, ask for status.
//!
//! | service            | pattern          | request            | response            |
//! |--------------------|------------------|--------------------|---------------------|
//! | `P/control`        | request-response | [`ControlRequest`] | [`ControlResponse`] |
//! | `P/control/event`  | event            | —                  | —                   |
//!
//! A client sends one request, then `notify()`s `P/control/event` so that the runtime wakes;
//! the runtime answers each request exactly once. `load` and `rollback` are answered when the
//! new model serves (or with the reason it does not); `status` at once. Both structs are
//! `#[repr(C)]`, fixed-size, and name their iceoryx2 types `lidarseg::ControlRequest` and
//! `lidarseg::ControlResponse`.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;

use super::services::{self, IpcError, ServiceNames, port_error};
use super::wire::{ClassesMessage, fixed_str, read_fixed_str};
use crate::stats::Histogram;

/// Codes of [`ControlRequest::command`].
pub mod command {
    /// Report the served bundle, class table, counters and latency.
    pub const STATUS: u32 = 0;
    /// Load the bundle at [`ControlRequest::path`](super::ControlRequest::path), relative to
    /// the runtime's bundle root.
    pub const LOAD: u32 = 1;
    /// Go back to the bundle served before the last swap.
    pub const ROLLBACK: u32 = 2;
}

/// Codes of [`ControlResponse::answer`].
pub mod answer {
    /// Done: the requested model serves (or the status is attached).
    pub const OK: u32 = 0;
    /// Refused: `message` says why; the served model is unchanged.
    pub const REFUSED: u32 = 1;
    /// Another load or rollback is in progress; ask again when it is answered.
    pub const BUSY: u32 = 2;
    /// Not a known command, or a path that is not UTF-8.
    pub const BAD_REQUEST: u32 = 3;
}

/// Capacity of [`ControlRequest::path`] and [`ControlResponse::bundle_dir`].
pub const PATH_BYTES: usize = 256;
/// Capacity of [`ControlResponse::message`].
pub const MESSAGE_BYTES: usize = 512;
/// Capacity of [`ControlResponse::backbone_id`] (a sha256 in hex).
pub const BACKBONE_ID_BYTES: usize = 64;

/// One request on `P/control`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::ControlRequest")]
pub struct ControlRequest {
    /// A [`command`] code.
    pub command: u32,
    /// Zero.
    pub reserved: u32,
    /// For `load`: the bundle directory, relative to the bundle root (or absolute inside it),
    /// UTF-8, NUL-padded.
    pub path: [u8; PATH_BYTES],
}

impl ControlRequest {
    /// A `status` request.
    pub fn status() -> Self {
        Self::with(command::STATUS, "")
    }

    /// A `load` request for `path`; `None` when the path does not fit [`PATH_BYTES`].
    pub fn load(path: &str) -> Option<Self> {
        (path.len() <= PATH_BYTES).then(|| Self::with(command::LOAD, path))
    }

    /// A `rollback` request.
    pub fn rollback() -> Self {
        Self::with(command::ROLLBACK, "")
    }

    fn with(command: u32, path: &str) -> Self {
        Self {
            command,
            reserved: 0,
            path: fixed_str(path),
        }
    }
}

/// Percentiles of one latency histogram, in nanoseconds.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::LatencySummary")]
pub struct LatencySummary {
    /// Observations.
    pub count: u64,
    /// Median.
    pub p50_ns: u64,
    /// 90th percentile.
    pub p90_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// Largest.
    pub max_ns: u64,
}

impl LatencySummary {
    /// The summary of `h`.
    pub fn of(h: &Histogram) -> Self {
        let ns = |d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        Self {
            count: h.count(),
            p50_ns: ns(h.quantile(0.5)),
            p90_ns: ns(h.quantile(0.9)),
            p99_ns: ns(h.quantile(0.99)),
            max_ns: ns(h.max()),
        }
    }
}

/// The runtime's answer on `P/control`: the outcome, and the state after it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("lidarseg::ControlResponse")]
pub struct ControlResponse {
    /// An [`answer`] code.
    pub answer: u32,
    /// Swaps (loads and rollbacks) applied since the runtime started.
    pub swaps: u32,
    /// Why a request was refused, or what was done; UTF-8, NUL-padded.
    pub message: [u8; MESSAGE_BYTES],
    /// Directory of the bundle served now; UTF-8, NUL-padded.
    pub bundle_dir: [u8; PATH_BYTES],
    /// sha256 of the backbone served now.
    pub backbone_id: [u8; BACKBONE_ID_BYTES],
    /// Scans taken from `P/scans`.
    pub received: u64,
    /// Labels messages published.
    pub published: u64,
    /// Scans overwritten before they were processed.
    pub dropped: u64,
    /// Scans answered with an error flag.
    pub errors: u64,
    /// Labels published after the budget.
    pub late: u64,
    /// Processing time per scan (receive to publish).
    pub total: LatencySummary,
    /// Scan age at publication (labels handed over minus the scan's timestamp).
    pub end_to_end: LatencySummary,
    /// Verifying, building and warming the model of the last swap, nanoseconds (0 before any).
    pub last_load_ns: u64,
    /// The class table served now, with the bundle id and version.
    pub classes: ClassesMessage,
}

impl Default for ControlResponse {
    fn default() -> Self {
        Self {
            answer: answer::OK,
            swaps: 0,
            message: [0; MESSAGE_BYTES],
            bundle_dir: [0; PATH_BYTES],
            backbone_id: [0; BACKBONE_ID_BYTES],
            received: 0,
            published: 0,
            dropped: 0,
            errors: 0,
            late: 0,
            total: LatencySummary::default(),
            end_to_end: LatencySummary::default(),
            last_load_ns: 0,
            classes: ClassesMessage::default(),
        }
    }
}

impl ControlResponse {
    /// Whether the request was carried out.
    pub fn is_ok(&self) -> bool {
        self.answer == answer::OK
    }

    /// The message text.
    pub fn message(&self) -> String {
        read_fixed_str(&self.message)
    }

    /// The served bundle's id.
    pub fn bundle_id(&self) -> String {
        read_fixed_str(&self.classes.bundle_id)
    }

    /// The served bundle's directory.
    pub fn bundle_dir(&self) -> String {
        read_fixed_str(&self.bundle_dir)
    }

    /// The served backbone's id.
    pub fn backbone_id(&self) -> String {
        read_fixed_str(&self.backbone_id)
    }
}

/// Why a control request got no answer.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// The client's ports could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// No runtime serves the prefix.
    #[error("no runtime answers on `{service}`: is `lidarseg serve` running with this prefix?")]
    NoRuntime {
        /// The control service.
        service: String,
    },
    /// iceoryx2 refused to send the request or deliver the answer.
    #[error("{what} on `{service}`: {reason}")]
    Transfer {
        /// The control service.
        service: String,
        /// Which operation.
        what: &'static str,
        /// iceoryx2's reason.
        reason: String,
    },
    /// The runtime did not answer in time.
    #[error("no answer on `{service}` within {after:?}")]
    Timeout {
        /// The control service.
        service: String,
        /// How long the client waited.
        after: Duration,
    },
    /// The path does not fit the request.
    #[error("bundle path `{path}` is longer than {PATH_BYTES} bytes")]
    PathTooLong {
        /// The path.
        path: String,
    },
}

/// The client side of `P/control`, for `lidarseg status`, `lidarseg-export deploy` and tests.
pub struct ControlClient {
    _node: Node<ipc::Service>,
    client: Client<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    notifier: Notifier<ipc::Service>,
    service: String,
}

impl ControlClient {
    /// A client of the runtime under `names`, its node named `node_name`.
    pub fn new(names: &ServiceNames, node_name: &str) -> Result<Self, ControlError> {
        let node = services::node(node_name)?;
        let client = services::control(&node, names)?
            .client_builder()
            .create()
            .map_err(|e| port_error(&names.control, "client", e))?;
        let notifier = services::event(&node, &names.control_event)?
            .notifier_builder()
            .create()
            .map_err(|e| port_error(&names.control_event, "notifier", e))?;
        Ok(Self {
            _node: node,
            client,
            notifier,
            service: names.control.clone(),
        })
    }

    /// Sends `request` and waits up to `timeout` for the answer.
    pub fn request(
        &self,
        request: ControlRequest,
        timeout: Duration,
    ) -> Result<ControlResponse, ControlError> {
        let transfer = |what: &'static str, e: &dyn std::fmt::Debug| ControlError::Transfer {
            service: self.service.clone(),
            what,
            reason: format!("{e:?}"),
        };
        let pending = self
            .client
            .send_copy(request)
            .map_err(|e| transfer("sending the request", &e))?;
        if pending.number_of_server_connections() == 0 {
            return Err(ControlError::NoRuntime {
                service: self.service.clone(),
            });
        }
        self.notifier
            .notify()
            .map_err(|e| transfer("waking the runtime", &e))?;
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(response) = pending
                .receive()
                .map_err(|e| transfer("receiving the answer", &e))?
            {
                return Ok(*response.payload());
            }
            if !pending.is_connected() {
                return Err(ControlError::NoRuntime {
                    service: self.service.clone(),
                });
            }
            if Instant::now() >= deadline {
                return Err(ControlError::Timeout {
                    service: self.service.clone(),
                    after: timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Asks the runtime to load the bundle at `path` (relative to its bundle root).
    pub fn load(&self, path: &str, timeout: Duration) -> Result<ControlResponse, ControlError> {
        let request = ControlRequest::load(path).ok_or_else(|| ControlError::PathTooLong {
            path: path.to_string(),
        })?;
        self.request(request, timeout)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, size_of};

    #[test]
    fn layouts_are_fixed() {
        assert_eq!(size_of::<ControlRequest>(), 8 + PATH_BYTES);
        assert_eq!(size_of::<LatencySummary>(), 40);
        assert_eq!(align_of::<ControlResponse>(), 8);
        assert_eq!(
            size_of::<ControlResponse>(),
            8 + MESSAGE_BYTES
                + PATH_BYTES
                + BACKBONE_ID_BYTES
                + 5 * 8
                + 2 * 40
                + 8
                + size_of::<ClassesMessage>()
        );
    }

    #[test]
    fn requests_carry_their_path_or_refuse_long_ones() {
        let r = ControlRequest::load("tuned-v2").unwrap();
        assert_eq!(r.command, command::LOAD);
        assert_eq!(read_fixed_str(&r.path), "tuned-v2");
        assert!(ControlRequest::load(&"x".repeat(PATH_BYTES + 1)).is_none());
        assert_eq!(ControlRequest::rollback().command, command::ROLLBACK);
    }
}
