//! `lidarseg inspect` on the committed default bundle: a fresh clone can serve without
//! training first. And on a broken copy of it: the command names the problem and fails.

mod common;

use common::output_text;
use std::path::{Path, PathBuf};
use std::process::Command;

fn default_bundle() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/bundles/synth-base")
}

fn inspect(bundle: &Path) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_lidarseg"))
        .arg("inspect")
        .arg(bundle)
        .output()
        .unwrap();
    let text = output_text(&out);
    (out.status.success(), text)
}

#[test]
fn the_default_bundle_inspects_clean() {
    let (ok, text) = inspect(&default_bundle());
    assert!(ok, "{text}");
    assert!(text.contains("sensor       `hdl64`"), "{text}");
    assert!(text.contains("backbone.onnx"), "{text}");
    assert!(text.contains("both networks load"), "{text}");
    assert_eq!(text.matches("  ok").count(), 2, "{text}");
    assert!(text.contains("classes      16 output channels"), "{text}");
}

#[test]
fn a_broken_copy_is_reported_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    for e in std::fs::read_dir(default_bundle()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.path().join(e.file_name())).unwrap();
    }
    let head = dir.path().join("head.onnx");
    let mut bytes = std::fs::read(&head).unwrap();
    bytes[10] ^= 0xff;
    std::fs::write(&head, bytes).unwrap();
    let (ok, text) = inspect(dir.path());
    assert!(!ok, "{text}");
    assert!(
        text.contains("head.onnx") && text.contains("MISMATCH"),
        "{text}"
    );
    assert!(
        text.contains("the runtime would refuse this bundle"),
        "{text}"
    );
}
