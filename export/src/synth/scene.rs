//! The static world of a sequence: the blocks near the ego route, filled with buildings,
//! fences, vegetation, street furniture, parked vehicles and standing people, by block kind.

use std::collections::BTreeSet;

use super::labels;
use super::objects::{self, Object, Placement, Pose};
use super::rng::{Purpose, SynthRng, chance, pick, stream, uniform};
use super::streets::{BlockKind, BlockRect, BlockStyle, StreetGrid};
use super::trajectory::Route;

/// Hands out instance ids (1..=65535, then wrapping) in a fixed order.
#[derive(Debug, Clone, Default)]
pub struct Instances {
    next: u32,
}

impl Instances {
    /// The next instance id.
    pub fn next_id(&mut self) -> u32 {
        self.next = self.next % 0xFFFF + 1;
        self.next
    }
}

/// Blocks whose rectangle comes within `radius` of the route, in a fixed order.
pub fn blocks_near(grid: &StreetGrid, route: &Route, radius: f32) -> Vec<(usize, usize)> {
    let mut set = BTreeSet::new();
    for p in route.samples(10.0) {
        let i0 = grid
            .along_y
            .partition_point(|s| s.pos <= p.x - radius)
            .saturating_sub(1);
        let i1 = grid.along_y.partition_point(|s| s.pos <= p.x + radius);
        let j0 = grid
            .along_x
            .partition_point(|s| s.pos <= p.y - radius)
            .saturating_sub(1);
        let j1 = grid.along_x.partition_point(|s| s.pos <= p.y + radius);
        for i in i0..i1.min(grid.along_y.len() - 1) {
            for j in j0..j1.min(grid.along_x.len() - 1) {
                let r = grid.block_rect(i, j);
                let dx = (r.x0 - p.x).max(p.x - r.x1).max(0.0);
                let dy = (r.y0 - p.y).max(p.y - r.y1).max(0.0);
                if dx * dx + dy * dy < radius * radius {
                    set.insert((i, j));
                }
            }
        }
    }
    set.into_iter().collect()
}

/// One edge of a block, counter-clockwise: local u along the edge, d inwards from the curb.
struct Edge {
    start: (f32, f32),
    dir: (f32, f32),
    length: f32,
    /// Grass verge width at the curb.
    verge: f32,
    /// Distance from the curb to the back of the sidewalk (verge + sidewalk).
    sidewalk: f32,
    parking: f32,
    primary: bool,
}

impl Edge {
    fn yaw(&self) -> f32 {
        self.dir.1.atan2(self.dir.0)
    }

    fn point(&self, u: f32, d: f32) -> (f32, f32) {
        // Inward is the left of the direction.
        (
            self.start.0 + self.dir.0 * u - self.dir.1 * d,
            self.start.1 + self.dir.1 * u + self.dir.0 * d,
        )
    }

    fn place(&self, u: f32, d: f32, z: f32, extra_yaw: f32) -> Placement {
        let (x, y) = self.point(u, d);
        Placement::new(x, y, z, self.yaw() + extra_yaw)
    }
}

fn edges(grid: &StreetGrid, r: &BlockRect) -> [Edge; 4] {
    let s = &grid.along_x[r.j];
    let n = &grid.along_x[r.j + 1];
    let w = &grid.along_y[r.i];
    let e = &grid.along_y[r.i + 1];
    [
        Edge {
            start: (r.x0, r.y0),
            dir: (1.0, 0.0),
            length: r.x1 - r.x0,
            verge: s.verge,
            sidewalk: s.verge + s.sidewalk,
            parking: s.parking[1],
            primary: true,
        },
        Edge {
            start: (r.x1, r.y0),
            dir: (0.0, 1.0),
            length: r.y1 - r.y0,
            verge: e.verge,
            sidewalk: e.verge + e.sidewalk,
            parking: e.parking[0],
            primary: false,
        },
        Edge {
            start: (r.x1, r.y1),
            dir: (-1.0, 0.0),
            length: r.x1 - r.x0,
            verge: n.verge,
            sidewalk: n.verge + n.sidewalk,
            parking: n.parking[0],
            primary: true,
        },
        Edge {
            start: (r.x0, r.y1),
            dir: (0.0, -1.0),
            length: r.y1 - r.y0,
            verge: w.verge,
            sidewalk: w.verge + w.sidewalk,
            parking: w.parking[1],
            primary: false,
        },
    ]
}

