//! The reports of an experiment grid, written from its finished cells ([`cells`]): the
//! paper's Tables I, II and III as Markdown and CSV ([`tables`]), the plot of the scores
//! against shots as SVG ([`plot`]), and all of them with the cells as JSON into the grid's
//! directory ([`write_tables`]). `fewshot::reproduce` runs the grid and calls them.

pub mod cells;
pub mod plot;
pub mod tables;

use std::path::Path;

use self::cells::Cell;
use self::plot::plot_svg;
use self::tables::{table_one, table_three, table_two};
use crate::run::dir::{CheckpointError, file_error, write_file};

/// Writes the tables (`table1.md`, `table1.csv` ... `table3.csv`), the cells
/// (`results.json`) and the plot (`plot.svg`) of `cells` at `shots` into `out`, each file
/// replaced atomically.
pub fn write_tables(out: &Path, cells: &[Cell], shots: &[usize]) -> Result<(), CheckpointError> {
    let (one_md, one_csv) = table_one(cells, shots);
    let (two_md, two_csv) = table_two(cells);
    let (three_md, three_csv) = table_three(cells, shots);
    let files = [
        ("table1.md", one_md),
        ("table1.csv", one_csv),
        ("table2.md", two_md),
        ("table2.csv", two_csv),
        ("table3.md", three_md),
        ("table3.csv", three_csv),
    ];
    for (name, text) in files {
        write_file(&out.join(name), text.as_bytes())?;
    }
    let json_path = out.join("results.json");
    let json = serde_json::to_string_pretty(cells).map_err(|e| file_error(&json_path, e))?;
    write_file(&json_path, json.as_bytes())?;
    write_file(&out.join("plot.svg"), plot_svg(cells, shots).as_bytes())
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::cells::Cell;
    use super::plot::plot_svg;
    use super::tables::{table_one, table_three, table_two};
    use crate::eval::metrics::Scores;
    use lidarseg_runtime::classes::Role;
    use lidarseg_runtime::tools::metrics::ClassScore;

    fn cell_of(method: &str, shots: usize, seed: u64, base: f64, novel: f64) -> Cell {
        Cell {
            method: method.to_string(),
            trains: "all".to_string(),
            shots,
            seed,
            scores: Scores {
                miou_base: base,
                miou_base_present: base,
                miou_novel: novel,
                miou: (base * 15.0 + novel * 4.0) / 19.0,
                accuracy: 90.0,
                classes: vec![ClassScore {
                    id: 1,
                    name: "car".to_string(),
                    role: Role::Novel,
                    iou: Some(novel),
                    points: 10,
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
            cell_of("ours", 10, 0, 50.0, 20.0),
            cell_of("ours", 100, 0, 52.0, 40.0),
            cell_of("lwf", 10, 0, 48.0, 18.0),
            cell_of("uce", 10, 0, 47.0, 19.0),
        ];
        let (md, csv) = table_one(&cells, &[10, 100]);
        assert!(
            md.contains("| ours | 50.0 / 20.0 / 43.7 | 52.0 / 40.0 / 49.5 |"),
            "{md}"
        );
        assert!(md.contains("| lwf | 48.0 / 18.0 / 41.7 | — |"), "{md}");
        assert!(md.contains("Seed 0."), "{md}");
        assert_eq!(csv.lines().count(), 5);
        let (md, _) = table_two(&cells);
        assert!(md.contains("| ours | 100 | 1 | 40.0 |"), "{md}");
        let (md, csv) = table_three(&cells, &[10, 100]);
        assert!(
            md.contains("| uce | all | 47.0 / 19.0 / 41.1 | — |") && !md.contains("ours"),
            "{md}"
        );
        assert_eq!(csv.lines().count(), 2);
        let svg = plot_svg(&cells, &[10, 100]);
        assert_eq!(svg.matches("<polyline").count(), 3 * 3);
        assert_eq!(svg.matches("error-bar").count(), 0);
        assert!(svg.contains(">lwf</text>"));
    }

    #[test]
    fn seeds_are_summarised_as_mean_and_deviation() {
        let cells = vec![
            cell_of("ours", 10, 0, 30.0, 20.0),
            cell_of("ours", 10, 1, 32.0, 22.0),
            cell_of("ours", 10, 2, 34.0, 27.0),
            cell_of("ours", 100, 0, 40.0, 30.0),
            cell_of("gfss", 10, 0, 36.0, 18.0),
            cell_of("gfss", 10, 1, 36.0, 18.0),
            cell_of("gfss", 10, 2, 36.0, 18.0),
        ];
        let (md, csv) = table_one(&cells, &[10, 100]);
        assert!(
            md.contains("| ours | 32.0 ± 2.0 / 23.0 ± 3.6 / 30.1 ± 2.3 |"),
            "{md}"
        );
        assert!(
            md.contains("| 40.0 / 30.0 / 37.9 (1 of 3 seeds) |"),
            "a figure of fewer seeds is marked: {md}"
        );
        assert!(md.contains("| gfss | 36.0 ± 0.0 / 18.0 ± 0.0 /"), "{md}");
        assert!(md.contains("over seeds 0, 1, 2."), "{md}");
        assert!(csv.contains("\nours,10,3,32.00,2.00,23.00,3.61,"), "{csv}");
        let (md, csv) = table_two(&cells);
        assert!(md.contains("| ours | 10 | 3 | 23.0 |"), "{md}");
        assert!(md.contains("Means over seeds 0, 1, 2."), "{md}");
        assert_eq!(csv.lines().count(), 1 + 3, "one row per method and shots");
        let svg = plot_svg(&cells, &[10, 100]);
        assert_eq!(
            svg.matches("error-bar").count(),
            3 * 2,
            "ours and gfss at 10 shots, in each panel"
        );
    }
}
