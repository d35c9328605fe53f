//! The reference trainers' augmentations of a labelled scan, applied to points before
//! projection: random point drop, mirror across the x axis (y -> -y) and random translation;
//! then this project's tilt (a real sensor's ground is rarely level with it) and remission
//! randomisation ([`super::remission`]).

use rand::RngExt;
use serde::{Deserialize, Serialize};

use lidarseg_runtime::Point;
use lidarseg_runtime::config::InvalidValue;

use super::perturb::{Relief, tilt};
use super::remission::RemissionAugment;

/// Which augmentations to apply and how strongly (`[augment]` of a training config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugmentConfig {
    /// Probability of mirroring the scan across the x axis.
    pub flip_probability: f64,
    /// Probability of translating the scan.
    pub translate_probability: f64,
    /// Largest translation along x, y and z, metres (drawn uniformly in +-max).
    pub translate_max_m: [f32; 3],
    /// Probability of dropping points.
    pub drop_probability: f64,
    /// Largest fraction of points dropped (the fraction is drawn uniformly in [0, max]).
    pub drop_max_fraction: f64,
    /// Probability of tilting the scan (0, the default, for configs written before it).
    #[serde(default)]
    pub tilt_probability: f64,
    /// Largest tilt, degrees: the scan is rotated about a horizontal axis of uniform heading
    /// by an angle drawn uniformly in [0, max], as a pitched or rolled car or a sloped street
    /// presents the ground to a real sensor ([`tilt`]).
    #[serde(default)]
    pub tilt_max_deg: f32,
    /// Probability of a rolling ground (0, the default, for configs written before it).
    #[serde(default)]
    pub relief_probability: f64,
    /// Largest amplitude of the rolling ground, metres: every point is raised by a smooth
    /// field of two waves of 20-80 m, zero under the sensor ([`Relief`]), as the ground of a
    /// real street rises and falls around the car where the simulator's is two planes.
    #[serde(default)]
    pub relief_max_m: f32,
    /// Remission randomisation, off when the table is absent.
    #[serde(default)]
    pub remission: RemissionAugment,
}

