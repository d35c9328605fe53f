//! Perturbations of a scan before it is labelled, to measure what a model leans on without
//! real labels: a model that reads the class from remission collapses when a real sensor's
//! remission is scaled, flattened, noisy or missing in places; one that needs every ring
//! breaks when beams drop out or sit at other elevations than the sensor it was trained on;
//! one trained on level ground breaks when the scan is tilted, as every real scan's ground is
//! a little.
//!
//! Each perturbation is drawn from a key (the frame's), so a score under perturbation is
//! reproducible, and is written `name=value` on the command line (`eval --perturb`).

use std::fmt;
use std::str::FromStr;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use lidarseg_runtime::Point;
use lidarseg_runtime::projection::ProjectionParams;
use lidarseg_runtime::scan::sensor::SensorConfig;

use crate::dataset::remission::darken_runs;
use crate::seed::{combine, mix};
use crate::synth::rng::normal;

/// One way of disturbing a scan. Remission values are on the KITTI scale [0, 1] and
/// converted with the sensor's `remission_scale`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Perturbation {
    /// Every remission times this gain (a sensor calibrated otherwise), clamped to the scale.
    RemissionGain(f32),
    /// Every remission replaced by this value (a sensor without remission).
    RemissionConstant(f32),
    /// Gaussian noise of this standard deviation added to every remission.
    RemissionNoise(f32),
    /// This share of the points, in runs along the scan, without remission (zero), as dark
    /// surfaces and far returns give a real sensor ([`darken_runs`]).
    RemissionDark(f32),
    /// Each ring (a row of the sensor's range image, a beam where rows and beams match) lost
    /// with this probability, all its points removed.
    BeamDropout(f32),
    /// Gaussian noise of this standard deviation (metres) on every point's range.
    RangeNoise(f32),
    /// Each ring's elevation shifted by its own Gaussian offset of this standard deviation
    /// (degrees), as a sensor with another beam layout.
    RingElevation(f32),
    /// The whole scan rotated by this angle (degrees) about a horizontal axis through the
    /// sensor, in a direction drawn per frame: a car pitched or rolled against the ground, or
    /// a sloped or cambered street. The simulator's ground is level with the sensor; the road
    /// ahead of the real KITTI scan's sensor is 2.25 degrees from its horizontal (0.9 pitch, 2.1
    /// roll), the nuScenes scan's 2.3 ahead and 4.1 behind
    /// (`export/results/real-scans/ground.py`).
    Tilt(f32),
    /// The ground made to roll: every point raised by a smooth field over the ground plane
    /// of up to this amplitude (metres), two waves of 20-80 m no steeper than 5 degrees, zero under
    /// the sensor ([`Relief`]). The simulator's ground is two planes; the real SemanticKITTI
    /// scan's, levelled, falls from the road at the sensor to 0.5 m below it at 25 m and more.
    Relief(f32),
}

/// The command-line names, in [`Perturbation`]'s order.
const NAMES: [&str; 9] = [
    "remission-gain",
    "remission-constant",
    "remission-noise",
    "remission-dark",
    "beam-dropout",
    "range-noise",
    "ring-elevation",
    "tilt",
    "relief",
];

/// A perturbation the command line names wrongly.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("perturbation `{text}`: {reason}")]
pub struct ParsePerturbationError {
    /// What was given.
    pub text: String,
    /// What was expected.
    pub reason: String,
}

impl Perturbation {
    /// The perturbations of the remission-robustness check, in the order reports list them.
    pub fn remission_set() -> Vec<Perturbation> {
        vec![
            Self::RemissionGain(0.5),
            Self::RemissionGain(2.0),
            Self::RemissionConstant(0.22),
            Self::RemissionNoise(0.1),
            Self::RemissionDark(0.2),
        ]
    }

    /// The sensor perturbations (rings and range), in report order.
    pub fn sensor_set() -> Vec<Perturbation> {
        vec![
            Self::BeamDropout(0.25),
            Self::RangeNoise(0.05),
            Self::RingElevation(0.2),
            Self::Tilt(2.5),
        ]
    }

