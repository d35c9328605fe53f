//! Moving traffic along the ego route: oncoming and accompanying vehicles, bicyclists and
//! motorcyclists at the curb or in the lanes, pedestrians walking on the sidewalks.
//!
//! Agents live in route coordinates (arc length and lateral offset) so that they share the
//! street with the ego wherever it goes; each is rebuilt per frame at its position then, with
//! the moving-* raw ids (252-259) and an instance id that stays the same across frames.

use rand::{RngExt, SeedableRng};

use super::labels;
use super::objects::{self, Object, Placement, Pose};
use super::rng::{Purpose, SynthRng, chance, key, pick, stream, uniform};
use super::scene::Instances;
use super::streets::StreetGrid;
use super::trajectory::{EgoState, Family, Route, RoutePoint};

/// What an agent is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentKind {
    /// Passenger car.
    Car,
    /// Truck.
    Truck,
    /// Bus or trailer.
    OtherVehicle,
    /// Person riding a bicycle.
    Bicyclist,
    /// Person riding a motorcycle.
    Motorcyclist,
    /// Walking person.
    Pedestrian,
}

/// Where across the street an agent keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lateral {
    /// A fixed offset from the route's centre line (positive: left).
    Lane(f32),
    /// In the bicycle margin at the curb: right (-1) or left (+1) side.
    Curb(f32),
    /// On the sidewalk, `d` metres in from the curb, right (-1) or left (+1) side.
    Sidewalk(f32, f32),
}

/// How an agent moves along the route.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Arc length `s0 + speed * t` (speed negative: against the route direction).
    Free {
        /// Arc length at time 0.
        s0: f32,
        /// Speed along the route, m/s.
        speed: f32,
    },
    /// A constant gap ahead of (positive) or behind (negative) the ego.
    Convoy {
        /// Gap in metres.
        gap: f32,
    },
}

/// One moving agent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agent {
    /// What it is.
    pub kind: AgentKind,
    /// How it moves.
    pub motion: Motion,
    /// Where across the street.
    pub lateral: Lateral,
    /// Instance id.
    pub instance: u32,
    /// Seed of its shape, so it looks the same in every frame.
    pub shape_key: u64,
}

/// The kind of a vehicle in the lanes. Motorcyclists share the parked motorcycle's geometry
/// and are background in base training, so they are kept rarer than parked motorcycles, as in
/// SemanticKITTI (0.004% against 0.040% of the points): at one in 20 vehicles here they held
/// 3.6 times the motorcycle points and the base model labelled 89% of motorcycle points as
/// background.
fn vehicle_kind(rng: &mut SynthRng) -> AgentKind {
    [
        AgentKind::Car,
        AgentKind::Truck,
        AgentKind::OtherVehicle,
        AgentKind::Motorcyclist,
    ][pick(rng, &[0.92, 0.04, 0.03, 0.01])]
}

/// The agents of a sequence whose route is `route` and whose frames span `duration` seconds.
pub fn generate(
    seed: u64,
    sequence: u32,
    route: &Route,
    lane: f32,
    duration: f32,
    inst: &mut Instances,
) -> Vec<Agent> {
    let mut rng = stream(seed, sequence, 0, Purpose::Traffic);
    let mut agents = Agents {
        seed,
        sequence,
        inst,
        agents: Vec::new(),
    };
    let stretch = Stretch {
        len: route.length,
        lane,
        duration,
    };
    // Each group draws from the one stream in this order, so a sequence's traffic stays
    // what it was.
    oncoming_vehicles(&mut rng, &mut agents, &stretch);
    convoy_vehicles(&mut rng, &mut agents, &stretch);
    bicyclists(&mut rng, &mut agents, &stretch);
    motorcyclists(&mut rng, &mut agents, &stretch);
    pedestrians(&mut rng, &mut agents, &stretch);
    agents.agents
}

/// The stretch of street the traffic of a sequence is placed along, and for how long.
struct Stretch {
    /// The route's length, metres.
    len: f32,
    /// The lane width, metres.
    lane: f32,
    /// Seconds the frames span.
    duration: f32,
}

