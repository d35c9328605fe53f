//! A finished cell of the experiment grid (one method at one shot count and one seed, and its
//! scores), as the tables and the plot read it; how they gather a method's cells over seeds,
//! and the spread of a score over those seeds.

use std::fmt;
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
    /// The seed of the shots and of the training (0 in results written before grids had
    /// several seeds, which all ran with seed 0).
    #[serde(default)]
    pub seed: u64,
    /// Validation scores.
    pub scores: Scores,
    /// Wall seconds of training and validation (0 for a cell read back from an earlier run).
    pub seconds: f64,
    /// The cell's run directory.
    pub run: PathBuf,
}

/// The cells of `method` at `shots` shots, one per seed, in the order of `cells`.
pub(super) fn seeds_of<'a>(cells: &'a [Cell], method: &str, shots: usize) -> Vec<&'a Cell> {
    cells
        .iter()
        .filter(|c| c.method == method && c.shots == shots)
        .collect()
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

/// The distinct seeds of `cells`, increasing.
pub(super) fn all_seeds(cells: &[Cell]) -> Vec<u64> {
    let mut seeds: Vec<u64> = cells.iter().map(|c| c.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    seeds
}

/// One score of a method at a shot count over its seeds: the mean and the sample standard
/// deviation, the paper's single-seed figure being one draw of what a seed change moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    /// The mean over the seeds.
    pub mean: f64,
    /// The sample standard deviation (n - 1), 0 for one seed.
    pub std: f64,
    /// How many seeds.
    pub seeds: usize,
}

impl Spread {
    /// The spread of `values`; `None` when there are none.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Self> {
        let values: Vec<f64> = values.into_iter().collect();
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let std = if values.len() > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Some(Self {
            mean,
            std,
            seeds: values.len(),
        })
    }

    /// The spread of `value` over `cells`.
    pub(super) fn over(cells: &[&Cell], value: fn(&Scores) -> f64) -> Option<Self> {
        Self::of(cells.iter().map(|c| value(&c.scores)))
    }
}

/// `mean ± std` to one decimal, or the mean alone for one seed.
impl fmt::Display for Spread {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.seeds > 1 {
            write!(f, "{:.1} ± {:.1}", self.mean, self.std)
        } else {
            write!(f, "{:.1}", self.mean)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Spread;

    #[test]
    fn spread_is_mean_and_sample_deviation() {
        let s = Spread::of([30.0, 32.0, 34.0]).unwrap();
        assert!((s.mean - 32.0).abs() < 1e-12 && (s.std - 2.0).abs() < 1e-12);
        assert_eq!(s.to_string(), "32.0 ± 2.0");
        let one = Spread::of([31.24]).unwrap();
        assert_eq!((one.std, one.to_string().as_str()), (0.0, "31.2"));
        assert_eq!(Spread::of(std::iter::empty()), None);
    }
}
