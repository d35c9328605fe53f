//! A small mutation fuzzer that runs on the stable toolchain: each target's seeds (valid
//! inputs) are mutated — bit flips, interesting bytes and numbers, insertions, deletions,
//! duplications, dictionary tokens, splices — and fed to the target under `catch_unwind`.
//! Inputs the target accepts join the corpus, so mutations reach past the first check. No
//! coverage feedback: it finds what breaks parsers near valid input, cheaply.
//!
//! `LIDARSEG_FUZZ_SECONDS` sets how long each target runs (default 2), `LIDARSEG_FUZZ_SEED`
//! the generator's seed. A panic saves the input under `target/fuzz-found/` and fails the
//! target; once fixed, the input goes into `runtime/tests/fuzz/regressions/<target>/`, which
//! every run replays first.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Corpus entries kept besides the seeds.
const CORPUS: usize = 256;

/// xorshift64*: fast, deterministic, good enough to pick mutations.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

/// Bytes that break parsers: bounds, signs, quotes, brackets, separators.
const BYTES: &[u8] = b"\x00\x01\x7f\x80\xff\"'=[]{}\n\r\t .,-+9e#\\";

/// Four-byte values that break numeric code: zero, extremes, NaN, infinities, -0.0, huge.
const WORDS: [u32; 9] = [
    0,
    u32::MAX,
    0x7fc0_0000,
    0x7f80_0000,
    0xff80_0000,
    0x8000_0000,
    0x7149_f2ca,
    0x0000_0001,
    0x7fff_ffff,
];

fn mutate(rng: &mut Rng, input: &mut Vec<u8>, dictionary: &[&[u8]], other: &[u8]) {
    let len = input.len();
    let at = rng.below(len + 1);
    match rng.below(10) {
        0 if len > 0 => {
            let i = rng.below(len);
            input[i] ^= 1 << rng.below(8);
        }
        1 if len > 0 => {
            let i = rng.below(len);
            input[i] = BYTES[rng.below(BYTES.len())];
        }
        2 => {
            let n = 1 + rng.below(8);
            let bytes: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
            input.splice(at..at, bytes);
        }
        3 if len > 0 => {
            let end = (at + 1 + rng.below(16)).min(len);
            input.drain(at.min(len - 1)..end);
        }
        4 if len > 0 => {
            let start = rng.below(len);
            let end = (start + 1 + rng.below(64)).min(len);
            let copy = input[start..end].to_vec();
            input.splice(at..at, copy);
        }
        5 if !dictionary.is_empty() => {
            let token = dictionary[rng.below(dictionary.len())];
            input.splice(at..at, token.iter().copied());
        }
        6 if len >= 4 => {
            let i = rng.below(len - 3) & !3;
            input[i..i + 4].copy_from_slice(&WORDS[rng.below(WORDS.len())].to_le_bytes());
        }
        7 if len > 0 => input.truncate(rng.below(len)),
        8 if !other.is_empty() => {
            let from = rng.below(other.len());
            input.truncate(at);
            input.extend_from_slice(&other[from..]);
        }
        _ if len > 0 => {
            let start = rng.below(len);
            let end = (start + 1 + rng.below(32)).min(len);
            for b in &mut input[start..end] {
                *b = rng.next() as u8;
            }
        }
        _ => input.push(rng.next() as u8),
    }
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn seconds() -> f64 {
    std::env::var("LIDARSEG_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .filter(|s: &f64| s.is_finite() && *s >= 0.0)
        .unwrap_or(2.0)
}

/// FNV-1a of `bytes`: names found inputs and seeds the generator from a target's name.
fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Runs `target` on `input`; on a panic saves the input and fails naming where it is.
fn run_one(name: &str, input: &[u8], target: &mut impl FnMut(&[u8]) -> bool) -> bool {
    match catch_unwind(AssertUnwindSafe(|| target(input))) {
        Ok(accepted) => accepted,
        Err(_) => {
            let dir = repo().join("target/fuzz-found");
            let _ = std::fs::create_dir_all(&dir);
            let path = dir.join(format!("{name}-{:016x}.bin", fnv(input)));
            let _ = std::fs::write(&path, input);
            panic!(
                "fuzz target `{name}` panicked on the input saved at {}; once fixed, keep it in runtime/tests/fuzz/regressions/{name}/",
                path.display()
            );
        }
    }
}

/// Fuzzes `target` (which returns whether it accepted the input) from `seeds`, with
/// `dictionary` tokens, for `LIDARSEG_FUZZ_SECONDS`; replays the target's regressions first.
pub fn fuzz(
    name: &str,
    seeds: Vec<Vec<u8>>,
    dictionary: &[&[u8]],
    mut target: impl FnMut(&[u8]) -> bool,
) {
    let regressions = repo().join("runtime/tests/fuzz/regressions").join(name);
    let mut replayed = 0;
    if let Ok(entries) = std::fs::read_dir(&regressions) {
        for entry in entries.flatten() {
            if let Ok(bytes) = std::fs::read(entry.path()) {
                run_one(name, &bytes, &mut target);
                replayed += 1;
            }
        }
    }
    assert!(!seeds.is_empty(), "fuzz target `{name}` has no seed");
    for seed in &seeds {
        run_one(name, seed, &mut target);
    }
    let seed = std::env::var("LIDARSEG_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| fnv(name.as_bytes()));
    let mut rng = Rng(seed | 1);
    let mut corpus: Vec<Vec<u8>> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs_f64(seconds());
    let (mut runs, mut accepted) = (0u64, 0u64);
    while Instant::now() < deadline {
        let pool = seeds.len() + corpus.len();
        let pick = |i: usize| {
            if i < seeds.len() {
                &seeds[i]
            } else {
                &corpus[i - seeds.len()]
            }
        };
        let mut input = pick(rng.below(pool)).clone();
        let other = pick(rng.below(pool)).clone();
        for _ in 0..=rng.below(8) {
            mutate(&mut rng, &mut input, dictionary, &other);
        }
        runs += 1;
        if run_one(name, &input, &mut target) {
            accepted += 1;
            if corpus.len() < CORPUS {
                corpus.push(input);
            } else {
                let slot = rng.below(CORPUS);
                corpus[slot] = input;
            }
        }
    }
    println!(
        "fuzz `{name}`: {runs} inputs ({accepted} accepted), {replayed} regressions, seed {seed}: no panic"
    );
}
