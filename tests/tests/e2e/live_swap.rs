//! Live swap with real processes: a `lidarseg serve` process labels scans streamed at 10 Hz
//! while this process deploys a fine-tuned bundle (export's `deploy`), a head-only bundle,
//! rolls back, and offers it bundles it must refuse. No scan may be lost, every label must
//! carry the version of the model that computed it, and serving must go on through refusals.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use burn::tensor::Device;

use lidarseg_export::bundle::deploy::{DeployOptions, deploy};
use lidarseg_export::model::{Head, ModelConfig, SegmentationModel};
use lidarseg_runtime::bundle::manifest::BundleKind;
use lidarseg_runtime::classes::table::ClassTable;
use lidarseg_runtime::ipc::control::ControlClient;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::ipc::vehicle::{LabelsReceiver, ScanSender};
use lidarseg_runtime::ipc::wire::{ControlRequest, ControlResponse, answer};
use lidarseg_runtime::tools::street::street_scan;
use lidarseg_tests::{
    dataset_classes, repo, tiny_base_bundle, tiny_meta, tiny_sensor, trained_tiny,
    write_tiny_bundle,
};

/// The `lidarseg` binary cargo built beside this test binary.
fn runtime_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let bin = exe
        .parent()
        .and_then(Path::parent)
        .unwrap()
        .join("lidarseg");
    assert!(
        bin.is_file(),
        "{} is missing: build it with `cargo test --workspace` (or `cargo build -p lidarseg-runtime`)",
        bin.display()
    );
    bin
}

struct Runtime(Child);

impl Drop for Runtime {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// What the vehicle saw of one scan.
#[derive(Debug, Clone, Copy)]
struct Seen {
    sequence: u64,
    sent: Instant,
    latency: Duration,
    version: u32,
    dropped_before: u32,
}

/// A head-only or full bundle of `model` with `table`, id `id`, version `version`, at `out`.
fn bundle_of(
    model: &SegmentationModel,
    table: ClassTable,
    id: &str,
    version: u32,
    kind: BundleKind,
    out: &Path,
) {
    let mut meta = tiny_meta(id, table);
    meta.version = version;
    write_tiny_bundle(model, meta, kind, out);
}

/// Streams street scans at 10 Hz until `stop`, then waits for the last labels.
fn vehicle(names: ServiceNames, stop: Arc<AtomicBool>) -> (u64, Vec<Seen>) {
    let sensor = tiny_sensor();
    let mut sender = ScanSender::new(&names, "swap-vehicle", sensor.max_points, 0).unwrap();
    let receiver = LabelsReceiver::new(&names, "swap-vehicle-rx").unwrap();
    let period = Duration::from_millis(100);
    let mut points = Vec::new();
    let mut sent_at = Vec::new();
    let mut seen = Vec::new();
    let record = |h: lidarseg_runtime::ipc::wire::LabelsHeader,
                  sent_at: &[Instant],
                  seen: &mut Vec<Seen>| {
        let sent = sent_at[h.sequence as usize];
        seen.push(Seen {
            sequence: h.sequence,
            sent,
            latency: sent.elapsed(),
            version: h.bundle_version,
            dropped_before: h.dropped_before,
        });
    };
    let start = Instant::now();
    let mut i = 0u64;
    while !stop.load(Ordering::Relaxed) {
        street_scan(&sensor, i as usize, sensor.max_points, &mut points);
        sent_at.push(Instant::now());
        sender.send(&points, 0).unwrap();
        i += 1;
        let next = start + period * i as u32;
        while let Some(left) = next.checked_duration_since(Instant::now()) {
            if let Some(s) = receiver.receive(left).unwrap() {
                record(*s.user_header(), &sent_at, &mut seen);
            }
        }
    }
    // The last scan is never overwritten: wait for its labels.
    while seen.last().is_none_or(|s| s.sequence + 1 < i) {
        let s = receiver
            .receive(Duration::from_secs(20))
            .unwrap()
            .expect("labels of the last scan within 20 s");
        record(*s.user_header(), &sent_at, &mut seen);
    }
    (i, seen)
}

/// One control operation and when it was asked and answered.
struct Op {
    what: &'static str,
    asked: Instant,
    answered: Instant,
    from: u32,
    to: u32,
}

fn expect_ok(what: &str, r: &ControlResponse, version: u32, classes: u32) {
    assert_eq!(r.answer, answer::OK, "{what}: {}", r.message());
    assert_eq!(r.classes.bundle_version, version, "{what}: {}", r.message());
    assert_eq!(r.classes.count, classes, "{what}");
}

fn expect_refused(what: &str, r: &ControlResponse, reason: &str, serving: u32) {
    assert_eq!(r.answer, answer::REFUSED, "{what} was not refused");
    assert!(
        r.message().contains(reason),
        "{what}: `{}` does not say `{reason}`",
        r.message()
    );
    assert_eq!(
        r.classes.bundle_version, serving,
        "{what} changed the model"
    );
}

#[test]
fn bundles_swap_live_without_losing_a_scan_and_refusals_keep_the_model() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let staging = dir.path().join("staging");
    std::fs::create_dir_all(&root).unwrap();
    let classes = dataset_classes();
    let features = ModelConfig::tiny().feature_channels();
    let device = Device::flex();

