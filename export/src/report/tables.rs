//! The paper's tables of a grid of cells, each as Markdown and CSV: Table I (mIoU_b, mIoU_n,
//! mIoU per method and shot count), Table II (per-class IoU of every cell) and Table III
//! (mIoU of the loss ablation's rows).

use std::fmt::Write as _;

use super::cells::{Cell, cell, methods_of};

/// The rows of the ablation table, in the paper's order.
pub const ABLATION: [&str; 6] = ["ce", "ce+kd", "ce+ukd", "uce+kd", "uce", "uce+ukd"];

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

/// Table III (mIoU of the ablation rows present in `cells`, with what each row trains) as
/// Markdown and CSV.
pub fn table_three(cells: &[Cell], shots: &[usize]) -> (String, String) {
    let mut md = String::from("| losses | trains |");
    for s in shots {
        let _ = write!(md, " mIoU at {s} shots |");
    }
    md.push_str("\n|---|---|");
    md.push_str(&"---:|".repeat(shots.len()));
    md.push('\n');
    let mut csv = String::from("losses,trains,shots,miou\n");
    for m in ABLATION {
        let Some(trains) = cells
            .iter()
            .find(|c| c.method == m)
            .map(|c| c.trains.as_str())
        else {
            continue;
        };
        let _ = write!(md, "| {m} | {trains} |");
        for &s in shots {
            match cell(cells, m, s) {
                Some(c) => {
                    let _ = write!(md, " {:.1} |", c.scores.miou);
                    let _ = writeln!(csv, "{m},{trains},{s},{:.2}", c.scores.miou);
                }
                None => md.push_str(" — |"),
            }
        }
        md.push('\n');
    }
    (md, csv)
}
