//! Fuzz targets for every parser that takes outside bytes: bundle manifests, signature files
//! and ONNX files (through tract's loader), scan and label files, the points of a scan as
//! the hot path gets them, and control requests down to the bundle path they resolve. Each
//! runs for `LIDARSEG_FUZZ_SECONDS` (2 by default, so the test run stays short; see the
//! README for the long runs) and fails on any panic.

mod mutate;

use std::path::{Path, PathBuf};

use lidarseg_runtime::Point;
use lidarseg_runtime::bundle::manifest::MANIFEST_FILE;
use lidarseg_runtime::bundle::root::BundleRoot;
use lidarseg_runtime::bundle::signature::{SecretKey, Trust, check};
use lidarseg_runtime::bundle::verify::{parse_manifest, verify};
use lidarseg_runtime::engine::load::open_full;
use lidarseg_runtime::engine::network::Network;
use lidarseg_runtime::engine::segmenter::Segmenter;
use lidarseg_runtime::ipc::wire::{ControlRequest, PATH_BYTES};
use lidarseg_runtime::scan::file::{ScanReader, encode_points};

use mutate::fuzz;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The committed bundles, the tiny one first (its networks load fastest).
fn bundles() -> [PathBuf; 3] {
    [
        repo().join("tests/fixtures/tiny-base"),
        repo().join("configs/bundles/synth-base"),
        repo().join("configs/bundles/synth-base-hdl32"),
    ]
}

/// Points on a few rings around the sensor, with a little of everything in them.
fn seed_points(n: usize) -> Vec<Point> {
    (0..n)
        .map(|i| {
            let azimuth = i as f32 * 0.37;
            let elevation = ((i % 16) as f32 * 2.0 - 15.0).to_radians();
            let range = 3.0 + (i % 40) as f32;
            Point::new(
                range * elevation.cos() * azimuth.cos(),
                range * elevation.cos() * azimuth.sin(),
                range * elevation.sin(),
                (i % 255) as f32,
            )
        })
        .collect()
}

const TOML_TOKENS: &[&[u8]] = &[
    b"[bundle]\n",
    b"[[classes.channels]]\n",
    b" = ",
    b"\"",
    b"-1",
    b"1e400",
    b"nan",
    b"inf",
    b"18446744073709551616",
    b"[]",
    b"{}",
    b"format_version = 1\n",
    b"max_points = 0\n",
    b"height = 0\n",
    b"\"../x\"",
];

#[test]
fn manifests() {
    let seeds = bundles()
        .iter()
        .map(|b| std::fs::read(b.join(MANIFEST_FILE)).unwrap())
        .collect();
    fuzz("manifest", seeds, TOML_TOKENS, |bytes| {
        std::str::from_utf8(bytes)
            .ok()
            .is_some_and(|text| parse_manifest(Path::new("fuzz"), text).is_ok())
    });
}

#[test]
fn signature_files() {
    let key = SecretKey::from_bytes([9; 32]);
    let manifest = std::fs::read(bundles()[0].join(MANIFEST_FILE)).unwrap();
    let trust = Trust::Keys {
        keys: vec![key.public()],
        allow_unsigned: false,
    };
    let seeds = vec![key.sign(&manifest).into_bytes()];
    fuzz("signature", seeds, TOML_TOKENS, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        check(&manifest, Some(&text), &trust).is_ok()
    });
}

/// Keeps the output readable: tract's own panics on malformed files are expected (the
/// loader refuses them as `NetworkError::Panicked`), so only other panics are printed.
fn quiet_tract_panics() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !info
                .location()
                .is_some_and(|l| l.file().contains("/tract-"))
            {
                default(info);
            }
        }));
    });
}

