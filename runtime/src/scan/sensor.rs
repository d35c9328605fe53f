//! LiDAR sensor descriptions: field of view, range-image size, point limits, remission scale
//! and the physics the simulator needs. A sensor is a config file, never a constant.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, InvalidValue, read_toml};

/// One LiDAR sensor as described by a `configs/sensors/*.toml` file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Short identifier, e.g. `hdl64`; carried in scan headers and bundle manifests.
    pub name: String,
    /// Human-readable make and model.
    pub model: String,
    /// Number of laser beams (rows of returns per revolution).
    pub beams: usize,
    /// Upper edge of the vertical field of view, degrees.
    pub fov_up_deg: f32,
    /// Lower edge of the vertical field of view, degrees (negative below the horizon).
    pub fov_down_deg: f32,
    /// Revolutions per second; `1 / rate_hz` is the latency budget of one scan.
    pub rate_hz: f32,
    /// Raw remission is divided by this to lie in [0, 1].
    pub remission_scale: f32,
    /// Largest point count of one scan; every buffer is sized from it once.
    pub max_points: usize,
    /// The range image the network sees.
    pub image: ImageSize,
    /// Sensor physics used by the simulator.
    pub physics: SensorPhysics,
}

/// Height (rows) and width (columns) of a range image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageSize {
    /// Rows, one per elevation bin.
    pub height: usize,
    /// Columns, one per azimuth bin.
    pub width: usize,
}

impl ImageSize {
    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.height * self.width
    }
}

/// One setting in which two sensor descriptions differ.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SensorDifference {
    /// The key, e.g. `max_points` or `image.width`.
    pub key: String,
    /// Its value in the first sensor.
    pub this: String,
    /// Its value in the second.
    pub other: String,
}

/// The first key under `prefix` whose value differs between two TOML values.
fn first_difference(prefix: &str, a: &toml::Value, b: &toml::Value) -> Option<SensorDifference> {
    match (a, b) {
        (toml::Value::Table(ta), toml::Value::Table(tb)) => {
            let keys = ta.keys().chain(tb.keys().filter(|k| !ta.contains_key(*k)));
            keys.into_iter().find_map(|key| {
                let path = if prefix.is_empty() {
                    key.clone()
                } else {
                    format!("{prefix}.{key}")
                };
                match (ta.get(key), tb.get(key)) {
                    (Some(va), Some(vb)) => first_difference(&path, va, vb),
                    (va, vb) => Some(SensorDifference {
                        key: path,
                        this: va.map_or("absent".to_string(), ToString::to_string),
                        other: vb.map_or("absent".to_string(), ToString::to_string),
                    }),
                }
            })
        }
        _ if a == b => None,
        _ => Some(SensorDifference {
            key: prefix.to_string(),
            this: a.to_string(),
            other: b.to_string(),
        }),
    }
}

/// How the sensor samples the world; only the simulator reads these.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorPhysics {
    /// Firings per revolution and beam.
    pub azimuth_steps: usize,
    /// Returns closer than this are not reported.
    pub min_range_m: f32,
    /// Returns farther than this are not reported.
    pub max_range_m: f32,
    /// Standard deviation of the range noise, metres.
    pub range_noise_m: f32,
    /// Height of the sensor origin above the ground, metres.
    pub mount_height_m: f32,
    /// Elevation of each beam, degrees, top to bottom.
    pub beam_elevations_deg: Vec<f32>,
}