    fn name_and_value(&self) -> (&'static str, f32) {
        match *self {
            Self::RemissionGain(v) => (NAMES[0], v),
            Self::RemissionConstant(v) => (NAMES[1], v),
            Self::RemissionNoise(v) => (NAMES[2], v),
            Self::RemissionDark(v) => (NAMES[3], v),
            Self::BeamDropout(v) => (NAMES[4], v),
            Self::RangeNoise(v) => (NAMES[5], v),
            Self::RingElevation(v) => (NAMES[6], v),
            Self::Tilt(v) => (NAMES[7], v),
            Self::Relief(v) => (NAMES[8], v),
        }
    }

    /// Applies the perturbation drawn from `key` to `points` of a scan of `sensor`; where
    /// points are removed, their entries of `train` go too (`train` may be empty for an
    /// unlabelled scan).
    pub fn apply(
        &self,
        sensor: &SensorConfig,
        key: u64,
        points: &mut Vec<Point>,
        train: &mut Vec<u8>,
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(mix(key));
        let scale = sensor.remission_scale;
        let projection = ProjectionParams::of(sensor);
        let rings = sensor.image.height;
        let ring_of = |p: &Point| projection.row(p.z.atan2(p.x.hypot(p.y)));
        match *self {
            Self::RemissionGain(g) => {
                for p in points.iter_mut() {
                    p.remission = (p.remission * g).clamp(0.0, scale);
                }
            }
            Self::RemissionConstant(c) => {
                for p in points.iter_mut() {
                    p.remission = c * scale;
                }
            }
            Self::RemissionNoise(sd) => {
                for p in points.iter_mut() {
                    p.remission = (p.remission + sd * scale * normal(&mut rng)).clamp(0.0, scale);
                }
            }
            Self::RemissionDark(share) => darken_runs(&mut rng, points, f64::from(share)),
            Self::RangeNoise(sd) => {
                for p in points.iter_mut() {
                    let r = p.range();
                    if r > 0.0 {
                        let k = ((r + sd * normal(&mut rng)) / r).max(0.0);
                        (p.x, p.y, p.z) = (p.x * k, p.y * k, p.z * k);
                    }
                }
            }
            Self::BeamDropout(share) => {
                let lost: Vec<bool> = (0..rings).map(|_| rng.random::<f32>() < share).collect();
                let labelled = train.len() == points.len();
                let mut kept = 0;
                for i in 0..points.len() {
                    if !lost[ring_of(&points[i])] {
                        points[kept] = points[i];
                        if labelled {
                            train[kept] = train[i];
                        }
                        kept += 1;
                    }
                }
                points.truncate(kept);
                if labelled {
                    train.truncate(kept);
                }
            }
            Self::RingElevation(sd) => {
                let offsets: Vec<f32> = (0..rings)
                    .map(|_| (sd * normal(&mut rng)).to_radians())
                    .collect();
                for p in points.iter_mut() {
                    let shift = offsets[ring_of(p)];
                    let (r, xy) = (p.range(), p.x.hypot(p.y));
                    if r > 0.0 && xy > 0.0 {
                        let pitch = p.z.atan2(xy) + shift;
                        let (s, c) = pitch.sin_cos();
                        let k = r * c / xy;
                        (p.x, p.y, p.z) = (p.x * k, p.y * k, r * s);
                    }
                }
            }
            Self::Tilt(degrees) => {
                let heading = rng.random_range(0.0..std::f32::consts::TAU);
                tilt(points, heading, degrees.to_radians());
            }
            Self::Relief(amplitude) => Relief::draw(&mut rng, amplitude).apply(points),
        }
    }

    /// A key for perturbing frame `index` of `sequence`.
    pub fn frame_key(sequence: u32, index: u32) -> u64 {
        combine(&[u64::from(sequence), u64::from(index), 0x9e27])
    }
}

/// Rotates `points` rigidly by `angle` (radians) about the horizontal axis through the origin
/// that points along `heading` (radians from x towards y): for a positive angle the points left
/// of the axis, looking along it, go down and those right of it up.
pub fn tilt(points: &mut [Point], heading: f32, angle: f32) {
    let (sh, ch) = heading.sin_cos();
    let (sa, ca) = angle.sin_cos();
    for p in points.iter_mut() {
        // Along the axis (kept), across it (rotated with z).
        let along = p.x * ch + p.y * sh;
        let across = -p.x * sh + p.y * ch;
        let across_rotated = across * ca + p.z * sa;
        p.z = -across * sa + p.z * ca;
        p.x = along * ch - across_rotated * sh;
        p.y = along * sh + across_rotated * ch;
    }
}

