//! The figures of one `lidarseg bench` run: the printed table, the JSON a regression job
//! saves, and the comparison against a saved run.

use std::fmt;
use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use lidarseg_runtime::bundle::manifest::Manifest;
use lidarseg_runtime::fs::write_atomic;
use lidarseg_runtime::stats::Histogram;

/// One stage's latency distribution, in milliseconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageRow {
    /// Stage name.
    pub name: String,
    /// Observations.
    pub count: u64,
    /// Smallest observation: the stage's cost with the least interference.
    pub min_ms: f64,
    /// Median.
    pub p50_ms: f64,
    /// 90th percentile.
    pub p90_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Largest observation.
    pub max_ms: f64,
    /// p99 - p50.
    pub jitter_ms: f64,
}

impl StageRow {
    /// The row of `h`.
    pub fn of(name: &str, h: &Histogram) -> Self {
        let ms = |q: f64| h.quantile(q).as_secs_f64() * 1e3;
        let (p50, p99) = (ms(0.5), ms(0.99));
        Self {
            name: name.to_string(),
            count: h.count(),
            min_ms: h.min().as_secs_f64() * 1e3,
            p50_ms: p50,
            p90_ms: ms(0.9),
            p99_ms: p99,
            max_ms: h.max().as_secs_f64() * 1e3,
            jitter_ms: p99 - p50,
        }
    }
}

/// Everything a bench run measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchReport {
    /// The bundle timed, `id version N`.
    pub bundle: String,
    /// `in-process` or `ipc`.
    pub mode: String,
    /// Scans per second sent.
    pub rate_hz: f64,
    /// Scans timed.
    pub scans: u64,
    /// The latency budget (the sensor's period).
    pub budget_ms: f64,
    /// Backbone + head GFLOP per scan.
    pub gflop: f64,
    /// GFLOP over the median backbone + head time.
    pub gflops_per_s: f64,
    /// Our own stages (projection, argmax, points/kNN) over the networks' time, medians.
    pub own_ratio: f64,
    /// Scans whose processing exceeded the budget (in-process) or were flagged late (ipc).
    pub deadline_misses: u64,
    /// Scans dropped because a newer one arrived first.
    pub drops: u64,
    /// Processed scans that were not the newest available when processing started.
    pub stale: u64,
    /// Per-stage latency.
    pub stages: Vec<StageRow>,
}

impl BenchReport {
    /// A report for `manifest`'s bundle from the measured rows and counts.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        manifest: &Manifest,
        mode: &str,
        rate_hz: f64,
        scans: u64,
        stages: Vec<StageRow>,
        deadline_misses: u64,
        drops: u64,
        stale: u64,
    ) -> Self {
        let p50 = |name: &str| {
            stages
                .iter()
                .find(|r| r.name == name)
                .map_or(0.0, |r| r.p50_ms)
        };
        let networks_ms = p50("backbone") + p50("head");
        let own_ms = p50("project") + p50("argmax") + p50("points/kNN");
        let flops = manifest.backbone.as_ref().map_or(0, |b| b.flops) + manifest.head.flops;
        let gflop = flops as f64 / 1e9;
        Self {
            bundle: format!("{} version {}", manifest.bundle.id, manifest.bundle.version),
            mode: mode.to_string(),
            rate_hz,
            scans,
            budget_ms: manifest.sensor.scan_period().as_secs_f64() * 1e3,
            gflop,
            gflops_per_s: if networks_ms > 0.0 {
                gflop / (networks_ms / 1e3)
            } else {
                0.0
            },
            own_ratio: if networks_ms > 0.0 {
                own_ms / networks_ms
            } else {
                0.0
            },
            deadline_misses,
            drops,
            stale,
            stages,
        }
    }

    /// The table `bench` prints.
    pub fn table(&self) -> String {
        let mut out = format!(
            "bench of {} ({}, {} scans at {} Hz, budget {:.0} ms)\n",
            self.bundle, self.mode, self.scans, self.rate_hz, self.budget_ms
        );
        out.push_str(&format!(
            "  {:<12} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
            "stage", "scans", "p50 ms", "p90 ms", "p99 ms", "max ms", "jitter"
        ));
        for r in &self.stages {
            out.push_str(&format!(
                "  {:<12} {:>6} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2}\n",
                r.name, r.count, r.p50_ms, r.p90_ms, r.p99_ms, r.max_ms, r.jitter_ms
            ));
        }
        out.push_str(&format!(
            "  deadline misses {}  drops {}  not-newest {}  model {:.2} GFLOP at {:.1} GFLOP/s  own stages / networks {:.1}%\n",
            self.deadline_misses,
            self.drops,
            self.stale,
            self.gflop,
            self.gflops_per_s,
            self.own_ratio * 100.0
        ));
        out
    }

    /// Writes the report as JSON to `path`, atomically.
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(self).context("encoding the bench report")?;
        write_atomic(path, text.as_bytes())?;
        Ok(())
    }

    /// Reads a report saved by [`save`](Self::save).
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not a `lidarseg bench --json` report", path.display()))
    }
}

