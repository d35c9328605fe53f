//! Writing a sequence in the SemanticKITTI layout: `velodyne/*.bin`, `labels/*.label`,
//! `poses.txt`, `calib.txt` and `times.txt`.
//!
//! `poses.txt` follows KITTI odometry: one row-major 3x4 matrix per frame, the pose of the
//! left camera of frame k in the camera frame of frame 0 (so the first row is the identity).
//! The camera and velodyne frames are related by `Tr` of `calib.txt` (velodyne -> camera):
//! `pose_cam = Tr * pose_velo * Tr^-1`, exactly as SemanticKITTI's tools undo it.

use std::fmt::Write as _;
use std::path::Path;

use lidarseg_runtime::Point;
use lidarseg_runtime::fs::write_atomic;
use lidarseg_runtime::scan::dataset::frame_file;
use lidarseg_runtime::scan::file::{ScanFileError, write_labels, write_points};

use super::trajectory::EgoState;

/// A rigid transform: rotation (row-major) and translation, in f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Rotation matrix, row-major.
    pub r: [[f64; 3]; 3],
    /// Translation.
    pub t: [f64; 3],
}

impl Rigid {
    /// Composition `self * o`.
    pub fn then(&self, o: &Rigid) -> Rigid {
        let mut r = [[0.0; 3]; 3];
        let mut t = self.t;
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| self.r[i][k] * o.r[k][j]).sum();
            }
            t[i] += (0..3).map(|k| self.r[i][k] * o.t[k]).sum::<f64>();
        }
        Rigid { r, t }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Rigid {
        let mut r = [[0.0; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = self.r[j][i];
            }
        }
        let t = [0, 1, 2].map(|i| -(0..3).map(|k| r[i][k] * self.t[k]).sum::<f64>());
        Rigid { r, t }
    }

    /// The sensor pose of an ego state in the world frame (yaw only).
    pub fn of_ego(e: &EgoState) -> Rigid {
        let (s, c) = f64::from(e.heading).sin_cos();
        Rigid {
            r: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            t: [
                f64::from(e.position.x),
                f64::from(e.position.y),
                f64::from(e.position.z),
            ],
        }
    }

    /// The 12 numbers of a KITTI pose row.
    pub fn row(&self) -> [f64; 12] {
        let mut out = [0.0; 12];
        for i in 0..3 {
            out[i * 4..i * 4 + 3].copy_from_slice(&self.r[i]);
            out[i * 4 + 3] = self.t[i];
        }
        out
    }
}

/// Velodyne -> left camera as in KITTI: camera x = -velo y, camera y = -velo z,
/// camera z = velo x, with the small KITTI lever arm.
pub const TR_VELO_TO_CAM: Rigid = Rigid {
    r: [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]],
    t: [-0.004, -0.076, -0.272],
};

fn fmt_row(out: &mut String, prefix: &str, values: &[f64]) {
    out.push_str(prefix);
    for (i, v) in values.iter().enumerate() {
        if i > 0 || !prefix.is_empty() {
            out.push(' ');
        }
        let _ = write!(out, "{v:.12e}");
    }
    out.push('\n');
}

/// The text of `poses.txt` for the ego states of a sequence.
pub fn poses_text(egos: &[EgoState]) -> String {
    let mut out = String::new();
    let Some(first) = egos.first() else {
        return out;
    };
    let w0_inv = Rigid::of_ego(first).inverse();
    let tr_inv = TR_VELO_TO_CAM.inverse();
    for e in egos {
        let velo = w0_inv.then(&Rigid::of_ego(e));
        let cam = TR_VELO_TO_CAM.then(&velo).then(&tr_inv);
        fmt_row(&mut out, "", &cam.row());
    }
    out
}

/// The text of `calib.txt`: KITTI-like P0-P3 and the velodyne -> camera `Tr`.
pub fn calib_text() -> String {
    let (f, cx, cy) = (718.856, 607.1928, 185.2157);
    let mut out = String::new();
    for (name, tx) in [
        ("P0:", 0.0),
        ("P1:", -386.1448),
        ("P2:", 45.38225),
        ("P3:", -337.2877),
    ] {
        fmt_row(
            &mut out,
            name,
            &[f, 0.0, cx, tx, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        );
    }
    fmt_row(&mut out, "Tr:", &TR_VELO_TO_CAM.row());
    out
}

/// The text of `times.txt`: seconds since the first frame.
pub fn times_text(egos: &[EgoState]) -> String {
    let mut out = String::new();
    for e in egos {
        let _ = writeln!(out, "{:.6e}", e.time);
    }
    out
}

/// Writes `poses.txt`, `calib.txt` and `times.txt` of a sequence directory.
pub fn write_sequence_files(dir: &Path, egos: &[EgoState]) -> Result<(), ScanFileError> {
    write_atomic(&dir.join("poses.txt"), poses_text(egos).as_bytes())?;
    write_atomic(&dir.join("calib.txt"), calib_text().as_bytes())?;
    Ok(write_atomic(
        &dir.join("times.txt"),
        times_text(egos).as_bytes(),
    )?)
}

/// Writes frame `index` of a sequence directory: its scan and its labels.
pub fn write_frame(
    dir: &Path,
    index: u32,
    points: &[Point],
    labels: &[u32],
) -> Result<(), ScanFileError> {
    write_points(&dir.join("velodyne").join(frame_file(index, "bin")), points)?;
    write_labels(&dir.join("labels").join(frame_file(index, "label")), labels)
}

#[cfg(test)]
mod tests {
    use super::super::geometry::Vec3;
    use super::*;

    fn ego(x: f32, y: f32, heading: f32) -> EgoState {
        EgoState {
            time: 0.0,
            s: 0.0,
            position: Vec3::new(x, y, 1.73),
            heading,
            speed: 0.0,
        }
    }

    #[test]
    fn first_pose_is_identity_and_forward_motion_is_camera_z() {
        let text = poses_text(&[
            ego(5.0, 2.0, 0.3),
            ego(5.0 + 10.0 * 0.3f32.cos(), 2.0 + 10.0 * 0.3f32.sin(), 0.3),
        ]);
        let rows: Vec<Vec<f64>> = text
            .lines()
            .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
            .collect();
        let id = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        for (a, b) in rows[0].iter().zip(id) {
            assert!((a - b).abs() < 1e-9);
        }
        // Driving 10 m forward moves the camera 10 m along its z axis.
        assert!((rows[1][11] - 10.0).abs() < 1e-4, "{:?}", rows[1]);
        assert!(rows[1][3].abs() < 1e-4 && rows[1][7].abs() < 1e-4);
    }

    #[test]
    fn calib_has_kitti_keys() {
        let c = calib_text();
        for k in ["P0:", "P1:", "P2:", "P3:", "Tr:"] {
            assert!(
                c.lines()
                    .any(|l| l.starts_with(k) && l.split_whitespace().count() == 13),
                "{k}"
            );
        }
    }
}