    // Base (version 3, outside the root), fine-tuned (4), a new head for it (5), and a head
    // trained on another backbone.
    let (_, base) = tiny_base_bundle(dir.path());
    let mut tuned = trained_tiny(16, 2);
    tuned
        .push_head(Head::new(features, 4, &device).unwrap())
        .unwrap();
    let tuned_dir = staging.join("tuned");
    bundle_of(
        &tuned,
        ClassTable::with_novel(&classes),
        "tuned",
        4,
        BundleKind::Full,
        &tuned_dir,
    );
    let mut retuned = tuned.clone();
    retuned.heads = vec![
        Head::new(features, 16, &device).unwrap(),
        Head::new(features, 4, &device).unwrap(),
    ];
    let head_dir = staging.join("head");
    bundle_of(
        &retuned,
        ClassTable::with_novel(&classes),
        "tuned-head",
        5,
        BundleKind::HeadOnly,
        &head_dir,
    );
    bundle_of(
        &trained_tiny(16, 9),
        ClassTable::base(&classes),
        "other-head",
        6,
        BundleKind::HeadOnly,
        &root.join("other-head"),
    );
    let corrupt = root.join("corrupt");
    bundle_of(
        &tuned,
        ClassTable::with_novel(&classes),
        "corrupt",
        7,
        BundleKind::Full,
        &corrupt,
    );
    let head_file = corrupt.join("head.onnx");
    let mut bytes = std::fs::read(&head_file).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x55;
    std::fs::write(&head_file, bytes).unwrap();

