//! The hot path allocates nothing in our code: after warm-up, 100 scans through the
//! [`Segmenter`] make exactly as many heap allocations as 100 runs of its two tract networks
//! alone (tract allocates its intermediate tensors inside each run, the outputs of the
//! engine's direct convolutions among them, which are tract operators; that count is reported).
//! Counted by a global allocator wrapper, on this thread only.
//!
//! And under the serving heap policy ([`heap::retain_freed_memory`]) those allocations fault
//! no page: the 100 scans take fewer page faults than scans (about 5,200 a scan without it).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use lidarseg_runtime::Point;
use lidarseg_runtime::classes::DatasetClasses;
use lidarseg_runtime::engine::load::open_full;
use lidarseg_runtime::engine::segmenter::Segmenter;
use lidarseg_runtime::heap;
use lidarseg_runtime::projection::knn::{KnnConfig, KnnRefiner};
use tract_onnx::prelude::*;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

/// Minor page faults of the whole process so far (every network thread included).
fn page_faults() -> i64 {
    let mut usage = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage writes one `rusage` into the pointer it is given.
    let done = unsafe { libc::getrusage(libc::RUSAGE_SELF, usage.as_mut_ptr()) };
    assert_eq!(done, 0, "getrusage failed");
    // SAFETY: written by the successful call above.
    unsafe { usage.assume_init() }.ru_minflt
}

fn scan(n: usize) -> Vec<Point> {
    (0..n)
        .map(|i| {
            let a = i as f32 * 0.0123;
            let r = 5.0 + (i % 97) as f32 * 0.4;
            Point::new(r * a.cos(), r * a.sin(), -1.5 + (i % 13) as f32 * 0.2, 0.3)
        })
        .collect()
}

/// On one network thread and on two (the served default, `configs/runtime.toml`), for the
/// default bundle and for the one that scales each scan's remission to its median (the
/// projector's histogram pass).
#[test]
fn a_hundred_scans_allocate_only_inside_tract() {
    let policy = heap::retain_freed_memory().unwrap();
    for bundle in ["synth-base", "synth-base-median"] {
        for threads in [1, 2] {
            hundred_scans(bundle, threads, policy);
        }
    }
}

fn hundred_scans(name: &str, threads: usize, policy: bool) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let bundle = root.join("configs/bundles").join(name);
    let classes = DatasetClasses::load(&root.join("configs/semantic-kitti.toml")).unwrap();
    let knn = KnnRefiner::new(KnnConfig::default()).unwrap();
    let mut segmenter = Segmenter::new(
        open_full(&bundle, threads).unwrap(),
        Some(knn),
        classes.ignore_id(),
        true,
    )
    .unwrap();
    segmenter.warm().unwrap();
    let points = scan(100_000);
    let mut labels = vec![0u8; points.len()];
    for _ in 0..2 {
        segmenter.process(&points, &mut labels).unwrap();
    }
    let runs = 100;
    let (before, faults_before) = (allocations(), page_faults());
    for _ in 0..runs {
        segmenter.process(&points, &mut labels).unwrap();
    }
    let in_process = allocations() - before;
    let faults = page_faults() - faults_before;

    // The same two networks alone, on an input tensor made beforehand.
    let mut networks = open_full(&bundle, threads).unwrap();
    let image = networks.manifest.sensor.image;
    let input: Arc<Tensor> =
        Arc::new(Tensor::zero::<f32>(&[1, 5, image.height, image.width]).unwrap());
    for _ in 0..2 {
        let f = networks
            .backbone
            .run(TValue::from_const(input.clone()))
            .unwrap();
        networks.head.run(f).unwrap();
    }
    let before = allocations();
    for _ in 0..runs {
        let f = networks
            .backbone
            .run(TValue::from_const(input.clone()))
            .unwrap();
        networks.head.run(f).unwrap();
    }
    let in_tract = allocations() - before;
    println!(
        "{name}, {threads} network thread(s), {runs} scans: {in_process} allocations through the segmenter, {in_tract} in tract's runs alone ({} per run); {faults} page faults",
        in_tract / runs
    );
    if policy {
        assert!(
            faults < runs as i64,
            "{faults} page faults in {runs} scans ({name}, {threads} network threads)"
        );
    }
    assert_eq!(
        in_process, in_tract,
        "our code allocated on the hot path ({name}, {threads} network threads)"
    );
}