#[test]
fn onnx_files() {
    quiet_tract_panics();
    let bundle = verify(&bundles()[0]).unwrap();
    let head_shape = bundle.manifest.head.input_shape.clone();
    let backbone_shape = bundle
        .manifest
        .backbone
        .as_ref()
        .unwrap()
        .input_shape
        .clone();
    let seeds = vec![bundle.head.clone(), bundle.backbone.clone().unwrap()];
    let tokens: &[&[u8]] = &[
        b"Conv",
        b"Relu",
        b"Reshape",
        b"Resize",
        b"\x08\x01",
        b"\x12\x00",
    ];
    fuzz("onnx", seeds, tokens, |bytes| {
        // Both input shapes: a mutated file may be either network.
        [&head_shape, &backbone_shape]
            .iter()
            .any(|shape| Network::from_bytes("fuzz.onnx", bytes, shape, 1).is_ok())
    });
}

#[test]
fn scan_and_label_files() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("000000.bin");
    let seeds = vec![encode_points(&seed_points(300)), vec![0; 7]];
    let mut reader = ScanReader::new();
    fuzz("scan-file", seeds, &[], |bytes| {
        std::fs::write(&path, bytes).unwrap();
        let (mut points, mut labels) = (Vec::new(), Vec::new());
        let scan = reader.read_points(&path, 1000, &mut points).is_ok();
        let label = reader.read_labels(&path, &mut labels).is_ok();
        scan || label
    });
}

#[test]
fn points_through_the_segmenter() {
    let mut segmenter =
        Segmenter::new(open_full(&bundles()[0], 1).unwrap(), None, 0, false).unwrap();
    let max = segmenter.max_points();
    let mut labels = vec![0u8; max];
    let seeds = vec![
        encode_points(&seed_points(2000)),
        encode_points(&seed_points(20)),
    ];
    fuzz("points", seeds, &[], |bytes| {
        let points: Vec<Point> = bytes
            .chunks_exact(Point::BYTES)
            .take(max)
            .map(|c| {
                let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
                Point::new(f(0), f(4), f(8), f(12))
            })
            .collect();
        let outcome = segmenter.process(&points, &mut labels);
        let ignore_or_class = labels[..points.len()].iter().all(|&l| l < 32);
        outcome.is_ok() && ignore_or_class
    });
}

#[test]
fn control_requests_and_bundle_paths() {
    let root_dir = tempfile::tempdir().unwrap();
    let outside = tempfile::tempdir().unwrap();
    for name in ["a", "b/c", "v1.2"] {
        std::fs::create_dir_all(root_dir.path().join(name)).unwrap();
        std::fs::write(root_dir.path().join(name).join(MANIFEST_FILE), "").unwrap();
    }
    std::os::unix::fs::symlink(outside.path(), root_dir.path().join("escape")).unwrap();
    let root = BundleRoot::new(root_dir.path()).unwrap();
    let request = |path: &str| {
        let r = ControlRequest::load(path).unwrap();
        // SAFETY: `ControlRequest` is `#[repr(C)]` plain data of this size.
        unsafe { std::slice::from_raw_parts((&raw const r).cast::<u8>(), size_of_val(&r)) }.to_vec()
    };
    let seeds = vec![
        request("a"),
        request("b/c"),
        request("escape"),
        request("/tmp"),
    ];
    let tokens: &[&[u8]] = &[b"/", b"..", b".", b"//", b"\0", b"escape/", b"a/../"];
    fuzz("control", seeds, tokens, |bytes| {
        let mut raw = [0u8; size_of::<ControlRequest>()];
        let n = bytes.len().min(raw.len());
        raw[..n].copy_from_slice(&bytes[..n]);
        // SAFETY: every bit pattern is a valid `ControlRequest` (integers and bytes only).
        let r: ControlRequest = unsafe { std::mem::transmute(raw) };
        let Ok(path) = r.path() else { return false };
        assert!(path.len() <= PATH_BYTES);
        match root.resolve(Path::new(path)) {
            Ok(dir) => {
                assert!(dir.starts_with(root.path()), "{path:?} resolved to {dir:?}");
                true
            }
            Err(_) => false,
        }
    });
}
