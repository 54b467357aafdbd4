//! Ground truth written beside every synthetic photo (`truth.json`).

use serde::{Deserialize, Serialize};

use crate::pose::Axes;
use crate::targets::{ArucoTruth, CheckerboardTruth};

/// Exact pose and camera model of one rendered photo. Conventions: `docs/conventions.md`.
#[allow(non_snake_case)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Program that wrote the file.
    pub program: String,
    /// Its version.
    pub version: String,
    /// Catalog id of the screen.
    pub screen_id: String,
    /// Catalog id of the camera.
    pub camera_id: String,
    /// Size of the photo `[width, height]` in pixels.
    pub image_size: [u32; 2],
    /// Where the photo sits in the full delivered image, `[x0, y0, width, height]` pixels.
    pub window_px: [u32; 4],
    /// Effective intrinsics (3×3, row-major, pixels, OpenCV; pixel centres at integers) of the
    /// photo, i.e. with the focused image distance and the window's offset applied.
    pub K: [[f64; 3]; 3],
    /// Brown–Conrady `[k1, k2, p1, p2, k3]`.
    pub distortion: [f64; 5],
    /// Rotation screen frame → OpenCV camera frame (row-major).
    pub R_w2c: [[f64; 3]; 3],
    /// Translation screen frame → camera frame, mm.
    pub t_w2c_mm: [f64; 3],
    /// Virtual origin (optical axis ∩ screen plane) in the screen frame, mm.
    pub virtual_origin_mm: [f64; 3],
    /// Camera optical centre relative to the virtual origin, screen axes, mm.
    pub camera_position_mm: [f64; 3],
    /// Camera axes in screen axes (paper §7).
    pub axes: Axes,
    /// Optical centre to virtual origin, mm.
    pub distance_mm: f64,
    /// Camera roll about its optical axis, degrees (the scene's `pose.roll_deg`).
    pub roll_deg: f64,
    /// Nominal (infinity-focus) focal length, mm.
    pub focal_length_nominal_mm: f64,
    /// Lens-to-sensor distance for the focus distance, mm: `f·s/(s − f)`.
    pub image_distance_mm: f64,
    /// Focus distance, mm.
    pub focus_distance_mm: f64,
    /// Pitch of one delivered pixel, µm.
    pub pixel_pitch_um: f64,
    /// CFA phase of the delivered mosaic at photo pixel (0, 0), e.g. `"RGGB"`.
    pub cfa_pattern: String,
    /// Colour period of the delivered mosaic in pixels (2 Bayer, 4 Quad Bayer).
    pub cfa_period_px: u32,
    /// Screen pixel pitch, µm.
    pub screen_pitch_um: f64,
    /// Distance at which the projected raster matches the CFA colour period at the image centre
    /// (zero moiré frequency), mm, for this focus setting.
    pub critical_distance_mm: f64,
    /// Analytic moiré frequency at the image centre, cycles per pixel, `|s_z/(T_s·f_x) − 1/P|`.
    pub moire_frequency_cpp: f64,
    /// Moiré vectors of the X and Y raster fundamentals at the image centre, cycles/px
    /// `[col, row]`: each projected fundamental (from the exact local Jacobian, tilt and roll
    /// included) minus its nearest point of the colour lattice `(1/P)·ℤ²`. With roll the
    /// moiré is faster than `moire_frequency_cpp` says; the larger of the two magnitudes is
    /// what must lie in an estimator's band.
    #[serde(default)]
    pub moire_vectors_cpp: [[f64; 2]; 2],
    /// Exposure time used, ms.
    pub exposure_ms: f64,
    /// ISO used (analog gain × the camera's base ISO).
    #[serde(default)]
    pub iso: f64,
    /// ADC conversion gain at that ISO, DN per electron.
    #[serde(default)]
    pub conversion_gain_dn_per_e: f64,
    /// Black level of the raw mosaic, DN.
    #[serde(default)]
    pub black_level_dn: u32,
    /// Largest raw code, DN.
    #[serde(default)]
    pub white_level_dn: u32,
    /// Camera motion during the exposure (absent: still camera); the pose above is the pose
    /// at `motion.reference_time_ms`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<crate::motion::MotionTruth>,
    /// The ArUco marker on the screen, when the content is `aruco`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aruco: Option<ArucoTruth>,
    /// The checkerboard's inner corners, when the content is `checkerboard`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkerboard: Option<CheckerboardTruth>,
    /// The fully resolved scene.
    pub scene: serde_json::Value,
}

impl Truth {
    /// The larger of the two centre moiré frequencies of [`Truth::moire_vectors_cpp`],
    /// cycles/px: the frequency an estimator must resolve at the image centre.
    pub fn centre_moire_cpp(&self) -> f64 {
        max_norm_cpp(&self.moire_vectors_cpp)
    }

    /// Pixel (full delivered image, OpenCV: pixel centres at integers) of screen point `p_mm`
    /// (screen frame, mm), through `R_w2c`, `t_w2c_mm`, the Brown–Conrady `distortion` and `K`;
    /// `None` behind the camera.
    pub fn project_px(&self, p_mm: [f64; 3]) -> Option<[f64; 2]> {
        let r = self.R_w2c;
        let c: Vec<f64> = (0..3)
            .map(|i| r[i][0] * p_mm[0] + r[i][1] * p_mm[1] + r[i][2] * p_mm[2] + self.t_w2c_mm[i])
            .collect();
        if c[2] <= 0.0 {
            return None;
        }
        let (x, y) = (c[0] / c[2], c[1] / c[2]);
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let rad = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
        let xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        Some([
            self.K[0][0] * xd + self.K[0][1] * yd + self.K[0][2],
            self.K[1][1] * yd + self.K[1][2],
        ])
    }
}

/// The larger norm of two moiré vectors, cycles/px ([`Truth::centre_moire_cpp`]).
pub fn max_norm_cpp(vectors_cpp: &[[f64; 2]; 2]) -> f64 {
    vectors_cpp
        .iter()
        .map(|k| k[0].hypot(k[1]))
        .fold(0.0, f64::max)
}
