//! `reproduce`: the paper's experiment grid — every method at every shot count on the same
//! shots — and its tables: Table I (mIoU_b, mIoU_n, mIoU per method and shot), Table II
//! (per-class IoU), Table III (the loss ablation), as Markdown, CSV and JSON, and a plot of the
//! three measures against shots (SVG).
//!
//! Each cell is a few-shot run under `DIR/cells/<method>-<shots>`; a cell whose `eval.json`
//! exists is finished and read back, not rerun, so an interrupted grid resumes where it
//! stopped (an unfinished cell is started over).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::config::FewShotConfig;
use super::finetune::{FineTune, FineTuneError, finetune};
use super::method::Method;
use crate::eval::metrics::Scores;
use crate::train::base::TrainObserver;
use crate::train::checkpoint::CheckpointError;

/// The grid to run.
#[derive(Debug, Clone)]
pub struct Grid<'a> {
    /// The base run.
    pub base: &'a Path,
    /// The dataset.
    pub data: &'a Path,
    /// The output directory (cells and tables).
    pub out: &'a Path,
    /// Methods, in table order.
    pub methods: Vec<Method>,
    /// Shot counts, increasing.
    pub shots: Vec<usize>,
    /// Seed of the shots (the same for every method).
    pub seed: u64,
    /// The schedule of every cell.
    pub config: &'a FewShotConfig,
}

/// One finished cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// The method.
    pub method: String,
    /// Scans per novel class.
    pub shots: usize,
    /// Validation scores.
    pub scores: Scores,
    /// Wall seconds of training and validation (0 for a cell read back from an earlier run).
    pub seconds: f64,
    /// The cell's run directory.
    pub run: PathBuf,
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
    /// A file could not be read or written.
    #[error(transparent)]
    File(#[from] CheckpointError),
}

/// The rows of the ablation table, in the paper's order.
pub const ABLATION: [&str; 6] = ["ce", "ce+kd", "ce+ukd", "uce+kd", "uce", "uce+ukd"];

/// Runs (or reads back) every cell of `grid`, then writes the tables and the plot into
/// `grid.out` (after every cell); returns the cells in method-major order. `observer` sees each cell's training;
/// `on_cell` is told of each cell as it finishes.
pub fn reproduce(
    grid: &Grid<'_>,
    observer: &mut dyn TrainObserver,
    on_cell: &mut dyn FnMut(&Cell),
) -> Result<Vec<Cell>, ReproduceError> {
    let mut cells = Vec::new();
    for method in &grid.methods {
        for &shots in &grid.shots {
            let run = grid
                .out
                .join("cells")
                .join(format!("{}-{shots}", method.name));
            let cell = run_cell(grid, *method, shots, &run, observer)?;
            on_cell(&cell);
            cells.push(cell);
            // The tables so far, so a long grid shows its progress.
            write_tables(grid.out, &cells, &grid.shots)?;
        }
    }
    Ok(cells)
}

fn run_cell(
    grid: &Grid<'_>,
    method: Method,
    shots: usize,
    run: &Path,
    observer: &mut dyn TrainObserver,
) -> Result<Cell, ReproduceError> {
    let cell_error = |source: FineTuneError| ReproduceError::Cell {
        method: method.name.to_string(),
        shots,
        source: Box::new(source),
    };
    let eval = run.join("eval.json");
    if eval.is_file() {
        let text = std::fs::read_to_string(&eval).map_err(|e| file_error(&eval, e))?;
        let scores: Scores = serde_json::from_str(&text).map_err(|e| file_error(&eval, e))?;
        return Ok(Cell {
            method: method.name.to_string(),
            shots,
            scores,
            seconds: 0.0,
            run: run.to_path_buf(),
        });
    }
    if run.exists() {
        std::fs::remove_dir_all(run).map_err(|e| file_error(run, e))?;
    }
    let started = Instant::now();
    let job = FineTune {
        base: grid.base,
        data: grid.data,
        out: run,
        method,
        shots,
        seed: grid.seed,
        config: grid.config,
    };
    let summary = finetune(&job, observer).map_err(cell_error)?;
    Ok(Cell {
        method: method.name.to_string(),
        shots,
        scores: summary.scores,
        seconds: started.elapsed().as_secs_f64(),
        run: run.to_path_buf(),
    })
}

fn file_error(path: &Path, reason: impl ToString) -> CheckpointError {
    CheckpointError::File {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

fn write(path: &Path, text: &str) -> Result<(), CheckpointError> {
    lidarseg_runtime::scanfile::write_atomic(path, text.as_bytes()).map_err(|e| file_error(path, e))
}

fn cell<'a>(cells: &'a [Cell], method: &str, shots: usize) -> Option<&'a Cell> {
    cells
        .iter()
        .find(|c| c.method == method && c.shots == shots)
}

/// The methods of `cells`, in first-seen order.
fn methods_of(cells: &[Cell]) -> Vec<&str> {
    let mut out: Vec<&str> = Vec::new();
    for c in cells {
        if !out.contains(&c.method.as_str()) {
            out.push(&c.method);
        }
    }
    out
}

