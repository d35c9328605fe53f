//! [`Loader`]: the thread that turns a bundle path into a [`Model`] ready to serve.
//!
//! Each load runs on a short-lived build thread at nice 19 (verify, build the tract plans,
//! warm them), so that it takes only CPU time serving leaves over; the loader thread itself
//! then makes the segmenter (its helper thread must run at normal priority) and hands the
//! result over. Outcomes go through a single-slot channel; after each, the loader calls its
//! waker so the serving thread looks at it between two scans.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::bundle::manifest::{BundleKind, Manifest};
use crate::bundle::root::BundleRoot;
use crate::bundle::verify::{Policy, verify_with};
use crate::classes::TrainId;
use crate::engine::load::{LoadedBundle, load_full_with, load_head_with};
use crate::engine::network::Convolutions;
use crate::engine::segmenter::{ReadyHead, Segmenter, warm_networks};
use crate::projection::knn::KnnRefiner;
use crate::threads::realtime::lower_current_thread_priority;

use super::{Model, SwapError};

/// How the loader builds models: the settings the serving segmenter was built with.
#[derive(Debug, Clone)]
pub struct LoaderSettings {
    /// Where bundles may be loaded from.
    pub root: BundleRoot,
    /// tract threads per network.
    pub threads: usize,
    /// Which code runs the networks' convolutions.
    pub convolutions: Convolutions,
    /// kNN refinement of new segmenters.
    pub knn: Option<KnnRefiner>,
    /// The ignore train id.
    pub ignore: TrainId,
    /// Whether new segmenters get a helper thread.
    pub helper: bool,
    /// Most classes a bundle may have (the wire's class table capacity).
    pub max_classes: usize,
    /// The limits every bundle is verified against.
    pub policy: Policy,
}

/// What the serving thread asks of the loader.
#[derive(Debug)]
enum Job {
    /// Build the bundle at this path (inside the root).
    Load(PathBuf),
    /// Hand back the model the last swap replaced.
    Rollback,
    /// A replaced model and its directory, to keep for a rollback.
    Retire(Model, PathBuf),
}

/// A model ready to be applied.
#[derive(Debug)]
pub struct Ready {
    /// The model.
    pub model: Model,
    /// Its bundle directory.
    pub dir: PathBuf,
    /// Resolving, verifying, building and warming it (zero for a rollback).
    pub took: Duration,
    /// Whether this is a rollback.
    pub rollback: bool,
}

/// The loader's answer to a load or rollback.
pub type Outcome = Result<Ready, SwapError>;

/// The served model as the loader knows it: what new bundles are checked against.
#[derive(Debug)]
struct Served {
    manifest: Manifest,
    features: Vec<usize>,
}

/// Handle of the loader thread, owned by the serving thread.
#[derive(Debug)]
pub struct Loader {
    jobs: Option<SyncSender<Job>>,
    outcomes: Receiver<Outcome>,
    thread: Option<JoinHandle<()>>,
}

impl Loader {
    /// Starts the loader for a runtime serving `serving` from `serving_dir`. `make_waker` runs
    /// on the loader thread and returns what it calls after each outcome (e.g. an iceoryx2
    /// notifier, which must be created on the thread that uses it).
    pub fn spawn<W, F>(
        settings: LoaderSettings,
        serving: &Segmenter,
        make_waker: W,
    ) -> Result<Self, SwapError>
    where
        W: FnOnce() -> F + Send + 'static,
        F: FnMut(),
    {
        let (jobs, job_rx) = sync_channel::<Job>(2);
        let (outcome_tx, outcomes) = sync_channel::<Outcome>(1);
        let served = Served {
            manifest: serving.manifest().clone(),
            features: serving.features_shape().to_vec(),
        };
        let thread = std::thread::Builder::new()
            .name("lidarseg-loader".to_string())
            .spawn(move || {
                let mut wake = make_waker();
                let mut state = LoaderState {
                    settings,
                    served,
                    previous: None,
                };
                for job in job_rx {
                    let outcome = match job {
                        Job::Retire(model, dir) => {
                            // The rollback target before this one is dropped here.
                            state.previous = Some((model, dir));
                            release_freed_memory();
                            continue;
                        }
                        Job::Load(path) => state.load(&path),
                        Job::Rollback => state.rollback(),
                    };
                    if outcome.is_err() {
                        release_freed_memory();
                    }
                    if let Ok(ready) = &outcome {
                        state.served = Served {
                            manifest: ready.model.manifest().clone(),
                            features: match &ready.model {
                                Model::Full(s) => s.features_shape().to_vec(),
                                Model::Head(_) => state.served.features.clone(),
                            },
                        };
                    }
                    if outcome_tx.send(outcome).is_err() {
                        return;
                    }
                    wake();
                }
            })
            .map_err(SwapError::Thread)?;
        Ok(Self {
            jobs: Some(jobs),
            outcomes,
            thread: Some(thread),
        })
    }

    fn send(&self, job: Job) -> Result<(), SwapError> {
        self.jobs
            .as_ref()
            .ok_or(SwapError::LoaderGone)?
            .send(job)
            .map_err(|_| SwapError::LoaderGone)
    }

    /// Asks for the bundle at `path` (inside the root); the outcome comes from
    /// [`try_outcome`](Self::try_outcome). One load or rollback at a time.
    pub fn load(&self, path: &Path) -> Result<(), SwapError> {
        self.send(Job::Load(path.to_path_buf()))
    }

