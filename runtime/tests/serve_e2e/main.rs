//! The runtime as a real process (`lidarseg serve`, spawned from the built binary) serving
//! the committed default bundle over iceoryx2 shared memory to this test, which plays the
//! vehicle: labels equal the in-process engine's, every scan ends as labels or a counted
//! drop, malformed scans get error-flagged labels and serving goes on, a second runtime on the
//! same prefix is refused, and real scans of two sensors (read from `../shared/data/real/`
//! where present) are served without an error flag. Hostile input — malformed scans, odd
//! sequences, bundle files that are not what they claim, services created with other
//! settings — is in [`hostile`]; signed bundles in [`signed`].

#[path = "../common/mod.rs"]
mod common;
mod hostile;
mod signed;

use common::output_text;

use std::ffi::OsStr;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use lidarseg_runtime::Point;
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::engine::load::open_full;
use lidarseg_runtime::engine::segmenter::Segmenter;
use lidarseg_runtime::ipc::control::ControlClient;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::ipc::vehicle::{LabelsReceiver, ScanSender};
use lidarseg_runtime::ipc::wire::{ControlRequest, ScanHeader, errors, flags, stage};
use lidarseg_runtime::projection::knn::KnnRefiner;
use lidarseg_runtime::serve::config::RuntimeConfig;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn bundle() -> PathBuf {
    repo().join("configs/bundles/synth-base")
}

/// `n` points spread over the HDL-64's field of view, 2-60 m away, deterministic.
fn scan(n: usize, seed: u64) -> Vec<Point> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    };
    (0..n)
        .map(|_| {
            let azimuth = next() * std::f32::consts::TAU;
            let elevation = (next() * 26.0 - 24.0).to_radians();
            let range = 2.0 + next() * 58.0;
            Point {
                x: range * elevation.cos() * azimuth.cos(),
                y: range * elevation.cos() * azimuth.sin(),
                z: range * elevation.sin() + 0.2 * (azimuth * 7.0).sin(),
                remission: next(),
            }
        })
        .collect()
}

/// A `lidarseg serve` process; killed when dropped.
struct Runtime(Child);

