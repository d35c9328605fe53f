//! `reproduce`: the paper's experiment grid — every method at every shot count and every
//! seed, all methods on the same shots for a seed — and, after every cell, its tables and
//! plot ([`crate::report`]: Table I, II, III as Markdown and CSV with the mean and deviation
//! over seeds, the cells as JSON, the three measures against shots as SVG with error bars).
//!
//! Each cell is a few-shot run under `DIR/cells/<method>-<shots>-seed<seed>`; a cell whose
//! `eval.json` exists is finished and read back, not rerun, so an interrupted grid resumes
//! where it stopped (an unfinished cell is started over); a finished cell of the other
//! shot-label setting, or of another seed, is refused rather than read into this grid's
//! tables. A method that trains exactly as another (Table III's plain-CE row is GFSS) reads
//! that method's finished cell instead of training the same run twice. A grid may also only
//! gather its finished cells ([`MissingCells::Skip`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use lidarseg_runtime::bundle::manifest::ShotLabels;
use lidarseg_runtime::bundle::verify::{BundleError, verify};

use super::base::BaseSource;
use super::config::FewShotConfig;
use super::finetune::{FewShotRecord, FineTune, FineTuneError, Shots, finetune};
use super::method::Method;
use crate::eval::metrics::Scores;
use crate::report::cells::Cell;
use crate::report::write_tables;
use crate::run::dir::{CheckpointError, file_error, read_toml};
use crate::train::steps::TrainObserver;

/// The grid to run.
#[derive(Debug, Clone)]
pub struct Grid<'a> {
    /// The base run or bundle.
    pub base: &'a BaseSource,
    /// The dataset.
    pub data: &'a Path,
    /// The output directory (cells and tables).
    pub out: &'a Path,
    /// Methods, in table order.
    pub methods: Vec<Method>,
    /// Shot counts, increasing.
    pub shots: Vec<usize>,
    /// Seeds of the shots and of the training (each the same for every method), in order.
    pub seeds: Vec<u64>,
    /// The schedule of every cell.
    pub config: &'a FewShotConfig,
    /// Whether a cell not yet finished is trained (`Train`) or left out of the tables
    /// (`Skip`: the tables of a long grid so far, while it runs elsewhere or later).
    pub missing: MissingCells,
}

/// What a grid does with a cell that has not finished.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissingCells {
    /// Train it.
    Train,
    /// Leave it out.
    Skip,
}

