//! Acceptance tests of `lidarseg-export synth` on a mini dataset: the runtime's dataset
//! reader reads it back, label counts equal point counts, every raw id is in the learning
//! map, the same seed gives identical bytes and another seed different ones, and `stats` and
//! the preview work on it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use lidarseg_export::stats;
use lidarseg_export::synth::{self, SynthConfig, SynthError};
use lidarseg_runtime::classes::{DatasetClasses, SplitName};
use lidarseg_runtime::scan::dataset::Dataset;
use lidarseg_runtime::scan::file::ScanReader;
use lidarseg_runtime::scan::sensor::SensorConfig;
use lidarseg_runtime::tools::render::{RenderOptions, render_scan};

fn config_path(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn classes() -> DatasetClasses {
    DatasetClasses::load(&config_path("configs/semantic-kitti.toml")).unwrap()
}

/// The HDL-64 with a quarter of its azimuth steps, so that tests in debug builds stay fast.
fn small_sensor() -> SensorConfig {
    let mut s = SensorConfig::load(&config_path("configs/sensors/hdl64.toml")).unwrap();
    s.physics.azimuth_steps = 512;
    s
}

fn mini(out: &Path, seed: u64) -> SynthConfig {
    SynthConfig {
        out: out.to_path_buf(),
        sequences: synth::parse_sequences("0,8").unwrap(),
        frames: 3,
        valid: vec![8],
        valid_frames: 4,
        seed,
        stride: synth::DEFAULT_STRIDE,
        sensor: small_sensor(),
        force: false,
    }
}

fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn mini_dataset_reads_back_with_known_labels() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = mini(dir.path(), 7);
    let summary = synth::generate(&cfg, &|| {}).unwrap();
    // Sequence 00 has `frames`, the validation sequence 08 `valid_frames`.
    assert_eq!(summary.scans, 3 + 4);
    let classes = classes();
    let map = classes.label_map();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(
        ds.sequences().iter().map(|s| s.id).collect::<Vec<_>>(),
        vec![0, 8]
    );
    let mut reader = ScanReader::new();
    let (mut points, mut labels) = (Vec::new(), Vec::new());
    let mut total = 0u64;
    let mut instances = 0usize;
    for seq in ds.sequences() {
        let frames = cfg.frames_of(seq.id) as usize;
        assert_eq!(seq.frames.len(), frames);
        for name in ["poses.txt", "times.txt"] {
            let text = std::fs::read_to_string(seq.dir.join(name)).unwrap();
            assert_eq!(text.lines().count(), frames, "{name}");
        }
        let poses = std::fs::read_to_string(seq.dir.join("poses.txt")).unwrap();
        assert!(poses.lines().all(|l| l.split_whitespace().count() == 12));
        let calib = std::fs::read_to_string(seq.dir.join("calib.txt")).unwrap();
        assert!(calib.lines().any(|l| l.starts_with("Tr:")));
        for f in &seq.frames {
            let label_path = f.labels.as_ref().expect("synthetic sequences are labelled");
            reader
                .read_labelled(
                    &f.scan,
                    label_path,
                    cfg.sensor.max_points,
                    &mut points,
                    &mut labels,
                )
                .unwrap();
            assert_eq!(points.len(), labels.len());
            // A quarter-width HDL-64 scan returns most of its rays.
            assert!(points.len() > 20_000, "{} points", points.len());
            assert!(points.iter().all(|p| p.is_finite()
                && p.range() <= cfg.sensor.physics.max_range_m + 0.5
                && (0.0..=1.0).contains(&p.remission)));
            for &l in &labels {
                assert!(
                    map.train_of(l).is_some(),
                    "raw id {} is not in the learning map",
                    l & 0xFFFF
                );
            }
            instances += labels.iter().filter(|&&l| l >> 16 != 0).count();
            total += points.len() as u64;
        }
    }
    assert_eq!(total, summary.points);
    assert!(instances > 0, "things carry instance ids");

    let s = stats::compute(&ds, &classes).unwrap();
    let train = s.split(SplitName::Train).unwrap();
    let valid = s.split(SplitName::Valid).unwrap();
    assert_eq!((train.scans, valid.scans), (3, 4));
    assert_eq!(train.unknown + valid.unknown, 0);
    // Road (train id 9) is everywhere.
    assert_eq!(train.classes[9].scans, 3);
    let table = s.table(&classes);
    assert!(table.contains("## train") && table.contains("## valid") && table.contains("| road |"));

    let img = render_scan(
        &cfg.sensor,
        &classes,
        &points,
        &labels,
        &RenderOptions::default(),
    )
    .unwrap();
    let png = dir.path().join("preview.png");
    img.write_png(&png).unwrap();
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let mut cfg = mini(a.path(), 3);
    cfg.sequences = vec![8];
    cfg.valid_frames = 2;
    synth::generate(&cfg, &|| {}).unwrap();
    synth::generate(
        &SynthConfig {
            out: b.path().to_path_buf(),
            ..cfg.clone()
        },
        &|| {},
    )
    .unwrap();
    synth::generate(
        &SynthConfig {
            out: c.path().to_path_buf(),
            seed: 4,
            ..cfg.clone()
        },
        &|| {},
    )
    .unwrap();
    let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
    assert_eq!(fa.len(), 2 * 2 + 3 + 1);
    assert!(fa == fb, "same arguments must give byte-identical files");
    let scan = PathBuf::from("sequences/08/velodyne/000001.bin");
    assert_ne!(fa[&scan], fc[&scan], "another seed must give another scan");
}