impl AugmentConfig {
    /// Checks probabilities and fractions lie in [0, 1] and translations are finite.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        for (key, p) in [
            ("augment.flip_probability", self.flip_probability),
            ("augment.translate_probability", self.translate_probability),
            ("augment.drop_probability", self.drop_probability),
            ("augment.drop_max_fraction", self.drop_max_fraction),
            ("augment.tilt_probability", self.tilt_probability),
            ("augment.relief_probability", self.relief_probability),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(InvalidValue::new(key, format!("{p} must lie in [0, 1]")));
            }
        }
        if self
            .translate_max_m
            .iter()
            .any(|t| !(t.is_finite() && *t >= 0.0))
        {
            return Err(InvalidValue::new(
                "augment.translate_max_m",
                format!(
                    "{:?} must be three non-negative numbers",
                    self.translate_max_m
                ),
            ));
        }
        if !(0.0..=90.0).contains(&self.tilt_max_deg) {
            return Err(InvalidValue::new(
                "augment.tilt_max_deg",
                format!("{} must lie in [0, 90] degrees", self.tilt_max_deg),
            ));
        }
        if !(0.0..=10.0).contains(&self.relief_max_m) {
            return Err(InvalidValue::new(
                "augment.relief_max_m",
                format!("{} must lie in [0, 10] metres", self.relief_max_m),
            ));
        }
        self.remission.validate()
    }

    /// Augments `points` and their `labels` in place (kept in step when points are dropped).
    pub fn apply<R: rand::Rng>(&self, rng: &mut R, points: &mut Vec<Point>, labels: &mut Vec<u8>) {
        if rng.random_bool(self.drop_probability) && self.drop_max_fraction > 0.0 {
            let fraction = rng.random_range(0.0..=self.drop_max_fraction);
            let mut kept = 0;
            for i in 0..points.len() {
                if !rng.random_bool(fraction) {
                    points[kept] = points[i];
                    labels[kept] = labels[i];
                    kept += 1;
                }
            }
            points.truncate(kept);
            labels.truncate(kept);
        }
        if rng.random_bool(self.flip_probability) {
            for p in points.iter_mut() {
                p.y = -p.y;
            }
        }
        if rng.random_bool(self.tilt_probability) && self.tilt_max_deg > 0.0 {
            let heading = rng.random_range(0.0..std::f32::consts::TAU);
            let angle = rng.random_range(0.0..=self.tilt_max_deg).to_radians();
            tilt(points, heading, angle);
        }
        if rng.random_bool(self.relief_probability) && self.relief_max_m > 0.0 {
            Relief::draw(rng, self.relief_max_m).apply(points);
        }
        if rng.random_bool(self.translate_probability) {
            let mut offset = [0.0f32; 3];
            for (o, &max) in offset.iter_mut().zip(&self.translate_max_m) {
                *o = if max > 0.0 {
                    rng.random_range(-max..=max)
                } else {
                    0.0
                };
            }
            for p in points.iter_mut() {
                p.x += offset[0];
                p.y += offset[1];
                p.z += offset[2];
            }
        }
        self.remission.apply(rng, points, labels);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::geometry::Vec3;
    use crate::test_support::tilt_from_vertical_deg;
    use rand::SeedableRng;

    fn config() -> AugmentConfig {
        AugmentConfig {
            flip_probability: 1.0,
            translate_probability: 0.0,
            translate_max_m: [5.0, 3.0, 1.0],
            drop_probability: 0.0,
            drop_max_fraction: 0.5,
            tilt_probability: 0.0,
            tilt_max_deg: 3.0,
            relief_probability: 0.0,
            relief_max_m: 1.0,
            remission: RemissionAugment::default(),
        }
    }

    #[test]
    fn flip_mirrors_y_and_keeps_labels() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut points = vec![
            Point::new(1.0, 2.0, 3.0, 0.5),
            Point::new(4.0, -5.0, 6.0, 0.1),
        ];
        let mut labels = vec![3, 9];
        config().apply(&mut rng, &mut points, &mut labels);
        assert_eq!(points[0], Point::new(1.0, -2.0, 3.0, 0.5));
        assert_eq!(points[1], Point::new(4.0, 5.0, 6.0, 0.1));
        assert_eq!(labels, vec![3, 9]);
    }

    #[test]
    fn drop_keeps_points_and_labels_in_step() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let cfg = AugmentConfig {
            flip_probability: 0.0,
            drop_probability: 1.0,
            drop_max_fraction: 0.9,
            ..config()
        };
        let mut points: Vec<Point> = (0..1000)
            .map(|i| Point::new(i as f32, 0.0, 0.0, 0.0))
            .collect();
        let mut labels: Vec<u8> = (0..1000).map(|i| (i % 250) as u8).collect();
        cfg.apply(&mut rng, &mut points, &mut labels);
        assert!(points.len() < 1000);
        assert_eq!(points.len(), labels.len());
        for (p, l) in points.iter().zip(&labels) {
            assert_eq!((p.x as usize % 250) as u8, *l);
        }
    }

    #[test]
    fn translation_moves_every_point_alike_within_bounds() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let cfg = AugmentConfig {
            flip_probability: 0.0,
            translate_probability: 1.0,
            ..config()
        };
        let mut points = vec![
            Point::new(0.0, 0.0, 0.0, 0.0),
            Point::new(10.0, 10.0, 10.0, 0.0),
        ];
        let mut labels = vec![1, 2];
        cfg.apply(&mut rng, &mut points, &mut labels);
        let d = [points[0].x, points[0].y, points[0].z];
        assert!(d[0].abs() <= 5.0 && d[1].abs() <= 3.0 && d[2].abs() <= 1.0);
        assert!((points[1].x - 10.0 - d[0]).abs() < 1e-5);
        assert!((points[1].y - 10.0 - d[1]).abs() < 1e-5);
        assert!((points[1].z - 10.0 - d[2]).abs() < 1e-5);
    }

    #[test]
    fn tilt_rotates_the_ground_within_its_bound_and_keeps_labels() {
        let cfg = AugmentConfig {
            flip_probability: 0.0,
            tilt_probability: 1.0,
            ..config()
        };
        let mut steepest = 0.0f32;
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut points = vec![
                Point::new(10.0, 0.0, -1.73, 0.2),
                Point::new(0.0, 10.0, -1.73, 0.2),
                Point::new(0.0, 0.0, -1.73, 0.2),
            ];
            let mut labels = vec![9, 11, 9];
            cfg.apply(&mut rng, &mut points, &mut labels);
            assert_eq!(labels, vec![9, 11, 9]);
            // The ground's normal after the rotation, from two of its directions.
            let [a, b, o] = [points[0], points[1], points[2]].map(|p| Vec3::new(p.x, p.y, p.z));
            let tilt = tilt_from_vertical_deg(a - o, b - o);
            assert!(tilt <= 3.0 + 1e-3, "tilted by {tilt} degrees, more than 3");
            steepest = steepest.max(tilt);
        }
        assert!(
            steepest > 1.0,
            "20 draws never tilted more than {steepest} degrees"
        );
    }

    #[test]
    fn bad_probability_is_refused_with_its_key() {
        let cfg = AugmentConfig {
            flip_probability: 1.5,
            ..config()
        };
        assert_eq!(cfg.validate().unwrap_err().key, "augment.flip_probability");
        let cfg = AugmentConfig {
            tilt_max_deg: 120.0,
            ..config()
        };
        assert_eq!(cfg.validate().unwrap_err().key, "augment.tilt_max_deg");
        let cfg = AugmentConfig {
            relief_max_m: -1.0,
            ..config()
        };
        assert_eq!(cfg.validate().unwrap_err().key, "augment.relief_max_m");
    }
}