    let prefix = format!("lidarseg-swap-{}", std::process::id());
    let mut child = Command::new(runtime_binary())
        .current_dir(repo())
        .args(["serve", "--bundle"])
        .arg(&base)
        .arg("--bundle-root")
        .arg(&root)
        .args(["--prefix", &prefix])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut ready = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut ready)
        .unwrap();
    let _runtime = Runtime(child);
    assert!(
        ready.starts_with("serving bundle `base` version 3"),
        "{ready}"
    );

    let names = ServiceNames::new(&prefix);
    let stop = Arc::new(AtomicBool::new(false));
    let streaming = {
        let (names, stop) = (names.clone(), stop.clone());
        std::thread::spawn(move || vehicle(names, stop))
    };
    let control = ControlClient::new(&names, "swap-control").unwrap();
    let timeout = Duration::from_secs(60);
    let steady = Duration::from_millis(1500);
    let deploy_options = DeployOptions {
        root: root.clone(),
        name: None,
        prefix: prefix.clone(),
        timeout,
    };
    let mut ops = Vec::new();
    let mut time = |what, from, to, f: &mut dyn FnMut() -> ControlResponse| {
        std::thread::sleep(steady);
        let asked = Instant::now();
        let r = f();
        ops.push(Op {
            what,
            asked,
            answered: Instant::now(),
            from,
            to,
        });
        r
    };

    let r = time("full", 3, 4, &mut || {
        deploy(&tuned_dir, &deploy_options).unwrap().answer
    });
    expect_ok("deploying the fine-tuned bundle", &r, 4, 20);
    assert!(root.join("tuned-v4/manifest.toml").is_file());
    let r = time("head-only", 4, 5, &mut || {
        deploy(&head_dir, &deploy_options).unwrap().answer
    });
    expect_ok("deploying the head-only bundle", &r, 5, 20);
    assert_eq!(r.bundle_id(), "tuned-head");
    let r = time("rollback", 5, 4, &mut || {
        control
            .request(ControlRequest::rollback(), timeout)
            .unwrap()
    });
    expect_ok("rolling back", &r, 4, 20);

    // Refusals while serving: each answered with its reason, the model untouched.
    let load = |path: &str| control.load(path, timeout).unwrap();
    expect_refused("a corrupt bundle", &load("corrupt"), "sha256", 4);
    expect_refused(
        "a bundle outside the root",
        &load(&tuned_dir.to_string_lossy()),
        "outside the bundle root",
        4,
    );
    expect_refused("a `..` path", &load("../staging/tuned"), "contains `..`", 4);
    expect_refused(
        "a head for another backbone",
        &load("other-head"),
        "its head needs backbone",
        4,
    );
    std::thread::sleep(steady);
    let status = control.request(ControlRequest::status(), timeout).unwrap();
    expect_ok("status", &status, 4, 20);
    assert_eq!(status.swaps, 3);
    // A late joiner gets the table once the runtime updates its connections (each tick).
    let late = LabelsReceiver::new(&names, "swap-classes").unwrap();
    let table = late
        .wait_for_classes(Duration::from_secs(5))
        .unwrap()
        .expect("a class table for a late joiner within 5 s");
    assert_eq!((table.bundle_version, table.count), (4, 20));

    stop.store(true, Ordering::Relaxed);
    let (sent, seen) = streaming.join().unwrap();

    // Every scan ends as labels or a counted drop.
    let dropped: u64 = seen.iter().map(|s| u64::from(s.dropped_before)).sum();
    assert_eq!(
        seen.len() as u64 + dropped,
        sent,
        "{} labelled, {dropped} dropped",
        seen.len()
    );

    // Versions change only at swaps: 3 -> 4 -> 5 -> 4, each inside its request's window.
    let mut changes = vec![seen[0].version];
    for pair in seen.windows(2) {
        if pair[1].version != pair[0].version {
            changes.push(pair[1].version);
        }
    }
    assert_eq!(changes, vec![3, 4, 5, 4]);
    for (i, op) in ops.iter().enumerate() {
        let since = i.checked_sub(1).map(|j| ops[j].answered);
        let until = ops.get(i + 1).map(|o| o.asked);
        for s in &seen {
            if s.sent < op.asked && since.is_none_or(|t| s.sent > t) {
                assert_eq!(
                    s.version, op.from,
                    "{}: scan {} sent before the request",
                    op.what, s.sequence
                );
            }
            if s.sent > op.answered && until.is_none_or(|t| s.sent < t) {
                assert_eq!(
                    s.version, op.to,
                    "{}: scan {} sent after the answer",
                    op.what, s.sequence
                );
            }
        }
    }

    // Drops and latency around each swap against steady state.
    let near = |s: &Seen| {
        ops.iter().any(|o| {
            s.sent + Duration::from_millis(200) >= o.asked
                && s.sent <= o.answered + Duration::from_millis(300)
        })
    };
    let (around, calm): (Vec<&Seen>, Vec<&Seen>) = seen.iter().partition(|s| near(s));
    let drops = |v: &[&Seen]| v.iter().map(|s| u64::from(s.dropped_before)).sum::<u64>();
    let mut calm_ms: Vec<f64> = calm.iter().map(|s| s.latency.as_secs_f64() * 1e3).collect();
    calm_ms.sort_by(f64::total_cmp);
    let p99 = calm_ms[((calm_ms.len() as f64 * 0.99).ceil() as usize).saturating_sub(1)];
    println!(
        "steady state: {} scans, {} dropped, end-to-end p50 {:.1} ms, p99 {p99:.1} ms",
        calm.len(),
        drops(&calm),
        calm_ms[calm_ms.len() / 2]
    );
    for op in &ops {
        let window: Vec<&Seen> = around
            .iter()
            .copied()
            .filter(|s| {
                s.sent + Duration::from_millis(200) >= op.asked
                    && s.sent <= op.answered + Duration::from_millis(300)
            })
            .collect();
        let worst = window.iter().map(|s| s.latency).max().unwrap_or_default();
        let first_new = seen
            .iter()
            .filter(|s| s.sent + s.latency >= op.asked)
            .find(|s| s.version == op.to)
            .map(|s| (s.sent + s.latency).duration_since(op.asked));
        println!(
            "{:>9}: answered in {:.0} ms, first labels of the new model {:.0} ms after the request; {} scans around it, worst end-to-end {:.1} ms, {} dropped",
            op.what,
            op.answered.duration_since(op.asked).as_secs_f64() * 1e3,
            first_new.unwrap_or_default().as_secs_f64() * 1e3,
            window.len(),
            worst.as_secs_f64() * 1e3,
            drops(&window)
        );
    }
    assert!(
        drops(&around) <= drops(&calm),
        "{} drops around swaps, {} in steady state",
        drops(&around),
        drops(&calm)
    );
}