/// Shortest and longest wavelength of a [`Relief`]'s waves, metres: hills and dips of a
/// street or a verge, not the roughness of its surface.
pub const RELIEF_WAVELENGTH_M: [f32; 2] = [20.0, 80.0];

/// Steepest slope of one wave of a [`Relief`], as a gradient (5 degrees): streets and verges
/// are rarely steeper.
pub const RELIEF_MAX_SLOPE: f32 = 0.087;

/// A rolling ground: a height field over the ground plane, the sum of two plane waves
/// `a sin(k . (x, y) + phase)` less its value at the sensor, so the ground under the car
/// stays where it is and the world rises or falls around it. Tilt is its linear part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Relief {
    /// Per wave: the wave vector (radians per metre along x and y), amplitude and phase.
    waves: [([f32; 2], f32, f32); 2],
}

impl Relief {
    /// Two waves of random heading, wavelength in [`RELIEF_WAVELENGTH_M`] and amplitude up to
    /// `amplitude / 2` each (and no steeper than [`RELIEF_MAX_SLOPE`]).
    pub fn draw<R: rand::Rng>(rng: &mut R, amplitude: f32) -> Self {
        let [short, long] = RELIEF_WAVELENGTH_M;
        let mut wave = || {
            let heading = rng.random_range(0.0..std::f32::consts::TAU);
            let wavelength = rng.random_range(short..=long);
            let k = std::f32::consts::TAU / wavelength;
            let a_max = (0.5 * amplitude).min(RELIEF_MAX_SLOPE / k).max(0.0);
            let a = rng.random_range(0.0..=a_max);
            let phase = rng.random_range(0.0..std::f32::consts::TAU);
            ([k * heading.cos(), k * heading.sin()], a, phase)
        };
        Self {
            waves: [wave(), wave()],
        }
    }

    /// The field's height at `(x, y)` relative to the sensor's position.
    pub fn height(&self, x: f32, y: f32) -> f32 {
        self.waves
            .iter()
            .map(|&([kx, ky], a, phase)| a * ((kx * x + ky * y + phase).sin() - phase.sin()))
            .sum()
    }

    /// Raises every point by the field's height under it.
    pub fn apply(&self, points: &mut [Point]) {
        for p in points.iter_mut() {
            p.z += self.height(p.x, p.y);
        }
    }
}

impl fmt::Display for Perturbation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (name, value) = self.name_and_value();
        write!(f, "{name}={value}")
    }
}

