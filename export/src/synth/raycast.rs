//! The simulated LiDAR: one ray per beam and azimuth step, nearest hit among the ground and
//! the objects, range noise, remission by material with noise, dropouts, and no return for
//! rays that hit nothing within the maximum range.
//!
//! Remission is not a class label: real surfaces of one class span a wide range (white and
//! black cars, fresh and worn asphalt) and a sensor's lasers differ in gain. So each object
//! and each ground patch tints its material's albedo by its own factor
//! ([`OBJECT_TINT`], [`GROUND_TINT`]), each beam has a fixed gain ([`BEAM_GAIN`]), the
//! return falls off with incidence and range, and dark returns are often lost (a ray drop
//! that depends on remission and range, as on a real sensor).
//!
//! Speed: objects are bucketed per scan into azimuth sectors around the sensor by their
//! bounding spheres, sorted by their nearest possible distance; a ray walks only its sector's
//! list and stops once the nearest remaining object is farther than its best hit. The ground
//! is intersected analytically ([`StreetGrid::intersect`]). The sensor moves during the
//! revolution (the ray origin advances with the ego), so scans show the motion skew of a
//! real spinning LiDAR; points are expressed in the sensor frame at the scan's start.

use lidarseg_runtime::Point;
use lidarseg_runtime::scan::sensor::SensorConfig;

use super::geometry::{Ray, Vec3, Yaw};
use super::materials::Surface;
use super::objects::Object;
use super::rng::{SynthRng, normal, unit};
use super::shapes::Shape;
use super::streets::StreetGrid;
use super::trajectory::EgoState;
use crate::seed::mix;

/// Azimuth columns per culling sector.
const COLUMNS_PER_SECTOR: usize = 4;

/// Azimuth of the first firing: the revolution starts and ends behind the vehicle, so the
/// seam of the motion skew lies at the back, as in KITTI.
const AZIMUTH_START: f32 = std::f32::consts::PI;

/// Range of the per-object albedo factor (uniform): paint, fabric and stone of one class
/// vary about threefold.
pub const OBJECT_TINT: (f32, f32) = (0.5, 1.6);

/// Share of objects whose surface is dark (black paint, dark fabric, wet wood): their factor
/// is drawn from [`DARK_TINT`] instead. About a fifth of a real KITTI scan's returns have a
/// remission near zero.
pub const DARK_SHARE: f32 = 0.25;

/// Range of a dark object's albedo factor (uniform).
pub const DARK_TINT: (f32, f32) = (0.0, 0.15);

/// Range of the per-patch ground albedo factor (uniform, patches of [`GROUND_PATCH_M`]).
pub const GROUND_TINT: (f32, f32) = (0.7, 1.5);

/// Side of a ground patch that shares one tint, metres.
pub const GROUND_PATCH_M: f32 = 12.0;

/// Range of the fixed per-beam gain (uniform): the ring structure of a real sensor's
/// remission, whose lasers are calibrated one by one.
pub const BEAM_GAIN: (f32, f32) = (0.8, 1.2);

/// Remission below which a return is lost with probability [`DARK_DROP`].
const DARK_REMISSION: f32 = 0.04;

/// Probability that a return darker than [`DARK_REMISSION`] is lost.
const DARK_DROP: f32 = 0.6;

fn lerp((lo, hi): (f32, f32), u: f32) -> f32 {
    lo + (hi - lo) * u
}

/// The sensor's ray pattern and noise model, precomputed from a [`SensorConfig`].
#[derive(Debug, Clone)]
pub struct SensorModel {
    beams: Vec<(f32, f32)>,
    beam_gain: Vec<f32>,
    columns: Vec<(f32, f32)>,
    min_range: f32,
    max_range: f32,
    noise: f32,
    remission_scale: f32,
    period: f32,
    /// Height of the sensor above the road.
    pub mount_height: f32,
}

