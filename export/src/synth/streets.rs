//! The street grid of a sequence and what the ground is made of at every point.
//!
//! Streets run along two perpendicular families of grid lines with random spacing; each has
//! its own number of lanes, lane markings, bicycle margin, parking strips and sidewalk width.
//! Between streets lie blocks, raised by the curb height: their top is sidewalk along the
//! curb, then a front strip and an interior whose class depends on the block's kind. The
//! ground is intersected analytically (two planes and the curb faces), never as triangles.

use super::geometry::{Ray, Vec3};
use super::labels;
use super::materials::{self, Material};
use super::rng::{Purpose, SynthRng, chance, pick, stream, uniform};
use crate::seed::mix;

/// Grid lines generated on each side of the origin, per family.
pub const LINES_PER_SIDE: usize = 40;

/// One street: a centre line at `pos` and its cross-section.
#[derive(Debug, Clone, PartialEq)]
pub struct Street {
    /// Coordinate of the centre line (y for streets along x, x for streets along y).
    pub pos: f32,
    /// Lanes per direction.
    pub lanes: u32,
    /// Lane width, metres.
    pub lane_width: f32,
    /// Margin between the outer lane and the parking strip or curb (bicycles ride here).
    pub margin: f32,
    /// Parking strip width on the negative and positive side (0 = none).
    pub parking: [f32; 2],
    /// Grass verge between the curb and the sidewalk, both sides (0 = none).
    pub verge: f32,
    /// Sidewalk width on both sides.
    pub sidewalk: f32,
    /// Asphalt remission of this street.
    pub asphalt: f32,
}

impl Street {
    /// Distance from the centre line to the curb on side 0 (negative) or 1 (positive).
    pub fn half_width(&self, side: usize) -> f32 {
        self.lanes as f32 * self.lane_width + self.margin + self.parking[side]
    }

    /// Width of the driven lanes on one side.
    pub fn lanes_width(&self) -> f32 {
        self.lanes as f32 * self.lane_width
    }
}

/// What a block is used for: decides its ground, frontage and buildings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlockKind {
    /// Dense buildings right behind the sidewalk.
    Urban,
    /// Houses with front yards, hedges, fences and trees.
    Residential,
    /// Grass, trees and bushes, no buildings.
    Park,
    /// Fenced yards, large halls, gravel lots.
    Industrial,
}

/// The style of one block: kind, front strip and ground classes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockStyle {
    /// What the block is.
    pub kind: BlockKind,
    /// Width of the front strip behind the sidewalk.
    pub front: f32,
    /// Raw label and material of the front strip.
    pub front_ground: (u32, Material),
    /// Raw label and material of the interior.
    pub interior_ground: (u32, Material),
}

/// A block's rectangle (top at curb height).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockRect {
    /// Index of the street along y on the block's west side (the block lies between it and
    /// the next one).
    pub i: usize,
    /// Index of the street along x on the block's south side.
    pub j: usize,
    /// West edge x.
    pub x0: f32,
    /// East edge x.
    pub x1: f32,
    /// South edge y.
    pub y0: f32,
    /// North edge y.
    pub y1: f32,
}

/// The ground the ray caster hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundHit {
    /// Distance along the ray.
    pub t: f32,
    /// Raw label.
    pub label: u32,
    /// Material.
    pub material: Material,
    /// Surface normal.
    pub normal: Vec3,
}

/// The street grid of one sequence.
#[derive(Debug, Clone)]
pub struct StreetGrid {
    /// Streets running along x (centre line at y = pos), sorted by pos.
    pub along_x: Vec<Street>,
    /// Streets running along y (centre line at x = pos), sorted by pos.
    pub along_y: Vec<Street>,
    /// Height of block tops above the road.
    pub curb: f32,
    styles: Vec<BlockStyle>,
}

fn make_street(rng: &mut SynthRng, pos: f32, lane_width: f32, main: bool) -> Street {
    let lanes = if main { 2 } else { 1 };
    let parking = |rng: &mut SynthRng| {
        if chance(rng, 0.4) {
            uniform(rng, 2.0, 2.3)
        } else {
            0.0
        }
    };
    Street {
        pos,
        lanes,
        lane_width,
        margin: uniform(rng, 0.25, 0.7),
        parking: [parking(rng), parking(rng)],
        verge: if chance(rng, 0.55) {
            uniform(rng, 1.0, 3.0)
        } else {
            0.0
        },
        sidewalk: uniform(rng, 1.8, 3.5),
        asphalt: uniform(rng, 0.14, 0.26),
    }
}