    /// Asks for the model the last swap replaced.
    pub fn rollback(&self) -> Result<(), SwapError> {
        self.send(Job::Rollback)
    }

    /// Gives a replaced model back to the loader thread (kept for a rollback, dropped there).
    pub fn retire(&self, model: Model, dir: PathBuf) -> Result<(), SwapError> {
        self.send(Job::Retire(model, dir))
    }

    /// The outcome of the last request, if it is there. Never blocks.
    pub fn try_outcome(&self) -> Option<Outcome> {
        match self.outcomes.try_recv() {
            Ok(outcome) => Some(outcome),
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => Some(Err(SwapError::LoaderGone)),
        }
    }
}

/// Gives the memory of dropped models back to the operating system. glibc keeps freed
/// memory in its per-thread arenas, so without this a runtime that swaps every minute keeps
/// the high-water mark of three models (serving, rollback target, the one being built)
/// resident for good, and its memory cannot be watched for leaks.
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free heap memory to the OS; it touches no live object.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// How long shutting down waits for the loader to finish the build in progress.
const SHUTDOWN_WAIT: Duration = Duration::from_secs(2);

impl Drop for Loader {
    /// Stops the loader: joined when it ends within [`SHUTDOWN_WAIT`] (it ends after the
    /// build in progress), otherwise left to end with the process, so that no bundle —
    /// however slow or hostile — holds up the runtime's shutdown.
    fn drop(&mut self) {
        self.jobs = None;
        let Some(thread) = self.thread.take() else {
            return;
        };
        let deadline = Instant::now() + SHUTDOWN_WAIT;
        while !thread.is_finished() && Instant::now() < deadline {
            while self.outcomes.try_recv().is_ok() {}
            std::thread::sleep(Duration::from_millis(10));
        }
        if thread.is_finished() {
            let _ = thread.join();
        } else {
            log::warn!(
                "the loader is still building a bundle after {SHUTDOWN_WAIT:?}; stopping without it"
            );
        }
    }
}

struct LoaderState {
    settings: LoaderSettings,
    served: Served,
    previous: Option<(Model, PathBuf)>,
}

/// What the build thread makes from a bundle: its networks, warmed.
enum Built {
    Full(Box<LoadedBundle>),
    Head(Box<ReadyHead>),
}

impl LoaderState {
    fn load(&mut self, path: &Path) -> Outcome {
        let start = Instant::now();
        let dir = self.settings.root.resolve(path)?;
        let settings = self.settings.clone();
        let backbone_id = self.served.manifest.bundle.backbone_id.clone();
        let backbone_spec = self.served.manifest.backbone.clone();
        let features = self.served.features.clone();
        let serving_sensor = self.served.manifest.sensor.clone();
        let build_dir = dir.clone();
        let built = std::thread::Builder::new()
            .name("lidarseg-build".to_string())
            .spawn(move || -> Result<Built, SwapError> {
                // Serving keeps its CPU share; a refusal only costs it.
                let _ = lower_current_thread_priority();
                let verified = verify_with(&build_dir, &settings.policy)?;
                let manifest = &verified.manifest;
                if let Some(d) = manifest.sensor.difference(&serving_sensor) {
                    return Err(SwapError::Sensor {
                        bundle: build_dir.clone(),
                        found: manifest.sensor.name.clone(),
                        serving: serving_sensor.name.clone(),
                        difference: Box::new(d),
                    });
                }
                if manifest.classes.len() > settings.max_classes {
                    return Err(SwapError::TooManyClasses {
                        bundle: build_dir.clone(),
                        classes: manifest.classes.len(),
                        max: settings.max_classes,
                    });
                }
                let build_error = |source| SwapError::Build {
                    bundle: build_dir.clone(),
                    source,
                };
                match manifest.bundle.kind {
                    BundleKind::Full => {
                        let mut loaded =
                            load_full_with(&verified, settings.threads, settings.convolutions)?;
                        warm_networks(&mut loaded).map_err(build_error)?;
                        Ok(Built::Full(Box::new(loaded)))
                    }
                    BundleKind::HeadOnly => {
                        let head = load_head_with(
                            &verified,
                            &backbone_id,
                            &features,
                            settings.threads,
                            settings.convolutions,
                        )?;
                        Ok(Built::Head(Box::new(
                            ReadyHead::new(head, backbone_spec).map_err(build_error)?,
                        )))
                    }
                }
            })
            .map_err(SwapError::Thread)?
            .join()
            .map_err(|_| SwapError::BuildPanicked {
                bundle: dir.clone(),
            })??;
        let model = match built {
            Built::Full(loaded) => Model::Full(Box::new(
                Segmenter::new(
                    *loaded,
                    self.settings.knn.clone(),
                    self.settings.ignore,
                    self.settings.helper,
                )
                .map_err(|source| SwapError::Build {
                    bundle: dir.clone(),
                    source,
                })?,
            )),
            Built::Head(head) => Model::Head(head),
        };
        Ok(Ready {
            model,
            dir,
            took: start.elapsed(),
            rollback: false,
        })
    }

    fn rollback(&mut self) -> Outcome {
        let (model, dir) = self.previous.take().ok_or(SwapError::NoPrevious)?;
        Ok(Ready {
            model,
            dir,
            took: Duration::ZERO,
            rollback: true,
        })
    }
}