impl SensorModel {
    /// The model of `sensor`'s physics section.
    pub fn new(sensor: &SensorConfig) -> Self {
        let ph = &sensor.physics;
        let beams = ph
            .beam_elevations_deg
            .iter()
            .map(|e| {
                let r = e.to_radians();
                (r.cos(), r.sin())
            })
            .collect();
        let beam_gain = (0..ph.beam_elevations_deg.len())
            .map(|b| lerp(BEAM_GAIN, unit(mix(b as u64), 0x6a1e)))
            .collect();
        let w = ph.azimuth_steps;
        let columns = (0..w)
            .map(|c| {
                let a = AZIMUTH_START + std::f32::consts::TAU * c as f32 / w as f32;
                (a.cos(), a.sin())
            })
            .collect();
        Self {
            beams,
            beam_gain,
            columns,
            min_range: ph.min_range_m,
            max_range: ph.max_range_m,
            noise: ph.range_noise_m,
            remission_scale: sensor.remission_scale,
            period: 1.0 / sensor.rate_hz,
            mount_height: ph.mount_height_m,
        }
    }

    /// Rays per scan.
    pub fn rays(&self) -> usize {
        self.beams.len() * self.columns.len()
    }

    /// Maximum range, metres.
    pub fn max_range(&self) -> f32 {
        self.max_range
    }
}

/// Objects bucketed by azimuth sector, each list sorted by nearest possible distance.
struct Sectors {
    offsets: Vec<u32>,
    entries: Vec<(f32, u32)>,
}

fn bucket(objects: &[&Object], origin: Vec3, yaw: f32, margin: f32, columns: usize) -> Sectors {
    let n_sectors = columns.div_ceil(COLUMNS_PER_SECTOR);
    let mut tagged: Vec<(u32, f32, u32)> = Vec::new();
    let tau = std::f32::consts::TAU;
    for (idx, o) in objects.iter().enumerate() {
        let rel = o.centre - origin;
        let d_xy = (rel.x * rel.x + rel.y * rel.y).sqrt();
        let r = o.radius + margin;
        let near = (rel.length() - r).max(0.0);
        let idx = idx as u32;
        if d_xy <= r {
            tagged.extend((0..n_sectors as u32).map(|s| (s, near, idx)));
            continue;
        }
        let az = rel.y.atan2(rel.x) - yaw - AZIMUTH_START;
        let half = (r / d_xy).asin();
        let to_col = |a: f32| a / tau * columns as f32;
        let c0 = to_col(az - half).floor() as i64;
        let c1 = to_col(az + half).ceil() as i64;
        let s0 = c0.div_euclid(COLUMNS_PER_SECTOR as i64);
        let s1 = c1.div_euclid(COLUMNS_PER_SECTOR as i64);
        let count = (s1 - s0 + 1).min(n_sectors as i64);
        for k in 0..count {
            let s = (s0 + k).rem_euclid(n_sectors as i64) as u32;
            tagged.push((s, near, idx));
        }
    }
    tagged.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut offsets = vec![0u32; n_sectors + 1];
    for t in &tagged {
        offsets[t.0 as usize + 1] += 1;
    }
    for s in 0..n_sectors {
        offsets[s + 1] += offsets[s];
    }
    Sectors {
        offsets,
        entries: tagged.into_iter().map(|t| (t.1, t.2)).collect(),
    }
}

/// The winning hit of one ray before sensor effects.
struct Found {
    t: f32,
    label: u32,
    albedo: f32,
    /// The object's or ground patch's own factor on the material's albedo.
    tint: f32,
    normal: Vec3,
    surface: Surface,
    facade: Option<(Vec3, Vec3)>,
    ground: bool,
}

