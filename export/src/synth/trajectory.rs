//! The ego route through the street grid, its speed profile, and the sensor pose per frame.
//!
//! The route follows street centre lines and turns at intersections on quarter circles; the
//! ego drives in the lane right of the centre line (right-hand traffic, as in Karlsruhe).
//! Frame `k` is taken at `k * stride / rate_hz` seconds, so consecutive frames are
//! `stride` sensor revolutions apart.

use super::geometry::Vec3;
use super::rng::{Purpose, SynthRng, pick, stream, uniform};
use super::streets::{LINES_PER_SIDE, Street, StreetGrid};

/// Which grid family a route piece runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// A street along x (index into `StreetGrid::along_x`).
    AlongX,
    /// A street along y (index into `StreetGrid::along_y`).
    AlongY,
}

/// One piece of the route.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Piece {
    /// A straight stretch along one street.
    Straight {
        /// Start point.
        start: (f32, f32),
        /// Heading, radians.
        heading: f32,
        /// The street driven on.
        family: Family,
        /// Its index.
        street: usize,
    },
    /// A quarter-circle turn inside an intersection.
    Arc {
        /// Centre of the circle.
        centre: (f32, f32),
        /// Radius.
        radius: f32,
        /// Angle of the start point seen from the centre.
        start_angle: f32,
        /// Heading at the start.
        heading: f32,
        /// +1 for a left turn, -1 for a right turn.
        turn: f32,
    },
}

/// A point of the route: position, heading, and whether it lies on a turn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoutePoint {
    /// Position on the centre line.
    pub x: f32,
    /// Position on the centre line.
    pub y: f32,
    /// Heading, radians.
    pub heading: f32,
    /// True inside a turn.
    pub turning: bool,
    /// The street driven on (the last one before a turn).
    pub street: (Family, usize),
}

impl RoutePoint {
    /// The point `lateral` metres to the left of the centre line (negative: right).
    pub fn offset(&self, lateral: f32) -> (f32, f32) {
        let (s, c) = self.heading.sin_cos();
        (self.x - s * lateral, self.y + c * lateral)
    }
}

/// The route of one sequence: pieces by arc length.
#[derive(Debug, Clone)]
pub struct Route {
    pieces: Vec<(f32, f32, Piece)>,
    /// Total length, metres.
    pub length: f32,
}

impl Route {
    /// A route of at least `length` metres through `grid`, starting mid-block on the street
    /// through the origin, heading +x. The route depends only on the seed and sequence: a
    /// longer route starts with the pieces of a shorter one.
    pub fn generate(grid: &StreetGrid, seed: u64, sequence: u32, length: f32) -> Self {
        let mut rng = stream(seed, sequence, 0, Purpose::Route);
        let first = &grid.along_y[LINES_PER_SIDE];
        let second = &grid.along_y[LINES_PER_SIDE + 1];
        let mut route = RouteBuilder {
            grid,
            pieces: Vec::new(),
            family: Family::AlongX,
            street: grid.origin_street(),
            dir: 1.0,
            c: first.pos + (second.pos - first.pos) * uniform(&mut rng, 0.2, 0.5),
            s: 0.0,
        };
        while route.s < length {
            route.drive_to_next_crossing(&mut rng);
        }
        route.finish()
    }

    /// The route point at arc length `s` (clamped into the route).
    pub fn at(&self, s: f32) -> RoutePoint {
        let s = s.clamp(0.0, self.length);
        let idx = self.pieces.partition_point(|p| p.0 <= s).saturating_sub(1);
        let (s0, _, piece) = self.pieces[idx];
        let ds = s - s0;
        let prev_street = self.pieces[..=idx].iter().rev().find_map(|p| match p.2 {
            Piece::Straight { family, street, .. } => Some((family, street)),
            Piece::Arc { .. } => None,
        });
        match piece {
            Piece::Straight {
                start,
                heading,
                family,
                street,
            } => RoutePoint {
                x: start.0 + heading.cos() * ds,
                y: start.1 + heading.sin() * ds,
                heading,
                turning: false,
                street: (family, street),
            },
            Piece::Arc {
                centre,
                radius,
                start_angle,
                heading,
                turn,
            } => {
                let a = start_angle + turn * ds / radius;
                RoutePoint {
                    x: centre.0 + radius * a.cos(),
                    y: centre.1 + radius * a.sin(),
                    heading: heading + turn * ds / radius,
                    turning: true,
                    street: prev_street.unwrap_or((Family::AlongX, 0)),
                }
            }
        }
    }

    /// Points every `step` metres along the whole route.
    pub fn samples(&self, step: f32) -> impl Iterator<Item = RoutePoint> + '_ {
        let n = (self.length / step) as usize;
        (0..=n).map(move |i| self.at(i as f32 * step))
    }
}

/// Streets this close to the grid's edge (by index) are not driven onto or past.
const EDGE_STREETS: usize = 3;