/// Why the grid stopped.
#[derive(Debug, thiserror::Error)]
pub enum ReproduceError {
    /// A cell failed.
    #[error("cell {method} at {shots} shots: {source}")]
    Cell {
        /// The method.
        method: String,
        /// The shots.
        shots: usize,
        /// What failed.
        source: Box<FineTuneError>,
    },
    /// A finished cell in the output directory was trained with other shot labels than the
    /// grid's: its scores would be read back into tables of another setting.
    #[error(
        "{run} was trained with shot_labels = {found:?}, this grid uses {expected:?}; give the \
         grid another --out"
    )]
    ShotLabels {
        /// The cell's run directory.
        run: PathBuf,
        /// The cell's setting.
        found: ShotLabels,
        /// The grid's.
        expected: ShotLabels,
    },
    /// A finished cell in the output directory was trained with another seed than its
    /// directory names.
    #[error("{run} was trained with seed {found}, its directory names seed {expected}")]
    Seed {
        /// The cell's run directory.
        run: PathBuf,
        /// The seed its record holds.
        found: u64,
        /// The seed the grid expects there.
        expected: u64,
    },
    /// A finished cell in the output directory adapted another base than the grid's (the
    /// path the cell records): its scores would be read back into tables of another model.
    #[error(
        "{run} adapted the base {found}, this grid adapts {expected}: name the base as the \
         cell does, or give the grid another --out"
    )]
    Base {
        /// The cell's run directory.
        run: PathBuf,
        /// The base its record names.
        found: PathBuf,
        /// The grid's base.
        expected: PathBuf,
    },
    /// A finished cell in the output directory adapted another backbone than the one the
    /// grid's base bundle holds now (a new bundle written where the cell's base was): its
    /// scores are of the old bundle.
    #[error(
        "{run} adapted the backbone {}, {base} holds the backbone {expected}: the bundle \
         changed since the cell ran; give the grid another --out",
        .found.as_deref().unwrap_or("that its record does not name")
    )]
    Backbone {
        /// The cell's run directory.
        run: PathBuf,
        /// The backbone id its record holds, if any.
        found: Option<String>,
        /// The grid's base bundle.
        base: PathBuf,
        /// That bundle's backbone id.
        expected: String,
    },
    /// The grid's base bundle could not be read or does not match its manifest.
    #[error(transparent)]
    Manifest(#[from] BundleError),
    /// A file could not be read or written.
    #[error(transparent)]
    File(#[from] CheckpointError),
}

/// Runs (or reads back) every cell of `grid`, seed by seed (so that a grid stopped early has
/// every method at its first seeds), and writes the tables and the plot into `grid.out` after
/// every cell; returns the cells in seed, then method, then shots order. `observer` sees each
/// cell's training; `on_cell` is told of each cell as it finishes.
pub fn reproduce(
    grid: &Grid<'_>,
    observer: &mut dyn TrainObserver,
    on_cell: &mut dyn FnMut(&Cell),
) -> Result<Vec<Cell>, ReproduceError> {
    let backbone = base_backbone(grid.base)?;
    let mut cells = Vec::new();
    for &seed in &grid.seeds {
        for method in &grid.methods {
            for &shots in &grid.shots {
                let finished = finished_twin(grid.out, *method, shots, seed);
                if grid.missing == MissingCells::Skip && finished.is_none() {
                    continue;
                }
                let cell = match finished {
                    Some(run) => read_cell(grid, backbone.as_deref(), *method, shots, seed, &run)?,
                    None => {
                        let run = cell_dir(grid.out, method.name, shots, seed);
                        train_cell(grid, *method, shots, seed, &run, observer)?
                    }
                };
                on_cell(&cell);
                cells.push(cell);
                // The tables so far, so a long grid shows its progress.
                write_tables(grid.out, &cells, &grid.shots)?;
            }
        }
    }
    Ok(cells)
}

/// The run directory of `method`'s cell at `shots` shots and `seed`.
fn cell_dir(out: &Path, method: &str, shots: usize, seed: u64) -> PathBuf {
    out.join("cells")
        .join(format!("{method}-{shots}-seed{seed}"))
}

/// The file whose presence marks the cell in run directory `run` finished: its scores, which
/// the run writes last.
fn finished_eval(run: &Path) -> PathBuf {
    run.join("eval.json")
}

/// The finished cell that answers `method` at `shots` shots and `seed`: its own, else that of
/// a method that trains as it does ([`Method::twins`]), which would be the same run.
fn finished_twin(out: &Path, method: Method, shots: usize, seed: u64) -> Option<PathBuf> {
    method
        .twins()
        .map(|twin| cell_dir(out, twin.name, shots, seed))
        .find(|run| finished_eval(run).is_file())
}

/// The backbone id of `base` when it is a bundle (its manifest's, the files checked against
/// it), which each cell records.
fn base_backbone(base: &BaseSource) -> Result<Option<String>, ReproduceError> {
    let BaseSource::Bundle { dir, .. } = base else {
        return Ok(None);
    };
    Ok(Some(verify(dir)?.manifest.bundle.backbone_id))
}

/// The cell of `method` at `shots` shots and `seed` read back from the finished run `run`,
/// which must have adapted the grid's base (at its path, and the backbone it holds now:
/// `backbone` for a bundle), in the grid's shot-label setting, with that seed.
fn read_cell(
    grid: &Grid<'_>,
    backbone: Option<&str>,
    method: Method,
    shots: usize,
    seed: u64,
    run: &Path,
) -> Result<Cell, ReproduceError> {
    let record: FewShotRecord = read_toml(&run.join("fewshot.toml"))?;
    if record.base_run != grid.base.path() {
        return Err(ReproduceError::Base {
            run: run.to_path_buf(),
            found: record.base_run,
            expected: grid.base.path().to_path_buf(),
        });
    }
    if let Some(expected) = backbone
        && record.base_backbone.as_deref() != Some(expected)
    {
        return Err(ReproduceError::Backbone {
            run: run.to_path_buf(),
            found: record.base_backbone,
            base: grid.base.path().to_path_buf(),
            expected: expected.to_string(),
        });
    }
    if record.config.shot_labels != grid.config.shot_labels {
        return Err(ReproduceError::ShotLabels {
            run: run.to_path_buf(),
            found: record.config.shot_labels,
            expected: grid.config.shot_labels,
        });
    }
    if record.seed != seed {
        return Err(ReproduceError::Seed {
            run: run.to_path_buf(),
            found: record.seed,
            expected: seed,
        });
    }
    let eval = finished_eval(run);
    let text = std::fs::read_to_string(&eval).map_err(|e| file_error(&eval, e))?;
    let scores: Scores = serde_json::from_str(&text).map_err(|e| file_error(&eval, e))?;
    Ok(cell(method, shots, seed, scores, 0.0, run))
}

/// The cell of `method` at `shots` shots and `seed`, trained anew in run directory `run` (an
/// unfinished run there started over).
fn train_cell(
    grid: &Grid<'_>,
    method: Method,
    shots: usize,
    seed: u64,
    run: &Path,
    observer: &mut dyn TrainObserver,
) -> Result<Cell, ReproduceError> {
    if run.exists() {
        std::fs::remove_dir_all(run).map_err(|e| file_error(run, e))?;
    }
    let started = Instant::now();
    let job = FineTune {
        base: grid.base,
        data: grid.data,
        out: run,
        method,
        shots: Shots::Drawn(shots),
        seed,
        config: grid.config,
    };
    let summary = finetune(&job, observer).map_err(|source| ReproduceError::Cell {
        method: method.name.to_string(),
        shots,
        source: Box::new(source),
    })?;
    let seconds = started.elapsed().as_secs_f64();
    Ok(cell(method, shots, seed, summary.scores, seconds, run))
}

/// A table cell: `method`'s `scores` at `shots` shots and `seed`, from run directory `run`.
fn cell(method: Method, shots: usize, seed: u64, scores: Scores, seconds: f64, run: &Path) -> Cell {
    Cell {
        method: method.name.to_string(),
        trains: method.trains().to_string(),
        shots,
        seed,
        scores,
        seconds,
        run: run.to_path_buf(),
    }
}
