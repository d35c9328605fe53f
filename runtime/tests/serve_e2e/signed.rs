//! Signed bundles against a real runtime process whose config trusts one key and refuses
//! unsigned bundles: it will not start on an unsigned bundle, and it refuses to load an
//! unsigned bundle, one signed by another key and one changed after signing, each with the
//! reason, while it loads one signed by its key.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use lidarseg_runtime::bundle::manifest::MANIFEST_FILE;
use lidarseg_runtime::bundle::signature::{SIGNATURE_FILE, SecretKey};
use lidarseg_runtime::ipc::control::ControlClient;
use lidarseg_runtime::ipc::services::ServiceNames;
use lidarseg_runtime::ipc::wire::answer;

use super::{bundle, copy_bundle, output_text, repo, spawn_runtime_args};

fn sign(dir: &Path, key: &SecretKey) {
    let manifest = std::fs::read(dir.join(MANIFEST_FILE)).unwrap();
    std::fs::write(dir.join(SIGNATURE_FILE), key.sign(&manifest)).unwrap();
}

/// The repository's runtime config, trusting only `key`'s signatures.
fn strict_config(dir: &Path, key: &SecretKey) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo().join("configs/runtime.toml")).unwrap();
    assert!(text.contains("trusted_keys = []") && text.contains("allow_unsigned = true"));
    let text = text
        .replace(
            "trusted_keys = []",
            &format!("trusted_keys = [\"{}\"]", key.public()),
        )
        .replace("allow_unsigned = true", "allow_unsigned = false");
    let path = dir.join("strict.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn only_bundles_signed_by_a_trusted_key_are_served() {
    let prefix = format!("lidarseg-e2e-signed-{}", std::process::id());
    let (key, other) = (
        SecretKey::from_bytes([3; 32]),
        SecretKey::from_bytes([4; 32]),
    );
    let root = tempfile::tempdir().unwrap();
    let config = strict_config(root.path(), &key);

    // Unsigned: the runtime does not even start on it.
    let out = Command::new(env!("CARGO_BIN_EXE_lidarseg"))
        .current_dir(repo())
        .args(["serve", "--bundle"])
        .arg(bundle())
        .arg("--config")
        .arg(&config)
        .args(["--prefix", &prefix])
        .output()
        .unwrap();
    let text = output_text(&out);
    assert!(!out.status.success(), "{text}");
    assert!(
        text.contains("it is not signed (manifest.sig is missing)"),
        "{text}"
    );

    let first = copy_bundle(root.path(), "first");
    sign(&first, &key);
    copy_bundle(root.path(), "unsigned");
    sign(&copy_bundle(root.path(), "other-key"), &other);
    let tampered = copy_bundle(root.path(), "tampered");
    sign(&tampered, &key);
    let manifest = std::fs::read_to_string(tampered.join(MANIFEST_FILE)).unwrap();
    std::fs::write(
        tampered.join(MANIFEST_FILE),
        manifest.replacen("version = ", "version = 9", 1),
    )
    .unwrap();
    sign(&copy_bundle(root.path(), "signed"), &key);

    let (_runtime, ready) = spawn_runtime_args(
        &prefix,
        &first,
        &[
            "--config".as_ref(),
            config.as_os_str(),
            "--bundle-root".as_ref(),
            root.path().as_os_str(),
        ],
    );
    assert!(ready.starts_with("serving"), "{ready}");
    let client = ControlClient::new(&ServiceNames::new(&prefix), "signed-client").unwrap();
    for (name, reason) in [
        ("unsigned", "it is not signed".to_string()),
        (
            "other-key",
            format!("signed by key {}, which is not among", other.public()),
        ),
        ("tampered", "it was changed after signing".to_string()),
    ] {
        let response = client.load(name, Duration::from_secs(60)).unwrap();
        assert_eq!(
            response.answer,
            answer::REFUSED,
            "{name}: {}",
            response.message()
        );
        assert!(
            response.message().contains(&reason),
            "{name}: {}",
            response.message()
        );
    }
    let response = client.load("signed", Duration::from_secs(60)).unwrap();
    assert!(response.is_ok(), "{}", response.message());
}