/// Table I as Markdown and CSV.
pub fn table_one(cells: &[Cell], shots: &[usize]) -> (String, String) {
    let mut md = String::from("| method |");
    let mut csv = String::from("method,shots,miou_base,miou_novel,miou,seconds\n");
    for s in shots {
        let _ = write!(md, " {s} shots: mIoU_b / mIoU_n / mIoU |");
    }
    md.push_str("\n|---|");
    md.push_str(&"---:|".repeat(shots.len()));
    md.push('\n');
    for m in methods_of(cells) {
        let _ = write!(md, "| {m} |");
        for &s in shots {
            match cell(cells, m, s) {
                Some(c) => {
                    let r = &c.scores;
                    let _ = write!(
                        md,
                        " {:.1} / {:.1} / {:.1} |",
                        r.miou_base, r.miou_novel, r.miou
                    );
                    let _ = writeln!(
                        csv,
                        "{m},{s},{:.2},{:.2},{:.2},{:.0}",
                        r.miou_base, r.miou_novel, r.miou, c.seconds
                    );
                }
                None => md.push_str(" — |"),
            }
        }
        md.push('\n');
    }
    (md, csv)
}

/// Table II (per-class IoU of every cell) as Markdown and CSV.
pub fn table_two(cells: &[Cell]) -> (String, String) {
    let Some(first) = cells.first() else {
        return (String::new(), String::new());
    };
    let names: Vec<&str> = first
        .scores
        .classes
        .iter()
        .map(|c| c.name.as_str())
        .collect();
    let mut md = format!("| method | shots | {} |\n|---|---:|", names.join(" | "));
    md.push_str(&"---:|".repeat(names.len()));
    md.push('\n');
    let mut csv = format!("method,shots,{}\n", names.join(","));
    for c in cells {
        let ious: Vec<String> = c
            .scores
            .classes
            .iter()
            .map(|k| k.iou.map_or("—".to_string(), |v| format!("{v:.1}")))
            .collect();
        let _ = writeln!(md, "| {} | {} | {} |", c.method, c.shots, ious.join(" | "));
        let _ = writeln!(
            csv,
            "{},{},{}",
            c.method,
            c.shots,
            ious.join(",").replace('—', "")
        );
    }
    (md, csv)
}

/// Table III (mIoU of the ablation rows present in `cells`) as Markdown and CSV.
pub fn table_three(cells: &[Cell], shots: &[usize]) -> (String, String) {
    let mut md = String::from("| losses |");
    for s in shots {
        let _ = write!(md, " mIoU at {s} shots |");
    }
    md.push_str("\n|---|");
    md.push_str(&"---:|".repeat(shots.len()));
    md.push('\n');
    let mut csv = String::from("losses,shots,miou\n");
    for m in ABLATION {
        if !cells.iter().any(|c| c.method == m) {
            continue;
        }
        let _ = write!(md, "| {m} |");
        for &s in shots {
            match cell(cells, m, s) {
                Some(c) => {
                    let _ = write!(md, " {:.1} |", c.scores.miou);
                    let _ = writeln!(csv, "{m},{s},{:.2}", c.scores.miou);
                }
                None => md.push_str(" — |"),
            }
        }
        md.push('\n');
    }
    (md, csv)
}

/// One of the plotted scores.
type Measure = fn(&Scores) -> f64;