fn make_style(rng: &mut SynthRng) -> BlockStyle {
    let kind = [
        BlockKind::Urban,
        BlockKind::Residential,
        BlockKind::Park,
        BlockKind::Industrial,
    ][pick(rng, &[0.25, 0.42, 0.18, 0.15])];
    let terrain = (labels::TERRAIN, materials::GRASS);
    let gravel = (labels::OTHER_GROUND, materials::GRAVEL);
    let (front, front_ground, interior_ground) = match kind {
        BlockKind::Urban => (
            uniform(rng, 0.3, 2.0),
            if chance(rng, 0.5) { gravel } else { terrain },
            gravel,
        ),
        BlockKind::Residential => (uniform(rng, 2.0, 6.0), terrain, terrain),
        BlockKind::Park => (uniform(rng, 0.0, 2.0), terrain, terrain),
        BlockKind::Industrial => (
            uniform(rng, 1.0, 4.0),
            terrain,
            if chance(rng, 0.5) {
                gravel
            } else {
                (labels::PARKING, materials::ASPHALT)
            },
        ),
    };
    BlockStyle {
        kind,
        front,
        front_ground,
        interior_ground,
    }
}

/// Index `k` of the line with position just below `c`, so that `c` lies in
/// `[lines[k].pos, lines[k+1].pos)`; `None` outside the grid.
fn cell(lines: &[Street], c: f32) -> Option<usize> {
    let k = lines.partition_point(|s| s.pos <= c);
    (k > 0 && k < lines.len()).then(|| k - 1)
}

impl StreetGrid {
    /// The grid of sequence `sequence` under `seed`, with lines on both sides of the origin;
    /// the street along x at index [`StreetGrid::origin_street`] runs through y = 0.
    pub fn generate(seed: u64, sequence: u32) -> Self {
        let mut rng = stream(seed, sequence, 0, Purpose::Grid);
        let lane_width = uniform(&mut rng, 2.8, 3.3);
        let curb = uniform(&mut rng, 0.1, 0.17);
        let family = |rng: &mut SynthRng, first: f32| {
            let mut pos = Vec::with_capacity(2 * LINES_PER_SIDE + 1);
            let mut c = first;
            let mut below = Vec::new();
            for _ in 0..LINES_PER_SIDE {
                c -= uniform(rng, 70.0, 150.0);
                below.push(c);
            }
            below.reverse();
            pos.extend(below);
            c = first;
            pos.push(c);
            for _ in 0..LINES_PER_SIDE {
                c += uniform(rng, 70.0, 150.0);
                pos.push(c);
            }
            pos.into_iter()
                .map(|p| {
                    let main = chance(rng, 0.15);
                    make_street(rng, p, lane_width, main)
                })
                .collect::<Vec<_>>()
        };
        let along_x = family(&mut rng, 0.0);
        let first_y = uniform(&mut rng, 30.0, 60.0);
        let along_y = family(&mut rng, first_y);
        let n = (along_x.len() - 1) * (along_y.len() - 1);
        let mut style_rng = stream(seed, sequence, 0, Purpose::Style);
        let styles = (0..n).map(|_| make_style(&mut style_rng)).collect();
        Self {
            along_x,
            along_y,
            curb,
            styles,
        }
    }

    /// Index of the street along x that passes through y = 0.
    pub fn origin_street(&self) -> usize {
        LINES_PER_SIDE
    }

    /// The style of block (i, j).
    pub fn style(&self, i: usize, j: usize) -> BlockStyle {
        self.styles[j * (self.along_y.len() - 1) + i]
    }

    /// A key unique to block (i, j) within the sequence.
    pub fn block_key(i: usize, j: usize) -> u64 {
        ((i as u64) << 32) | j as u64
    }

    /// The rectangle of block (i, j).
    pub fn block_rect(&self, i: usize, j: usize) -> BlockRect {
        let (w, e) = (&self.along_y[i], &self.along_y[i + 1]);
        let (s, n) = (&self.along_x[j], &self.along_x[j + 1]);
        BlockRect {
            i,
            j,
            x0: w.pos + w.half_width(1),
            x1: e.pos - e.half_width(0),
            y0: s.pos + s.half_width(1),
            y1: n.pos - n.half_width(0),
        }
    }

