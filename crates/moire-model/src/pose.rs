//! Camera pose relative to the screen, and the frame conversions of `docs/conventions.md`.
//!
//! Screen frame: origin at the centre of the active area, X right along pixel rows, Y up along
//! columns, Z out of the screen toward the viewer, millimetres. Camera frame: OpenCV (x right,
//! y down, z forward). Paper axes `(u, v, w) = (x_cv, −y_cv, −z_cv)` expressed in screen axes.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// The pose of a scene file: the camera looks at screen point `target_mm` (the virtual origin)
/// from `distance_mm` along its optical axis.
///
/// Rotation convention: the camera axes in screen coordinates are the columns of
/// `R = R_y(yaw) · R_x(−pitch) · R_z(roll)` applied to the fronto-parallel axes `u = X, v = Y,
/// w = Z`. Positive yaw moves the camera toward +X (it looks back toward −X); positive pitch moves
/// it toward +Y (it looks down); positive roll turns `u` toward `v` (counter-clockwise as seen by
/// a viewer standing in front of the screen).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Screen point `[X, Y]` on the optical axis, in mm, screen frame.
    #[serde(default)]
    pub target_mm: [f64; 2],
    /// Distance from the optical centre to the target along the optical axis, in mm.
    pub distance_mm: f64,
    /// Tilt of the optical axis about screen Y, degrees.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Tilt of the optical axis about screen −X, degrees.
    #[serde(default)]
    pub pitch_deg: f64,
    /// Rotation of the camera about its optical axis, degrees.
    #[serde(default)]
    pub roll_deg: f64,
}

/// Camera axes in screen coordinates, unit vectors (paper §7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Axes {
    /// Camera right (`x_cv`).
    pub u: [f64; 3],
    /// Camera up (`−y_cv`).
    pub v: [f64; 3],
    /// From the screen toward the camera (`−z_cv`).
    pub w: [f64; 3],
}

impl Axes {
    /// Angles between these axes and `other`'s, `[u, v, w]` pairwise, degrees in [0, 180].
    pub fn angles_deg(&self, other: &Axes) -> [f64; 3] {
        [
            angle_deg(self.u, other.u),
            angle_deg(self.v, other.v),
            angle_deg(self.w, other.w),
        ]
    }

    /// Mean of [`Axes::angles_deg`] (the paper's posture MAE between two orientations),
    /// degrees.
    pub fn mean_angle_deg(&self, other: &Axes) -> f64 {
        let a = self.angles_deg(other);
        (a[0] + a[1] + a[2]) / 3.0
    }

    /// The roll of these axes in the [`Pose`] convention (`R = R_y(yaw)·R_x(−pitch)·R_z(roll)`),
    /// degrees in (−180, 180]: the angle from the roll-free right axis `R_y·R_x·X` to `u`
    /// about `w`.
    pub fn roll_deg(&self) -> f64 {
        let w = Vector3::from(self.w);
        let yaw = w.x.atan2(w.z);
        let a_x = Vector3::new(yaw.cos(), 0.0, -yaw.sin());
        let a_y = w.cross(&a_x);
        let u = Vector3::from(self.u);
        u.dot(&a_y).atan2(u.dot(&a_x)).to_degrees()
    }
}

/// Angle between vectors `a` and `b`, degrees (`NaN` when one is zero): atan2 of `|a×b|` and
/// `a·b` keeps precision for tiny angles, which acos does not.
fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let na = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let nb = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
    if na == 0.0 || nb == 0.0 {
        return f64::NAN;
    }
    let c = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    (c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        .sqrt()
        .atan2(dot)
        .to_degrees()
}

