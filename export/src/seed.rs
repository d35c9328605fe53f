//! Seed mixing shared by everything that draws reproducible randomness: the synthetic scenes
//! ([`crate::synth`]), the dropout masks ([`crate::model::dropout`]) and the loader's order and
//! augmentation streams ([`crate::dataset::loader`]). A random stream is keyed by the values
//! it belongs to (a seed, a step, a position ...) through these pure functions, so it depends
//! on those values only and never on thread timing.

/// SplitMix64's output function: scrambles the bits of `z` so that nearby inputs give
/// unrelated outputs.
pub fn finalize(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64 finaliser: a strong 64-bit mix (one SplitMix64 step from state `z`).
pub fn mix(z: u64) -> u64 {
    finalize(z.wrapping_add(0x9E37_79B9_7F4A_7C15))
}

/// A key of several values, each mixed into the mix of those before it: `[a, b, c]` gives
/// `mix(mix(mix(a) ^ b) ^ c)`, so swapping two values gives another key.
pub fn combine(parts: &[u64]) -> u64 {
    parts.iter().fold(0, |key, &part| mix(key ^ part))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn combine_chains_mix_over_its_parts() {
        assert_eq!(combine(&[3, 5, 7]), mix(mix(mix(3) ^ 5) ^ 7));
        assert_ne!(combine(&[3, 5, 7]), combine(&[5, 3, 7]));
        // SplitMix64's first output from seed 0.
        assert_eq!(mix(0), 0xE220_A839_7B1D_CDAF);
    }
}