impl SensorConfig {
    /// Reads and validates the sensor file at `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let sensor: Self = read_toml(path)?;
        sensor.validate().map_err(|e| e.in_file(path))?;
        Ok(sensor)
    }

    /// Checks every value that the type alone cannot: a usable field of view, a non-empty
    /// image, beams inside the field of view, positive ranges and rates.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        let finite = |key: &str, v: f32| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(InvalidValue::new(
                    key,
                    format!("{v} is not a finite number"),
                ))
            }
        };
        finite("fov_up_deg", self.fov_up_deg)?;
        finite("fov_down_deg", self.fov_down_deg)?;
        if self.fov_up_deg <= self.fov_down_deg {
            return Err(InvalidValue::new(
                "fov_up_deg",
                format!(
                    "fov_up_deg ({}) must be greater than fov_down_deg ({})",
                    self.fov_up_deg, self.fov_down_deg
                ),
            ));
        }
        if self.fov_up_deg > 90.0 || self.fov_down_deg < -90.0 {
            return Err(InvalidValue::new(
                "fov_up_deg",
                format!(
                    "the field of view [{}, {}] deg must lie within [-90, 90]",
                    self.fov_down_deg, self.fov_up_deg
                ),
            ));
        }
        if self.image.height == 0 {
            return Err(InvalidValue::new("image.height", "must be at least 1"));
        }
        if self.image.width == 0 {
            return Err(InvalidValue::new("image.width", "must be at least 1"));
        }
        if self.beams == 0 {
            return Err(InvalidValue::new("beams", "must be at least 1"));
        }
        if self.max_points == 0 || self.max_points > u32::MAX as usize {
            return Err(InvalidValue::new(
                "max_points",
                format!("{} must lie in 1..={}", self.max_points, u32::MAX),
            ));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(InvalidValue::new(
                "rate_hz",
                format!("{} must be a positive number", self.rate_hz),
            ));
        }
        if !(self.remission_scale.is_finite() && self.remission_scale > 0.0) {
            return Err(InvalidValue::new(
                "remission_scale",
                format!("{} must be a positive number", self.remission_scale),
            ));
        }
        self.physics.validate(self)
    }

    /// The first setting in which `other` differs from this sensor, as its key with this
    /// sensor's value and `other`'s (`physics.` keys included); `None` when they are equal.
    pub fn difference(&self, other: &Self) -> Option<SensorDifference> {
        let (Ok(mine), Ok(theirs)) = (toml::Value::try_from(self), toml::Value::try_from(other))
        else {
            return (self != other).then(|| SensorDifference {
                key: "sensor".to_string(),
                this: format!("{self:?}"),
                other: format!("{other:?}"),
            });
        };
        first_difference("", &mine, &theirs)
    }

    /// Checks that the range image can pass through a network that downsamples rows by
    /// `factor[0]` and columns by `factor[1]`.
    pub fn check_downsampling(&self, factor: [usize; 2]) -> Result<(), InvalidValue> {
        for (key, size, f) in [
            ("image.height", self.image.height, factor[0]),
            ("image.width", self.image.width, factor[1]),
        ] {
            if f == 0 || !size.is_multiple_of(f) {
                return Err(InvalidValue::new(
                    key,
                    format!("{size} is not divisible by the network's downsampling factor {f}"),
                ));
            }
        }
        Ok(())
    }

    /// The latency budget of one scan, from the sensor's rate.
    pub fn scan_period(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(1.0 / f64::from(self.rate_hz))
    }
}