impl Pose {
    /// Rotation whose columns are `u, v, w` in screen axes.
    pub fn rotation_uvw(&self) -> Matrix3<f64> {
        let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), self.yaw_deg.to_radians());
        let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), -self.pitch_deg.to_radians());
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), self.roll_deg.to_radians());
        (ry * rx * rz).into_inner()
    }

    /// The camera axes `u, v, w` in screen coordinates.
    pub fn axes(&self) -> Axes {
        let r = self.rotation_uvw();
        let col = |i: usize| [r[(0, i)], r[(1, i)], r[(2, i)]];
        Axes {
            u: col(0),
            v: col(1),
            w: col(2),
        }
    }

    /// Virtual origin `[X, Y, 0]` in the screen frame, mm.
    pub fn virtual_origin_mm(&self) -> Vector3<f64> {
        Vector3::new(self.target_mm[0], self.target_mm[1], 0.0)
    }

    /// Camera optical centre relative to the virtual origin, screen axes, mm.
    pub fn camera_position_rel_mm(&self) -> Vector3<f64> {
        self.rotation_uvw().column(2) * self.distance_mm
    }

    /// Camera optical centre in the screen frame, mm.
    pub fn camera_center_mm(&self) -> Vector3<f64> {
        self.virtual_origin_mm() + self.camera_position_rel_mm()
    }

    /// Rotation from the screen frame to the OpenCV camera frame.
    pub fn r_w2c(&self) -> Matrix3<f64> {
        let r = self.rotation_uvw();
        // OpenCV camera axes in screen coordinates: x = u, y = −v, z = −w.
        let c2w = Matrix3::from_columns(&[r.column(0).into_owned(), -r.column(1), -r.column(2)]);
        c2w.transpose()
    }

    /// Translation of the screen→camera transform, mm: `x_c = R_w2c · X_s + t_w2c`.
    pub fn t_w2c_mm(&self) -> Vector3<f64> {
        -(self.r_w2c() * self.camera_center_mm())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_are_accurate_for_tiny_and_large_errors() {
        assert!((angle_deg([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]) - 90.0).abs() < 1e-12);
        let e = 1e-7f64;
        assert!((angle_deg([1.0, 0.0, 0.0], [1.0, e, 0.0]) - e.to_degrees()).abs() < 1e-15);
        assert!((angle_deg([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]) - 180.0).abs() < 1e-12);
        assert!(angle_deg([0.0; 3], [1.0, 0.0, 0.0]).is_nan());
    }

    /// The mean axis angle: a yaw of 6° turns `u` and `w` by 6° and leaves `v`, so 4°; the
    /// distance and the virtual origin do not enter the axes.
    #[test]
    fn mean_angle_is_the_posture_mae() {
        let pose = |yaw_deg: f64, target_mm: [f64; 2], distance_mm: f64| Pose {
            target_mm,
            distance_mm,
            yaw_deg,
            pitch_deg: 0.0,
            roll_deg: 0.0,
        };
        let a = pose(0.0, [0.0, 0.0], 300.0).axes();
        assert!(
            a.mean_angle_deg(&pose(0.0, [5.0, -3.0], 320.0).axes())
                .abs()
                < 1e-9
        );
        let d = a.mean_angle_deg(&pose(6.0, [0.0, 0.0], 300.0).axes());
        assert!((d - 4.0).abs() < 1e-9, "{d}");
    }

    #[test]
    fn roll_is_recovered_from_the_axes() {
        for (yaw, pitch, roll) in [
            (0.0, 0.0, 0.0),
            (12.0, -7.0, 25.0),
            (-14.0, 9.0, -170.0),
            (3.0, 14.0, 90.0),
            (-1.0, -2.0, 180.0),
        ] {
            let a = Pose {
                target_mm: [0.0, 0.0],
                distance_mm: 300.0,
                yaw_deg: yaw,
                pitch_deg: pitch,
                roll_deg: roll,
            }
            .axes();
            let d = (a.roll_deg() - roll + 540.0).rem_euclid(360.0) - 180.0;
            assert!(
                d.abs() < 1e-9,
                "yaw {yaw} pitch {pitch} roll {roll}: {}",
                a.roll_deg()
            );
        }
    }

    #[test]
    fn axes_follow_the_documented_convention() {
        let p = |yaw: f64, pitch: f64, roll: f64| Pose {
            target_mm: [0.0, 0.0],
            distance_mm: 100.0,
            yaw_deg: yaw,
            pitch_deg: pitch,
            roll_deg: roll,
        };
        let a = p(0.0, 0.0, 0.0).axes();
        assert_eq!(
            (a.u, a.v, a.w),
            ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
        );
        assert!(
            p(10.0, 0.0, 0.0).camera_position_rel_mm().x > 0.0,
            "yaw moves the camera to +X"
        );
        assert!(
            p(0.0, 10.0, 0.0).camera_position_rel_mm().y > 0.0,
            "pitch moves the camera to +Y"
        );
        assert!(p(0.0, 0.0, 10.0).axes().u[1] > 0.0, "roll turns u toward v");
        // The target projects onto the optical axis; R_w2c is a rotation.
        let q = p(7.0, -4.0, 12.0);
        let c = q.r_w2c() * q.virtual_origin_mm() + q.t_w2c_mm();
        assert!(c.x.abs() < 1e-9 && c.y.abs() < 1e-9 && (c.z - 100.0).abs() < 1e-9);
        assert!((q.r_w2c().determinant() - 1.0).abs() < 1e-12);
    }
}
