//! A finished cell of the experiment grid (one method at one shot count, and its scores),
//! as the tables and the plot read it, and how they look cells up.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::eval::metrics::Scores;

/// One finished cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// The method.
    pub method: String,
    /// What the method trains (`all`, `heads`, `novel head`, `backbone + novel head`).
    pub trains: String,
    /// Scans per novel class.
    pub shots: usize,
    /// Validation scores.
    pub scores: Scores,
    /// Wall seconds of training and validation (0 for a cell read back from an earlier run).
    pub seconds: f64,
    /// The cell's run directory.
    pub run: PathBuf,
}

/// The cell of `method` at `shots` shots, if `cells` has it.
pub(super) fn cell<'a>(cells: &'a [Cell], method: &str, shots: usize) -> Option<&'a Cell> {
    cells
        .iter()
        .find(|c| c.method == method && c.shots == shots)
}

/// The methods of `cells`, in first-seen order.
pub(super) fn methods_of(cells: &[Cell]) -> Vec<&str> {
    let mut out: Vec<&str> = Vec::new();
    for c in cells {
        if !out.contains(&c.method.as_str()) {
            out.push(&c.method);
        }
    }
    out
}