impl FromStr for Perturbation {
    type Err = ParsePerturbationError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let err = |reason: String| ParsePerturbationError {
            text: text.to_string(),
            reason,
        };
        let (name, value) = text.split_once('=').ok_or_else(|| {
            err(format!(
                "expected NAME=VALUE with NAME one of {}",
                NAMES.join(", ")
            ))
        })?;
        let v: f32 = value
            .trim()
            .parse()
            .map_err(|e| err(format!("value `{value}`: {e}")))?;
        if !(v.is_finite() && v >= 0.0) {
            return Err(err(format!("value {v} must be a non-negative number")));
        }
        let share = |v: f32| {
            if v <= 1.0 {
                Ok(v)
            } else {
                Err(err(format!("{v} is a share and must lie in [0, 1]")))
            }
        };
        match name.trim() {
            "remission-gain" => Ok(Self::RemissionGain(v)),
            "remission-constant" => Ok(Self::RemissionConstant(share(v)?)),
            "remission-noise" => Ok(Self::RemissionNoise(v)),
            "remission-dark" => Ok(Self::RemissionDark(share(v)?)),
            "beam-dropout" => Ok(Self::BeamDropout(share(v)?)),
            "range-noise" => Ok(Self::RangeNoise(v)),
            "ring-elevation" => Ok(Self::RingElevation(v)),
            "tilt" if v <= 90.0 => Ok(Self::Tilt(v)),
            "tilt" => Err(err(format!("{v} degrees is more than 90"))),
            "relief" if v <= 10.0 => Ok(Self::Relief(v)),
            "relief" => Err(err(format!("{v} m is more than 10"))),
            other => Err(err(format!(
                "unknown name `{other}`; expected one of {}",
                NAMES.join(", ")
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::geometry::Vec3;
    use crate::test_support::tilt_from_vertical_deg;
    use proptest::prelude::*;

    fn sensor() -> SensorConfig {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sensors/hdl64.toml");
        SensorConfig::load(&path).unwrap()
    }

    fn ring_scan(sensor: &SensorConfig) -> (Vec<Point>, Vec<u8>) {
        let fov = sensor.fov_up_deg - sensor.fov_down_deg;
        let mut points = Vec::new();
        let mut train = Vec::new();
        for ring in 0..sensor.beams {
            let pitch =
                (sensor.fov_up_deg - (ring as f32 + 0.5) / sensor.beams as f32 * fov).to_radians();
            for k in 0..10 {
                let az = k as f32 * 0.6;
                let r = 12.0;
                points.push(Point::new(
                    r * pitch.cos() * az.cos(),
                    r * pitch.cos() * az.sin(),
                    r * pitch.sin(),
                    0.3,
                ));
                train.push(ring as u8);
            }
        }
        (points, train)
    }

    #[test]
    fn every_name_reads_back_as_it_is_written() {
        for p in Perturbation::remission_set()
            .into_iter()
            .chain(Perturbation::sensor_set())
        {
            assert_eq!(p.to_string().parse::<Perturbation>().unwrap(), p);
        }
    }

    #[test]
    fn a_wrong_name_or_value_is_refused_naming_it() {
        let e = "remission-scale=2".parse::<Perturbation>().unwrap_err();
        assert!(
            e.to_string().contains("unknown name `remission-scale`"),
            "{e}"
        );
        let e = "beam-dropout=1.5".parse::<Perturbation>().unwrap_err();
        assert!(e.to_string().contains("must lie in [0, 1]"), "{e}");
        let e = "range-noise".parse::<Perturbation>().unwrap_err();
        assert!(e.to_string().contains("NAME=VALUE"), "{e}");
    }

    #[test]
    fn beam_dropout_removes_whole_rings_with_their_labels() {
        let sensor = sensor();
        let (mut points, mut train) = ring_scan(&sensor);
        Perturbation::BeamDropout(0.5).apply(&sensor, 3, &mut points, &mut train);
        assert_eq!(points.len(), train.len());
        assert!(points.len() < sensor.beams * 10 && !points.is_empty());
        for ring in 0..sensor.beams as u8 {
            let n = train.iter().filter(|&&t| t == ring).count();
            assert!(n == 0 || n == 10, "ring {ring} kept {n} of 10 points");
        }
        let projection = ProjectionParams::of(&sensor);
        for (p, &t) in points.iter().zip(&train) {
            let row = projection.row(p.z.atan2(p.x.hypot(p.y)));
            assert_eq!(row, usize::from(t));
        }
    }

    #[test]
    fn remission_perturbations_stay_on_the_sensor_scale() {
        let sensor = sensor();
        let (points, train) = ring_scan(&sensor);
        for p in [
            Perturbation::RemissionGain(5.0),
            Perturbation::RemissionNoise(0.5),
            Perturbation::RemissionConstant(0.22),
            Perturbation::RemissionDark(0.5),
        ] {
            let (mut out, mut t) = (points.clone(), train.clone());
            p.apply(&sensor, 1, &mut out, &mut t);
            assert!(
                out.iter().all(|q| (0.0..=1.0).contains(&q.remission)),
                "{p}"
            );
            assert_eq!(t, train);
        }
    }

    proptest! {
        #[test]
        fn ring_elevation_keeps_range_and_azimuth(
            x in -60.0f32..60.0, y in -60.0f32..60.0, z in -5.0f32..2.0, sd in 0.0f32..1.0, key: u64
        ) {
            prop_assume!(x.hypot(y) > 1.0);
            let sensor = sensor();
            let p = Point::new(x, y, z, 0.2);
            let mut points = vec![p];
            Perturbation::RingElevation(sd).apply(&sensor, key, &mut points, &mut Vec::new());
            let q = points[0];
            prop_assert!((q.range() - p.range()).abs() < 1e-3 * p.range().max(1.0));
            prop_assert!((q.y.atan2(q.x) - p.y.atan2(p.x)).abs() < 1e-4);
        }

        #[test]
        fn tilt_is_rigid_and_tilts_level_ground_by_its_angle(
            heading in 0.0f32..std::f32::consts::TAU, degrees in 0.0f32..10.0,
            ground in prop::collection::vec((-40.0f32..40.0, -40.0f32..40.0), 3..20)
        ) {
            let mut points: Vec<Point> =
                ground.iter().map(|&(x, y)| Point::new(x, y, -1.73, 0.2)).collect();
            let before = points.clone();
            tilt(&mut points, heading, degrees.to_radians());
            for (a, b) in before.iter().zip(&points) {
                prop_assert!((a.range() - b.range()).abs() < 1e-3, "{a:?} -> {b:?}");
            }
            let distance = |a: &Point, b: &Point| (a.x - b.x).hypot(a.y - b.y).hypot(a.z - b.z);
            for i in 1..points.len() {
                let (d0, d1) = (distance(&before[i - 1], &before[i]), distance(&points[i - 1], &points[i]));
                prop_assert!((d0 - d1).abs() < 1e-3, "{d0} -> {d1}");
            }
            // The ground's normal, from the rotated axes, is `degrees` from vertical.
            let (sh, ch) = heading.sin_cos();
            let mut axes = vec![Point::new(ch, sh, 0.0, 0.0), Point::new(-sh, ch, 0.0, 0.0)];
            tilt(&mut axes, heading, degrees.to_radians());
            let (u, v) = (axes[0], axes[1]);
            let angle = tilt_from_vertical_deg(Vec3::new(u.x, u.y, u.z), Vec3::new(v.x, v.y, v.z));
            prop_assert!((angle - degrees).abs() < 0.01, "{angle} against {degrees}");
            prop_assert!(u.z.abs() < 1e-6, "the axis itself stays level");
        }
    }

    proptest! {
        #[test]
        fn relief_is_zero_under_the_sensor_bounded_and_no_steeper_than_its_limit(
            seed: u64, amplitude in 0.0f32..3.0, x in -80.0f32..80.0, y in -80.0f32..80.0,
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let relief = Relief::draw(&mut rng, amplitude);
            prop_assert!(relief.height(0.0, 0.0).abs() < 1e-6);
            prop_assert!(relief.height(x, y).abs() <= 2.0 * amplitude + 1e-5);
            // Two waves, each no steeper than the limit: a finite difference of the sum is
            // within twice it.
            let step = 0.1;
            let rise = (relief.height(x + step, y) - relief.height(x, y)).abs() / step;
            prop_assert!(rise <= 2.0 * RELIEF_MAX_SLOPE + 1e-3, "gradient {rise}");
            let mut points = vec![Point::new(x, y, -1.73, 0.2)];
            relief.apply(&mut points);
            prop_assert!((points[0].z - (-1.73 + relief.height(x, y))).abs() < 1e-5);
            prop_assert_eq!((points[0].x, points[0].y), (x, y));
        }
    }

    #[test]
    fn relief_reads_back_and_refuses_a_mountain() {
        let p: Perturbation = "relief=0.5".parse().unwrap();
        assert_eq!(p, Perturbation::Relief(0.5));
        assert_eq!(p.to_string().parse::<Perturbation>().unwrap(), p);
        let e = "relief=20".parse::<Perturbation>().unwrap_err();
        assert!(e.to_string().contains("more than 10"), "{e}");
    }

    #[test]
    fn tilt_lowers_the_left_of_its_axis() {
        let mut points = vec![Point::new(0.0, 10.0, 0.0, 0.0)];
        tilt(&mut points, 0.0, 2.0f32.to_radians());
        assert!((points[0].z + 10.0 * 2.0f32.to_radians().sin()).abs() < 1e-4);
        let e = "tilt=120".parse::<Perturbation>().unwrap_err();
        assert!(e.to_string().contains("more than 90"), "{e}");
    }
}
