//! Control between two scans: `status`, `load` and `rollback` requests on `P/control`, and
//! the model the [loader](crate::swap::loader) made ready, applied and announced on
//! `P/classes`. Nothing here runs inside the hot path; it runs between every two scans, and
//! when the serving loop is woken by a control request or its interval tick.

use std::path::PathBuf;
use std::time::Duration;

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server as ControlServer;
use iceoryx2::prelude::*;

use super::hot_path::Core;
use crate::ipc::services::now_ns;
use crate::ipc::wire::{
    ClassesMessage, ControlRequest, ControlResponse, HealthMessage, LatencySummary, answer,
    command, fixed_str, stage,
};
use crate::swap::Model;
use crate::swap::loader::{Loader, Outcome};

pub(super) type ControlRequestIn =
    ActiveRequest<ipc::Service, ControlRequest, (), ControlResponse, ()>;

/// The `control` side of the server: requests, the loader, the swap in progress.
pub(super) struct Control {
    pub(super) server: ControlServer<ipc::Service, ControlRequest, (), ControlResponse, ()>,
    pub(super) loader: Option<Loader>,
    /// The `load` or `rollback` request waiting for the loader's outcome.
    pub(super) pending: Option<ControlRequestIn>,
    /// The served bundle's directory.
    pub(super) dir: PathBuf,
    /// Verifying, building and warming the model of the last swap.
    pub(super) last_load: Duration,
    /// When the served bundle was put in place, nanoseconds since the Unix epoch.
    pub(super) serving_since_ns: u64,
    /// The last health assessment.
    pub(super) health: HealthMessage,
}

impl Control {
    /// Between two scans: applies a ready model, then answers waiting requests.
    pub(super) fn poll(
        &mut self,
        core: &mut Core,
        classes: &Publisher<ipc::Service, ClassesMessage, ()>,
    ) {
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
        let start = |loader: &Loader, path: &str| match payload.command {
            command::LOAD => loader.load(std::path::Path::new(path)),
            _ => loader.rollback(),
        };
        let path = match (payload.command, payload.path()) {
            (command::LOAD, Err(e)) => {
                let message = format!("the load path is not UTF-8: {e}");
                let _ = request.send_copy(self.response(core, answer::BAD_REQUEST, &message));
                return;
            }
            (_, path) => path.unwrap_or_default(),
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
                (Some(loader), None) => match start(loader, path) {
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
        core.stats.swaps = core.stats.swaps.saturating_add(1);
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
        self.serving_since_ns = now_ns();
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
            send_failures: s.send_failures,
            out_of_order: s.out_of_order,
            publisher_changes: s.publisher_changes,
            total: LatencySummary::of(&s.stages[stage::TOTAL]),
            end_to_end: LatencySummary::of(&s.end_to_end),
            last_load_ns: u64::try_from(self.last_load.as_nanos()).unwrap_or(u64::MAX),
            classes: ClassesMessage::of(
                &manifest.classes,
                &manifest.bundle.id,
                manifest.bundle.version,
            )
            .unwrap_or_default(),
            health: self.health,
        }
    }
}
