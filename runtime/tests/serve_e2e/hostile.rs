//! Hostile and faulty input against a real runtime process: every case the wire docs
//! (`runtime/src/ipc/wire.rs`) describe is sent and answered as documented; sequences that
//! restart or run backwards cause no false drops; bundle files that are FIFOs or oversized
//! are refused at once and leave the runtime able to load and to stop; a `P/scans` created
//! with other settings is refused with the setting named; health turns to error when scans
//! stop.

use std::process::Command;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use lidarseg_runtime::Point;
use lidarseg_runtime::bundle::verify::verify;
use lidarseg_runtime::ipc::control::ControlClient;
use lidarseg_runtime::ipc::services::{ServiceNames, now_ns};
use lidarseg_runtime::ipc::vehicle::{LabelsReceiver, ScanSender};
use lidarseg_runtime::ipc::wire::{
    ControlRequest, LabelsHeader, ScanHeader, answer, errors, flags, health, read_fixed_str,
};

use super::{Runtime, bundle, copy_bundle, interrupt, repo, scan, spawn_runtime_args};

const WAIT: Duration = Duration::from_secs(20);

/// The next labels message, copied out of shared memory.
fn next(receiver: &LabelsReceiver) -> (LabelsHeader, Vec<u8>) {
    let sample = receiver.receive(WAIT).unwrap().expect("labels within 20 s");
    (*sample.user_header(), sample.payload().to_vec())
}

fn header(sequence: u64, timestamp_ns: u64, point_count: usize) -> ScanHeader {
    ScanHeader {
        sequence,
        timestamp_ns,
        point_count: point_count as u32,
        sensor_id: 0,
    }
}

fn serve(prefix: &str) -> Runtime {
    let (runtime, ready) = spawn_runtime_args(prefix, &bundle(), &[]);
    assert!(ready.starts_with("serving"), "{ready}");
    runtime
}

#[test]
fn every_documented_wire_case_is_answered_as_documented() {
    let prefix = format!("lidarseg-e2e-wire-{}", std::process::id());
    let _runtime = serve(&prefix);
    let names = ServiceNames::new(&prefix);
    let max = verify(&bundle()).unwrap().manifest.sensor.max_points;
    let mut sender = ScanSender::new(&names, "wire-vehicle", max + 1, 0).unwrap();
    let receiver = LabelsReceiver::new(&names, "wire-vehicle-rx").unwrap();
    let client = ControlClient::new(&names, "wire-client").unwrap();
    let status = || client.request(ControlRequest::status(), WAIT).unwrap();
    let good = scan(5_000, 1);

    // A good scan: one label per point (late or not: this machine may be busy).
    sender
        .send_with_header(&good, header(10, now_ns(), good.len()))
        .unwrap();
    let (h, labels) = next(&receiver);
    assert_eq!(
        (h.flags & !flags::LATE, h.error, h.point_count as usize),
        (0, 0, good.len())
    );
    assert_eq!(labels.len(), good.len());

    // A count mismatch within the sensor's maximum: one ignore label per payload point.
    sender
        .send_with_header(&good, header(11, now_ns(), 4_000))
        .unwrap();
    let (h, labels) = next(&receiver);
    assert_eq!(h.error, errors::COUNT_MISMATCH);
    assert_ne!(h.flags & flags::ERROR, 0);
    assert_eq!(h.point_count as usize, good.len());
    assert!(labels.len() == good.len() && labels.iter().all(|&l| l == 0));

    // A payload over the maximum, its header agreeing or not: the error and no labels.
    let over = scan(max + 1, 2);
    for (sequence, claimed) in [(12, over.len()), (13, 17)] {
        sender
            .send_with_header(&over, header(sequence, now_ns(), claimed))
            .unwrap();
        let (h, labels) = next(&receiver);
        assert_eq!(h.sequence, sequence);
        assert_eq!(h.error, errors::TOO_MANY_POINTS, "claimed {claimed}");
        assert_eq!((h.point_count, labels.len()), (0, 0));
    }

    // Repeated and backwards sequences: labelled, flagged, no drops counted; the scan after
    // them counts the gap from the last one received.
    for sequence in [13, 5] {
        sender
            .send_with_header(&good, header(sequence, now_ns(), good.len()))
            .unwrap();
        let (h, labels) = next(&receiver);
        assert_eq!(h.sequence, sequence);
        assert_ne!(h.flags & flags::OUT_OF_ORDER, 0, "{h:?}");
        assert_eq!((h.flags & flags::DROPPED_BEFORE, h.dropped_before), (0, 0));
        assert_eq!(labels.len(), good.len());
    }
    sender
        .send_with_header(&good, header(8, now_ns(), good.len()))
        .unwrap();
    let (h, _) = next(&receiver);
    assert_eq!((h.flags & flags::OUT_OF_ORDER, h.dropped_before), (0, 2));

    // A jump to the largest sequence: the drop count saturates instead of wrapping.
    sender
        .send_with_header(&good, header(u64::MAX, now_ns(), good.len()))
        .unwrap();
    let (h, _) = next(&receiver);
    assert_eq!(h.dropped_before, u32::MAX);

    // No timestamp: never late, and left out of the end-to-end statistics.
    let before = status();
    sender
        .send_with_header(&good, header(1, 0, good.len()))
        .unwrap();
    let (h, _) = next(&receiver);
    assert_eq!((h.flags & flags::LATE, h.age_ns), (0, 0));
    let after = status();
    assert_eq!(after.end_to_end.count, before.end_to_end.count);
    assert!(
        after.end_to_end.max_ns < 60_000_000_000,
        "{:?}",
        after.end_to_end
    );

    // `status` accounts for every scan: 9 received, 9 published, errors 3, out of order 3.
    assert_eq!((after.received, after.published), (9, 9));
    assert_eq!(
        (after.errors, after.out_of_order, after.send_failures),
        (3, 3, 0)
    );
    assert_eq!(after.dropped, 2 + (u64::MAX - 8 - 1));

    // A `load` path that is not UTF-8 is a bad request; an unknown command too.
    let mut bad = ControlRequest::load("x").unwrap();
    bad.path[0] = 0xff;
    let answer_of = |request| client.request(request, WAIT).unwrap();
    let response = answer_of(bad);
    assert_eq!(
        response.answer,
        answer::BAD_REQUEST,
        "{}",
        response.message()
    );
    assert!(
        response.message().contains("UTF-8"),
        "{}",
        response.message()
    );
    let mut unknown = ControlRequest::status();
    unknown.command = 77;
    assert_eq!(answer_of(unknown).answer, answer::BAD_REQUEST);
    assert_eq!(answer_of(ControlRequest::status()).answer, answer::OK);
}

