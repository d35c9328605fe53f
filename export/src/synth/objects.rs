//! Composite objects built from primitives, each part carrying its label and material.
//!
//! Shapes are what a segmenter has to learn, so every class gets its own silhouette: a car is
//! a body, a glass cabin and four tyres; a person has legs, torso, arms and a head and is much
//! wider than a pole; a bicycle is two spoked wheels and thin tubes; a bicyclist is a person
//! riding a bicycle and, as in SemanticKITTI, the rider *and* the ridden bicycle carry the
//! bicyclist label (the same for motorcyclists). Parked bicycles and motorcycles without a
//! rider keep their vehicle label.

use super::geometry::{Vec3, Yaw};
use super::labels;
use super::materials::{self, Material, Surface};
use super::rng::{SynthRng, chance, pick, uniform};
use super::shapes::Shape;

/// One primitive of an object.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// Geometry, world frame.
    pub shape: Shape,
    /// Bounding sphere centre.
    pub centre: Vec3,
    /// Bounding sphere radius.
    pub radius: f32,
    /// The `.label` entry (raw id | instance << 16).
    pub label: u32,
    /// Optical behaviour.
    pub material: Material,
}

impl Part {
    /// A part with its bounding sphere computed from the shape.
    pub fn new(shape: Shape, label: u32, material: Material) -> Self {
        let (centre, radius) = shape.bounding_sphere();
        Self {
            shape,
            centre,
            radius,
            label,
            material,
        }
    }
}

/// A group of parts with one bounding sphere, the unit the ray caster culls.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// The parts.
    pub parts: Vec<Part>,
    /// Bounding sphere centre.
    pub centre: Vec3,
    /// Bounding sphere radius.
    pub radius: f32,
}

impl Object {
    /// An object of `parts` with a bounding sphere around all of them.
    pub fn new(parts: Vec<Part>) -> Self {
        let (mut lo, mut hi) = (
            Vec3::new(f32::MAX, f32::MAX, f32::MAX),
            Vec3::new(f32::MIN, f32::MIN, f32::MIN),
        );
        for p in &parts {
            let r = Vec3::new(p.radius, p.radius, p.radius);
            let (a, b) = (p.centre - r, p.centre + r);
            lo = Vec3::new(lo.x.min(a.x), lo.y.min(a.y), lo.z.min(a.z));
            hi = Vec3::new(hi.x.max(b.x), hi.y.max(b.y), hi.z.max(b.z));
        }
        let centre = (lo + hi) * 0.5;
        let radius = parts
            .iter()
            .map(|p| (p.centre - centre).length() + p.radius)
            .fold(0.0f32, f32::max);
        Self {
            parts,
            centre,
            radius,
        }
    }
}

/// Where an object stands: ground position and heading (local x forward, y left, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Position on the ground, world frame (z is the ground height there).
    pub origin: Vec3,
    /// Heading.
    pub yaw: Yaw,
}

impl Placement {
    /// A placement at `(x, y)` on ground height `z`, heading `yaw` radians.
    pub fn new(x: f32, y: f32, z: f32, yaw: f32) -> Self {
        Self {
            origin: Vec3::new(x, y, z),
            yaw: Yaw::new(yaw),
        }
    }

    /// A local point in the world frame.
    pub fn at(&self, x: f32, y: f32, z: f32) -> Vec3 {
        self.origin + self.yaw.apply(Vec3::new(x, y, z))
    }

    /// A box of `size` whose bottom centre sits at local `(x, y, z)`.
    pub fn boxed(&self, x: f32, y: f32, z: f32, size: Vec3) -> Shape {
        self.boxed_yaw(x, y, z, size, 0.0)
    }

    /// Like [`Placement::boxed`], turned by `extra_yaw` radians relative to the placement.
    pub fn boxed_yaw(&self, x: f32, y: f32, z: f32, size: Vec3, extra_yaw: f32) -> Shape {
        let c = self.at(x, y, z + size.z * 0.5);
        Shape::Box {
            centre: c,
            half: size * 0.5,
            yaw: Yaw::new(self.yaw.angle() + extra_yaw),
        }
    }

    /// A cylinder between two local points.
    pub fn tube(&self, a: (f32, f32, f32), b: (f32, f32, f32), radius: f32) -> Shape {
        Shape::cylinder_between(self.at(a.0, a.1, a.2), self.at(b.0, b.1, b.2), radius)
    }

    /// An ellipsoid centred at a local point.
    pub fn ellipsoid(&self, x: f32, y: f32, z: f32, radii: Vec3) -> Shape {
        Shape::Ellipsoid {
            centre: self.at(x, y, z),
            radii,
            yaw: self.yaw,
        }
    }
}

fn tinted(m: Material, albedo: f32) -> Material {
    Material {
        albedo: albedo.clamp(0.01, 1.0),
        ..m
    }
}

