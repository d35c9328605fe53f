//! What `replay` and `demo` print at the end of a drive.

use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::ipc::wire::stage;
use lidarseg_runtime::stats::Histogram;
use lidarseg_runtime::tools::metrics::Scores;

use super::drive::DriveReport;
use crate::table::latency_table;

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
