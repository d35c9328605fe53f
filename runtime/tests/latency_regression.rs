//! Latency regression tests: `lidarseg bench` in a short mode, asserting only what does not
//! depend on the machine's speed — every processed scan was the newest available (no
//! queueing), our own stages stay under 10% of the networks' time in the same run, and
//! `--compare` fails naming the figure that regressed. One test function, so that no other
//! test of this binary runs beside the timed runs. (Zero allocations on the hot path:
//! `hot_path_alloc.rs`.) The p99/p50 spread is printed, not asserted: on this shared machine
//! tract alone spreads 1.3-1.7 over 40 scans, so no bound on it would be a test of our code.

mod common;

use common::output_text;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Runs `lidarseg bench ARGS --json OUT` from the repository root; returns the report, or
/// the output when the command failed.
fn bench(args: &[&str], json: &Path) -> Result<Value, String> {
    let out = Command::new(env!("CARGO_BIN_EXE_lidarseg"))
        .current_dir(repo())
        .arg("bench")
        .args(args)
        .arg("--json")
        .arg(json)
        .output()
        .unwrap();
    let text = output_text(&out);
    println!("{text}");
    if !out.status.success() {
        return Err(text);
    }
    let report = std::fs::read_to_string(json).unwrap();
    Ok(serde_json::from_str(&report).unwrap())
}

fn stage<'a>(report: &'a Value, name: &str) -> &'a Value {
    report["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == name)
        .unwrap_or_else(|| panic!("no stage {name} in {report}"))
}

fn ms(report: &Value, name: &str, key: &str) -> f64 {
    stage(report, name)[key].as_f64().unwrap()
}

#[test]
fn the_default_bundle_keeps_its_latency_contract() {
    let dir = tempfile::tempdir().unwrap();

    // The engine alone: own stages against the networks. This machine is shared: a run
    // disturbed by a neighbour is repeated, up to three times, and the last must hold; a
    // real regression fails all three.
    let engine_json = dir.path().join("engine.json");
    let mut last: Option<(f64, Value)> = None;
    for _ in 0..3 {
        let engine = bench(&["--scans", "40"], &engine_json).unwrap();
        // Fastest against fastest: each stage's least-disturbed cost.
        let own_ratio = ms(&engine, "own stages", "min_ms")
            / (ms(&engine, "backbone", "min_ms") + ms(&engine, "head", "min_ms"));
        let spread = ms(&engine, "total", "p99_ms") / ms(&engine, "total", "p50_ms");
        println!("own stages / networks {own_ratio:.3}, total p99 / p50 {spread:.2}");
        let held = own_ratio < 0.10;
        last = Some((own_ratio, engine));
        if held {
            break;
        }
    }
    let (own_ratio, engine) = last.unwrap();
    assert!(
        own_ratio < 0.10,
        "own stages take {:.1}% of the networks' time",
        own_ratio * 100.0
    );

    // The full loop over iceoryx2: every processed scan was the newest one available, and
    // every scan was labelled or counted as dropped (the bench fails otherwise).
    let ipc = bench(&["--ipc", "--scans", "40"], &dir.path().join("ipc.json")).unwrap();
    assert_eq!(ipc["scans"], 40);
    assert_eq!(ipc["stale"], 0, "scans waited behind newer ones");
    let labelled = stage(&ipc, "end-to-end")["count"].as_u64().unwrap();
    assert_eq!(labelled + ipc["drops"].as_u64().unwrap(), 40);

    // A baseline ten times faster than this machine: the comparison must fail and say where.
    let mut fast = engine.clone();
    for s in fast["stages"].as_array_mut().unwrap() {
        for key in ["p50_ms", "p90_ms", "p99_ms"] {
            s[key] = Value::from(s[key].as_f64().unwrap() / 10.0);
        }
    }
    let baseline = dir.path().join("fast.json");
    std::fs::write(&baseline, serde_json::to_string(&fast).unwrap()).unwrap();
    let err = bench(
        &["--scans", "5", "--compare", baseline.to_str().unwrap()],
        &dir.path().join("again.json"),
    )
    .unwrap_err();
    assert!(err.contains("REGRESSION backbone p50 ms"), "{err}");
}