/// The agents of a sequence so far, and where their ids and shapes come from.
struct Agents<'a> {
    /// The dataset seed.
    seed: u64,
    /// The sequence.
    sequence: u32,
    /// The sequence's instance ids.
    inst: &'a mut Instances,
    /// The agents.
    agents: Vec<Agent>,
}

impl Agents<'_> {
    /// Adds an agent with the next instance id and a shape keyed by its index (and a draw
    /// from `rng`, after those that placed it).
    fn push(&mut self, rng: &mut SynthRng, kind: AgentKind, motion: Motion, lateral: Lateral) {
        let id = self.agents.len() as u64;
        self.agents.push(Agent {
            kind,
            motion,
            lateral,
            instance: self.inst.next_id(),
            shape_key: key(self.seed, self.sequence, id, Purpose::Traffic)
                ^ u64::from(rng.random::<u32>()),
        });
    }
}

/// Oncoming vehicles (one per 35 m of route), passing the ego during the sequence.
fn oncoming_vehicles(rng: &mut SynthRng, agents: &mut Agents<'_>, stretch: &Stretch) {
    let (len, lane, duration) = (stretch.len, stretch.lane, stretch.duration);
    for _ in 0..(len / 35.0) as usize {
        let speed = -uniform(rng, 6.0, 14.0);
        let s0 = uniform(rng, 0.0, len - speed * duration);
        let kind = vehicle_kind(rng);
        agents.push(
            rng,
            kind,
            Motion::Free { s0, speed },
            Lateral::Lane(lane * 0.5),
        );
    }
}

/// Vehicles driving with the ego, one ahead and one behind, each with probability 0.6.
fn convoy_vehicles(rng: &mut SynthRng, agents: &mut Agents<'_>, stretch: &Stretch) {
    for gap in [uniform(rng, 12.0, 35.0), -uniform(rng, 10.0, 30.0)] {
        if chance(rng, 0.6) {
            let kind = vehicle_kind(rng);
            agents.push(
                rng,
                kind,
                Motion::Convoy { gap },
                Lateral::Lane(-stretch.lane * 0.5),
            );
        }
    }
}

/// Bicyclists at the curb in both directions (one per 220 m of route, and one more).
fn bicyclists(rng: &mut SynthRng, agents: &mut Agents<'_>, stretch: &Stretch) {
    let (len, duration) = (stretch.len, stretch.duration);
    for _ in 0..(len / 220.0) as usize + 1 {
        let with_route = chance(rng, 0.6);
        let v = uniform(rng, 3.0, 6.5);
        let (speed, side) = if with_route { (v, -1.0) } else { (-v, 1.0) };
        let s0 = uniform(
            rng,
            -speed.max(0.0) * duration,
            len - speed.min(0.0) * duration,
        );
        agents.push(
            rng,
            AgentKind::Bicyclist,
            Motion::Free { s0, speed },
            Lateral::Curb(side),
        );
    }
}

/// Motorcyclists in the lanes (one per 300 m of route, and one more): oncoming, or keeping a
/// gap ahead of or behind the ego.
fn motorcyclists(rng: &mut SynthRng, agents: &mut Agents<'_>, stretch: &Stretch) {
    let (len, lane, duration) = (stretch.len, stretch.lane, stretch.duration);
    for _ in 0..(len / 300.0) as usize + 1 {
        let oncoming = chance(rng, 0.6);
        let v = uniform(rng, 7.0, 15.0);
        if oncoming {
            let s0 = uniform(rng, 0.0, len + v * duration);
            let l = lane * 0.5 + uniform(rng, -0.4, 0.4);
            agents.push(
                rng,
                AgentKind::Motorcyclist,
                Motion::Free { s0, speed: -v },
                Lateral::Lane(l),
            );
        } else {
            let gap = uniform(rng, 40.0, 70.0) * if chance(rng, 0.5) { 1.0 } else { -1.0 };
            agents.push(
                rng,
                AgentKind::Motorcyclist,
                Motion::Convoy { gap },
                Lateral::Lane(-lane * 0.5),
            );
        }
    }
}

