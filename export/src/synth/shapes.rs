//! Geometric primitives with exact ray intersection: yawed boxes, finite cylinders along any
//! axis, and yawed ellipsoids. Composite objects (`objects`) are built from these.

use super::geometry::{Ray, Vec3, Yaw};

/// Where a ray meets a primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the ray to the entry point.
    pub t: f32,
    /// Distance along the ray to the exit point (for volumetric materials such as foliage).
    pub t_exit: f32,
    /// Outward unit normal at the entry point, world frame.
    pub normal: Vec3,
    /// Entry point in the primitive's own frame (for surface patterns such as windows).
    pub local: Vec3,
}

/// One primitive shape in world coordinates.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A box of half extents `half` about `centre`, rotated by `yaw` about the vertical.
    Box {
        /// Centre of the box.
        centre: Vec3,
        /// Half extents along the box's own x, y, z.
        half: Vec3,
        /// Rotation about the vertical axis.
        yaw: Yaw,
    },
    /// A capped cylinder from `base` along the unit `axis` for `length`, of `radius`.
    Cylinder {
        /// Centre of the first cap.
        base: Vec3,
        /// Unit axis.
        axis: Vec3,
        /// Length along the axis.
        length: f32,
        /// Radius.
        radius: f32,
    },
    /// An ellipsoid of semi-axes `radii` about `centre`, rotated by `yaw`.
    Ellipsoid {
        /// Centre.
        centre: Vec3,
        /// Semi-axes along its own x, y, z.
        radii: Vec3,
        /// Rotation about the vertical axis.
        yaw: Yaw,
    },
}

impl Shape {
    /// A box standing on `z = bottom`, centred at `(x, y)` horizontally.
    pub fn standing_box(x: f32, y: f32, bottom: f32, size: Vec3, yaw: f32) -> Shape {
        Shape::Box {
            centre: Vec3::new(x, y, bottom + size.z * 0.5),
            half: size * 0.5,
            yaw: Yaw::new(yaw),
        }
    }

    /// A cylinder between two points.
    pub fn cylinder_between(a: Vec3, b: Vec3, radius: f32) -> Shape {
        let d = b - a;
        let length = d.length().max(1e-4);
        Shape::Cylinder {
            base: a,
            axis: d * (1.0 / length),
            length,
            radius,
        }
    }

    /// The centre and radius of a sphere containing the shape.
    pub fn bounding_sphere(&self) -> (Vec3, f32) {
        match *self {
            Shape::Box { centre, half, .. } => (centre, half.length()),
            Shape::Cylinder {
                base,
                axis,
                length,
                radius,
            } => (
                base + axis * (length * 0.5),
                (length * length * 0.25 + radius * radius).sqrt(),
            ),
            Shape::Ellipsoid { centre, radii, .. } => (centre, radii.x.max(radii.y).max(radii.z)),
        }
    }

    /// The lowest and highest z the shape reaches.
    pub fn z_range(&self) -> (f32, f32) {
        match *self {
            Shape::Box { centre, half, .. } => (centre.z - half.z, centre.z + half.z),
            Shape::Cylinder {
                base,
                axis,
                length,
                radius,
            } => {
                let top = base.z + axis.z * length;
                let spread = radius * (1.0 - axis.z * axis.z).max(0.0).sqrt();
                (base.z.min(top) - spread, base.z.max(top) + spread)
            }
            Shape::Ellipsoid { centre, radii, .. } => (centre.z - radii.z, centre.z + radii.z),
        }
    }

    /// The nearest entry of `ray` into the shape closer than `t_max`; rays starting inside
    /// the shape do not hit it.
    pub fn intersect(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        match *self {
            Shape::Box { centre, half, yaw } => intersect_box(ray, centre, half, yaw, t_max),
            Shape::Cylinder {
                base,
                axis,
                length,
                radius,
            } => intersect_cylinder(ray, base, axis, length, radius, t_max),
            Shape::Ellipsoid { centre, radii, yaw } => {
                intersect_ellipsoid(ray, centre, radii, yaw, t_max)
            }
        }
    }
}