#[test]
fn a_restarted_publisher_starts_the_accounting_again() {
    let prefix = format!("lidarseg-e2e-restart-{}", std::process::id());
    let _runtime = serve(&prefix);
    let names = ServiceNames::new(&prefix);
    let receiver = LabelsReceiver::new(&names, "restart-rx").unwrap();
    let points = scan(5_000, 3);
    let mut first = ScanSender::new(&names, "restart-first", 10_000, 100).unwrap();
    for _ in 0..3 {
        first.send(&points, 0).unwrap();
        next(&receiver);
    }
    drop(first);
    // The new sender continues far ahead, then another one starts from 0 again.
    for (node, start) in [("restart-second", 140), ("restart-third", 0)] {
        let mut sender = ScanSender::new(&names, node, 10_000, start).unwrap();
        for i in 0..3 {
            sender.send(&points, 0).unwrap();
            let (h, _) = next(&receiver);
            assert_eq!(h.sequence, start + i);
            assert_eq!(
                (h.dropped_before, h.flags & flags::OUT_OF_ORDER),
                (0, 0),
                "{node}: {h:?}"
            );
        }
    }
    let client = ControlClient::new(&names, "restart-client").unwrap();
    let status = client.request(ControlRequest::status(), WAIT).unwrap();
    assert_eq!((status.dropped, status.out_of_order), (0, 0));
    assert_eq!(status.publisher_changes, 2);
}

#[test]
fn a_scans_service_created_with_other_settings_is_refused_by_name() {
    let prefix = format!("lidarseg-e2e-settings-{}", std::process::id());
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name: ServiceName = format!("{prefix}/scans").as_str().try_into().unwrap();
    let _squatter = node
        .service_builder(&name)
        .publish_subscribe::<[Point]>()
        .user_header::<ScanHeader>()
        .max_publishers(2)
        .max_subscribers(4)
        .subscriber_max_buffer_size(1)
        .history_size(0)
        .enable_safe_overflow(true)
        .create()
        .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_lidarseg"))
        .current_dir(repo())
        .args(["serve", "--bundle"])
        .arg(bundle())
        .args(["--prefix", &prefix])
        .output()
        .unwrap();
    let text = super::output_text(&out);
    assert!(!out.status.success(), "{text}");
    assert!(
        text.contains(&format!("`{prefix}/scans` exists with max_publishers = 2")),
        "{text}"
    );
}