/// Kinds of passenger car body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CarBody {
    Sedan,
    Hatchback,
    Suv,
    Van,
}

/// A car: body, glass cabin, four tyres, mirrors and (for vans) a tall box.
pub fn car(rng: &mut SynthRng, at: Placement, label: u32) -> Object {
    let body = [
        CarBody::Sedan,
        CarBody::Hatchback,
        CarBody::Suv,
        CarBody::Van,
    ][pick(rng, &[0.4, 0.3, 0.2, 0.1])];
    let (len, wid, body_h, cabin_h) = match body {
        CarBody::Sedan => (uniform(rng, 4.3, 4.9), uniform(rng, 1.75, 1.9), 0.62, 0.48),
        CarBody::Hatchback => (uniform(rng, 3.7, 4.3), uniform(rng, 1.68, 1.8), 0.64, 0.52),
        CarBody::Suv => (uniform(rng, 4.4, 4.9), uniform(rng, 1.85, 2.0), 0.8, 0.6),
        CarBody::Van => (uniform(rng, 4.8, 5.3), uniform(rng, 1.9, 2.0), 1.1, 0.8),
    };
    let clearance = if body == CarBody::Suv { 0.35 } else { 0.28 };
    let paint = tinted(materials::CONCRETE, uniform(rng, 0.06, 0.45));
    let mut parts = Vec::new();
    parts.push(Part::new(
        at.boxed(0.0, 0.0, clearance, Vec3::new(len, wid, body_h)),
        label,
        paint,
    ));
    let (cabin_len, cabin_x) = match body {
        CarBody::Sedan => (len * 0.48, -len * 0.06),
        CarBody::Hatchback => (len * 0.6, -len * 0.12),
        CarBody::Suv => (len * 0.62, -len * 0.12),
        CarBody::Van => (len * 0.78, -len * 0.08),
    };
    let top = clearance + body_h;
    parts.push(Part::new(
        at.boxed(cabin_x, 0.0, top, Vec3::new(cabin_len, wid - 0.14, cabin_h)),
        label,
        materials::CAR_GLASS,
    ));
    // Roof: a thin solid plate over the glass cabin.
    parts.push(Part::new(
        at.boxed(
            cabin_x,
            0.0,
            top + cabin_h - 0.05,
            Vec3::new(cabin_len - 0.2, wid - 0.24, 0.06),
        ),
        label,
        paint,
    ));
    // A plate-like rear with a high-remission licence plate.
    parts.push(Part::new(
        at.boxed(
            -len * 0.5 - 0.01,
            0.0,
            clearance + 0.15,
            Vec3::new(0.03, 0.52, 0.12),
        ),
        label,
        materials::SIGN_FACE,
    ));
    for s in [-1.0f32, 1.0] {
        parts.push(Part::new(
            at.boxed(
                cabin_x + cabin_len * 0.5 - 0.1,
                s * (wid * 0.5 + 0.08),
                top + 0.05,
                Vec3::new(0.12, 0.16, 0.12),
            ),
            label,
            paint,
        ));
    }
    let r = uniform(rng, 0.3, 0.35);
    let axle = len * 0.5 - 0.8;
    for (x, y) in [(axle, 1.0f32), (axle, -1.0), (-axle, 1.0), (-axle, -1.0)] {
        let y0 = y * (wid * 0.5 - 0.2);
        let y1 = y * (wid * 0.5 + 0.01);
        parts.push(Part::new(
            at.tube((x, y0, r), (x, y1, r), r),
            label,
            materials::TYRE,
        ));
    }
    Object::new(parts)
}

/// A truck: cab, cargo box or tank, and three axles.
pub fn truck(rng: &mut SynthRng, at: Placement, label: u32) -> Object {
    let cargo_len = uniform(rng, 4.5, 8.0);
    let wid = uniform(rng, 2.3, 2.55);
    let cab_len = 2.1;
    let total = cargo_len + cab_len + 0.3;
    let paint = tinted(materials::CONCRETE, uniform(rng, 0.1, 0.5));
    let front = total * 0.5;
    let mut parts = vec![
        Part::new(
            at.boxed(
                front - cab_len * 0.5,
                0.0,
                0.55,
                Vec3::new(cab_len, wid, 1.5),
            ),
            label,
            paint,
        ),
        Part::new(
            at.boxed(
                front - cab_len * 0.5 + 0.1,
                0.0,
                2.05,
                Vec3::new(cab_len - 0.3, wid - 0.1, 0.9),
            ),
            label,
            materials::CAR_GLASS,
        ),
    ];
    let cargo_x = front - cab_len - 0.3 - cargo_len * 0.5;
    if chance(rng, 0.25) {
        // A tanker.
        parts.push(Part::new(
            at.tube(
                (cargo_x - cargo_len * 0.5, 0.0, 2.0),
                (cargo_x + cargo_len * 0.5, 0.0, 2.0),
                1.1,
            ),
            label,
            tinted(paint, 0.5),
        ));
    } else {
        let h = uniform(rng, 2.4, 3.0);
        parts.push(Part::new(
            at.boxed(cargo_x, 0.0, 1.0, Vec3::new(cargo_len, wid + 0.05, h)),
            label,
            paint,
        ));
    }
    parts.push(Part::new(
        at.boxed(cargo_x, 0.0, 0.5, Vec3::new(cargo_len, 1.0, 0.5)),
        label,
        tinted(materials::TYRE, 0.15),
    ));
    let r = 0.5;
    for x in [
        front - 1.2,
        cargo_x - cargo_len * 0.3,
        cargo_x - cargo_len * 0.3 - 1.2,
    ] {
        for y in [-1.0f32, 1.0] {
            parts.push(Part::new(
                at.tube(
                    (x, y * (wid * 0.5 - 0.35), r),
                    (x, y * (wid * 0.5 - 0.02), r),
                    r,
                ),
                label,
                materials::TYRE,
            ));
        }
    }
    Object::new(parts)
}