fn intersect_box(ray: &Ray, centre: Vec3, half: Vec3, yaw: Yaw, t_max: f32) -> Option<Hit> {
    let o = yaw.invert(ray.origin - centre);
    let d = yaw.invert(ray.dir);
    let (mut t_near, mut t_far) = (f32::NEG_INFINITY, f32::INFINITY);
    let mut axis = 0usize;
    let mut sign = 1.0f32;
    for (i, (oi, di, hi)) in [(o.x, d.x, half.x), (o.y, d.y, half.y), (o.z, d.z, half.z)]
        .into_iter()
        .enumerate()
    {
        if di.abs() < 1e-12 {
            if oi.abs() > hi {
                return None;
            }
            continue;
        }
        let inv = 1.0 / di;
        let (t1, t2) = ((-hi - oi) * inv, (hi - oi) * inv);
        let (lo, hi_t) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
        if lo > t_near {
            t_near = lo;
            axis = i;
            sign = -di.signum();
        }
        t_far = t_far.min(hi_t);
        if t_near > t_far {
            return None;
        }
    }
    if t_near <= 0.0 || t_near >= t_max {
        return None;
    }
    let n_local = match axis {
        0 => Vec3::new(sign, 0.0, 0.0),
        1 => Vec3::new(0.0, sign, 0.0),
        _ => Vec3::new(0.0, 0.0, sign),
    };
    Some(Hit {
        t: t_near,
        t_exit: t_far,
        normal: yaw.apply(n_local),
        local: o + d * t_near,
    })
}

fn intersect_cylinder(
    ray: &Ray,
    base: Vec3,
    axis: Vec3,
    length: f32,
    radius: f32,
    t_max: f32,
) -> Option<Hit> {
    let m = ray.origin - base;
    let md = m.dot(axis);
    let dd = ray.dir.dot(axis);
    let m_perp = m - axis * md;
    let d_perp = ray.dir - axis * dd;
    let r2 = radius * radius;
    let mut best: Option<(f32, Vec3, f32)> = None; // (t, normal, height along axis)
    let a = d_perp.dot(d_perp);
    if a > 1e-12 {
        let b = m_perp.dot(d_perp);
        let c = m_perp.dot(m_perp) - r2;
        let disc = b * b - a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-b - disc.sqrt()) / a;
        let h = md + t * dd;
        if t > 0.0 && t < t_max && (0.0..=length).contains(&h) {
            let n = (m_perp + d_perp * t) * (1.0 / radius);
            best = Some((t, n, h));
        }
    } else if m_perp.dot(m_perp) > r2 {
        return None;
    }
    if dd.abs() > 1e-12 {
        for (cap, n) in [(0.0, -axis), (length, axis)] {
            let t = (cap - md) / dd;
            if t > 0.0 && t < best.map_or(t_max, |b| b.0) {
                let p = m_perp + d_perp * t;
                if p.dot(p) <= r2 && n.dot(ray.dir) < 0.0 {
                    best = Some((t, n, cap));
                }
            }
        }
    }
    best.map(|(t, normal, h)| {
        let p = m_perp + d_perp * t;
        Hit {
            t,
            t_exit: t + 2.0 * radius,
            normal,
            local: Vec3::new(p.length(), 0.0, h),
        }
    })
}

