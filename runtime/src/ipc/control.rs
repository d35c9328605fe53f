//! The client side of the `P/control` request-response service: load a bundle, roll back,
//! ask for status. The request and response types are wire types
//! ([`ControlRequest`], [`ControlResponse`] in [`super::wire`]).
//!
//! A client sends one request, then `notify()`s `P/control/event` so that the runtime wakes;
//! the runtime answers each request exactly once. `load` and `rollback` are answered when the
//! new model serves (or with the reason it does not); `status` at once.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;

use super::services::{self, IpcError, ServiceNames, port_error};
use super::wire::{ControlRequest, ControlResponse, PATH_BYTES};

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
