//! The latency table every command that times scans prints (`serve`, `replay`, `demo`).

use lidarseg_runtime::stats::Histogram;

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