/// Casts one full scan from the ego state `ego` into `points` and `labels` (cleared first).
/// `frame_key` seeds the stateless per-ray patterns, `rng` the per-ray noise.
#[allow(clippy::too_many_arguments)]
pub fn scan(
    model: &SensorModel,
    grid: &StreetGrid,
    objects: &[&Object],
    ego: &EgoState,
    frame_key: u64,
    rng: &mut SynthRng,
    points: &mut Vec<Point>,
    labels: &mut Vec<u32>,
) {
    points.clear();
    labels.clear();
    let yaw = Yaw::new(ego.heading);
    let forward = yaw.apply(Vec3::new(1.0, 0.0, 0.0));
    let travel = ego.speed * model.period;
    let sectors = bucket(
        objects,
        ego.position,
        ego.heading,
        travel.abs() + 0.05,
        model.columns.len(),
    );
    let w = model.columns.len();
    for (b, &(ce, se)) in model.beams.iter().enumerate() {
        for (c, &(ca, sa)) in model.columns.iter().enumerate() {
            let dir = yaw.apply(Vec3::new(ce * ca, ce * sa, se));
            let origin = ego.position + forward * (travel * c as f32 / w as f32);
            let ray = Ray { origin, dir };
            let ray_key = mix(frame_key ^ (b * w + c) as u64);
            let Some(hit) = trace(&ray, grid, objects, &sectors, c, model.max_range, ray_key)
            else {
                continue;
            };
            let Some((t, albedo)) = surface_effects(&hit, ray_key) else {
                continue;
            };
            if t < model.min_range || t >= model.max_range {
                continue;
            }
            let cos_inc = hit.normal.dot(dir).abs();
            let far = t / model.max_range;
            let mut rem = albedo * hit.tint * model.beam_gain[b] * (0.75 + 0.25 * cos_inc);
            rem *= 1.0 - 0.2 * far;
            if hit.ground {
                let p = ray.at(t);
                rem *= 0.85 + 0.3 * unit(StreetGrid::texture(p.x * 1.5, p.y * 1.5), 11);
            }
            rem = (rem + 0.025 * normal(rng)).clamp(0.0, 1.0);
            let p_drop = 0.003 + 0.6 * far * far * (1.0 - rem) * (1.0 - rem);
            if unit(ray_key, 2) < p_drop || (rem < DARK_REMISSION && unit(ray_key, 6) < DARK_DROP) {
                continue;
            }
            let t_noisy = t + model.noise * normal(rng);
            let p_world = origin + dir * t_noisy;
            let p = yaw.invert(p_world - ego.position);
            points.push(Point::new(p.x, p.y, p.z, rem * model.remission_scale));
            labels.push(hit.label);
        }
    }
}

fn trace(
    ray: &Ray,
    grid: &StreetGrid,
    objects: &[&Object],
    sectors: &Sectors,
    column: usize,
    max_range: f32,
    ray_key: u64,
) -> Option<Found> {
    let mut best: Option<Found> = grid.intersect(ray, max_range).map(|g| Found {
        t: g.t,
        label: g.label,
        albedo: g.material.albedo,
        tint: ground_tint(ray.at(g.t)),
        normal: g.normal,
        surface: g.material.surface,
        facade: None,
        ground: true,
    });
    let mut best_t = best.as_ref().map_or(max_range, |f| f.t);
    let s = column / COLUMNS_PER_SECTOR;
    let (lo, hi) = (sectors.offsets[s] as usize, sectors.offsets[s + 1] as usize);
    for &(near, idx) in &sectors.entries[lo..hi] {
        if near >= best_t {
            break;
        }
        let obj = objects[idx as usize];
        if !ray.may_hit_sphere(obj.centre, obj.radius, best_t) {
            continue;
        }
        for (pi, part) in obj.parts.iter().enumerate() {
            if !ray.may_hit_sphere(part.centre, part.radius, best_t) {
                continue;
            }
            let Some(h) = part.shape.intersect(ray, best_t) else {
                continue;
            };
            let salt = (u64::from(idx) << 12) ^ pi as u64;
            let mut t = h.t;
            match part.material.surface {
                Surface::Porous { pass } if unit(ray_key, salt) < pass => continue,
                Surface::Foliage { depth } => {
                    let u = unit(ray_key, salt).max(1e-6);
                    t += -depth * u.ln();
                    if t > h.t_exit || t >= best_t {
                        continue;
                    }
                }
                Surface::Wheel { rim } => {
                    let on_cap = h.local.z <= 1e-4
                        || matches!(part.shape, Shape::Cylinder { length, .. } if h.local.z >= length - 1e-4);
                    if on_cap && h.local.x < rim && unit(ray_key, salt) < 0.85 {
                        continue;
                    }
                }
                _ => {}
            }
            let facade = match (&part.shape, part.material.surface) {
                (Shape::Box { half, .. }, Surface::Facade { .. }) => Some((h.local, *half)),
                _ => None,
            };
            best_t = t;
            best = Some(Found {
                t,
                label: part.label,
                albedo: part.material.albedo,
                tint: object_tint(obj),
                normal: h.normal,
                surface: part.material.surface,
                facade,
                ground: false,
            });
        }
    }
    best
}