/// An other-vehicle: a bus (with a window band), a trailer on two wheels, or a caravan.
pub fn other_vehicle(rng: &mut SynthRng, at: Placement, label: u32) -> Object {
    let kind = pick(rng, &[0.35, 0.4, 0.25]);
    let mut parts = Vec::new();
    let paint = tinted(materials::CONCRETE, uniform(rng, 0.15, 0.5));
    let (len, wid) = match kind {
        0 => {
            let len = uniform(rng, 10.0, 12.5);
            parts.push(Part::new(
                at.boxed(0.0, 0.0, 0.35, Vec3::new(len, 2.55, 1.0)),
                label,
                paint,
            ));
            parts.push(Part::new(
                at.boxed(0.0, 0.0, 1.35, Vec3::new(len - 0.1, 2.5, 1.2)),
                label,
                materials::SHOP_GLASS,
            ));
            parts.push(Part::new(
                at.boxed(0.0, 0.0, 2.55, Vec3::new(len, 2.55, 0.5)),
                label,
                paint,
            ));
            (len, 2.55)
        }
        1 => {
            let len = uniform(rng, 2.5, 4.0);
            let h = uniform(rng, 0.5, 1.8);
            parts.push(Part::new(
                at.boxed(0.0, 0.0, 0.6, Vec3::new(len, 1.8, h)),
                label,
                paint,
            ));
            parts.push(Part::new(
                at.tube((len * 0.5, 0.0, 0.5), (len * 0.5 + 1.2, 0.0, 0.45), 0.05),
                label,
                materials::POLE_METAL,
            ));
            (len * 0.4, 1.8)
        }
        _ => {
            let len = uniform(rng, 5.0, 7.0);
            parts.push(Part::new(
                at.boxed(0.0, 0.0, 0.45, Vec3::new(len, 2.3, 2.2)),
                label,
                tinted(paint, 0.55),
            ));
            (len, 2.3)
        }
    };
    let r = 0.4;
    let axles: &[f32] = if kind == 0 { &[0.35, -0.3] } else { &[0.0] };
    for a in axles {
        for y in [-1.0f32, 1.0] {
            let x = a * len;
            parts.push(Part::new(
                at.tube(
                    (x, y * (wid * 0.5 - 0.3), r),
                    (x, y * (wid * 0.5 + 0.01), r),
                    r,
                ),
                label,
                materials::TYRE,
            ));
        }
    }
    Object::new(parts)
}

/// Body proportions and pose of a person.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Height scale, 1 = 1.75 m.
    pub scale: f32,
    /// Walking phase in radians (legs and arms swing with its sine).
    pub phase: f32,
    /// Stride amplitude in radians (0 when standing still).
    pub stride: f32,
}

fn clothes(rng: &mut SynthRng) -> Material {
    tinted(materials::CONCRETE, uniform(rng, 0.08, 0.6))
}

