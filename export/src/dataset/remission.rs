//! Remission randomisation for training: a model that reads the class from remission is blind
//! on a real sensor, whose surfaces of one class span a wide range of remission and whose
//! calibration differs from the simulator's. Each augmented scan gets a random gain and gamma,
//! each class in it its own factor, per-point noise, runs of points without remission (dark
//! surfaces, far returns), and sometimes no remission at all (a constant), so that geometry has
//! to carry the decision.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use lidarseg_runtime::Point;
use lidarseg_runtime::config::InvalidValue;

/// Class factors are drawn for train ids below this (every dataset config has fewer).
const MAX_TRAIN_IDS: usize = 256;

/// How strongly to randomise remission (`[augment.remission]` of a training config). The
/// default changes nothing, so configs written before it existed train as they did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemissionAugment {
    /// Probability that a scan's remission is randomised at all.
    pub probability: f64,
    /// Largest scan gain, as a power of two: the gain is `2^u`, `u` uniform in `[-max, max]`.
    pub gain_log2_max: f32,
    /// Largest gamma, as a power of two: remission becomes `r^(2^u)`, `u` in `[-max, max]`.
    pub gamma_log2_max: f32,
    /// Largest per-class factor, as a power of two (drawn per class and scan like the gain).
    pub class_log2_max: f32,
    /// Standard deviation of the per-point additive noise.
    pub noise: f32,
    /// Probability (of a randomised scan) that every remission is replaced by one constant
    /// drawn uniformly in `[0, constant_max]`.
    pub constant_probability: f64,
    /// Largest constant.
    pub constant_max: f32,
    /// Largest share of a scan's points whose remission is zeroed in runs along the scan
    /// ([`darken_runs`]); the share is drawn uniformly in `[0, dark_max]` for each randomised
    /// scan that keeps its remission. Absent (0) in configs written before it existed.
    #[serde(default)]
    pub dark_max: f32,
}

impl RemissionAugment {
    /// Checks probabilities and the dark share lie in [0, 1] and the strengths are finite and
    /// non-negative.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        for (key, p) in [
            ("augment.remission.probability", self.probability),
            (
                "augment.remission.constant_probability",
                self.constant_probability,
            ),
            ("augment.remission.dark_max", f64::from(self.dark_max)),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(InvalidValue::new(key, format!("{p} must lie in [0, 1]")));
            }
        }
        for (key, v) in [
            ("augment.remission.gain_log2_max", self.gain_log2_max),
            ("augment.remission.gamma_log2_max", self.gamma_log2_max),
            ("augment.remission.class_log2_max", self.class_log2_max),
            ("augment.remission.noise", self.noise),
            ("augment.remission.constant_max", self.constant_max),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(InvalidValue::new(
                    key,
                    format!("{v} must be a non-negative number"),
                ));
            }
        }
        Ok(())
    }

    /// Randomises the remission of `points` (train ids `labels`, one per point) in place,
    /// keeping it in [0, 1]. Draws nothing when the probability is zero.
    pub fn apply<R: rand::Rng>(&self, rng: &mut R, points: &mut [Point], labels: &[u8]) {
        if self.probability <= 0.0 || !rng.random_bool(self.probability) {
            return;
        }
        if rng.random_bool(self.constant_probability) {
            let c = rng.random_range(0.0..=self.constant_max);
            for p in points.iter_mut() {
                p.remission = c;
            }
            return;
        }
        let gain = log2_uniform(rng, self.gain_log2_max);
        let gamma = log2_uniform(rng, self.gamma_log2_max);
        let mut class_gain = [1.0f32; MAX_TRAIN_IDS];
        for g in &mut class_gain {
            *g = log2_uniform(rng, self.class_log2_max);
        }
        for (p, &label) in points.iter_mut().zip(labels) {
            let noise = if self.noise > 0.0 {
                self.noise * (rng.random::<f32>() - 0.5) * 12f32.sqrt()
            } else {
                0.0
            };
            let r = p.remission.clamp(0.0, 1.0).powf(gamma) * gain * class_gain[usize::from(label)];
            p.remission = (r + noise).clamp(0.0, 1.0);
        }
        if self.dark_max > 0.0 {
            let share = rng.random_range(0.0..=f64::from(self.dark_max));
            darken_runs(rng, points, share);
        }
    }
}

/// The mean length, in points along the scan, of a run of [`darken_runs`].
pub const DARK_RUN_POINTS: f64 = 10.0;