/// Places items along `[u0, u1)` with random spacing in `[lo, hi)`, calling `f(u)` for each.
fn along(
    rng: &mut SynthRng,
    u0: f32,
    u1: f32,
    lo: f32,
    hi: f32,
    mut f: impl FnMut(&mut SynthRng, f32),
) {
    let mut u = u0 + uniform(rng, 0.0, hi);
    while u < u1 {
        f(rng, u);
        u += uniform(rng, lo, hi);
    }
}

fn standing(rng: &mut SynthRng) -> Pose {
    Pose {
        scale: uniform(rng, 0.85, 1.1),
        phase: uniform(rng, 0.0, std::f32::consts::TAU),
        stride: if chance(rng, 0.3) { 0.15 } else { 0.0 },
    }
}

/// Parked vehicles along the parking strip of an edge.
fn park_vehicles(rng: &mut SynthRng, e: &Edge, inst: &mut Instances, out: &mut Vec<Object>) {
    let d = -e.parking * 0.5;
    let mut u = 7.0 + uniform(rng, 0.0, 3.0);
    let occupancy = uniform(rng, 0.25, 0.7);
    while u < e.length - 7.0 {
        let flip = if chance(rng, 0.5) {
            0.0
        } else {
            std::f32::consts::PI
        };
        if !chance(rng, occupancy) {
            u += uniform(rng, 4.0, 7.0);
            continue;
        }
        // Car, truck, other-vehicle, a group of motorcycles, a bicycle: motorcycles are 0.11%
        // of the training points, above the motorcyclists' 0.06% (see `traffic::vehicle_kind`).
        match pick(rng, &[0.84, 0.02, 0.025, 0.08, 0.035]) {
            0 => {
                let at = e.place(u + 2.5, d, 0.0, flip + uniform(rng, -0.04, 0.04));
                out.push(objects::car(
                    rng,
                    at,
                    labels::pack(labels::CAR, inst.next_id()),
                ));
                u += uniform(rng, 5.3, 7.0);
            }
            1 => {
                let at = e.place(u + 5.0, d, 0.0, flip);
                out.push(objects::truck(
                    rng,
                    at,
                    labels::pack(labels::TRUCK, inst.next_id()),
                ));
                u += 11.0;
            }
            2 => {
                let at = e.place(u + 4.0, d, 0.0, flip);
                let raw = if chance(rng, 0.3) {
                    labels::BUS
                } else {
                    labels::OTHER_VEHICLE
                };
                out.push(objects::other_vehicle(
                    rng,
                    at,
                    labels::pack(raw, inst.next_id()),
                ));
                u += 13.0;
            }
            3 => {
                for k in 0..1 + pick(rng, &[0.5, 0.3, 0.2]) {
                    let at = e.place(
                        u + 0.8 + k as f32 * 1.1,
                        d,
                        0.0,
                        1.2 + uniform(rng, -0.2, 0.2),
                    );
                    out.push(objects::motorcycle(
                        rng,
                        at,
                        labels::pack(labels::MOTORCYCLE, inst.next_id()),
                    ));
                }
                u += 4.0;
            }
            _ => {
                let at = e.place(u + 0.8, d + 0.6, 0.0, flip);
                out.push(objects::bicycle(
                    rng,
                    at,
                    labels::pack(labels::BICYCLE, inst.next_id()),
                ));
                u += 2.5;
            }
        }
    }
}

