//! Live swap: a new bundle (or just a new head) replaces the served model between two scans.
//!
//! The [`loader::Loader`] thread does all the slow work off the serving thread — resolving
//! the path inside the [bundle root](crate::bundle::root), verifying the manifest and
//! hashes, building the tract plans and warming them, at the lowest CPU priority — and hands
//! one ready [`Model`] at a time to the serving thread through a single-slot channel. The
//! serving thread applies it with [`Model::apply`], which only moves values, and sends the
//! replaced model back to the loader, which keeps it for a rollback and drops the one before
//! it there, never on the serving thread.

use std::path::PathBuf;

use crate::bundle::manifest::Manifest;
use crate::bundle::root::RootError;
use crate::bundle::verify::BundleError;
use crate::engine::load::LoadError;
use crate::engine::segmenter::{ReadyHead, SegmentError, Segmenter};
use crate::scan::sensor::SensorDifference;

pub mod loader;

/// What a swap puts in place: a whole segmenter, or a head for the loaded backbone.
#[derive(Debug)]
pub enum Model {
    /// A full bundle: backbone, head, class table, sensor buffers.
    Full(Box<Segmenter>),
    /// A head-only bundle's head, for the backbone being served.
    Head(Box<ReadyHead>),
}

impl Model {
    /// The manifest the served model reports once this is applied.
    pub fn manifest(&self) -> &Manifest {
        match self {
            Self::Full(s) => s.manifest(),
            Self::Head(h) => &h.manifest,
        }
    }

    /// Puts this model in place of `serving`'s, returning what it replaced (a segmenter for a
    /// segmenter, a head for a head). Moves values only.
    pub fn apply(self, serving: &mut Segmenter) -> Self {
        match self {
            Self::Full(mut new) => {
                std::mem::swap(serving, &mut *new);
                Self::Full(new)
            }
            Self::Head(head) => Self::Head(Box::new(serving.swap_head(*head))),
        }
    }
}

/// Why a load or rollback was refused. The served model is untouched by any of them.
#[derive(Debug, thiserror::Error)]
pub enum SwapError {
    /// The path is not a bundle directory inside the bundle root.
    #[error(transparent)]
    Root(#[from] RootError),
    /// The manifest or a file's hash is wrong.
    #[error(transparent)]
    Verify(#[from] BundleError),
    /// The networks do not load, disagree with the manifest, or the head is for another
    /// backbone.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// The networks failed while warming up, or the segmenter could not be built.
    #[error("bundle {bundle}: {source}")]
    Build {
        /// The bundle directory.
        bundle: PathBuf,
        /// What failed.
        source: SegmentError,
    },
    /// The bundle was made for another sensor than the one being served.
    #[error(
        "bundle {bundle}: made for sensor `{found}`, but the runtime serves `{serving}`: sensor.{} is {} in the bundle, {} in the served model",
        difference.key,
        difference.this,
        difference.other
    )]
    Sensor {
        /// The bundle directory.
        bundle: PathBuf,
        /// The bundle's sensor name.
        found: String,
        /// The served sensor's name.
        serving: String,
        /// The first sensor setting that differs (e.g. `max_points`), the bundle's value
        /// first.
        difference: Box<SensorDifference>,
    },
    /// The class table does not fit the wire's class table.
    #[error("bundle {bundle}: {classes} classes exceed the {max} the `classes` service carries")]
    TooManyClasses {
        /// The bundle directory.
        bundle: PathBuf,
        /// Classes of the bundle.
        classes: usize,
        /// The wire's capacity.
        max: usize,
    },
    /// A rollback with nothing to roll back to.
    #[error("nothing to roll back to: no swap has happened yet")]
    NoPrevious,
    /// Building the bundle's networks panicked (a tract bug on this file).
    #[error("bundle {bundle}: building its networks panicked")]
    BuildPanicked {
        /// The bundle directory.
        bundle: PathBuf,
    },
    /// The loader thread has stopped (it panicked).
    #[error("the loader thread has stopped")]
    LoaderGone,
    /// The build thread could not be started.
    #[error("starting the build thread: {0}")]
    Thread(std::io::Error),
}