    /// The block whose raised top covers `(x, y)`, if any.
    pub fn block_at(&self, x: f32, y: f32) -> Option<BlockRect> {
        let i = cell(&self.along_y, x)?;
        let j = cell(&self.along_x, y)?;
        let r = self.block_rect(i, j);
        (x > r.x0 && x < r.x1 && y > r.y0 && y < r.y1).then_some(r)
    }

    /// The nearest street of `lines` containing coordinate `c` between its curbs, with the
    /// signed offset from its centre line.
    fn street_containing(lines: &[Street], c: f32) -> Option<(&Street, f32)> {
        let k = cell(lines, c)?;
        for s in [&lines[k], &lines[k + 1]] {
            let t = c - s.pos;
            if t > -s.half_width(0) && t < s.half_width(1) {
                return Some((s, t));
            }
        }
        None
    }

    /// Distance along a street from `s` to the nearest crossing street's curb (negative
    /// inside the crossing).
    fn to_crossing(cross: &[Street], s: f32) -> f32 {
        let Some(k) = cell(cross, s) else {
            return f32::MAX;
        };
        let a = s - cross[k].pos - cross[k].half_width(1);
        let b = cross[k + 1].pos - cross[k + 1].half_width(0) - s;
        a.min(b)
    }

    /// Raw label and material of the road level (z = 0) at `(x, y)`: road, lane markings,
    /// zebra crossings, parking strips. Points under a block report sidewalk.
    pub fn road_surface(&self, x: f32, y: f32) -> (u32, Material) {
        let sx = Self::street_containing(&self.along_x, y);
        let sy = Self::street_containing(&self.along_y, x);
        let asphalt = |s: &Street| Material {
            albedo: s.asphalt,
            ..materials::ASPHALT
        };
        match (sx, sy) {
            (Some((s, _)), Some(_)) => (labels::ROAD, asphalt(s)),
            (Some((s, t)), None) => self.street_surface(s, t, x, &self.along_y),
            (None, Some((s, t))) => self.street_surface(s, t, y, &self.along_x),
            (None, None) => (labels::SIDEWALK, materials::PAVING),
        }
    }

    fn street_surface(&self, s: &Street, t: f32, along: f32, cross: &[Street]) -> (u32, Material) {
        let asphalt = Material {
            albedo: s.asphalt,
            ..materials::ASPHALT
        };
        let side = usize::from(t >= 0.0);
        let a = t.abs();
        let to_cross = Self::to_crossing(cross, along);
        let lanes = s.lanes_width();
        let marking = (labels::LANE_MARKING, materials::MARKING);
        if (0.0..3.5).contains(&to_cross) && a < lanes {
            // Zebra crossing.
            return if a.rem_euclid(1.0) < 0.5 {
                marking
            } else {
                (labels::ROAD, asphalt)
            };
        }
        if a > s.half_width(side) - s.parking[side] && s.parking[side] > 0.0 && to_cross > 6.0 {
            if along.rem_euclid(5.8) < 0.12 {
                return marking;
            }
            return (labels::PARKING, materials::ASPHALT);
        }
        let dashed = |period: f32, on: f32| along.rem_euclid(period) < on;
        if a < 0.07 && (s.lanes > 1 || dashed(9.0, 3.0)) {
            return marking;
        }
        for k in 1..s.lanes {
            if (a - k as f32 * s.lane_width).abs() < 0.07 && dashed(12.0, 4.0) {
                return marking;
            }
        }
        if (a - lanes - 0.15).abs() < 0.08 {
            return marking;
        }
        (labels::ROAD, asphalt)
    }

    /// Raw label and material of a block's top at `(x, y)`.
    pub fn block_surface(&self, r: &BlockRect, x: f32, y: f32) -> (u32, Material) {
        let edges = [
            (y - r.y0, &self.along_x[r.j]),
            (r.x1 - x, &self.along_y[r.i + 1]),
            (r.y1 - y, &self.along_x[r.j + 1]),
            (x - r.x0, &self.along_y[r.i]),
        ];
        let (d, street) = edges
            .iter()
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map_or((0.0, &self.along_x[r.j]), |e| (e.0, e.1));
        if d < street.verge {
            return (labels::TERRAIN, materials::GRASS);
        }
        if d < street.verge + street.sidewalk {
            return (labels::SIDEWALK, materials::PAVING);
        }
        let style = self.style(r.i, r.j);
        if d < street.verge + street.sidewalk + style.front {
            style.front_ground
        } else {
            style.interior_ground
        }
    }