/// Lamps, signs, trees, bins, people and bicycles on the sidewalk of an edge.
fn sidewalk_furniture(
    rng: &mut SynthRng,
    e: &Edge,
    kind: BlockKind,
    z: f32,
    inst: &mut Instances,
    out: &mut Vec<Object>,
) {
    let sw = e.sidewalk;
    let (u0, u1) = (sw + 1.0, e.length - sw - 1.0);
    let to_road = -std::f32::consts::FRAC_PI_2;
    let tree_lined = chance(
        rng,
        match kind {
            BlockKind::Residential => 0.8,
            BlockKind::Park => 0.85,
            BlockKind::Urban => 0.5,
            BlockKind::Industrial => 0.4,
        },
    );
    if tree_lined {
        let size = uniform(rng, 0.9, 1.5);
        let verge = e.verge;
        along(rng, u0, u1, 6.0, 11.0, |rng, u| {
            let d = if verge > 0.8 {
                verge * 0.5
            } else {
                uniform(rng, 0.6, 1.0)
            };
            let at = e.place(u, d, z, uniform(rng, 0.0, 6.3));
            let sz = size * uniform(rng, 0.85, 1.15);
            out.push(objects::tree(rng, at, sz));
        });
    }
    if e.verge > 1.2 {
        along(rng, u0, u1, 6.0, 30.0, |rng, u| {
            let at = e.place(u, e.verge * 0.5, 0.0, uniform(rng, 0.0, 6.3));
            out.push(objects::bush(rng, at, z));
        });
    }
    let lamp_off = uniform(rng, 3.0, 6.0);
    along(rng, u0 + lamp_off, u1, 22.0, 36.0, |rng, u| {
        let at = e.place(u, 0.4, 0.0, to_road);
        if chance(rng, 0.8) {
            out.push(objects::street_lamp(rng, at, z));
        } else {
            out.push(objects::utility_pole(rng, at, z));
        }
    });
    for u in [uniform(rng, 2.0, 5.0), e.length - uniform(rng, 2.0, 5.0)] {
        if chance(rng, 0.75) {
            let at = e.place(
                u,
                0.35,
                0.0,
                if chance(rng, 0.5) {
                    0.0
                } else {
                    std::f32::consts::PI
                },
            );
            out.push(objects::traffic_sign(rng, at, z));
        }
    }
    along(rng, u0, u1, 25.0, 90.0, |rng, u| {
        let at = e.place(
            u,
            0.35,
            0.0,
            if chance(rng, 0.5) {
                0.0
            } else {
                std::f32::consts::PI
            },
        );
        out.push(objects::traffic_sign(rng, at, z));
    });
    along(rng, u0, u1, 15.0, 60.0, |rng, u| {
        let at = e.place(u, uniform(rng, 0.3, 0.6), 0.0, 0.0);
        out.push(objects::other_object(rng, at, z));
    });
    let walk0 = e.verge + 0.6;
    along(rng, u0, u1, 25.0, 110.0, |rng, u| {
        let group = 1 + pick(rng, &[0.6, 0.3, 0.1]);
        for k in 0..group {
            let d = uniform(rng, walk0, (sw - 0.3).max(walk0 + 0.1));
            let at = e.place(u + k as f32 * 0.7, d, z, uniform(rng, 0.0, 6.3));
            let pose = standing(rng);
            out.push(objects::person(
                rng,
                at,
                labels::pack(labels::PERSON, inst.next_id()),
                pose,
            ));
        }
    });
    along(rng, u0, u1, 30.0, 120.0, |rng, u| {
        for k in 0..1 + pick(rng, &[0.4, 0.3, 0.2, 0.1]) {
            let at = e.place(
                u + k as f32 * 0.75,
                sw - 0.45,
                z,
                std::f32::consts::FRAC_PI_2 + uniform(rng, -0.15, 0.15),
            );
            out.push(objects::bicycle(
                rng,
                at,
                labels::pack(labels::BICYCLE, inst.next_id()),
            ));
        }
    });
    if kind == BlockKind::Urban && chance(rng, 0.3) {
        let u = uniform(rng, u0, u1.max(u0 + 1.0));
        out.push(objects::other_structure(
            rng,
            e.place(u, sw - 1.0, 0.0, 0.0),
            z,
        ));
    }
}