/// The three measures against shots, one line per method, as an SVG of three panels.
pub fn plot_svg(cells: &[Cell], shots: &[usize]) -> String {
    const PANEL: f64 = 300.0;
    const MARGIN: f64 = 40.0;
    const COLOURS: [&str; 11] = [
        "#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
        "#bcbd22", "#17becf", "#000000",
    ];
    let methods = methods_of(cells);
    let width = 3.0 * (PANEL + MARGIN) + MARGIN;
    let height = PANEL + 2.0 * MARGIN + 16.0 * methods.len() as f64;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    let (lo, hi) = (
        (*shots.first().unwrap_or(&1)).max(1) as f64,
        (*shots.last().unwrap_or(&1)).max(2) as f64,
    );
    // Shots on a log axis, as the paper spaces 10, 20, 50, 100.
    let x_of = |s: usize| {
        let span = (hi.ln() - lo.ln()).max(1e-9);
        ((s.max(1) as f64).ln() - lo.ln()) / span * PANEL
    };
    let measures: [(&str, Measure); 3] = [
        ("mIoU_b", |s| s.miou_base),
        ("mIoU_n", |s| s.miou_novel),
        ("mIoU", |s| s.miou),
    ];
    for (p, (title, value)) in measures.iter().enumerate() {
        let x0 = MARGIN + p as f64 * (PANEL + MARGIN);
        let y0 = MARGIN;
        let _ = writeln!(
            svg,
            "<rect x=\"{x0}\" y=\"{y0}\" width=\"{PANEL}\" height=\"{PANEL}\" fill=\"none\" stroke=\"#888\"/>\n<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" font-size=\"13\">{title} (%) against shots</text>",
            x0 + PANEL / 2.0,
            y0 - 10.0
        );
        for tick in [0, 20, 40, 60, 80, 100] {
            let y = y0 + PANEL * (1.0 - f64::from(tick) / 100.0);
            let _ = writeln!(
                svg,
                "<line x1=\"{x0}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#eee\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{tick}</text>",
                x0 + PANEL,
                x0 - 4.0,
                y + 4.0
            );
        }
        for &s in shots {
            let x = x0 + x_of(s);
            let _ = writeln!(
                svg,
                "<text x=\"{x}\" y=\"{}\" text-anchor=\"middle\">{s}</text>",
                y0 + PANEL + 14.0
            );
        }
        for (k, m) in methods.iter().enumerate() {
            let points: Vec<String> = shots
                .iter()
                .filter_map(|&s| cell(cells, m, s).map(|c| (s, value(&c.scores))))
                .map(|(s, v)| {
                    format!(
                        "{:.1},{:.1}",
                        x0 + x_of(s),
                        y0 + PANEL * (1.0 - v.clamp(0.0, 100.0) / 100.0)
                    )
                })
                .collect();
            let colour = COLOURS[k % COLOURS.len()];
            let _ = writeln!(
                svg,
                "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\"/>",
                points.join(" ")
            );
            for pt in &points {
                let (x, y) = pt.split_once(',').unwrap_or(("0", "0"));
                let _ = writeln!(
                    svg,
                    "<circle cx=\"{x}\" cy=\"{y}\" r=\"3\" fill=\"{colour}\"/>"
                );
            }
        }
    }
    for (k, m) in methods.iter().enumerate() {
        let y = PANEL + 2.0 * MARGIN + 16.0 * k as f64;
        let colour = COLOURS[k % COLOURS.len()];
        let _ = writeln!(
            svg,
            "<line x1=\"{MARGIN}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{colour}\" stroke-width=\"2\"/><text x=\"{}\" y=\"{y}\">{m}</text>",
            y - 4.0,
            MARGIN + 20.0,
            y - 4.0,
            MARGIN + 26.0
        );
    }
    svg.push_str("</svg>\n");
    svg
}

fn write_tables(out: &Path, cells: &[Cell], shots: &[usize]) -> Result<(), CheckpointError> {
    let (one_md, one_csv) = table_one(cells, shots);
    let (two_md, two_csv) = table_two(cells);
    let (three_md, three_csv) = table_three(cells, shots);
    write(&out.join("table1.md"), &one_md)?;
    write(&out.join("table1.csv"), &one_csv)?;
    write(&out.join("table2.md"), &two_md)?;
    write(&out.join("table2.csv"), &two_csv)?;
    write(&out.join("table3.md"), &three_md)?;
    write(&out.join("table3.csv"), &three_csv)?;
    let json_path = out.join("results.json");
    let json = serde_json::to_string_pretty(cells).map_err(|e| file_error(&json_path, e))?;
    write(&json_path, &json)?;
    write(&out.join("plot.svg"), &plot_svg(cells, shots))
}

#[cfg(test)]
mod tests {
    use super::*;
    use lidarseg_runtime::classes::Role;
    use lidarseg_runtime::metrics::ClassScore;

    fn cell_of(method: &str, shots: usize, base: f64, novel: f64) -> Cell {
        Cell {
            method: method.to_string(),
            shots,
            scores: Scores {
                miou_base: base,
                miou_novel: novel,
                miou: (base * 15.0 + novel * 4.0) / 19.0,
                accuracy: 90.0,
                classes: vec![ClassScore {
                    id: 1,
                    name: "car".to_string(),
                    role: Role::Novel,
                    iou: Some(novel),
                }],
                points: 10,
            },
            seconds: 12.0,
            run: PathBuf::from("cells"),
        }
    }

    #[test]
    fn tables_hold_every_cell_and_mark_missing_ones() {
        let cells = vec![
            cell_of("ours", 10, 50.0, 20.0),
            cell_of("ours", 100, 52.0, 40.0),
            cell_of("lwf", 10, 48.0, 18.0),
            cell_of("uce", 10, 47.0, 19.0),
        ];
        let (md, csv) = table_one(&cells, &[10, 100]);
        assert!(
            md.contains("| ours | 50.0 / 20.0 / 43.7 | 52.0 / 40.0 / 49.5 |"),
            "{md}"
        );
        assert!(md.contains("| lwf | 48.0 / 18.0 / 41.7 | — |"), "{md}");
        assert_eq!(csv.lines().count(), 5);
        let (md, _) = table_two(&cells);
        assert!(md.contains("| ours | 100 | 40.0 |"), "{md}");
        let (md, csv) = table_three(&cells, &[10, 100]);
        assert!(
            md.contains("| uce | 41.1 | — |") && !md.contains("ours"),
            "{md}"
        );
        assert_eq!(csv.lines().count(), 2);
        let svg = plot_svg(&cells, &[10, 100]);
        assert_eq!(svg.matches("<polyline").count(), 3 * 3);
        assert!(svg.contains(">lwf</text>"));
    }
}