/// A walking or standing person: two legs, torso, two arms and a head.
pub fn person(rng: &mut SynthRng, at: Placement, label: u32, pose: Pose) -> Object {
    let s = pose.scale;
    let cloth = clothes(rng);
    let trousers = clothes(rng);
    let hip = 0.92 * s;
    let leg = 0.9 * s;
    let swing = pose.stride * pose.phase.sin();
    let mut parts = Vec::new();
    for (side, sw) in [(1.0f32, swing), (-1.0, -swing)] {
        let foot = (
            leg * sw.sin(),
            side * 0.1 * s,
            (hip - leg * sw.cos()).max(0.0),
        );
        parts.push(Part::new(
            at.tube((0.0, side * 0.1 * s, hip), foot, 0.075 * s),
            label,
            trousers,
        ));
    }
    parts.push(Part::new(
        at.ellipsoid(0.0, 0.0, 1.2 * s, Vec3::new(0.13 * s, 0.21 * s, 0.32 * s)),
        label,
        cloth,
    ));
    let shoulder = 1.43 * s;
    let arm = 0.62 * s;
    for (side, sw) in [(1.0f32, -swing), (-1.0, swing)] {
        let hand = (
            arm * sw.sin() * 0.8,
            side * 0.27 * s,
            shoulder - arm * sw.cos(),
        );
        parts.push(Part::new(
            at.tube((0.0, side * 0.25 * s, shoulder), hand, 0.045 * s),
            label,
            cloth,
        ));
    }
    parts.push(Part::new(
        at.ellipsoid(0.0, 0.0, 1.64 * s, Vec3::new(0.1 * s, 0.09 * s, 0.12 * s)),
        label,
        materials::SKIN,
    ));
    if chance(rng, 0.25) {
        parts.push(Part::new(
            at.boxed(-0.2 * s, 0.0, 1.05 * s, Vec3::new(0.16, 0.3, 0.4)),
            label,
            clothes(rng),
        ));
    }
    Object::new(parts)
}

fn bicycle_parts(rng: &mut SynthRng, at: Placement, label: u32, parts: &mut Vec<Part>) {
    let r = 0.34;
    let paint = tinted(materials::POLE_METAL, uniform(rng, 0.1, 0.6));
    for x in [-0.52f32, 0.53] {
        parts.push(Part::new(
            at.tube((x, -0.018, r), (x, 0.018, r), r),
            label,
            Material::new(0.1, Surface::Wheel { rim: r - 0.05 }),
        ));
    }
    let tube = 0.022;
    let bb = (0.0, 0.0, 0.3);
    let seat = (-0.15, 0.0, 0.85);
    let head_top = (0.42, 0.0, 0.84);
    let head_low = (0.45, 0.0, 0.66);
    for (a, b) in [
        (bb, seat),
        ((-0.13, 0.0, 0.78), head_top),
        (bb, head_low),
        (bb, (-0.52, 0.0, r)),
        ((-0.14, 0.0, 0.8), (-0.52, 0.0, r)),
        (head_low, (0.53, 0.0, r)),
        (head_top, (0.4, 0.0, 1.0)),
    ] {
        parts.push(Part::new(at.tube(a, b, tube), label, paint));
    }
    parts.push(Part::new(
        at.tube((0.38, -0.3, 1.0), (0.38, 0.3, 1.0), 0.016),
        label,
        paint,
    ));
    parts.push(Part::new(
        at.boxed(-0.17, 0.0, 0.88, Vec3::new(0.26, 0.12, 0.06)),
        label,
        materials::TYRE,
    ));
}

/// A parked bicycle: two spoked wheels, a diamond frame of thin tubes, handlebar and saddle.
pub fn bicycle(rng: &mut SynthRng, at: Placement, label: u32) -> Object {
    let mut parts = Vec::new();
    bicycle_parts(rng, at, label, &mut parts);
    Object::new(parts)
}

/// Where a rider touches the vehicle (local coordinates) and how big the head is.
struct Seating {
    seat: (f32, f32, f32),
    bar: (f32, f32, f32),
    pedals: [(f32, f32, f32); 2],
    helmet: f32,
}

/// A rider seated at `seating.seat`, hands on the bar, feet on the pedals.
fn rider_parts(
    rng: &mut SynthRng,
    at: Placement,
    label: u32,
    seating: &Seating,
    parts: &mut Vec<Part>,
) {
    let Seating {
        seat,
        bar,
        pedals,
        helmet,
    } = *seating;
    let cloth = clothes(rng);
    let shoulder = (seat.0 + 0.25, 0.0, seat.2 + 0.55);
    parts.push(Part::new(
        at.tube((seat.0, 0.0, seat.2 + 0.05), shoulder, 0.16),
        label,
        cloth,
    ));
    parts.push(Part::new(
        at.ellipsoid(
            shoulder.0 + 0.08,
            0.0,
            shoulder.2 + 0.22,
            Vec3::new(helmet, helmet * 0.9, helmet),
        ),
        label,
        materials::SKIN,
    ));
    for (i, side) in [1.0f32, -1.0].into_iter().enumerate() {
        let hip = (seat.0, side * 0.1, seat.2 + 0.05);
        let foot = pedals[i];
        let knee = (
            (hip.0 + foot.0) * 0.5 + 0.25,
            side * 0.14,
            (hip.2 + foot.2) * 0.5 + 0.05,
        );
        parts.push(Part::new(at.tube(hip, knee, 0.07), label, cloth));
        parts.push(Part::new(at.tube(knee, foot, 0.055), label, cloth));
        let sh = (shoulder.0, side * 0.22, shoulder.2);
        parts.push(Part::new(
            at.tube(sh, (bar.0, side * bar.1, bar.2), 0.045),
            label,
            cloth,
        ));
    }
}