/// Makes `path` a FIFO.
fn mkfifo(path: &std::path::Path) {
    let c_path = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path and a plain mode.
    assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
}

#[test]
fn fifo_and_oversize_bundle_files_are_refused_and_the_runtime_stays_in_control() {
    let prefix = format!("lidarseg-e2e-files-{}", std::process::id());
    let root = tempfile::tempdir().unwrap();
    let fifo = copy_bundle(root.path(), "fifo");
    std::fs::remove_file(fifo.join("backbone.onnx")).unwrap();
    mkfifo(&fifo.join("backbone.onnx"));
    let big = copy_bundle(root.path(), "big");
    // A sparse file larger than the runtime's limit (configs/runtime.toml: 256 MiB).
    std::fs::OpenOptions::new()
        .write(true)
        .open(big.join("backbone.onnx"))
        .unwrap()
        .set_len(300 * 1024 * 1024)
        .unwrap();
    copy_bundle(root.path(), "good");
    let (mut runtime, ready) = spawn_runtime_args(
        &prefix,
        &bundle(),
        &["--bundle-root".as_ref(), root.path().as_os_str()],
    );
    assert!(ready.starts_with("serving"), "{ready}");
    let names = ServiceNames::new(&prefix);
    let client = ControlClient::new(&names, "files-client").unwrap();
    let mut times = Vec::new();
    for (bundle, expected) in [
        ("fifo", "backbone.onnx is a FIFO, not a regular file"),
        (
            "big",
            "backbone.onnx has 314572800 bytes, more than the limit of 268435456",
        ),
    ] {
        let asked = Instant::now();
        let response = client.load(bundle, Duration::from_secs(60)).unwrap();
        times.push((bundle, asked.elapsed()));
        assert_eq!(response.answer, answer::REFUSED, "{bundle}");
        assert!(
            response.message().contains(expected),
            "{}",
            response.message()
        );
    }
    let response = client.load("good", Duration::from_secs(60)).unwrap();
    assert!(response.is_ok(), "{}", response.message());
    // The loader is idle again and the runtime stops on SIGINT.
    let exited = interrupt(&mut runtime, Duration::from_secs(10));
    println!("refused after {times:?}; SIGINT stopped the runtime after {exited:?}");
    assert!(
        exited.is_some(),
        "SIGINT did not stop the runtime within 10 s"
    );
}

#[test]
fn health_is_published_and_turns_to_error_when_scans_stop() {
    let prefix = format!("lidarseg-e2e-health-{}", std::process::id());
    let _runtime = serve(&prefix);
    let names = ServiceNames::new(&prefix);
    let node = lidarseg_runtime::ipc::services::node("health-watcher").unwrap();
    let health = lidarseg_runtime::ipc::services::health(&node, &names)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let latest = || {
        let mut last = None;
        let deadline = Instant::now() + Duration::from_secs(5);
        while last.is_none() && Instant::now() < deadline {
            while let Some(sample) = health.receive().unwrap() {
                last = Some(*sample.payload());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        last.expect("a health message within 5 s")
    };
    let mut sender = ScanSender::new(&names, "health-vehicle", 10_000, 0).unwrap();
    let receiver = LabelsReceiver::new(&names, "health-vehicle-rx").unwrap();
    let points = scan(5_000, 5);
    for _ in 0..5 {
        sender.send(&points, 0).unwrap();
        next(&receiver);
    }
    // The runtime's silence period (configs/runtime.toml: 1 s) plus two ticks.
    std::thread::sleep(Duration::from_millis(2200));
    let h = latest();
    assert_eq!(h.level, health::ERROR, "{}: {}", h.level_name(), h.reason());
    assert!(h.reason().starts_with("no scan for"), "{}", h.reason());
    assert_eq!(read_fixed_str(&h.bundle_id), "synth-base");
    assert!(h.serving_since_ns > 0 && h.serving_since_ns <= h.timestamp_ns);
    let client = ControlClient::new(&names, "health-client").unwrap();
    let status = client.request(ControlRequest::status(), WAIT).unwrap();
    assert_eq!(status.health.level, health::ERROR);
}
