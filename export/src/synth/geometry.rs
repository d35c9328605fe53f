//! Small 3-D vector and ray types for the LiDAR simulator.
//!
//! Everything is `f32`: scenes span a few kilometres at most, where `f32` still resolves well
//! below the sensor's range noise, and the ray caster's inner loop is faster in single precision.

use std::ops::{Add, Mul, Neg, Sub};

/// A point or direction in metres; x forward/east, y left/north, z up.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Vec3 {
    /// First coordinate.
    pub x: f32,
    /// Second coordinate.
    pub y: f32,
    /// Third coordinate (up).
    pub z: f32,
}

impl Vec3 {
    /// The vector `(x, y, z)`.
    pub const fn new(x: f32, y: f32, z: f32) -> Self {
        Self { x, y, z }
    }

    /// The zero vector.
    pub const ZERO: Vec3 = Vec3::new(0.0, 0.0, 0.0);
    /// The unit up vector.
    pub const Z: Vec3 = Vec3::new(0.0, 0.0, 1.0);

    /// Dot product.
    pub fn dot(self, o: Vec3) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }

    /// Cross product.
    pub fn cross(self, o: Vec3) -> Vec3 {
        Vec3::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }

    /// Euclidean length.
    pub fn length(self) -> f32 {
        self.dot(self).sqrt()
    }

    /// This vector scaled to unit length (the zero vector stays zero).
    pub fn normalized(self) -> Vec3 {
        let l = self.length();
        if l > 0.0 { self * (1.0 / l) } else { self }
    }

    /// Component-wise product.
    pub fn mul_elem(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x * o.x, self.y * o.y, self.z * o.z)
    }

    /// Horizontal (x, y) distance to `o`.
    pub fn dist_xy(self, o: Vec3) -> f32 {
        ((self.x - o.x).powi(2) + (self.y - o.y).powi(2)).sqrt()
    }
}

impl Add for Vec3 {
    type Output = Vec3;
    fn add(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl Sub for Vec3 {
    type Output = Vec3;
    fn sub(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}

impl Mul<f32> for Vec3 {
    type Output = Vec3;
    fn mul(self, s: f32) -> Vec3 {
        Vec3::new(self.x * s, self.y * s, self.z * s)
    }
}

impl Neg for Vec3 {
    type Output = Vec3;
    fn neg(self) -> Vec3 {
        Vec3::new(-self.x, -self.y, -self.z)
    }
}

/// A rotation about the vertical axis by a yaw angle, kept as its cosine and sine so that
/// shapes do not recompute them per ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Yaw {
    /// Cosine of the yaw.
    pub cos: f32,
    /// Sine of the yaw.
    pub sin: f32,
}

impl Yaw {
    /// The rotation by `angle` radians (counter-clockwise seen from above).
    pub fn new(angle: f32) -> Self {
        Self {
            cos: angle.cos(),
            sin: angle.sin(),
        }
    }

    /// No rotation.
    pub const IDENTITY: Yaw = Yaw { cos: 1.0, sin: 0.0 };

    /// Rotates a local vector into the world frame.
    pub fn apply(self, v: Vec3) -> Vec3 {
        Vec3::new(
            self.cos * v.x - self.sin * v.y,
            self.sin * v.x + self.cos * v.y,
            v.z,
        )
    }

    /// Rotates a world vector into the local frame (the inverse of [`Yaw::apply`]).
    pub fn invert(self, v: Vec3) -> Vec3 {
        Vec3::new(
            self.cos * v.x + self.sin * v.y,
            -self.sin * v.x + self.cos * v.y,
            v.z,
        )
    }

    /// The angle in radians.
    pub fn angle(self) -> f32 {
        self.sin.atan2(self.cos)
    }
}

/// A half-line from `origin` along the unit vector `dir`; `t` along it is a distance in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Where the ray starts (the sensor).
    pub origin: Vec3,
    /// Unit direction.
    pub dir: Vec3,
}

impl Ray {
    /// The point at distance `t`.
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.dir * t
    }

    /// Whether the ray passes within `radius` of `centre` before distance `t_max`: a cheap
    /// rejection test against a bounding sphere.
    pub fn may_hit_sphere(&self, centre: Vec3, radius: f32, t_max: f32) -> bool {
        let oc = centre - self.origin;
        let along = oc.dot(self.dir);
        let d2 = oc.dot(oc);
        let r2 = radius * radius;
        if d2 <= r2 {
            return true;
        }
        if along < 0.0 {
            return false;
        }
        let perp2 = d2 - along * along;
        if perp2 > r2 {
            return false;
        }
        along - (r2 - perp2).sqrt() < t_max
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_round_trips() {
        let y = Yaw::new(0.7);
        let v = Vec3::new(1.0, -2.0, 3.0);
        let back = y.invert(y.apply(v));
        assert!((back - v).length() < 1e-5);
        assert!((Yaw::new(0.7).angle() - 0.7).abs() < 1e-6);
        let r = Yaw::new(std::f32::consts::FRAC_PI_2).apply(Vec3::new(1.0, 0.0, 0.0));
        assert!((r - Vec3::new(0.0, 1.0, 0.0)).length() < 1e-6);
    }

    #[test]
    fn sphere_rejection() {
        let ray = Ray {
            origin: Vec3::ZERO,
            dir: Vec3::new(1.0, 0.0, 0.0),
        };
        assert!(ray.may_hit_sphere(Vec3::new(10.0, 0.5, 0.0), 1.0, 100.0));
        assert!(!ray.may_hit_sphere(Vec3::new(10.0, 1.5, 0.0), 1.0, 100.0));
        assert!(!ray.may_hit_sphere(Vec3::new(-10.0, 0.0, 0.0), 1.0, 100.0));
        assert!(!ray.may_hit_sphere(Vec3::new(10.0, 0.0, 0.0), 1.0, 5.0));
    }
}