/// The albedo factor of the ground patch around `p`.
fn ground_tint(p: Vec3) -> f32 {
    let key = StreetGrid::texture(p.x / GROUND_PATCH_M, p.y / GROUND_PATCH_M);
    lerp(GROUND_TINT, unit(key, 13))
}

/// The albedo factor of `obj`, keyed by where it stands (to the metre), so a parked object
/// keeps its tint from scan to scan.
fn object_tint(obj: &Object) -> f32 {
    let key = StreetGrid::texture(obj.centre.x, obj.centre.y);
    if unit(key, 19) < DARK_SHARE {
        lerp(DARK_TINT, unit(key, 17))
    } else {
        lerp(OBJECT_TINT, unit(key, 17))
    }
}

/// Glass and windows: returns the final distance and albedo, or `None` for no return.
fn surface_effects(hit: &Found, ray_key: u64) -> Option<(f32, f32)> {
    match hit.surface {
        Surface::Glass { dropout } => (unit(ray_key, 3) >= dropout).then_some((hit.t, hit.albedo)),
        Surface::Facade {
            storey,
            pitch,
            window,
        } => {
            let Some((local, half)) = hit.facade else {
                return Some((hit.t, hit.albedo));
            };
            if hit.normal.z.abs() > 0.5 {
                return Some((hit.t, hit.albedo));
            }
            let along = if (local.x.abs() - half.x).abs() < 1e-3 {
                local.y + half.y
            } else {
                local.x + half.x
            };
            let height = local.z + half.z;
            let in_window = height > 1.0
                && (along / pitch).fract() < window
                && (0.35..0.85).contains(&(height / storey).fract());
            if !in_window {
                return Some((hit.t, hit.albedo));
            }
            if unit(ray_key, 4) < 0.5 {
                None
            } else {
                Some((hit.t + 0.3 + 2.5 * unit(ray_key, 5), 0.25))
            }
        }
        _ => Some((hit.t, hit.albedo)),
    }
}

#[cfg(test)]
mod tests {
    use super::super::rng::{Purpose, stream};
    use super::*;

    #[test]
    fn bucketing_puts_objects_in_their_sector() {
        use super::super::materials;
        use super::super::objects::{Object, Part};
        let obj = Object::new(vec![Part::new(
            Shape::standing_box(20.0, 0.0, 0.0, Vec3::new(1.0, 1.0, 1.0), 0.0),
            10,
            materials::CONCRETE,
        )]);
        let objs = [&obj];
        let s = bucket(&objs, Vec3::ZERO, 0.0, 0.0, 2000);
        // Straight ahead is half a revolution after the start (column 1000, sector 250); the
        // cube's bounding sphere spans +-0.043 rad = +-14 columns there.
        let count = |k: usize| s.offsets[k + 1] - s.offsets[k];
        assert!((246..=253).all(|k| count(k) == 1));
        assert_eq!(count(245) + count(254) + count(0) + count(125), 0);
        let _ = stream(0, 0, 0, Purpose::Sensor);
    }
}