#[test]
fn other_data_is_not_overwritten_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = mini(dir.path(), 1);
    cfg.sequences = vec![3];
    cfg.frames = 1;
    synth::generate(&cfg, &|| {}).unwrap();
    // The same arguments again: allowed (regeneration).
    synth::generate(&cfg, &|| {}).unwrap();
    // Other arguments: refused, naming the directory, unless forced.
    let other = SynthConfig {
        seed: 2,
        ..cfg.clone()
    };
    let err = synth::generate(&other, &|| {}).unwrap_err();
    assert!(matches!(err, SynthError::NotEmpty { .. }), "{err}");
    assert!(err.to_string().contains("--force"), "{err}");
    synth::generate(
        &SynthConfig {
            force: true,
            ..other
        },
        &|| {},
    )
    .unwrap();
}

/// The acceptance check on the default dataset, which takes a minute or two in release:
/// `cargo run --release -p lidarseg-export -- synth --out data/synth`, then
/// `cargo test --workspace --test e2e -- --ignored default_dataset`.
#[test]
#[ignore = "needs the default dataset in data/synth (or LIDARSEG_SYNTH_DIR)"]
fn default_dataset_has_every_class_in_train_and_valid() {
    let root = std::env::var_os("LIDARSEG_SYNTH_DIR")
        .map_or_else(|| config_path("data/synth"), PathBuf::from);
    let classes = classes();
    let s = stats::compute(&Dataset::open(&root).unwrap(), &classes).unwrap();
    for split in [SplitName::Train, SplitName::Valid] {
        let st = s.split(split).unwrap();
        for id in 1..classes.num_train() {
            assert!(
                st.classes[id].points > 0,
                "{split}: no {}",
                classes.name(id as u8)
            );
        }
    }
    let train = s.split(SplitName::Train).unwrap();
    let valid = s.split(SplitName::Valid).unwrap();
    // The validation sequence measures every class: enough points, and not a small fraction
    // of the class's training share (one short drive can miss the trucks and the buses).
    for id in 1..classes.num_train() {
        let share = |st: &stats::SplitStats| st.classes[id].points as f64 / st.points as f64;
        let (t, v) = (share(train), share(valid));
        let name = classes.name(id as u8);
        assert!(
            valid.classes[id].points >= 50_000,
            "valid: only {} {name} points",
            valid.classes[id].points
        );
        assert!(
            v >= t / 4.0,
            "valid holds {:.3}% {name}, training {:.3}%",
            100.0 * v,
            100.0 * t
        );
    }
    for id in classes.novel_ids() {
        let n = train.classes[usize::from(id)].scans;
        assert!(n >= 150, "{} in only {n} training scans", classes.name(id));
    }
}