impl Drop for Runtime {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_runtime(prefix: &str) -> (Runtime, String) {
    spawn_runtime_with(prefix, &bundle())
}

fn spawn_runtime_with(prefix: &str, bundle: &Path) -> (Runtime, String) {
    spawn_runtime_args(prefix, bundle, &[])
}

/// `lidarseg serve` on `bundle` and `prefix` with `extra` arguments, and its first line.
fn spawn_runtime_args(prefix: &str, bundle: &Path, extra: &[&OsStr]) -> (Runtime, String) {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let mut child = Command::new(env!("CARGO_BIN_EXE_lidarseg"))
        .current_dir(repo())
        .args(["serve", "--bundle"])
        .arg(bundle)
        .args(["--prefix", prefix])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    (Runtime(child), line)
}

fn in_process_engine() -> Segmenter {
    let config = RuntimeConfig::load(&repo().join("configs/runtime.toml")).unwrap();
    let classes = DatasetClasses::load(&repo().join(&config.classes)).unwrap();
    let knn = config.knn.config().map(|k| KnnRefiner::new(k).unwrap());
    let mut s = Segmenter::new(
        open_full(&bundle(), 1).unwrap(),
        knn,
        classes.ignore_id(),
        config.helper_thread,
    )
    .unwrap();
    s.warm().unwrap();
    s
}

#[test]
fn a_real_runtime_process_serves_labels_over_shared_memory() {
    let prefix = format!("lidarseg-e2e-{}", std::process::id());
    let (_runtime, ready) = spawn_runtime(&prefix);
    assert!(ready.starts_with("serving bundle `synth-base`"), "{ready}");
    let names = ServiceNames::new(&prefix);
    let mut engine = in_process_engine();
    let max = engine.max_points();
    let mut sender = ScanSender::new(&names, "e2e-vehicle", max + 8, 100).unwrap();
    let receiver = LabelsReceiver::new(&names, "e2e-vehicle-rx").unwrap();
    // Each labels message copied out, so the shared-memory sample goes back at once.
    let next = |timeout: Duration| {
        receiver
            .receive(timeout)
            .unwrap()
            .map(|s| (*s.user_header(), s.payload().to_vec()))
    };
    let wait = Duration::from_secs(20);

    // Ping-pong: each scan's labels equal the in-process engine's, one per point.
    for seed in 0..5 {
        let points = scan(20_000 + 1000 * seed as usize, seed);
        let header = sender.send(&points, 3).unwrap();
        let (h, labels) = next(wait).expect("labels within 20 s");
        assert_eq!(h.sequence, header.sequence);
        assert_eq!(h.timestamp_ns, header.timestamp_ns);
        assert_eq!(h.flags & flags::ERROR, 0, "{h:?}");
        assert_eq!(labels.len(), points.len());
        assert_eq!(h.point_count as usize, points.len());
        let mut want = vec![0u8; points.len()];
        engine.process(&points, &mut want).unwrap();
        assert_eq!(labels, want, "scan {seed}");
    }
    // The receiver joined after the runtime published its table: it arrives with the
    // runtime's next connection update (every 500 ms tick), which five fast scans may precede.
    let classes = receiver
        .wait_for_classes(Duration::from_secs(5))
        .unwrap()
        .expect("a class table published within 5 s");
    assert_eq!(classes.count, 16);

    // Malformed scans: error-flagged labels, and the runtime keeps serving.
    let points = scan(1000, 9);
    let lying = ScanHeader {
        sequence: 105,
        timestamp_ns: 1,
        point_count: 999,
        sensor_id: 3,
    };
    sender.send_with_header(&points, lying).unwrap();
    let (h, labels) = next(wait).unwrap();
    assert_eq!(h.error, errors::COUNT_MISMATCH);
    assert_ne!(h.flags & flags::ERROR, 0);
    assert!(labels.iter().all(|&l| l == 0));

    let too_many = scan(max + 1, 10);
    let header = ScanHeader {
        sequence: 106,
        timestamp_ns: 1,
        point_count: too_many.len() as u32,
        sensor_id: 3,
    };
    sender.send_with_header(&too_many, header).unwrap();
    let (h, labels) = next(wait).unwrap();
    assert_eq!(h.error, errors::TOO_MANY_POINTS);
    assert!(labels.is_empty());

    let invalid = vec![Point::new(f32::NAN, 0.0, 0.0, 0.0); 500];
    let header = ScanHeader {
        sequence: 107,
        timestamp_ns: 1,
        point_count: 500,
        sensor_id: 3,
    };
    sender.send_with_header(&invalid, header).unwrap();
    let (h, labels) = next(wait).unwrap();
    assert_eq!(h.error, errors::NO_VALID_POINTS);
    assert_eq!(labels.len(), 500);

    // A burst far faster than the engine: only the newest scan waits, the overwritten ones
    // are counted, and every scan ends as labels or as a counted drop.
    let burst = 12u64;
    let points = scan(20_000, 11);
    let first = sender.send(&points, 3).unwrap().sequence;
    for _ in 1..burst {
        sender.send(&points, 3).unwrap();
    }
    let (mut labelled, mut dropped) = (0u64, 0u64);
    while let Some((h, labels)) = next(Duration::from_secs(3)) {
        assert!(h.sequence >= first && h.sequence < first + burst, "{h:?}");
        labelled += 1;
        dropped += u64::from(h.dropped_before);
        assert_eq!(labels.len(), points.len());
    }
    assert_eq!(
        labelled + dropped,
        burst,
        "{labelled} labelled, {dropped} dropped"
    );
    assert!(dropped > 0, "a burst of {burst} scans dropped none");
}

#[test]
fn a_second_runtime_on_the_same_prefix_is_refused() {
    let prefix = format!("lidarseg-e2e-twice-{}", std::process::id());
    let (_first, ready) = spawn_runtime(&prefix);
    assert!(ready.starts_with("serving"), "{ready}");
    let out = Command::new(env!("CARGO_BIN_EXE_lidarseg"))
        .current_dir(repo())
        .args(["serve", "--bundle"])
        .arg(bundle())
        .args(["--prefix", &prefix])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("another runtime already serves prefix `{prefix}`")),
        "{err}"
    );
}