/// Zeroes the remission of runs of consecutive points, `share` of them on average, in runs of
/// [`DARK_RUN_POINTS`] on average: a real sensor returns no remission from dark surfaces and
/// from far away, in stretches along its scan lines (scans store points in scan order). The
/// real KITTI scan of `shared/data/real` has 19.8% of its points below 0.01, a dark point
/// followed by another 90% of the time; the simulator's scans 1.4%. Draws nothing for a share
/// of 0; a share of 1 zeroes every point.
pub fn darken_runs<R: rand::Rng>(rng: &mut R, points: &mut [Point], share: f64) {
    if share <= 0.0 {
        return;
    }
    if share >= 1.0 {
        points.iter_mut().for_each(|p| p.remission = 0.0);
        return;
    }
    // A two-state chain whose dark state holds `share` of the points: it leaves a run with
    // probability `exit` and enters one with `enter`, share = enter / (enter + exit).
    let exit = (1.0 / DARK_RUN_POINTS).min((1.0 - share) / share);
    let enter = share * exit / (1.0 - share);
    let mut dark = rng.random_bool(share);
    for p in points.iter_mut() {
        if dark {
            p.remission = 0.0;
        }
        dark = rng.random_bool(if dark { 1.0 - exit } else { enter });
    }
}

/// `2^u` with `u` uniform in `[-max, max]` (1 for `max` = 0, without a draw).
fn log2_uniform<R: rand::Rng>(rng: &mut R, max: f32) -> f32 {
    if max > 0.0 {
        rng.random_range(-max..=max).exp2()
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn strong() -> RemissionAugment {
        RemissionAugment {
            probability: 1.0,
            gain_log2_max: 1.0,
            gamma_log2_max: 0.5,
            class_log2_max: 1.0,
            noise: 0.03,
            constant_probability: 0.0,
            constant_max: 0.6,
            dark_max: 0.3,
        }
    }

    fn scan() -> (Vec<Point>, Vec<u8>) {
        let points = (0..2000)
            .map(|i| Point::new(i as f32, 1.0, 0.0, (i % 100) as f32 / 100.0))
            .collect();
        let labels = (0..2000).map(|i| (i % 2) as u8 * 9).collect();
        (points, labels)
    }

    #[test]
    fn default_leaves_the_scan_and_the_random_stream_alone() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (mut points, labels) = scan();
        let before = points.clone();
        RemissionAugment::default().apply(&mut rng, &mut points, &labels);
        assert_eq!(points, before);
        let mut fresh = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        assert_eq!(rng.random::<u64>(), fresh.random::<u64>());
    }

    #[test]
    fn randomised_remission_stays_in_range_and_moves_geometry_not() {
        let (points, labels) = scan();
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut out = points.clone();
            strong().apply(&mut rng, &mut out, &labels);
            for (a, b) in points.iter().zip(&out) {
                assert!((0.0..=1.0).contains(&b.remission));
                assert_eq!((a.x, a.y, a.z), (b.x, b.y, b.z));
            }
        }
    }

    #[test]
    fn classes_get_factors_of_their_own() {
        let (points, labels) = scan();
        let cfg = RemissionAugment {
            gain_log2_max: 0.0,
            gamma_log2_max: 0.0,
            noise: 0.0,
            ..strong()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut out = points.clone();
        cfg.apply(&mut rng, &mut out, &labels);
        // Points 10 and 11 have remission 0.10 and 0.11 but classes 0 and 9.
        let ratio = |i: usize| out[i].remission / points[i].remission;
        assert!((ratio(10) - ratio(12)).abs() < 1e-5);
        assert!((ratio(10) - ratio(11)).abs() > 1e-3);
    }

    #[test]
    fn constant_replaces_every_remission() {
        let (points, labels) = scan();
        let cfg = RemissionAugment {
            constant_probability: 1.0,
            ..strong()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut out = points;
        cfg.apply(&mut rng, &mut out, &labels);
        let c = out[0].remission;
        assert!((0.0..=0.6).contains(&c));
        assert!(out.iter().all(|p| p.remission == c));
    }

    #[test]
    fn dark_runs_take_their_share_in_runs_of_their_length() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        for share in [0.05, 0.2, 0.5, 0.95] {
            let mut points = vec![Point::new(1.0, 0.0, 0.0, 0.5); 200_000];
            darken_runs(&mut rng, &mut points, share);
            let dark: Vec<bool> = points.iter().map(|p| p.remission == 0.0).collect();
            let n = dark.iter().filter(|&&d| d).count();
            let runs = dark.windows(2).filter(|w| w[1] && !w[0]).count().max(1);
            let got = n as f64 / points.len() as f64;
            assert!((got - share).abs() < 0.02, "share {share}: {got}");
            let run = n as f64 / runs as f64;
            let expected = DARK_RUN_POINTS.max(share / (1.0 - share));
            assert!(
                (run / expected - 1.0).abs() < 0.1,
                "share {share}: runs of {run}"
            );
        }
    }

    #[test]
    fn a_dark_share_outside_zero_to_one_is_refused_with_its_key() {
        let cfg = RemissionAugment {
            dark_max: 1.5,
            ..strong()
        };
        assert_eq!(
            cfg.validate().unwrap_err().key,
            "augment.remission.dark_max"
        );
    }

    #[test]
    fn negative_strength_is_refused_with_its_key() {
        let cfg = RemissionAugment {
            noise: -0.1,
            ..strong()
        };
        assert_eq!(cfg.validate().unwrap_err().key, "augment.remission.noise");
    }
}