/// One figure worse than its baseline by more than the tolerance.
#[derive(Debug, Clone, PartialEq)]
pub struct Regression {
    /// What was measured, e.g. `backbone p99`.
    pub figure: String,
    /// The baseline's value.
    pub baseline: f64,
    /// This run's value.
    pub current: f64,
}

impl fmt::Display for Regression {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let change = if self.baseline > 0.0 {
            format!("{:+.0}%", (self.current / self.baseline - 1.0) * 100.0)
        } else {
            "new".to_string()
        };
        write!(
            f,
            "{}: {:.3} against baseline {:.3} ({change})",
            self.figure, self.current, self.baseline
        )
    }
}

/// The figures of `current` worse than in `baseline` by more than `tolerance` (0.1 = 10%):
/// stage p50/p90/p99 and the counts (misses, drops, not-newest) higher, GFLOP/s lower.
pub fn compare(baseline: &BenchReport, current: &BenchReport, tolerance: f64) -> Vec<Regression> {
    let mut out = Vec::new();
    let mut higher_is_worse = |figure: String, b: f64, c: f64| {
        if c > b * (1.0 + tolerance) && c > b {
            out.push(Regression {
                figure,
                baseline: b,
                current: c,
            });
        }
    };
    for cur in &current.stages {
        let Some(base) = baseline.stages.iter().find(|b| b.name == cur.name) else {
            continue;
        };
        higher_is_worse(format!("{} p50 ms", cur.name), base.p50_ms, cur.p50_ms);
        higher_is_worse(format!("{} p90 ms", cur.name), base.p90_ms, cur.p90_ms);
        higher_is_worse(format!("{} p99 ms", cur.name), base.p99_ms, cur.p99_ms);
    }
    let rate = |count: u64, scans: u64| count as f64 / scans.max(1) as f64;
    for (name, b, c) in [
        (
            "deadline misses per scan",
            rate(baseline.deadline_misses, baseline.scans),
            rate(current.deadline_misses, current.scans),
        ),
        (
            "drops per scan",
            rate(baseline.drops, baseline.scans),
            rate(current.drops, current.scans),
        ),
        (
            "not-newest per scan",
            rate(baseline.stale, baseline.scans),
            rate(current.stale, current.scans),
        ),
    ] {
        higher_is_worse(name.to_string(), b, c);
    }
    if current.gflops_per_s < baseline.gflops_per_s * (1.0 - tolerance) {
        out.push(Regression {
            figure: "GFLOP/s".to_string(),
            baseline: baseline.gflops_per_s,
            current: current.gflops_per_s,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(backbone_p99: f64, drops: u64, gflops: f64) -> BenchReport {
        let row = |name: &str, p: f64| StageRow {
            name: name.to_string(),
            count: 100,
            min_ms: p,
            p50_ms: p,
            p90_ms: p,
            p99_ms: p,
            max_ms: p,
            jitter_ms: 0.0,
        };
        BenchReport {
            bundle: "b version 1".to_string(),
            mode: "in-process".to_string(),
            rate_hz: 10.0,
            scans: 100,
            budget_ms: 100.0,
            gflop: 1.0,
            gflops_per_s: gflops,
            own_ratio: 0.1,
            deadline_misses: 0,
            drops,
            stale: 0,
            stages: vec![row("project", 5.0), row("backbone", backbone_p99)],
        }
    }

    #[test]
    fn figures_within_the_tolerance_pass_and_worse_ones_are_named() {
        let base = report(50.0, 0, 20.0);
        assert!(compare(&base, &report(54.0, 0, 19.0), 0.1).is_empty());
        let worse = compare(&base, &report(60.0, 3, 15.0), 0.1);
        let figures: Vec<&str> = worse.iter().map(|r| r.figure.as_str()).collect();
        assert_eq!(
            figures,
            [
                "backbone p50 ms",
                "backbone p90 ms",
                "backbone p99 ms",
                "drops per scan",
                "GFLOP/s"
            ]
        );
        assert!(worse[0].to_string().contains("+20%"), "{}", worse[0]);
    }

    #[test]
    fn a_report_survives_its_json() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bench.json");
        let r = report(50.0, 1, 20.0);
        r.save(&path).unwrap();
        assert_eq!(BenchReport::load(&path).unwrap(), r);
        std::fs::write(&path, "{\"bundle\": 1}").unwrap();
        let err = BenchReport::load(&path).unwrap_err().to_string();
        assert!(err.contains("bench.json"), "{err}");
    }
}
