//! The LiDAR point as it lies in `.bin` files and on the shared-memory wire.

#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// One LiDAR return: position in the sensor frame (metres) and remission as the sensor
/// reports it. `#[repr(C)]`: four little-endian `f32`, 16 bytes, the layout of a KITTI `.bin`
/// record and of the `scans` service payload.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend), type_name("lidarseg::Point"))]
pub struct Point {
    /// Forward, metres.
    pub x: f32,
    /// Left, metres.
    pub y: f32,
    /// Up, metres.
    pub z: f32,
    /// Reflected intensity in the sensor's own scale (see `SensorConfig::remission_scale`).
    pub remission: f32,
}

impl Point {
    /// Size of one point on disk and on the wire.
    pub const BYTES: usize = 16;

    /// A point at `(x, y, z)` with remission `remission`.
    pub const fn new(x: f32, y: f32, z: f32, remission: f32) -> Self {
        Self { x, y, z, remission }
    }

    /// Distance from the sensor origin.
    pub fn range(&self) -> f32 {
        (self.x * self.x + self.y * self.y + self.z * self.z).sqrt()
    }

    /// True if every coordinate is finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}
