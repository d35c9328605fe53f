//! The paper's tables of a grid of cells, each as Markdown and CSV: Table I (mIoU_b, mIoU_n,
//! mIoU per method and shot count), Table II (per-class IoU of every method and shot count)
//! and Table III (the loss ablation's rows with Table I's three measures). Where a grid ran
//! several seeds, a figure is the mean over them with the sample standard deviation
//! (`mean ± std`), and the Markdown ends with the seeds it covers.

use std::fmt::Write as _;

use super::cells::{Cell, Spread, all_seeds, methods_of, seeds_of};
use crate::eval::metrics::Scores;

/// The rows of the ablation table, in the paper's order.
pub const ABLATION: [&str; 6] = ["ce", "ce+kd", "ce+ukd", "uce+kd", "uce", "uce+ukd"];

/// Table I's three measures.
const MEASURES: [fn(&Scores) -> f64; 3] = [|s| s.miou_base, |s| s.miou_novel, |s| s.miou];

/// The CSV columns of Table I's three measures, each as mean and deviation.
const MEASURE_COLUMNS: &str = "miou_base,miou_base_std,miou_novel,miou_novel_std,miou,miou_std";

/// Table I as Markdown and CSV.
pub fn table_one(cells: &[Cell], shots: &[usize]) -> (String, String) {
    let mut md = String::from("| method |");
    let mut csv = format!("method,shots,seeds,{MEASURE_COLUMNS},seconds\n");
    measure_headers(&mut md, shots);
    md.push_str("\n|---|");
    md.push_str(&"---:|".repeat(shots.len()));
    md.push('\n');
    let grid_seeds = all_seeds(cells).len();
    for m in methods_of(cells) {
        let _ = write!(md, "| {m} |");
        for &s in shots {
            let group = seeds_of(cells, m, s);
            if let Some(figures) = measures(&mut md, &group, grid_seeds) {
                let seconds = group.iter().map(|c| c.seconds).sum::<f64>() / group.len() as f64;
                let _ = writeln!(csv, "{m},{s},{figures},{seconds:.0}");
            }
        }
        md.push('\n');
    }
    seeds_line(&mut md, cells, Figures::Spreads);
    (md, csv)
}

/// The Markdown header cells of a table with Table I's three measures at each shot count.
fn measure_headers(md: &mut String, shots: &[usize]) {
    for s in shots {
        let _ = write!(md, " {s} shots: mIoU_b / mIoU_n / mIoU |");
    }
}

/// Writes the Markdown cell of `group`'s three measures (` — ` when it has no cells) and
/// returns their CSV fields: the seed count, then each measure's mean and deviation.
fn measures(md: &mut String, group: &[&Cell], grid_seeds: usize) -> Option<String> {
    let spreads: Vec<Spread> = MEASURES
        .iter()
        .filter_map(|&value| Spread::over(group, value))
        .collect();
    let [b, n, all] = spreads[..] else {
        md.push_str(" — |");
        return None;
    };
    let _ = write!(md, " {b} / {n} / {all}{} |", fewer_seeds(b, grid_seeds));
    Some(format!(
        "{},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2}",
        b.seeds, b.mean, b.std, n.mean, n.std, all.mean, all.std
    ))
}

/// Table II (per-class IoU, the mean over seeds, of every method and shot count) as Markdown
/// and CSV.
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
    let mut md = format!(
        "| method | shots | seeds | {} |\n|---|---:|---:|",
        names.join(" | ")
    );
    md.push_str(&"---:|".repeat(names.len()));
    md.push('\n');
    let mut csv = format!("method,shots,seeds,{}\n", names.join(","));
    let mut done: Vec<(&str, usize)> = Vec::new();
    for c in cells {
        let key = (c.method.as_str(), c.shots);
        if done.contains(&key) {
            continue;
        }
        done.push(key);
        let group = seeds_of(cells, key.0, key.1);
        let ious: Vec<String> = (0..names.len())
            .map(|k| {
                Spread::of(
                    group
                        .iter()
                        .filter_map(|g| g.scores.classes.get(k).and_then(|s| s.iou)),
                )
                .map_or("—".to_string(), |s| format!("{:.1}", s.mean))
            })
            .collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} |",
            key.0,
            key.1,
            group.len(),
            ious.join(" | ")
        );
        let _ = writeln!(
            csv,
            "{},{},{},{}",
            key.0,
            key.1,
            group.len(),
            ious.join(",").replace('—', "")
        );
    }
    seeds_line(&mut md, cells, Figures::Means);
    (md, csv)
}

/// Table III (the ablation rows present in `cells`, with what each row trains, and Table I's
/// three measures, as the paper's table gives them) as Markdown and CSV.
pub fn table_three(cells: &[Cell], shots: &[usize]) -> (String, String) {
    let mut md = String::from("| losses | trains |");
    measure_headers(&mut md, shots);
    md.push_str("\n|---|---|");
    md.push_str(&"---:|".repeat(shots.len()));
    md.push('\n');
    let mut csv = format!("losses,trains,shots,seeds,{MEASURE_COLUMNS}\n");
    let grid_seeds = all_seeds(cells).len();
    let mut any = false;
    for m in ABLATION {
        let Some(trains) = cells
            .iter()
            .find(|c| c.method == m)
            .map(|c| c.trains.as_str())
        else {
            continue;
        };
        any = true;
        let _ = write!(md, "| {m} | {trains} |");
        for &s in shots {
            if let Some(figures) = measures(&mut md, &seeds_of(cells, m, s), grid_seeds) {
                let _ = writeln!(csv, "{m},{trains},{s},{figures}");
            }
        }
        md.push('\n');
    }
    if any {
        seeds_line(&mut md, cells, Figures::Spreads);
    }
    (md, csv)
}

/// A mark on a figure that has fewer seeds than the grid (a grid still running): `(n of N
/// seeds)`, else nothing.
fn fewer_seeds(spread: Spread, grid_seeds: usize) -> String {
    if spread.seeds < grid_seeds {
        format!(" ({} of {grid_seeds} seeds)", spread.seeds)
    } else {
        String::new()
    }
}

/// What a table's figures are over several seeds.
#[derive(Clone, Copy)]
enum Figures {
    /// Means and deviations.
    Spreads,
    /// Means only.
    Means,
}

/// The closing line of a Markdown table: which seeds its figures are over.
fn seeds_line(md: &mut String, cells: &[Cell], figures: Figures) {
    let seeds = all_seeds(cells);
    if seeds.is_empty() {
        return;
    }
    let list = seeds
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ");
    let _ = match (seeds.len() > 1, figures) {
        (false, _) => writeln!(md, "\nSeed {list}."),
        (true, Figures::Spreads) => {
            writeln!(md, "\nMean ± sample standard deviation over seeds {list}.")
        }
        (true, Figures::Means) => writeln!(md, "\nMeans over seeds {list}."),
    };
}
