//! Fixtures shared by the unit tests of several modules.

use lidarseg_runtime::classes::DatasetClasses;

use crate::synth::geometry::Vec3;

/// The repository's SemanticKITTI classes (`configs/semantic-kitti.toml`, as built in).
pub(crate) fn semantic_kitti_classes() -> DatasetClasses {
    DatasetClasses::semantic_kitti().expect("configs/semantic-kitti.toml loads")
}

/// Angle in degrees between the vertical and the normal of the plane spanned by `u` and `v`:
/// how far a rotation has tilted a ground those two directions lie in. Read with atan2 of the
/// normal's horizontal and vertical parts, which holds its precision near 0 degrees, where acos
/// of the vertical part alone loses ~0.03 degrees to f32 rounding.
pub(crate) fn tilt_from_vertical_deg(u: Vec3, v: Vec3) -> f32 {
    let n = u.cross(v);
    n.x.hypot(n.y).atan2(n.z).to_degrees()
}