/// A bicyclist: a person riding a bicycle, legs on the pedals at crank angle `phase`; the
/// whole ensemble carries `label` (bicyclist or moving-bicyclist).
pub fn bicyclist(rng: &mut SynthRng, at: Placement, label: u32, phase: f32) -> Object {
    let mut parts = Vec::new();
    bicycle_parts(rng, at, label, &mut parts);
    let crank = 0.17;
    let pedals = [
        (crank * phase.cos(), 0.1, 0.3 + crank * phase.sin()),
        (-crank * phase.cos(), -0.1, 0.3 - crank * phase.sin()),
    ];
    rider_parts(
        rng,
        at,
        label,
        &Seating {
            seat: (-0.17, 0.0, 0.9),
            bar: (0.38, 0.26, 1.0),
            pedals,
            helmet: 0.12,
        },
        &mut parts,
    );
    Object::new(parts)
}

fn motorcycle_parts(rng: &mut SynthRng, at: Placement, label: u32, parts: &mut Vec<Part>) {
    let paint = tinted(materials::CONCRETE, uniform(rng, 0.1, 0.55));
    let r = 0.31;
    for x in [-0.72f32, 0.72] {
        parts.push(Part::new(
            at.tube((x, -0.07, r), (x, 0.07, r), r),
            label,
            materials::TYRE,
        ));
    }
    parts.push(Part::new(
        at.boxed(-0.05, 0.0, 0.3, Vec3::new(0.6, 0.34, 0.38)),
        label,
        tinted(materials::POLE_METAL, 0.4),
    ));
    parts.push(Part::new(
        at.boxed(0.0, 0.0, 0.68, Vec3::new(1.1, 0.3, 0.24)),
        label,
        paint,
    ));
    parts.push(Part::new(
        at.tube((0.72, 0.0, r), (0.55, 0.0, 1.0), 0.04),
        label,
        materials::POLE_METAL,
    ));
    parts.push(Part::new(
        at.tube((0.55, -0.38, 1.02), (0.55, 0.38, 1.02), 0.022),
        label,
        materials::POLE_METAL,
    ));
    parts.push(Part::new(
        at.boxed(-0.72, 0.0, 0.62, Vec3::new(0.5, 0.24, 0.06)),
        label,
        paint,
    ));
}

/// A parked motorcycle: two fat tyres, engine block, tank and seat, fork and handlebar.
pub fn motorcycle(rng: &mut SynthRng, at: Placement, label: u32) -> Object {
    let mut parts = Vec::new();
    motorcycle_parts(rng, at, label, &mut parts);
    Object::new(parts)
}

/// A motorcyclist: a helmeted rider on a motorcycle, all labelled `label`.
pub fn motorcyclist(rng: &mut SynthRng, at: Placement, label: u32) -> Object {
    let mut parts = Vec::new();
    motorcycle_parts(rng, at, label, &mut parts);
    rider_parts(
        rng,
        at,
        label,
        &Seating {
            seat: (-0.25, 0.0, 0.8),
            bar: (0.5, 0.34, 1.02),
            pedals: [(0.05, 0.2, 0.35), (0.05, -0.2, 0.35)],
            helmet: 0.16,
        },
        &mut parts,
    );
    Object::new(parts)
}

/// A tree: trunk (raw trunk) and one to three crown ellipsoids (raw vegetation); conifers
/// get one tall narrow crown.
pub fn tree(rng: &mut SynthRng, at: Placement, size: f32) -> Object {
    let trunk_r = uniform(rng, 0.1, 0.22) * size.sqrt();
    let stem = uniform(rng, 1.3, 2.6) * size.sqrt();
    let mut parts = vec![Part::new(
        at.tube((0.0, 0.0, 0.0), (0.0, 0.0, stem + 1.0), trunk_r),
        labels::TRUNK,
        tinted(materials::BARK, uniform(rng, 0.25, 0.4)),
    )];
    let leaves = tinted(materials::LEAVES, uniform(rng, 0.38, 0.62));
    if chance(rng, 0.2) {
        let r = uniform(rng, 1.2, 2.2) * size;
        let h = uniform(rng, 3.5, 6.0) * size;
        parts.push(Part::new(
            at.ellipsoid(0.0, 0.0, stem * 0.5 + h, Vec3::new(r, r, h)),
            labels::VEGETATION,
            leaves,
        ));
    } else {
        let blobs = 1 + pick(rng, &[0.5, 0.3, 0.2]);
        for _ in 0..blobs {
            let r = uniform(rng, 2.0, 4.0) * size;
            let rz = r * uniform(rng, 0.8, 1.2);
            let (dx, dy) = (
                uniform(rng, -0.8, 0.8) * size,
                uniform(rng, -0.8, 0.8) * size,
            );
            parts.push(Part::new(
                at.ellipsoid(dx, dy, stem + rz * 0.8, Vec3::new(r, r * 0.95, rz)),
                labels::VEGETATION,
                leaves,
            ));
        }
    }
    Object::new(parts)
}

