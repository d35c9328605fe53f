//! Deterministic randomness. Every random choice is drawn from a `ChaCha8Rng` seeded from
//! (dataset seed, sequence, item, purpose), or from a stateless hash of the same, so the
//! output depends only on the arguments and never on how rayon schedules the work. The keys
//! are mixed by [`crate::seed`].

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::seed::{combine, mix};

/// The simulator's random generator.
pub type SynthRng = ChaCha8Rng;

/// What a random stream is for: distinct purposes never share a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Purpose {
    /// The street grid of a sequence.
    Grid = 1,
    /// The ego route and speed profile.
    Route = 2,
    /// The static content of one block (item = block key).
    Block = 3,
    /// The moving traffic of a sequence.
    Traffic = 4,
    /// Per-ray sensor noise of one frame (item = frame).
    Sensor = 5,
    /// Per-sequence street and style parameters.
    Style = 6,
}

/// A 64-bit key from the dataset seed, a sequence, an item within it and a purpose.
pub fn key(seed: u64, sequence: u32, item: u64, purpose: Purpose) -> u64 {
    combine(&[seed ^ ((purpose as u64) << 56), u64::from(sequence), item])
}

/// A generator for (seed, sequence, item, purpose).
pub fn stream(seed: u64, sequence: u32, item: u64, purpose: Purpose) -> SynthRng {
    SynthRng::seed_from_u64(key(seed, sequence, item, purpose))
}

/// A uniform number in [0, 1) from a hash of `key` and `salt`, without any state.
pub fn unit(key: u64, salt: u64) -> f32 {
    (mix(key ^ mix(salt)) >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// A standard normal sample (Box-Muller) from `rng`.
pub fn normal(rng: &mut SynthRng) -> f32 {
    let u1: f32 = rng.random::<f32>().max(1e-7);
    let u2: f32 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// A uniform sample in [lo, hi).
pub fn uniform(rng: &mut SynthRng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

/// True with probability `p`.
pub fn chance(rng: &mut SynthRng, p: f32) -> bool {
    rng.random::<f32>() < p
}

/// Picks an index with probability proportional to `weights`.
pub fn pick(rng: &mut SynthRng, weights: &[f32]) -> usize {
    let total: f32 = weights.iter().sum();
    let mut x = rng.random::<f32>() * total;
    for (i, w) in weights.iter().enumerate() {
        if x < *w {
            return i;
        }
        x -= w;
    }
    weights.len().saturating_sub(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u32> = (0..4)
            .map(|_| stream(1, 2, 3, Purpose::Block).random())
            .collect();
        let mut s = stream(1, 2, 3, Purpose::Block);
        let first: u32 = s.random();
        assert_eq!(a[0], first);
        let mut t = stream(1, 2, 3, Purpose::Traffic);
        let other: u32 = t.random();
        assert_ne!(first, other);
        assert_ne!(key(1, 2, 3, Purpose::Block), key(2, 2, 3, Purpose::Block));
    }

    #[test]
    fn unit_is_in_range_and_spread() {
        let mean: f32 = (0..10_000).map(|i| unit(42, i)).sum::<f32>() / 10_000.0;
        assert!((mean - 0.5).abs() < 0.02, "{mean}");
        assert!((0..1000).all(|i| (0.0..1.0).contains(&unit(7, i))));
    }

    #[test]
    fn pick_respects_zero_weights() {
        let mut r = stream(0, 0, 0, Purpose::Style);
        for _ in 0..100 {
            assert_ne!(pick(&mut r, &[1.0, 0.0, 2.0]), 1);
        }
    }
}
