//! Scoring an estimate against the truth (paper §8.1).

use moire_model::{Axes, Truth};
use serde::{Deserialize, Serialize};

/// Errors of one estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Errors {
    /// Euclidean position error, mm.
    pub position_mm: f64,
    /// Signed per-axis position error (estimate − truth), screen axes, mm.
    pub position_xyz_mm: [f64; 3],
    /// Angle between estimated and true `u`, `v`, `w`, degrees.
    pub axis_deg: [f64; 3],
    /// Mean of the three axis errors (the paper's MAE), degrees.
    pub mae_deg: f64,
    /// Distance error (estimate − truth), mm.
    pub distance_mm: f64,
    /// Roll error (estimate − truth, both from the axes in the [`moire_model::Pose`]
    /// convention), degrees in (−180, 180].
    pub roll_deg: f64,
}

/// Scores an estimated position (relative to the virtual origin, screen axes) and axes.
pub fn score(position_mm: [f64; 3], axes: &Axes, distance_mm: f64, truth: &Truth) -> Errors {
    let t = truth.camera_position_mm;
    let d = [
        position_mm[0] - t[0],
        position_mm[1] - t[1],
        position_mm[2] - t[2],
    ];
    let axis_deg = axes.angles_deg(&truth.axes);
    Errors {
        position_mm: (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt(),
        position_xyz_mm: d,
        axis_deg,
        mae_deg: (axis_deg[0] + axis_deg[1] + axis_deg[2]) / 3.0,
        distance_mm: distance_mm - truth.distance_mm,
        roll_deg: (axes.roll_deg() - truth.axes.roll_deg() + 540.0).rem_euclid(360.0) - 180.0,
    }
}

/// Median of finite values (`NaN` when none).
pub fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}