/// A bush: one or two low foliage ellipsoids.
pub fn bush(rng: &mut SynthRng, at: Placement, z: f32) -> Object {
    let leaves = tinted(materials::HEDGE, uniform(rng, 0.38, 0.6));
    let n = 1 + pick(rng, &[0.6, 0.4]);
    let parts = (0..n)
        .map(|i| {
            let r = uniform(rng, 0.5, 1.4);
            Part::new(
                at.ellipsoid(
                    i as f32 * r * 0.9,
                    0.0,
                    z + r * 0.6,
                    Vec3::new(r, r * 0.9, r * 0.8),
                ),
                labels::VEGETATION,
                leaves,
            )
        })
        .collect();
    Object::new(parts)
}

/// A hedge along local x: a long volumetric foliage box.
pub fn hedge(rng: &mut SynthRng, at: Placement, z: f32, length: f32) -> Object {
    let h = uniform(rng, 0.8, 2.4);
    let w = uniform(rng, 0.6, 1.4);
    Object::new(vec![Part::new(
        at.boxed(length * 0.5, 0.0, z, Vec3::new(length, w, h)),
        labels::VEGETATION,
        tinted(materials::HEDGE, uniform(rng, 0.4, 0.6)),
    )])
}

/// A street lamp, local x pointing at the road: pole, arm and lamp head (all raw pole).
pub fn street_lamp(rng: &mut SynthRng, at: Placement, z: f32) -> Object {
    let h = uniform(rng, 5.5, 9.0);
    let r = uniform(rng, 0.07, 0.13);
    let arm = uniform(rng, 0.8, 2.2);
    let metal = tinted(materials::POLE_METAL, uniform(rng, 0.25, 0.5));
    Object::new(vec![
        Part::new(
            at.tube((0.0, 0.0, z), (0.0, 0.0, z + h), r),
            labels::POLE,
            metal,
        ),
        Part::new(
            at.tube((0.0, 0.0, z + h - 0.2), (arm, 0.0, z + h), 0.05),
            labels::POLE,
            metal,
        ),
        Part::new(
            at.boxed(arm, 0.0, z + h - 0.25, Vec3::new(0.6, 0.3, 0.2)),
            labels::POLE,
            metal,
        ),
    ])
}

/// A utility pole: a thick, tall plain pole.
pub fn utility_pole(rng: &mut SynthRng, at: Placement, z: f32) -> Object {
    let h = uniform(rng, 7.0, 10.0);
    Object::new(vec![Part::new(
        at.tube((0.0, 0.0, z), (0.0, 0.0, z + h), uniform(rng, 0.13, 0.18)),
        labels::POLE,
        tinted(materials::BARK, 0.3),
    )])
}

/// A traffic sign, local x pointing along the traffic it faces: a thin post (raw pole) and
/// one or two plates (raw traffic-sign), square, round or triangular-ish.
pub fn traffic_sign(rng: &mut SynthRng, at: Placement, z: f32) -> Object {
    let h = uniform(rng, 2.0, 2.8);
    let metal = tinted(materials::POLE_METAL, 0.3);
    let face = tinted(materials::SIGN_FACE, uniform(rng, 0.75, 1.0));
    let mut parts = vec![Part::new(
        at.tube(
            (0.0, 0.0, z),
            (0.0, 0.0, z + h + 0.2),
            uniform(rng, 0.03, 0.05),
        ),
        labels::POLE,
        metal,
    )];
    let plates = 1 + usize::from(chance(rng, 0.3));
    for i in 0..plates {
        let zc = z + h - i as f32 * 0.75;
        if chance(rng, 0.5) {
            let r = uniform(rng, 0.3, 0.4);
            parts.push(Part::new(
                at.tube((0.04, 0.0, zc), (0.08, 0.0, zc), r),
                labels::TRAFFIC_SIGN,
                face,
            ));
        } else {
            let w = uniform(rng, 0.55, 0.9);
            let hh = uniform(rng, 0.5, 0.8);
            parts.push(Part::new(
                at.boxed(0.06, 0.0, zc - hh * 0.5, Vec3::new(0.04, w, hh)),
                labels::TRAFFIC_SIGN,
                face,
            ));
        }
    }
    Object::new(parts)
}