fn intersect_ellipsoid(ray: &Ray, centre: Vec3, radii: Vec3, yaw: Yaw, t_max: f32) -> Option<Hit> {
    let inv = Vec3::new(1.0 / radii.x, 1.0 / radii.y, 1.0 / radii.z);
    let o = yaw.invert(ray.origin - centre).mul_elem(inv);
    let d = yaw.invert(ray.dir).mul_elem(inv);
    let a = d.dot(d);
    let b = o.dot(d);
    let c = o.dot(o) - 1.0;
    if c <= 0.0 {
        return None;
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    let t = (-b - sq) / a;
    if t <= 0.0 || t >= t_max {
        return None;
    }
    let p = o + d * t;
    let n_local = p.mul_elem(inv).normalized();
    Some(Hit {
        t,
        t_exit: (-b + sq) / a,
        normal: yaw.apply(n_local),
        local: p.mul_elem(radii),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: (f32, f32, f32), d: (f32, f32, f32)) -> Ray {
        Ray {
            origin: Vec3::new(o.0, o.1, o.2),
            dir: Vec3::new(d.0, d.1, d.2).normalized(),
        }
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-4
    }

    #[test]
    fn box_hit_front_face() {
        let b = Shape::standing_box(10.0, 0.0, 0.0, Vec3::new(2.0, 2.0, 2.0), 0.0);
        let h = b
            .intersect(&ray((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)), 100.0)
            .unwrap();
        assert!(close(h.t, 9.0) && close(h.t_exit, 11.0));
        assert!((h.normal - Vec3::new(-1.0, 0.0, 0.0)).length() < 1e-5);
        assert!(
            b.intersect(&ray((0.0, 0.0, 2.5), (1.0, 0.0, 0.0)), 100.0)
                .is_none()
        );
        assert!(
            b.intersect(&ray((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)), 8.0)
                .is_none()
        );
    }

    #[test]
    fn yawed_box_hit_on_corner_diagonal() {
        // A unit cube rotated by 45 degrees presents its edge at x = 10 - sqrt(2)/2.
        let b = Shape::standing_box(
            10.0,
            0.0,
            -0.5,
            Vec3::new(1.0, 1.0, 1.0),
            std::f32::consts::FRAC_PI_4,
        );
        let h = b
            .intersect(&ray((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)), 100.0)
            .unwrap();
        assert!(close(h.t, 10.0 - 0.5f32.sqrt()), "{}", h.t);
    }

    #[test]
    fn vertical_cylinder_side_and_cap() {
        let c = Shape::cylinder_between(Vec3::new(5.0, 0.0, 0.0), Vec3::new(5.0, 0.0, 4.0), 0.5);
        let h = c
            .intersect(&ray((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)), 100.0)
            .unwrap();
        assert!(close(h.t, 4.5));
        assert!((h.normal - Vec3::new(-1.0, 0.0, 0.0)).length() < 1e-5);
        // Straight down onto the top cap from 6 m above the base.
        let h = c
            .intersect(&ray((5.0, 0.2, 6.0), (0.0, 0.0, -1.0)), 100.0)
            .unwrap();
        assert!(close(h.t, 2.0));
        assert!((h.normal - Vec3::Z).length() < 1e-5);
        // Passing above the top misses.
        assert!(
            c.intersect(&ray((0.0, 0.0, 4.5), (1.0, 0.0, 0.0)), 100.0)
                .is_none()
        );
    }

    #[test]
    fn tilted_cylinder_hit() {
        // A wheel: axis along y, radius 0.3, centre (3, 0, 0.3); a ray along x at the axle height.
        let c = Shape::cylinder_between(Vec3::new(3.0, -0.1, 0.3), Vec3::new(3.0, 0.1, 0.3), 0.3);
        let h = c
            .intersect(&ray((0.0, 0.0, 0.3), (1.0, 0.0, 0.0)), 100.0)
            .unwrap();
        assert!(close(h.t, 2.7));
        // From the side, along y, the cap is hit at y = -0.1.
        let h = c
            .intersect(&ray((3.0, -5.0, 0.3), (0.0, 1.0, 0.0)), 100.0)
            .unwrap();
        assert!(close(h.t, 4.9));
    }

    #[test]
    fn ellipsoid_hit() {
        let e = Shape::Ellipsoid {
            centre: Vec3::new(0.0, 10.0, 2.0),
            radii: Vec3::new(1.0, 2.0, 3.0),
            yaw: Yaw::IDENTITY,
        };
        let h = e
            .intersect(&ray((0.0, 0.0, 2.0), (0.0, 1.0, 0.0)), 100.0)
            .unwrap();
        assert!(close(h.t, 8.0) && close(h.t_exit, 12.0));
        let h = e
            .intersect(&ray((0.0, 10.0, 10.0), (0.0, 0.0, -1.0)), 100.0)
            .unwrap();
        assert!(close(h.t, 5.0));
        assert!((h.normal - Vec3::Z).length() < 1e-5);
        assert!(
            e.intersect(&ray((1.5, 0.0, 2.0), (0.0, 1.0, 0.0)), 100.0)
                .is_none()
        );
    }

    #[test]
    fn bounding_spheres_contain_hits() {
        let c = Shape::cylinder_between(Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 4.0), 0.5);
        let (centre, r) = c.bounding_sphere();
        assert!(close(centre.z, 2.0) && r >= 2.0);
        assert_eq!(c.z_range(), (0.0, 4.0));
    }
}
