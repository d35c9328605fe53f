//! A street canyon traced with a sensor's own beams: ground, a wall on each side and posts
//! between, with a little range and remission jitter, turning slightly from scan to scan.
//! It gives benchmarks a realistic scan (point count, occlusion, empty sky) without a
//! dataset; it carries no labels.

use crate::scan::point::Point;
use crate::scan::sensor::SensorConfig;

/// Distance from the sensor to each wall, metres.
const WALL_M: f32 = 12.0;

/// Writes into `points` scan number `index` of the street as `sensor` sees it, at most
/// `limit` points (its maximum is the sensor's firings per revolution times its beams, less
/// the rays that leave the scene).
pub fn street_scan(sensor: &SensorConfig, index: usize, limit: usize, points: &mut Vec<Point>) {
    points.clear();
    let phys = &sensor.physics;
    let heading = index as f32 * 0.01;
    let mut state = 0x9E37_79B9_7F4A_7C15u64 ^ (index as u64).wrapping_mul(0xA24B_AED4_963E_E407);
    let mut jitter = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    for step in 0..phys.azimuth_steps {
        let yaw = step as f32 / phys.azimuth_steps as f32 * std::f32::consts::TAU;
        let (sin_yaw, cos_yaw) = yaw.sin_cos();
        let across = (yaw - heading).sin().abs();
        for &elevation in &phys.beam_elevations_deg {
            let (sin_el, cos_el) = elevation.to_radians().sin_cos();
            let mut t = phys.max_range_m;
            if sin_el < 0.0 {
                t = t.min(-phys.mount_height_m / sin_el);
            }
            if across * cos_el > 1e-6 {
                t = t.min(WALL_M / (across * cos_el));
            }
            if (step / 40) % 3 == 0 {
                t = t.min(8.0 + 4.0 * (step % 7) as f32);
            }
            if t >= phys.max_range_m {
                continue;
            }
            let t = t + 0.02 * jitter();
            points.push(Point::new(
                t * cos_el * cos_yaw,
                t * cos_el * sin_yaw,
                t * sin_el,
                0.5 + jitter() * 0.5,
            ));
            if points.len() == limit {
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_street_is_seen_within_range_and_above_the_ground() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sensors/hdl64.toml");
        let sensor = SensorConfig::load(&path).unwrap();
        let mut points = Vec::new();
        street_scan(&sensor, 3, usize::MAX, &mut points);
        assert!(points.len() > 100_000, "{}", points.len());
        let floor = -sensor.physics.mount_height_m - 0.02;
        for p in &points {
            assert!(p.range() < sensor.physics.max_range_m && p.range() > 1.0);
            assert!(p.z >= floor, "{p:?}");
        }
        let mut limited = Vec::new();
        street_scan(&sensor, 3, 1000, &mut limited);
        assert_eq!(limited, points[..1000]);
    }
}