/// A fence or wall along local x for `length`, standing on `z`.
pub fn fence(rng: &mut SynthRng, at: Placement, z: f32, length: f32) -> Object {
    let kind = pick(rng, &[0.4, 0.3, 0.3]);
    let (h, thick, mat) = match kind {
        0 => (
            uniform(rng, 1.2, 2.2),
            0.05,
            tinted(materials::MESH, uniform(rng, 0.2, 0.4)),
        ),
        1 => (uniform(rng, 0.8, 1.5), 0.05, materials::PICKET),
        _ => (
            uniform(rng, 0.6, 2.5),
            0.25,
            tinted(materials::CONCRETE, uniform(rng, 0.2, 0.4)),
        ),
    };
    let mut parts = vec![Part::new(
        at.boxed(length * 0.5, 0.0, z, Vec3::new(length, thick, h)),
        labels::FENCE,
        mat,
    )];
    if kind != 2 {
        // Posts every 2.5 m.
        let n = (length / 2.5) as usize;
        for i in 0..=n {
            parts.push(Part::new(
                at.tube((i as f32 * 2.5, 0.0, z), (i as f32 * 2.5, 0.0, z + h), 0.04),
                labels::FENCE,
                materials::POLE_METAL,
            ));
        }
    }
    Object::new(parts)
}

/// A building whose facade runs along local x for `length`, extending `depth` towards local
/// +y: one or more blocks of different heights, windows, sometimes balconies and a shop front.
pub fn building(rng: &mut SynthRng, at: Placement, z: f32, length: f32, depth: f32) -> Object {
    let storey = uniform(rng, 2.8, 3.4);
    let floors = 1 + pick(rng, &[0.15, 0.25, 0.25, 0.15, 0.1, 0.1]);
    let h = storey * floors as f32 + uniform(rng, 0.3, 1.5);
    let albedo = uniform(rng, 0.18, 0.45);
    let facade = Material::new(
        albedo,
        Surface::Facade {
            storey,
            pitch: uniform(rng, 2.0, 4.0),
            window: uniform(rng, 0.3, 0.6),
        },
    );
    let mut parts = vec![Part::new(
        at.boxed(length * 0.5, depth * 0.5, z, Vec3::new(length, depth, h)),
        labels::BUILDING,
        facade,
    )];
    if chance(rng, 0.4) {
        // A recessed or protruding upper part.
        let inset = uniform(rng, -1.0, 2.0);
        let h2 = storey * uniform(rng, 1.0, 3.0);
        parts.push(Part::new(
            at.boxed(
                length * 0.5,
                depth * 0.5 + inset * 0.5,
                z + h,
                Vec3::new(length * uniform(rng, 0.5, 1.0), depth - inset.abs(), h2),
            ),
            labels::BUILDING,
            facade,
        ));
    }
    if floors > 1 && chance(rng, 0.35) {
        let n = (length / 5.0) as usize;
        for i in 0..n {
            for f in 1..floors {
                parts.push(Part::new(
                    at.boxed(
                        2.5 + i as f32 * 5.0,
                        -0.5,
                        z + f as f32 * storey - 0.1,
                        Vec3::new(2.5, 1.0, 1.0),
                    ),
                    labels::BUILDING,
                    Material::solid(albedo * 0.9),
                ));
            }
        }
    }
    if chance(rng, 0.3) {
        parts.push(Part::new(
            at.boxed(
                length * 0.5,
                0.02,
                z + 0.3,
                Vec3::new(length * 0.8, 0.1, 2.2),
            ),
            labels::BUILDING,
            materials::SHOP_GLASS,
        ));
    }
    Object::new(parts)
}

/// Other-structure clutter: a bus shelter, a kiosk or a garage.
pub fn other_structure(rng: &mut SynthRng, at: Placement, z: f32) -> Object {
    let label = labels::OTHER_STRUCTURE;
    if chance(rng, 0.5) {
        let l = uniform(rng, 3.0, 5.0);
        Object::new(vec![
            Part::new(
                at.boxed(0.0, 0.0, z + 2.3, Vec3::new(l, 1.6, 0.12)),
                label,
                materials::CONCRETE,
            ),
            Part::new(
                at.boxed(0.0, 0.75, z, Vec3::new(l, 0.05, 2.3)),
                label,
                materials::SHOP_GLASS,
            ),
            Part::new(
                at.boxed(-l * 0.5, 0.0, z, Vec3::new(0.05, 1.6, 2.3)),
                label,
                materials::SHOP_GLASS,
            ),
        ])
    } else {
        let s = Vec3::new(
            uniform(rng, 2.0, 5.0),
            uniform(rng, 2.0, 4.0),
            uniform(rng, 2.2, 3.0),
        );
        Object::new(vec![Part::new(
            at.boxed(0.0, s.y * 0.5, z, s),
            label,
            tinted(materials::CONCRETE, uniform(rng, 0.2, 0.5)),
        )])
    }
}