/// A copy of the default bundle in `root`/`name`; returns its directory.
fn copy_bundle(root: &Path, name: &str) -> PathBuf {
    let copy = root.join(name);
    std::fs::create_dir(&copy).unwrap();
    for file in ["manifest.toml", "backbone.onnx", "head.onnx"] {
        std::fs::copy(bundle().join(file), copy.join(file)).unwrap();
    }
    copy
}

/// Sends SIGINT to `runtime`; how long it took to exit, or `None` if it still ran after
/// `limit`.
fn interrupt(runtime: &mut Runtime, limit: Duration) -> Option<Duration> {
    let pid = libc::pid_t::try_from(runtime.0.id()).unwrap();
    let asked = Instant::now();
    // SAFETY: kill(2) on the child this test spawned and has not reaped.
    unsafe {
        libc::kill(pid, libc::SIGINT);
    }
    while asked.elapsed() < limit {
        if runtime.0.try_wait().unwrap().is_some() {
            return Some(asked.elapsed());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

/// The engine's processing period, from a few scans sent one at a time.
fn processing_period(
    sender: &mut ScanSender,
    receiver: &LabelsReceiver,
    points: &[Point],
) -> Duration {
    let mut totals = Vec::new();
    for _ in 0..4 {
        sender.send(points, 1).unwrap();
        let labels = receiver.receive(Duration::from_secs(20)).unwrap().unwrap();
        totals.push(labels.user_header().stage_ns[stage::TOTAL]);
    }
    totals.sort_unstable();
    Duration::from_nanos(u64::from(totals[totals.len() / 2]))
}

/// Publishes `points` at three times the rate `period` allows until `stop`, taking the labels;
/// returns the scans sent and the drops the labels reported.
fn overload(
    names: &ServiceNames,
    points: &[Point],
    period: Duration,
    stop: &AtomicBool,
) -> (u64, u64) {
    let mut sender = ScanSender::new(names, "overload-control-vehicle", 40_000, 0).unwrap();
    let receiver = LabelsReceiver::new(names, "overload-control-vehicle-rx").unwrap();
    let (mut sent, mut dropped) = (0u64, 0u64);
    while !stop.load(Ordering::SeqCst) {
        let due = Instant::now() + period / 3;
        while let Some(l) = receiver
            .receive(due.saturating_duration_since(Instant::now()))
            .unwrap()
        {
            dropped += u64::from(l.user_header().dropped_before);
            if Instant::now() >= due {
                break;
            }
        }
        sender.send(points, 1).unwrap();
        sent += 1;
    }
    (sent, dropped)
}

/// While scans arrive three times faster than the runtime processes them, `status`, `load`
/// and `rollback` are each answered, and SIGINT stops the runtime: control is never starved.
#[test]
fn control_is_answered_and_sigint_stops_the_runtime_under_overload() {
    let prefix = format!("lidarseg-e2e-overload-control-{}", std::process::id());
    let root = tempfile::tempdir().unwrap();
    copy_bundle(root.path(), "copy");
    let (mut runtime, ready) = spawn_runtime_args(
        &prefix,
        &bundle(),
        &["--bundle-root".as_ref(), root.path().as_os_str()],
    );
    assert!(ready.starts_with("serving"), "{ready}");
    let names = ServiceNames::new(&prefix);
    let points = scan(30_000, 23);
    let period = {
        let mut sender = ScanSender::new(&names, "overload-control-probe", 40_000, 0).unwrap();
        let receiver = LabelsReceiver::new(&names, "overload-control-probe-rx").unwrap();
        processing_period(&mut sender, &receiver, &points)
    };
    let stop = AtomicBool::new(false);
    let client = ControlClient::new(&names, "overload-control-client").unwrap();
    let (answers, exited, (sent, dropped)) = std::thread::scope(|scope| {
        let publisher = scope.spawn(|| overload(&names, &points, period, &stop));
        // Let the overload build up.
        std::thread::sleep(period * 10);
        let mut answers = Vec::new();
        for (what, request) in [
            ("status", ControlRequest::status()),
            ("load", ControlRequest::load("copy").unwrap()),
            ("rollback", ControlRequest::rollback()),
        ] {
            let asked = Instant::now();
            let answer = client.request(request, Duration::from_secs(60)).unwrap();
            assert!(answer.is_ok(), "{what}: {}", answer.message());
            answers.push((what, asked.elapsed()));
        }
        let exited = interrupt(&mut runtime, Duration::from_secs(10));
        stop.store(true, Ordering::SeqCst);
        (answers, exited, publisher.join().unwrap())
    });
    println!(
        "overload of {sent} scans at 3x a {period:?} processing period ({dropped} dropped): answers {answers:?}; SIGINT stopped the runtime after {exited:?}"
    );
    assert!(dropped > 0, "the scans did not overload the runtime");
    assert!(
        exited.is_some(),
        "SIGINT did not stop the overloaded runtime within 10 s"
    );
}

#[test]
fn overload_keeps_only_the_newest_scan_waiting() {
    let prefix = format!("lidarseg-e2e-overload-{}", std::process::id());
    let (_runtime, ready) = spawn_runtime(&prefix);
    assert!(ready.starts_with("serving"), "{ready}");
    let names = ServiceNames::new(&prefix);
    let mut sender = ScanSender::new(&names, "overload-vehicle", 40_000, 0).unwrap();
    let receiver = LabelsReceiver::new(&names, "overload-vehicle-rx").unwrap();
    let points = scan(30_000, 21);

    let period = processing_period(&mut sender, &receiver, &points);

    // Publish eight times faster than that, on a fixed schedule: this process shares the two
    // cores with the runtime, so a wait or a send may overrun, and the schedule does not let the
    // overruns add up. The period is measured while the other tests of this binary may share the
    // cores too, so the engine can run faster during the burst than while measured; at 8x it is
    // still overloaded by far (at 3x, paced from each send, it was not always: CI once saw 9
    // drops of 30).
    let sent = 30u64;
    let start = Instant::now();
    let first = sender.send(&points, 1).unwrap().sequence;
    let mut labelled = Vec::new();
    for k in 1..sent {
        let due = start + period * u32::try_from(k).unwrap() / 8;
        loop {
            let left = due.saturating_duration_since(std::time::Instant::now());
            if left < Duration::from_millis(1) {
                break;
            }
            if let Some(l) = receiver.receive(left).unwrap() {
                labelled.push(*l.user_header());
            }
        }
        sender.send(&points, 1).unwrap();
    }
    let burst = start.elapsed();
    while let Some(l) = receiver.receive(Duration::from_secs(3)).unwrap() {
        labelled.push(*l.user_header());
    }
    let ours: Vec<_> = labelled.iter().filter(|h| h.sequence >= first).collect();
    let dropped: u64 = ours.iter().map(|h| u64::from(h.dropped_before)).sum();
    assert_eq!(
        ours.len() as u64 + dropped,
        sent,
        "every scan is labelled or a counted drop"
    );
    // At 8x the engine's rate about seven eighths are overwritten; ask for a third, which holds
    // until the engine runs five times faster than measured.
    assert!(
        dropped * 3 >= sent,
        "at 8x the engine's measured rate scans must be dropped, not queued: {dropped} of {sent}"
    );
    // Only the newest scan waits: none is older at processing start than one processing
    // period (plus a quarter for the wake-up and the sender's own pacing).
    let max_total = ours
        .iter()
        .map(|h| h.stage_ns[stage::TOTAL])
        .max()
        .unwrap_or(0);
    for h in &ours {
        assert!(
            h.age_ns as f64 <= 1.25 * f64::from(max_total),
            "scan {} waited {} ns, a processing period is up to {max_total} ns",
            h.sequence,
            h.age_ns
        );
    }
    println!(
        "overload: period {period:?}, {sent} sent in {burst:?}, {} labelled, {dropped} dropped",
        ours.len()
    );
}

#[test]
fn a_killed_runtime_is_replaced_and_the_vehicle_side_reconnects() {
    let prefix = format!("lidarseg-e2e-kill-{}", std::process::id());
    let names = ServiceNames::new(&prefix);
    let (mut first, ready) = spawn_runtime(&prefix);
    assert!(ready.starts_with("serving"), "{ready}");
    let mut sender = ScanSender::new(&names, "kill-vehicle", 40_000, 0).unwrap();
    let receiver = LabelsReceiver::new(&names, "kill-vehicle-rx").unwrap();
    let points = scan(10_000, 31);
    let wait = Duration::from_secs(20);
    sender.send(&points, 1).unwrap();
    assert!(receiver.receive(wait).unwrap().is_some());

    // kill -9: no clean-up runs in the runtime; its ports are left behind as a dead node.
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    let (_second, ready) = spawn_runtime(&prefix);
    assert!(
        ready.starts_with("serving"),
        "the restarted runtime: {ready}"
    );
    // The same vehicle-side ports reach the new runtime.
    let mut answered = false;
    for _ in 0..5 {
        let sent = sender.send(&points, 1).unwrap();
        if let Some(labels) = receiver.receive(Duration::from_secs(10)).unwrap() {
            assert_eq!(labels.user_header().sequence, sent.sequence);
            assert_eq!(labels.payload().len(), points.len());
            answered = true;
            break;
        }
    }
    assert!(
        answered,
        "the vehicle got no labels from the restarted runtime"
    );
}

/// Not a test on its own: the publisher process of
/// `a_killed_publisher_is_replaced_and_serving_resumes`, started from this test binary with
/// `E2E_PUBLISHER_PREFIX` set; publishes a scan every 50 ms until killed.
#[test]
#[ignore = "helper process, started by another test"]
fn publisher_process() {
    let Ok(prefix) = std::env::var("E2E_PUBLISHER_PREFIX") else {
        return;
    };
    let names = ServiceNames::new(&prefix);
    let mut sender = ScanSender::new(&names, "e2e-publisher", 40_000, 0).unwrap();
    let points = scan(10_000, 41);
    loop {
        sender.send(&points, 2).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn spawn_publisher(prefix: &str) -> Runtime {
    let child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "publisher_process", "--ignored", "--nocapture"])
        .env("E2E_PUBLISHER_PREFIX", prefix)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    Runtime(child)
}

#[test]
fn a_killed_publisher_is_replaced_and_serving_resumes() {
    let prefix = format!("lidarseg-e2e-pubkill-{}", std::process::id());
    let names = ServiceNames::new(&prefix);
    let (_runtime, ready) = spawn_runtime(&prefix);
    assert!(ready.starts_with("serving"), "{ready}");
    let receiver = LabelsReceiver::new(&names, "pubkill-rx").unwrap();
    let labels_within = |seconds: u64| {
        let deadline = std::time::Instant::now() + Duration::from_secs(seconds);
        let mut n = 0;
        while std::time::Instant::now() < deadline && n < 3 {
            if receiver.receive(Duration::from_secs(1)).unwrap().is_some() {
                n += 1;
            }
        }
        n
    };
    let mut first = spawn_publisher(&prefix);
    assert_eq!(labels_within(30), 3, "labels from the first publisher");
    // kill -9 mid-stream, then a new publisher process takes its place.
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    let _second = spawn_publisher(&prefix);
    assert_eq!(
        labels_within(30),
        3,
        "labels after the publisher was replaced"
    );
}

/// The README's Python client (the `iceoryx2` package from PyPI, its own ctypes copies of the
/// wire types) gets exactly one label per point of the scan it publishes.
#[test]
#[ignore = "needs LIDARSEG_PYTHON, a python with iceoryx2==0.10.0 (.ci/run makes one)"]
fn the_python_client_gets_one_label_per_point() {
    let python = std::env::var("LIDARSEG_PYTHON").expect("LIDARSEG_PYTHON names the python");
    let prefix = format!("e2e-python-{}", std::process::id());
    let (_runtime, line) = spawn_runtime(&prefix);
    assert!(line.contains("serving bundle"), "{line}");
    let out = Command::new(python)
        .arg(repo().join("runtime/examples/python/client.py"))
        .arg(&prefix)
        .output()
        .unwrap();
    let text = output_text(&out);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("scan 1: 20000 labels"), "{text}");
}

/// The real scans of `../shared/data/real/` (see its README), when that folder is present.
fn real_scans() -> Option<PathBuf> {
    let dir = repo().join("../shared/data/real");
    dir.join("kitti-object-000008.bin").is_file().then_some(dir)
}

/// The points of a file of little-endian `f32` records of `fields` floats, the first four of
/// which are x, y, z and remission.
fn read_records(path: &Path, fields: usize) -> Vec<Point> {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(bytes.len() % (4 * fields), 0, "{}", path.display());
    bytes
        .chunks_exact(4 * fields)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes(c[4 * i..4 * i + 4].try_into().unwrap());
            Point::new(f(0), f(1), f(2), f(3))
        })
        .collect()
}