/// A route being laid out, piece by piece: where it ends and on which street.
struct RouteBuilder<'a> {
    /// The grid driven through.
    grid: &'a StreetGrid,
    /// The pieces so far: start arc length, length, piece.
    pieces: Vec<(f32, f32, Piece)>,
    /// The family of the street driven on.
    family: Family,
    /// Its index.
    street: usize,
    /// The driving direction along it: +1 or -1.
    dir: f32,
    /// The route's end, as a position along the street.
    c: f32,
    /// The route's length so far.
    s: f32,
}

impl RouteBuilder<'_> {
    /// The streets of the family driven on and those of the crossing family.
    fn streets(&self) -> (&[Street], &[Street]) {
        match self.family {
            Family::AlongX => (&self.grid.along_x, &self.grid.along_y),
            Family::AlongY => (&self.grid.along_y, &self.grid.along_x),
        }
    }

    /// Drives on to the next crossing street ahead: straight through it (probability 0.6),
    /// or turning onto it (0.2 left, 0.2 right; a turn is forced near the grid's edge).
    fn drive_to_next_crossing(&mut self, rng: &mut SynthRng) {
        let (lines, cross) = self.streets();
        let pos = lines[self.street].pos;
        let c = self.c;
        // The next crossing street ahead.
        let k = if self.dir > 0.0 {
            cross.partition_point(|l| l.pos <= c + 1.0)
        } else {
            cross.partition_point(|l| l.pos < c - 1.0).saturating_sub(1)
        };
        let k = k.min(cross.len() - 1);
        let at = cross[k].pos;
        let hi_x = self.grid.along_x.len() - 4;
        let hi_y = self.grid.along_y.len() - 4;
        let hi = if self.family == Family::AlongX {
            hi_y
        } else {
            hi_x
        };
        let cross_hi = if self.family == Family::AlongX {
            hi_x
        } else {
            hi_y
        };
        let must_turn = (self.dir > 0.0 && k >= hi) || (self.dir < 0.0 && k <= EDGE_STREETS);
        // Turning onto the crossing street heads along it with sign `new_dir`.
        let choice = if must_turn {
            1 + pick(rng, &[1.0, 1.0])
        } else {
            pick(rng, &[0.6, 0.2, 0.2])
        };
        if choice == 0 {
            let heading = heading_of(self.family, self.dir);
            let piece = straight(self.family, self.street, pos, self.c, heading);
            self.pieces.push((self.s, (at - self.c).abs(), piece));
            self.s += (at - self.c).abs();
            self.c = at;
        } else {
            // Left (+1) or right (-1) in the driving frame.
            let turn = if choice == 1 { 1.0f32 } else { -1.0 };
            self.turn_onto(k, turn, cross_hi);
        }
    }

    /// Turns onto crossing street `k` to the left (`turn` +1) or right (-1), the other way
    /// where the street turned onto has no room ahead (its index range ends at `cross_hi`):
    /// a straight up to the turn, then a quarter circle inside the intersection.
    fn turn_onto(&mut self, k: usize, mut turn: f32, cross_hi: usize) {
        let (lines, cross) = self.streets();
        let pos = lines[self.street].pos;
        let at = cross[k].pos;
        let hw = cross[k].half_width(0).min(lines[self.street].half_width(0));
        let new_family = match self.family {
            Family::AlongX => Family::AlongY,
            Family::AlongY => Family::AlongX,
        };
        let mut new_dir = new_dir_of(self.family, self.dir, turn);
        // Stay inside the grid: the street we turn onto must have room ahead.
        let street = self.street;
        let heading_ok =
            |nd: f32| (nd > 0.0 && street + 1 < cross_hi) || (nd < 0.0 && street > EDGE_STREETS);
        if !heading_ok(new_dir) {
            turn = -turn;
            new_dir = -new_dir;
        }
        let radius = (hw * 1.2).clamp(5.0, 9.0);
        let heading = heading_of(self.family, self.dir);
        let straight_len = (at - self.c).abs() - radius;
        if straight_len > 0.0 {
            let piece = straight(self.family, self.street, pos, self.c, heading);
            self.pieces.push((self.s, straight_len, piece));
            self.s += straight_len;
        }
        let start = point_on(self.family, pos, at - self.dir * radius);
        let left = (-heading.sin(), heading.cos());
        let centre = (
            start.0 + left.0 * radius * turn,
            start.1 + left.1 * radius * turn,
        );
        let start_angle = (start.1 - centre.1).atan2(start.0 - centre.0);
        let arc_len = radius * std::f32::consts::FRAC_PI_2;
        let arc = Piece::Arc {
            centre,
            radius,
            start_angle,
            heading,
            turn,
        };
        self.pieces.push((self.s, arc_len, arc));
        self.s += arc_len;
        self.family = new_family;
        self.street = k;
        self.dir = new_dir;
        self.c = pos + new_dir * radius;
    }

    /// The route: the pieces with a final straight, so that it always extends 200 m past
    /// the length asked for.
    fn finish(mut self) -> Route {
        let (lines, _) = self.streets();
        let pos = lines[self.street].pos;
        let heading = heading_of(self.family, self.dir);
        let piece = straight(self.family, self.street, pos, self.c, heading);
        self.pieces.push((self.s, 200.0, piece));
        Route {
            pieces: self.pieces,
            length: self.s + 200.0,
        }
    }
}

