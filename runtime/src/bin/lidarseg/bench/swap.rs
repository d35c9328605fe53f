//! `lidarseg bench --ipc --swap ...`: swaps models while the bench drives scans, and reports
//! each swap's latency against steady state: how long the answer took, when the first labels
//! of the new model arrived, and the worst end-to-end latency and the drops of the scans
//! around it.

use std::time::{Duration, Instant};

use lidarseg_runtime::ipc::control::ControlClient;
use lidarseg_runtime::ipc::services::{ServiceNames, now_ns};
use lidarseg_runtime::ipc::wire::ControlRequest;

use crate::vehicle::drive::LabelledScan;

/// One swap the bench asked for and what the runtime answered.
#[derive(Debug, Clone)]
pub struct SwapOp {
    /// A bundle path inside the root, or `rollback`.
    pub spec: String,
    /// When it was asked, ns since the Unix epoch.
    pub asked_ns: u64,
    /// When it was answered, same clock.
    pub answered_ns: u64,
    /// The runtime's message.
    pub message: String,
    /// Whether it was carried out.
    pub ok: bool,
    /// The bundle version serving after it.
    pub version: u32,
}

/// Sends `specs` (bundle paths or `rollback`) one by one, evenly spread over `duration`
/// starting now, as a control client of the runtime under `names`.
pub fn run_swaps(
    names: &ServiceNames,
    specs: &[String],
    duration: Duration,
) -> anyhow::Result<Vec<SwapOp>> {
    let client = ControlClient::new(
        names,
        &format!("lidarseg-bench-control-{}", std::process::id()),
    )?;
    let start = Instant::now();
    let gap = duration / (specs.len() as u32 + 1);
    let mut ops = Vec::with_capacity(specs.len());
    for (k, spec) in specs.iter().enumerate() {
        if let Some(wait) = (start + gap * (k as u32 + 1)).checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let request = if spec == "rollback" {
            ControlRequest::rollback()
        } else {
            ControlRequest::load(spec)
                .ok_or_else(|| anyhow::anyhow!("--swap `{spec}` is too long a path"))?
        };
        let asked_ns = now_ns();
        let r = client.request(request, Duration::from_secs(60))?;
        ops.push(SwapOp {
            spec: spec.clone(),
            asked_ns,
            answered_ns: now_ns(),
            message: r.message(),
            ok: r.is_ok(),
            version: r.classes.bundle_version,
        });
    }
    Ok(ops)
}

/// Scans sent from 200 ms before a request to 300 ms after its answer count as around it.
fn around(scan: &LabelledScan, op: &SwapOp) -> bool {
    scan.timestamp_ns + 200_000_000 >= op.asked_ns
        && scan.timestamp_ns <= op.answered_ns + 300_000_000
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

/// The swap table: steady-state end-to-end p50/p99 and drops, then one row per swap.
pub fn swap_table(log: &[LabelledScan], ops: &[SwapOp]) -> String {
    let e2e = |s: &LabelledScan| s.received_ns.saturating_sub(s.timestamp_ns);
    let mut steady: Vec<u64> = log
        .iter()
        .filter(|s| !ops.iter().any(|o| around(s, o)))
        .map(e2e)
        .collect();
    steady.sort_unstable();
    let steady_drops: u64 = log
        .iter()
        .filter(|s| !ops.iter().any(|o| around(s, o)))
        .map(|s| u64::from(s.dropped_before))
        .sum();
    let pct = |q: f64| {
        steady
            .get(((steady.len() as f64 * q).ceil() as usize).saturating_sub(1))
            .copied()
            .unwrap_or(0)
    };
    let mut out = format!(
        "steady state: {} scans, {steady_drops} dropped, end-to-end p50 {:.1} ms, p99 {:.1} ms\n",
        steady.len(),
        ms(pct(0.5)),
        ms(pct(0.99))
    );
    out += &format!(
        "{:<28} {:>6} {:>9} {:>14} {:>7} {:>10} {:>7}\n",
        "swap", "result", "answer ms", "first new ms", "scans", "worst ms", "drops"
    );
    for op in ops {
        let window: Vec<&LabelledScan> = log.iter().filter(|s| around(s, op)).collect();
        let worst = window.iter().map(|s| e2e(s)).max().unwrap_or(0);
        let drops: u64 = window.iter().map(|s| u64::from(s.dropped_before)).sum();
        let first_new = log
            .iter()
            .filter(|s| s.received_ns >= op.asked_ns)
            .find(|s| s.bundle_version == op.version)
            .map_or(f64::NAN, |s| ms(s.received_ns - op.asked_ns));
        out += &format!(
            "{:<28} {:>6} {:>9.0} {:>14.0} {:>7} {:>10.1} {:>7}\n",
            op.spec,
            if op.ok { "ok" } else { "refused" },
            ms(op.answered_ns.saturating_sub(op.asked_ns)),
            first_new,
            window.len(),
            ms(worst),
            drops
        );
        if !op.ok {
            out += &format!("  {}\n", op.message);
        }
    }
    out
}
