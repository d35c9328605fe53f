//! A two-argument arctangent for the projection's hot loop.
//!
//! The projection takes two arctangents per point (azimuth and elevation). The C library's
//! `atan2f` and `asinf` are calls the compiler cannot inline, and they were the largest part
//! of projecting a scan. [`atan2`] is an inlined odd polynomial after octant reduction: its
//! error is below 6e-7 rad, two float roundings at pi (the most found over 5e7 random points
//! is 4.8e-7, two units in the last place of an angle above 2), four orders of magnitude
//! below a pixel of a 2048-column image (3e-3 rad), and it returns the same signed results
//! as `f32::atan2` on the axes (the seam of the image depends on the sign of a zero).
//! Training and serving both project through it.

use std::f32::consts::{FRAC_PI_2, PI};

/// Coefficients of atan(a) ~ a P(a^2) on [0, 1], fitted for minimal maximum error in f32
/// Horner evaluation (error below 1.5e-7 rad over the interval).
const ATAN: [f32; 8] = [
    0.999_999_34,
    -0.333_298_6,
    0.199_465_65,
    -0.139_086_28,
    0.096_421_92,
    -0.055_912_24,
    0.021_862_894,
    -0.004_054_548_7,
];

/// The angle of the point (x, y) from the positive x axis, in [-pi, pi], as `y.atan2(x)`
/// within 6e-7 rad, for finite arguments; the sign of a zero `y` and of a zero `x` are
/// honoured as `f32::atan2` does (atan2(-0, 1) = -0, atan2(0, -1) = pi, atan2(-0, -1) = -pi).
#[inline]
pub fn atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (small, large) = (ax.min(ay), ax.max(ay));
    let a = if large > 0.0 { small / large } else { 0.0 };
    let s = a * a;
    let mut p = ATAN[7];
    for &c in ATAN[..7].iter().rev() {
        // Not `mul_add`: without FMA in the target it is a library call.
        p = p * s + c;
    }
    let mut t = a * p;
    if ay > ax {
        t = FRAC_PI_2 - t;
    }
    if x.is_sign_negative() {
        t = PI - t;
    }
    t.copysign(y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn axes_and_signed_zeros_match_the_library() {
        for (y, x) in [
            (0.0f32, 1.0f32),
            (-0.0, 1.0),
            (0.0, -1.0),
            (-0.0, -1.0),
            (1.0, 0.0),
            (-1.0, 0.0),
            (0.0, 0.0),
            (-0.0, 0.0),
            (0.0, -0.0),
            (-0.0, -0.0),
            (1.0, 1.0),
            (-1.0, -1.0),
        ] {
            let (ours, std) = (atan2(y, x), y.atan2(x));
            assert!(
                (ours - std).abs() < 6e-7,
                "atan2({y}, {x}) = {ours}, std {std}"
            );
            assert_eq!(
                ours.is_sign_negative(),
                std.is_sign_negative(),
                "sign of atan2({y}, {x})"
            );
        }
    }

    proptest! {
        #[test]
        fn within_6e_7_of_the_library(y in -1e4f32..1e4, x in -1e4f32..1e4) {
            let (ours, std) = (atan2(y, x), y.atan2(x));
            prop_assert!((ours - std).abs() < 6e-7, "atan2({}, {}) = {}, std {}", y, x, ours, std);
        }

        #[test]
        fn tiny_and_huge_ratios_stay_accurate(y in -1.0f32..1.0, scale in -30i32..30) {
            let x = 2f32.powi(scale);
            for (yy, xx) in [(y, x), (x, y), (-y, -x)] {
                let (ours, std) = (atan2(yy, xx), yy.atan2(xx));
                prop_assert!((ours - std).abs() < 6e-7, "atan2({}, {}) = {}, std {}", yy, xx, ours, std);
            }
        }
    }
}