fn heading_of(family: Family, dir: f32) -> f32 {
    match (family, dir > 0.0) {
        (Family::AlongX, true) => 0.0,
        (Family::AlongX, false) => std::f32::consts::PI,
        (Family::AlongY, true) => std::f32::consts::FRAC_PI_2,
        (Family::AlongY, false) => -std::f32::consts::FRAC_PI_2,
    }
}

/// Direction sign along the crossing street after turning left (+1) or right (-1).
fn new_dir_of(family: Family, dir: f32, turn: f32) -> f32 {
    // Left of +x is +y; left of +y is -x.
    match family {
        Family::AlongX => dir * turn,
        Family::AlongY => -dir * turn,
    }
}

fn point_on(family: Family, pos: f32, c: f32) -> (f32, f32) {
    match family {
        Family::AlongX => (c, pos),
        Family::AlongY => (pos, c),
    }
}

fn straight(family: Family, street: usize, pos: f32, c: f32, heading: f32) -> Piece {
    Piece::Straight {
        start: point_on(family, pos, c),
        heading,
        family,
        street,
    }
}

/// The ego vehicle's state at one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoState {
    /// Time since the first frame, seconds.
    pub time: f64,
    /// Arc length along the route.
    pub s: f32,
    /// Sensor position, world frame (z = mount height).
    pub position: Vec3,
    /// Heading, radians.
    pub heading: f32,
    /// Forward speed, m/s.
    pub speed: f32,
}

/// The ego's speed profile: a cruising speed per sequence with slow variations, slowed down
/// in turns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedProfile {
    cruise: f32,
    amplitude: f32,
    period: f32,
    phase: f32,
}

impl SpeedProfile {
    /// The profile of a sequence.
    pub fn generate(rng: &mut SynthRng) -> Self {
        Self {
            cruise: uniform(rng, 6.0, 12.0),
            amplitude: uniform(rng, 0.1, 0.35),
            period: uniform(rng, 20.0, 60.0),
            phase: uniform(rng, 0.0, std::f32::consts::TAU),
        }
    }

    /// Speed at time `t` at route point `p`.
    pub fn speed(&self, t: f32, p: &RoutePoint) -> f32 {
        let v = self.cruise
            * (1.0 + self.amplitude * (std::f32::consts::TAU * t / self.period + self.phase).sin());
        if p.turning { v.min(4.5) } else { v }
    }
}

/// Ego states for `frames` frames `dt` seconds apart, driving in the lane `lane_offset`
/// metres left of the centre line (negative: right) at sensor height `mount`.
pub fn ego_states(
    route: &Route,
    profile: &SpeedProfile,
    frames: u32,
    dt: f64,
    lane_offset: f32,
    mount: f32,
) -> Vec<EgoState> {
    let mut out = Vec::with_capacity(frames as usize);
    let (mut s, mut t) = (0.0f32, 0.0f64);
    let substeps = 10;
    let h = dt / f64::from(substeps);
    for k in 0..frames {
        let p = route.at(s);
        let speed = profile.speed(t as f32, &p);
        let (x, y) = p.offset(lane_offset);
        out.push(EgoState {
            time: f64::from(k) * dt,
            s,
            position: Vec3::new(x, y, mount),
            heading: p.heading,
            speed,
        });
        for _ in 0..substeps {
            let p = route.at(s);
            s += profile.speed(t as f32, &p) * h as f32;
            t += h;
        }
    }
    out
}

/// Route length needed for `frames` frames `dt` apart (an upper bound from the profile).
pub fn length_needed(profile: &SpeedProfile, frames: u32, dt: f64) -> f32 {
    profile.cruise * (1.0 + profile.amplitude) * (f64::from(frames) * dt) as f32 + 50.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn route_is_continuous_and_stays_on_streets() {
        let g = StreetGrid::generate(5, 2);
        let r = Route::generate(&g, 5, 2, 2000.0);
        let mut prev = r.at(0.0);
        for p in r.samples(0.5) {
            let jump = ((p.x - prev.x).powi(2) + (p.y - prev.y).powi(2)).sqrt();
            assert!(jump < 0.6, "jump of {jump} m at ({}, {})", p.x, p.y);
            // The ego lane is road level, never on a block.
            let (x, y) = p.offset(-1.6);
            assert!(
                g.block_at(x, y).is_none(),
                "ego lane on a block at ({x}, {y})"
            );
            prev = p;
        }
        assert!(r.length >= 2000.0);
    }

    #[test]
    fn longer_routes_extend_shorter_ones() {
        let g = StreetGrid::generate(5, 1);
        let a = Route::generate(&g, 5, 1, 300.0);
        let b = Route::generate(&g, 5, 1, 900.0);
        for s in [0.0f32, 50.0, 150.0, 280.0] {
            assert_eq!(a.at(s), b.at(s));
        }
    }
}