/// Buildings, fences, hedges and vegetation behind the sidewalk of an edge.
fn frontage(
    rng: &mut SynthRng,
    e: &Edge,
    style: &BlockStyle,
    depth_room: f32,
    z: f32,
    inst: &mut Instances,
    out: &mut Vec<Object>,
) {
    let (kind, front) = (style.kind, style.front);
    let sw = e.sidewalk;
    let margin = if e.primary {
        sw + 1.0
    } else {
        sw + front + depth_room.min(45.0) + 2.0
    };
    let (u0, u1) = (margin, e.length - margin);
    if u1 <= u0 + 5.0 {
        return;
    }
    let setback = sw + front;
    let max_depth = (depth_room - front - 2.0).clamp(4.0, 30.0);
    match kind {
        BlockKind::Urban => {
            let mut u = u0;
            while u < u1 - 6.0 {
                let w = uniform(rng, 10.0, 35.0).min(u1 - u);
                let depth = uniform(rng, 10.0, 20.0).min(max_depth);
                out.push(objects::building(
                    rng,
                    e.place(u, setback, 0.0, 0.0),
                    z,
                    w,
                    depth,
                ));
                if front > 1.2 && chance(rng, 0.4) {
                    out.push(objects::hedge(
                        rng,
                        e.place(u + 1.0, sw + front * 0.5, 0.0, 0.0),
                        z,
                        w - 2.0,
                    ));
                }
                let gap = if chance(rng, 0.6) {
                    0.0
                } else {
                    uniform(rng, 3.0, 8.0)
                };
                if gap > 0.0 {
                    out.push(objects::fence(
                        rng,
                        e.place(u + w, setback, 0.0, 0.0),
                        z,
                        gap,
                    ));
                }
                u += w + gap;
            }
        }
        BlockKind::Residential => {
            let mut u = u0;
            while u < u1 - 10.0 {
                let lot = uniform(rng, 14.0, 26.0).min(u1 - u);
                match pick(rng, &[0.6, 0.3, 0.1]) {
                    0 => out.push(objects::hedge(
                        rng,
                        e.place(u + 0.5, sw + 0.6, 0.0, 0.0),
                        z,
                        lot - 1.0,
                    )),
                    1 => out.push(objects::fence(
                        rng,
                        e.place(u + 0.2, sw + 0.15, 0.0, 0.0),
                        z,
                        lot - 0.4,
                    )),
                    _ => {}
                }
                let w = lot - uniform(rng, 3.0, 7.0);
                let depth = uniform(rng, 8.0, 13.0).min(max_depth);
                out.push(objects::building(
                    rng,
                    e.place(u + (lot - w) * 0.5, setback, 0.0, 0.0),
                    z,
                    w,
                    depth,
                ));
                for _ in 0..pick(rng, &[0.2, 0.4, 0.3, 0.1]) {
                    let at = e.place(
                        u + uniform(rng, 1.0, lot - 1.0),
                        sw + uniform(rng, 1.2, front.max(1.5)),
                        0.0,
                        uniform(rng, 0.0, 6.3),
                    );
                    out.push(objects::bush(rng, at, z));
                }
                if chance(rng, 0.5) {
                    let at = e.place(
                        u + uniform(rng, 2.0, lot - 2.0),
                        sw + front * 0.5 + 0.5,
                        z,
                        0.0,
                    );
                    let sz = uniform(rng, 0.7, 1.2);
                    out.push(objects::tree(rng, at, sz));
                }
                if chance(rng, 0.25) {
                    let at = e.place(u + lot - 2.0, setback + 1.0, 0.0, 0.0);
                    out.push(objects::other_structure(rng, at, z));
                }
                u += lot;
            }
        }
        BlockKind::Park => {
            if chance(rng, 0.5) {
                let mut u = u0;
                while u < u1 - 4.0 {
                    let l = uniform(rng, 15.0, 40.0).min(u1 - u);
                    out.push(objects::fence(rng, e.place(u, sw + 0.2, 0.0, 0.0), z, l));
                    u += l + uniform(rng, 2.0, 6.0);
                }
            } else if chance(rng, 0.8) {
                out.push(objects::hedge(
                    rng,
                    e.place(u0, sw + 0.8, 0.0, 0.0),
                    z,
                    u1 - u0,
                ));
            }
            let deep = (depth_room - 2.0).clamp(5.0, 40.0);
            let n = ((u1 - u0) * deep / 110.0) as usize;
            for _ in 0..n {
                let at = e.place(
                    uniform(rng, u0, u1),
                    sw + uniform(rng, 2.0, deep),
                    z,
                    uniform(rng, 0.0, 6.3),
                );
                let sz = uniform(rng, 0.7, 1.4);
                out.push(objects::tree(rng, at, sz));
            }
            for _ in 0..n / 2 {
                let at = e.place(
                    uniform(rng, u0, u1),
                    sw + uniform(rng, 1.5, deep),
                    0.0,
                    uniform(rng, 0.0, 6.3),
                );
                out.push(objects::bush(rng, at, z));
            }
            for _ in 0..n / 6 {
                let at = e.place(
                    uniform(rng, u0, u1),
                    sw + uniform(rng, 2.0, 10.0),
                    z,
                    uniform(rng, 0.0, 6.3),
                );
                let pose = standing(rng);
                out.push(objects::person(
                    rng,
                    at,
                    labels::pack(labels::PERSON, inst.next_id()),
                    pose,
                ));
            }
        }
        BlockKind::Industrial => {
            let mut u = u0;
            while u < u1 - 4.0 {
                let l = uniform(rng, 20.0, 60.0).min(u1 - u);
                out.push(objects::fence(rng, e.place(u, sw + 0.2, 0.0, 0.0), z, l));
                if chance(rng, 0.5) {
                    out.push(objects::hedge(rng, e.place(u, sw + 1.2, 0.0, 0.0), z, l));
                }
                u += l + uniform(rng, 4.0, 9.0);
            }
            let mut u = u0 + uniform(rng, 0.0, 10.0);
            while u < u1 - 15.0 {
                let w = uniform(rng, 20.0, 60.0).min(u1 - u);
                let back = uniform(rng, 4.0, 14.0);
                let depth = uniform(rng, 12.0, 30.0).min((max_depth - back).max(4.0));
                out.push(objects::building(
                    rng,
                    e.place(u, setback + back, 0.0, 0.0),
                    z,
                    w,
                    depth,
                ));
                if chance(rng, 0.2) {
                    let at = e.place(
                        u + uniform(rng, 3.0, w.max(4.0)),
                        setback + back * 0.5,
                        z,
                        uniform(rng, 0.0, 6.3),
                    );
                    let raw = [labels::TRUCK, labels::OTHER_VEHICLE, labels::CAR]
                        [pick(rng, &[0.5, 0.25, 0.25])];
                    let label = labels::pack(raw, inst.next_id());
                    out.push(match raw {
                        labels::TRUCK => objects::truck(rng, at, label),
                        labels::OTHER_VEHICLE => objects::other_vehicle(rng, at, label),
                        _ => objects::car(rng, at, label),
                    });
                }
                if chance(rng, 0.3) {
                    out.push(objects::other_structure(
                        rng,
                        e.place(u + w + 2.0, setback + 2.0, 0.0, 0.0),
                        z,
                    ));
                }
                u += w + uniform(rng, 6.0, 20.0);
            }
        }
    }
}