    /// The first ground surface `ray` meets closer than `t_max`: a block top, a curb face or
    /// the road level.
    pub fn intersect(&self, ray: &Ray, t_max: f32) -> Option<GroundHit> {
        let d = ray.dir;
        if d.z >= -1e-6 {
            return None;
        }
        let t_top = (self.curb - ray.origin.z) / d.z;
        if t_top >= t_max {
            return None;
        }
        let top = ray.at(t_top);
        if let Some(r) = self.block_at(top.x, top.y) {
            let (label, material) = self.block_surface(&r, top.x, top.y);
            return Some(GroundHit {
                t: t_top,
                label,
                material,
                normal: Vec3::Z,
            });
        }
        let t0 = -ray.origin.z / d.z;
        let p0 = ray.at(t0);
        let Some(r) = self.block_at(p0.x, p0.y) else {
            if t0 >= t_max {
                return None;
            }
            let (label, material) = self.road_surface(p0.x, p0.y);
            return Some(GroundHit {
                t: t0,
                label,
                material,
                normal: Vec3::Z,
            });
        };
        // Between the two planes the ray crossed into block `r` through a curb face.
        let mut t_in = t_top;
        let mut normal = Vec3::Z;
        for (o, dd, lo, hi, n_lo, n_hi) in [
            (
                top.x,
                d.x,
                r.x0,
                r.x1,
                Vec3::new(-1.0, 0.0, 0.0),
                Vec3::new(1.0, 0.0, 0.0),
            ),
            (
                top.y,
                d.y,
                r.y0,
                r.y1,
                Vec3::new(0.0, -1.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
            ),
        ] {
            if dd.abs() < 1e-9 {
                continue;
            }
            let (face, n) = if dd > 0.0 { (lo, n_lo) } else { (hi, n_hi) };
            let t = t_top + (face - o) / dd;
            if t > t_in && t <= t0 {
                t_in = t;
                normal = n;
            }
        }
        (t_in < t_max).then_some(GroundHit {
            t: t_in,
            label: labels::SIDEWALK,
            material: materials::CONCRETE,
            normal,
        })
    }

    /// A hash of the position, for ground texture.
    pub fn texture(x: f32, y: f32) -> u64 {
        mix(((x.floor() as i64 as u64) << 32) ^ (y.floor() as i64 as u64 & 0xFFFF_FFFF))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn origin_street_is_road_and_blocks_are_raised() {
        let g = StreetGrid::generate(3, 0);
        let k = g.origin_street();
        assert_eq!(g.along_x[k].pos, 0.0);
        // Looking straight down from 1.73 m above the centre of the origin street: road level.
        let x = (g.along_y[LINES_PER_SIDE].pos + g.along_y[LINES_PER_SIDE + 1].pos) * 0.5;
        let ray = Ray {
            origin: Vec3::new(x, -1.0, 1.73),
            dir: Vec3::new(0.0, 0.0, -1.0),
        };
        let h = g.intersect(&ray, 100.0).unwrap();
        assert!((h.t - 1.73).abs() < 1e-4);
        assert!([labels::ROAD, labels::LANE_MARKING].contains(&h.label));
        // Straight down onto a block: the top at curb height, sidewalk next to the street.
        let y = g.along_x[k].half_width(1) + g.along_x[k].verge + 0.5;
        let ray = Ray {
            origin: Vec3::new(x, y, 1.73),
            dir: Vec3::new(0.0, 0.0, -1.0),
        };
        let h = g.intersect(&ray, 100.0).unwrap();
        assert!((h.t - (1.73 - g.curb)).abs() < 1e-4);
        assert_eq!(h.label, labels::SIDEWALK);
    }

    #[test]
    fn grazing_ray_hits_the_curb_face() {
        let g = StreetGrid::generate(3, 0);
        let k = g.origin_street();
        let x = (g.along_y[LINES_PER_SIDE].pos + g.along_y[LINES_PER_SIDE + 1].pos) * 0.5;
        let curb_y = g.along_x[k].half_width(1);
        // Aimed at the road level 0.3 m behind the curb: it passes the curb-height plane over
        // the road and meets the curb face.
        let dir = Vec3::new(0.0, curb_y + 0.3, -1.73).normalized();
        let ray = Ray {
            origin: Vec3::new(x, 0.0, 1.73),
            dir,
        };
        let h = g.intersect(&ray, 100.0).unwrap();
        assert_eq!(h.label, labels::SIDEWALK);
        assert!((h.normal - Vec3::new(0.0, -1.0, 0.0)).length() < 1e-5);
        assert!((ray.at(h.t).y - curb_y).abs() < 1e-3);
    }
}