/// Other-object clutter: a bin, a bollard, a bench or an advertising column.
pub fn other_object(rng: &mut SynthRng, at: Placement, z: f32) -> Object {
    let label = labels::OTHER_OBJECT;
    let m = tinted(materials::CONCRETE, uniform(rng, 0.1, 0.5));
    let parts = match pick(rng, &[0.35, 0.3, 0.2, 0.15]) {
        0 => vec![Part::new(
            at.tube((0.0, 0.0, z), (0.0, 0.0, z + 1.0), 0.3),
            label,
            m,
        )],
        1 => vec![Part::new(
            at.tube((0.0, 0.0, z), (0.0, 0.0, z + 0.9), 0.1),
            label,
            m,
        )],
        2 => vec![
            Part::new(
                at.boxed(0.0, 0.0, z + 0.42, Vec3::new(1.8, 0.45, 0.06)),
                label,
                m,
            ),
            Part::new(
                at.boxed(0.0, 0.2, z + 0.45, Vec3::new(1.8, 0.05, 0.45)),
                label,
                m,
            ),
            Part::new(at.boxed(-0.8, 0.0, z, Vec3::new(0.06, 0.4, 0.42)), label, m),
            Part::new(at.boxed(0.8, 0.0, z, Vec3::new(0.06, 0.4, 0.42)), label, m),
        ],
        _ => vec![Part::new(
            at.tube((0.0, 0.0, z), (0.0, 0.0, z + 2.8), 0.6),
            label,
            m,
        )],
    };
    Object::new(parts)
}

#[cfg(test)]
mod tests {
    use super::super::geometry::Ray;
    use super::super::rng::{Purpose, stream};
    use super::*;

    fn hits(o: &Object, ray: &Ray) -> Option<(f32, u32)> {
        o.parts
            .iter()
            .filter_map(|p| p.shape.intersect(ray, 1e9).map(|h| (h.t, p.label)))
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    #[test]
    fn person_is_wider_than_a_pole_and_has_a_head() {
        let mut rng = stream(0, 0, 0, Purpose::Block);
        let at = Placement::new(10.0, 0.0, 0.0, 0.0);
        let p = person(
            &mut rng,
            at,
            labels::PERSON,
            Pose {
                scale: 1.0,
                phase: 0.0,
                stride: 0.0,
            },
        );
        // Seen from the side (along +y), the torso at 1.2 m is about 0.26 m deep: the ray at
        // x = 10.1 still hits it, where a 0.1 m pole would not be hit.
        let side = Ray {
            origin: Vec3::new(10.1, -10.0, 1.2),
            dir: Vec3::new(0.0, 1.0, 0.0),
        };
        assert_eq!(hits(&p, &side).map(|h| h.1), Some(labels::PERSON));
        let head = Ray {
            origin: Vec3::new(0.0, 0.0, 1.64),
            dir: Vec3::new(1.0, 0.0, 0.0),
        };
        let (t, _) = hits(&p, &head).unwrap();
        assert!((t - 9.9).abs() < 0.01, "{t}");
        let above = Ray {
            origin: Vec3::new(0.0, 0.0, 1.9),
            dir: Vec3::new(1.0, 0.0, 0.0),
        };
        assert!(hits(&p, &above).is_none());
        assert!(p.radius > 0.8 && p.radius < 1.5);
    }

    #[test]
    fn car_has_tyres_and_body() {
        let mut rng = stream(0, 0, 1, Purpose::Block);
        let c = car(&mut rng, Placement::new(0.0, 5.0, 0.0, 0.0), labels::CAR);
        let wheel_level = Ray {
            origin: Vec3::new(1.0, 0.0, 0.15),
            dir: Vec3::new(0.0, 1.0, 0.0),
        };
        // Low under the body only the tyres are hit.
        let mut found = false;
        for x in [-2.5f32, -1.5, 1.5, 2.5] {
            let r = Ray {
                origin: Vec3::new(x, 0.0, 0.15),
                ..wheel_level
            };
            found |= c
                .parts
                .iter()
                .any(|p| p.material == materials::TYRE && p.shape.intersect(&r, 1e9).is_some());
        }
        assert!(found);
        assert!(c.parts.iter().all(|p| p.label == labels::CAR));
    }

    #[test]
    fn bicyclist_covers_rider_and_bicycle() {
        let mut rng = stream(0, 0, 2, Purpose::Block);
        let b = bicyclist(
            &mut rng,
            Placement::new(0.0, 0.0, 0.0, 0.0),
            labels::BICYCLIST,
            0.3,
        );
        assert!(b.parts.iter().all(|p| p.label == labels::BICYCLIST));
        assert!(
            b.parts
                .iter()
                .any(|p| matches!(p.material.surface, Surface::Wheel { .. }))
        );
        let (_, top) = b
            .parts
            .iter()
            .map(|p| p.shape.z_range())
            .fold((0.0f32, 0.0f32), |a, r| (a.0.min(r.0), a.1.max(r.1)));
        assert!(top > 1.6 && top < 2.1, "{top}");
    }
}