/// Fills block (i, j) with its static objects.
pub fn populate_block(
    grid: &StreetGrid,
    seed: u64,
    sequence: u32,
    (i, j): (usize, usize),
    inst: &mut Instances,
    out: &mut Vec<Object>,
) {
    let mut rng = stream(seed, sequence, StreetGrid::block_key(i, j), Purpose::Block);
    let rect = grid.block_rect(i, j);
    let style = grid.style(i, j);
    let half_depth = ((rect.x1 - rect.x0).min(rect.y1 - rect.y0) * 0.5).max(0.0);
    let z = grid.curb;
    for e in edges(grid, &rect) {
        if e.length < 10.0 {
            continue;
        }
        if e.parking > 0.0 {
            park_vehicles(&mut rng, &e, inst, out);
        }
        sidewalk_furniture(&mut rng, &e, style.kind, z, inst, out);
        frontage(&mut rng, &e, &style, half_depth - e.sidewalk, z, inst, out);
    }
}

/// The static objects of every block within `radius` of the route.
pub fn static_objects(
    grid: &StreetGrid,
    route: &Route,
    seed: u64,
    sequence: u32,
    radius: f32,
    inst: &mut Instances,
) -> Vec<Object> {
    let mut out = Vec::new();
    for b in blocks_near(grid, route, radius) {
        populate_block(grid, seed, sequence, b, inst, &mut out);
    }
    out
}