/// Sends `points` to a runtime serving `bundle`; returns the labels, the flags and the
/// error code of the answer.
fn serve_one(bundle: &Path, tag: &str, points: &[Point]) -> (Vec<u8>, u32, u32) {
    let prefix = format!("e2e-real-{tag}-{}", std::process::id());
    let (_runtime, ready) = spawn_runtime_with(&prefix, bundle);
    assert!(ready.starts_with("serving bundle"), "{ready}");
    let names = ServiceNames::new(&prefix);
    let mut sender = ScanSender::new(&names, "e2e-real", points.len(), 0).unwrap();
    let receiver = LabelsReceiver::new(&names, "e2e-real-rx").unwrap();
    let sent = sender.send(points, 0).unwrap();
    let sample = receiver
        .receive(Duration::from_secs(20))
        .unwrap()
        .expect("labels within 20 s");
    let h = *sample.user_header();
    assert_eq!(h.sequence, sent.sequence);
    (sample.payload().to_vec(), h.flags, h.error)
}

#[test]
fn real_scans_of_two_sensors_are_served_without_an_error_flag() {
    let Some(dir) = real_scans() else {
        eprintln!("skipped: ../shared/data/real is not here");
        return;
    };
    let kitti = read_records(&dir.join("kitti-object-000008.bin"), 4);
    let (labels, raised, error) = serve_one(&bundle(), "kitti", &kitti);
    assert_eq!((raised & flags::ERROR, error), (0, 0));
    assert_eq!(labels.len(), kitti.len());
    assert!(
        labels.iter().any(|&l| l != 0),
        "every KITTI point labelled ignore"
    );

    let nuscenes = read_records(&dir.join("nuscenes-lidar-top.pcd.bin"), 5);
    let hdl32 = repo().join("configs/bundles/synth-base-hdl32");
    let (labels, raised, error) = serve_one(&hdl32, "nuscenes", &nuscenes);
    assert_eq!((raised & flags::ERROR, error), (0, 0));
    assert_eq!(labels.len(), nuscenes.len());
    assert!(
        labels.iter().any(|&l| l != 0),
        "every nuScenes point labelled ignore"
    );
}