impl SensorPhysics {
    fn validate(&self, sensor: &SensorConfig) -> Result<(), InvalidValue> {
        if self.azimuth_steps == 0 {
            return Err(InvalidValue::new(
                "physics.azimuth_steps",
                "must be at least 1",
            ));
        }
        if !(self.min_range_m.is_finite() && self.min_range_m >= 0.0) {
            return Err(InvalidValue::new(
                "physics.min_range_m",
                format!("{} must be a non-negative number", self.min_range_m),
            ));
        }
        if !(self.max_range_m.is_finite() && self.max_range_m > self.min_range_m) {
            return Err(InvalidValue::new(
                "physics.max_range_m",
                format!(
                    "{} must be a number greater than physics.min_range_m ({})",
                    self.max_range_m, self.min_range_m
                ),
            ));
        }
        if !(self.range_noise_m.is_finite() && self.range_noise_m >= 0.0) {
            return Err(InvalidValue::new(
                "physics.range_noise_m",
                format!("{} must be a non-negative number", self.range_noise_m),
            ));
        }
        if !(self.mount_height_m.is_finite() && self.mount_height_m > 0.0) {
            return Err(InvalidValue::new(
                "physics.mount_height_m",
                format!("{} must be a positive number", self.mount_height_m),
            ));
        }
        if self.beam_elevations_deg.len() != sensor.beams {
            return Err(InvalidValue::new(
                "physics.beam_elevations_deg",
                format!(
                    "lists {} elevations but `beams` is {}",
                    self.beam_elevations_deg.len(),
                    sensor.beams
                ),
            ));
        }
        if sensor.beams * self.azimuth_steps > sensor.max_points {
            return Err(InvalidValue::new(
                "max_points",
                format!(
                    "{} is less than beams x physics.azimuth_steps = {}, the most returns one revolution gives",
                    sensor.max_points,
                    sensor.beams * self.azimuth_steps
                ),
            ));
        }
        for (i, &e) in self.beam_elevations_deg.iter().enumerate() {
            if !(e.is_finite() && e >= sensor.fov_down_deg && e <= sensor.fov_up_deg) {
                return Err(InvalidValue::new(
                    format!("physics.beam_elevations_deg[{i}]"),
                    format!(
                        "{e} deg lies outside the field of view [{}, {}]",
                        sensor.fov_down_deg, sensor.fov_up_deg
                    ),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn configs() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sensors")
    }

    fn hdl64_text() -> String {
        std::fs::read_to_string(configs().join("hdl64.toml")).unwrap()
    }

    fn load_text(text: &str) -> Result<SensorConfig, ConfigError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sensor.toml");
        std::fs::write(&path, text).unwrap();
        SensorConfig::load(&path)
    }

    #[test]
    fn shipped_sensors_load() {
        for name in ["hdl64", "vlp16", "os1-64", "os1-64-rellis3d", "hdl32"] {
            let s = SensorConfig::load(&configs().join(format!("{name}.toml"))).unwrap();
            assert_eq!(s.name, name);
            s.check_downsampling([16, 16]).unwrap();
        }
    }

    #[test]
    fn the_first_differing_setting_is_named_with_both_values() {
        let a = SensorConfig::load(&configs().join("hdl64.toml")).unwrap();
        assert_eq!(a.difference(&a), None);
        let mut b = a.clone();
        b.max_points += 1;
        let d = a.difference(&b).unwrap();
        assert_eq!(d.key, "max_points");
        assert_eq!(d.this, a.max_points.to_string());
        assert_eq!(d.other, b.max_points.to_string());
        let mut c = a.clone();
        c.image.width /= 2;
        assert_eq!(a.difference(&c).unwrap().key, "image.width");
        let mut p = a.clone();
        p.physics.mount_height_m += 0.5;
        assert_eq!(a.difference(&p).unwrap().key, "physics.mount_height_m");
    }

    #[test]
    fn unknown_key_is_named() {
        let text = hdl64_text().replace("beams = 64", "beams = 64\nbeamz = 3");
        let err = load_text(&text).unwrap_err().to_string();
        assert!(err.contains("sensor.toml"), "{err}");
        assert!(err.contains("beamz"), "{err}");
    }

    #[test]
    fn missing_key_is_named() {
        let text = hdl64_text().replace("rate_hz = 10.0\n", "");
        let err = load_text(&text).unwrap_err().to_string();
        assert!(err.contains("rate_hz"), "{err}");
    }

    #[test]
    fn inverted_fov_is_refused() {
        let text = hdl64_text().replace("fov_up_deg = 3.0", "fov_up_deg = -30.0");
        let err = load_text(&text).unwrap_err().to_string();
        assert!(err.contains("sensor.toml"), "{err}");
        assert!(err.contains("`fov_up_deg`"), "{err}");
        assert!(err.contains("greater than fov_down_deg"), "{err}");
    }

    #[test]
    fn zero_width_is_refused() {
        let text = hdl64_text().replace("width = 2048", "width = 0");
        let err = load_text(&text).unwrap_err().to_string();
        assert!(err.contains("`image.width`"), "{err}");
    }

    #[test]
    fn beam_outside_fov_is_refused() {
        let text = hdl64_text().replace("2.000, 1.667", "4.000, 1.667");
        let err = load_text(&text).unwrap_err().to_string();
        assert!(err.contains("beam_elevations_deg[0]"), "{err}");
    }

    #[test]
    fn indivisible_width_is_refused() {
        let text = hdl64_text().replace("width = 2048", "width = 2000");
        let s = load_text(&text).unwrap();
        let err = s.check_downsampling([16, 32]).unwrap_err();
        assert_eq!(err.key, "image.width");
        assert!(err.reason.contains("2000"), "{}", err.reason);
        assert!(err.reason.contains("32"), "{}", err.reason);
    }
}