/// Pedestrians walking on both sidewalks (one per 40 m of route).
fn pedestrians(rng: &mut SynthRng, agents: &mut Agents<'_>, stretch: &Stretch) {
    let len = stretch.len;
    for _ in 0..(len / 40.0) as usize {
        let v = uniform(rng, 0.8, 1.6) * if chance(rng, 0.5) { 1.0 } else { -1.0 };
        let s0 = uniform(rng, 0.0, len);
        let side = if chance(rng, 0.5) { 1.0 } else { -1.0 };
        let d = uniform(rng, 0.6, 1.6);
        agents.push(
            rng,
            AgentKind::Pedestrian,
            Motion::Free { s0, speed: v },
            Lateral::Sidewalk(side, d),
        );
    }
}

fn street_of<'a>(grid: &'a StreetGrid, p: &RoutePoint) -> &'a super::streets::Street {
    match p.street.0 {
        Family::AlongX => &grid.along_x[p.street.1],
        Family::AlongY => &grid.along_y[p.street.1],
    }
}

/// The objects of every agent present at the time of `ego`.
pub fn objects_at(
    agents: &[Agent],
    grid: &StreetGrid,
    route: &Route,
    ego: &EgoState,
    seed: u64,
) -> Vec<Object> {
    let t = ego.time as f32;
    let mut out = Vec::new();
    for a in agents {
        let (s, speed) = match a.motion {
            Motion::Free { s0, speed } => (s0 + speed * t, speed),
            Motion::Convoy { gap } => (ego.s + gap, ego.speed),
        };
        if s < 0.0 || s > route.length {
            continue;
        }
        let p = route.at(s);
        let street = street_of(grid, &p);
        let lateral = match a.lateral {
            Lateral::Lane(l) => l,
            Lateral::Curb(side) => {
                if p.turning {
                    continue;
                }
                side * (street.lanes_width() + street.margin * 0.5)
            }
            Lateral::Sidewalk(side, d) => {
                if p.turning {
                    continue;
                }
                let hw = street.half_width(usize::from(side > 0.0));
                side * (hw + street.verge + d.min(street.sidewalk - 0.4))
            }
        };
        let (x, y) = p.offset(lateral);
        let heading = if speed < 0.0 {
            p.heading + std::f32::consts::PI
        } else {
            p.heading
        };
        let on_block = matches!(a.lateral, Lateral::Sidewalk(..));
        let z = if on_block { grid.curb } else { 0.0 };
        let at = Placement::new(x, y, z, heading);
        let mut rng = SynthRng::seed_from_u64(a.shape_key ^ seed);
        let moving = speed.abs() > 0.3;
        let label =
            |raw: u32| labels::pack(if moving { labels::moving(raw) } else { raw }, a.instance);
        let travelled = s.abs();
        out.push(match a.kind {
            AgentKind::Car => objects::car(&mut rng, at, label(labels::CAR)),
            AgentKind::Truck => objects::truck(&mut rng, at, label(labels::TRUCK)),
            AgentKind::OtherVehicle => {
                objects::other_vehicle(&mut rng, at, label(labels::OTHER_VEHICLE))
            }
            AgentKind::Bicyclist => {
                objects::bicyclist(&mut rng, at, label(labels::BICYCLIST), travelled / 0.35)
            }
            AgentKind::Motorcyclist => {
                objects::motorcyclist(&mut rng, at, label(labels::MOTORCYCLIST))
            }
            AgentKind::Pedestrian => {
                let scale = uniform(&mut rng, 0.85, 1.1);
                objects::person(
                    &mut rng,
                    at,
                    label(labels::PERSON),
                    Pose {
                        scale,
                        phase: travelled / 0.7 * std::f32::consts::PI,
                        stride: 0.35,
                    },
                )
            }
        });
    }
    out
}
