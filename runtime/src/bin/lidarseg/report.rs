//! Tables printed by `serve`, `replay` and `demo`.

use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::ipc::wire::stage;
use lidarseg_runtime::metrics::Scores;
use lidarseg_runtime::stats::Histogram;

use super::drive::DriveReport;

/// Prints one row per `(name, histogram)`: count, p50, p99, max in milliseconds.
pub fn latency_table(title: &str, rows: &[(&str, &Histogram)]) {
    println!("{title}");
    println!(
        "  {:<12} {:>7} {:>9} {:>9} {:>9}",
        "stage", "scans", "p50 ms", "p99 ms", "max ms"
    );
    for (name, h) in rows {
        let (p50, p99, max) = h.summary_ms();
        println!(
            "  {name:<12} {:>7} {p50:>9.2} {p99:>9.2} {max:>9.2}",
            h.count()
        );
    }
}

/// Prints what a drive saw: counts, the latency table and the scores.
pub fn print_drive(report: &DriveReport, classes: &DatasetClasses) {
    println!(
        "sent {} scans to bundle {}: {} labelled ({} late, {} errors, {} with a wrong label count, {} not the newest scan), {} dropped by the runtime as older than the newest, {} unanswered",
        report.sent,
        report.bundle(),
        report.labelled,
        report.late,
        report.errors,
        report.mismatched,
        report.stale,
        report.dropped,
        report.unanswered()
    );
    let mut rows: Vec<(&str, &Histogram)> = stage::NAMES
        .iter()
        .copied()
        .zip(report.stages.iter())
        .collect();
    rows.push(("end-to-end", &report.end_to_end));
    latency_table(
        "latency (stages as the runtime measured them; end-to-end from scan timestamp to labels received)",
        &rows,
    );
    println!("{}", Scores::of(&report.matrix, classes).to_markdown());
    println!("classes under 30 IoU:");
    println!("{}", report.matrix.weak_classes_markdown(classes, 0.30));
}
