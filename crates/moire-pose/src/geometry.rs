//! Geometry of the moiré (§6–§7): projected raster frequency ↔ distance (Eq. 8–9, with the
//! thin-lens correction; the estimator takes Eq. 9 in vector form, the smaller singular value
//! of `M`), roll from the moiré direction (Eq. 12, closed form, reported as a diagnostic),
//! multilateration (Eq. 10), the expected colour phases, and the local moiré of a full pinhole
//! model (the centre pose, the full-model fit and the tests). The paper's printed Eq. 9 and its
//! Eq. 13 (Rodrigues) are test oracles in this module's tests: the estimator's posture is the
//! pinhole fit to the centre's `M`, which needs neither.
//!
//! # Sign conventions (derived, and pinned by tests)
//! Image frequency vectors are `[k_col, k_row]` in cycles/px (row axis pointing **down**).
//! For a fronto-parallel camera rolled by `θ` (moire_model::Pose: positive roll turns `u`
//! toward `v`, counter-clockwise for a viewer in front of the screen), the image of screen `+X`
//! points along `(cos θ, sin θ)` in `(col, row)`: with the row axis down that is a *clockwise*
//! turn on the displayed image, i.e. the raster appears rotated by `−θ` in an up-pointing image
//! frame. So the projected raster frequencies are
//! `f_pX = f_p·(cos θ, sin θ)` and `f_pY = f_p·(sin θ, −cos θ)` (screen `+Y` is image up; the
//! screen→image Jacobian `f_px/d·[[cos θ, sin θ], [sin θ, −cos θ]]` is a reflection), and the
//! moiré vectors are `k_X = g_X − f_pX`, `k_Y = g_Y − f_pY` with the CFA lattice vectors
//! `g_X = (1/P, 0)`, `g_Y = (0, −1/P)` (paper Eq. 6). Hence
//! `θ = atan2(−k_X,row, 1/P − k_X,col) = atan2(−k_Y,col, 1/P + k_Y,row)`, and
//! `k_Y = (k_X,row, −k_X,col)` (a quarter turn) for square pixels.

use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use moire_model::{Camera, Pose, Screen};
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use serde::Serialize;

use crate::errors::EstimateError;

/// Which side of the critical distance `d_c` (where the moiré frequency is zero) the camera is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// `d < d_c`: the projected raster is coarser than the CFA (`|f_p| < f_c`).
    Near,
    /// `d > d_c`: the projected raster is finer than the CFA (`|f_p| > f_c`).
    Far,
}

/// The device constants the geometry needs, in consistent units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Optics {
    /// Nominal (infinity) focal length, mm.
    pub focal_length_mm: f64,
    /// Delivered pixel pitch `c`, mm.
    pub pixel_pitch_mm: f64,
    /// CFA colour period `P`, delivered pixels.
    pub cfa_period_px: f64,
    /// Cell `T_s` of the screen's chroma lattice, mm: the pixel pitch, twice it on PenTile
    /// ([`moire_model::Screen::lattice_pitch_um`]). The projected rasters `f_pX`, `f_pY` are
    /// this cell's frequencies.
    pub screen_pitch_mm: f64,
    /// Which harmonics of that cell the raster carries (PenTile: those with `n + m` even).
    pub harmonics: crate::lattice::Harmonics,
    /// The reciprocal-lattice points the analysis channel's aliases lie at
    /// ([`CfaLattice::Square`] until a channel is chosen: [`Optics::with_channel`]).
    pub lattice: CfaLattice,
}

/// The points `G = (a, b)·f_c` of the CFA reciprocal lattice at which an analysis channel's
/// samples alias a raster harmonic (`k = G − (n·f_pX + m·f_pY)`).
///
/// A colour sampled on the square lattice of period `P` (R and B of a Bayer or Quad Bayer CFA,
/// one site per colour cell) aliases against every `(a, b)`. Green is sampled on the quincunx
/// of the colour cells (two per cell, diagonal neighbours), whose reciprocal lattice holds only
/// the points with `a + b` even: `g_X = (f_c, 0)` and `g_Y` are not among them, the diagonal
/// `(f_c, f_c)` is. A channel with any R or B weight carries the whole square lattice. (The
/// camera's colour correction leaks R and B into the delivered green plane, with the square
/// lattice's aliases at the matrix's off-diagonal weight; such a green plane is chosen as the
/// analysis channel only when its own aliases beat every R/B combination's, so its peaks are
/// quincunx aliases or screen content.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CfaLattice {
    /// Every `(a, b)`.
    #[default]
    Square,
    /// The points with `a + b` even (the green sites).
    Quincunx,
}

impl CfaLattice {
    /// The lattice the analysis planes of `channel` alias against.
    pub fn of(channel: crate::image_ops::Channel) -> CfaLattice {
        if channel == crate::image_ops::Channel::Green {
            CfaLattice::Quincunx
        } else {
            CfaLattice::Square
        }
    }

    /// Whether `(a, b)·f_c` is a point of this lattice.
    pub fn carries(self, a: i64, b: i64) -> bool {
        match self {
            CfaLattice::Square => true,
            CfaLattice::Quincunx => (a + b).rem_euclid(2) == 0,
        }
    }

    /// The largest |component| along either axis, cycles/px, of a frequency whose nearest
    /// point of this lattice (lattice frequency `fc`) is the origin: the alias cell's reach
    /// along the axes (the square's half side `fc/2`; the quincunx diamond's vertex at `fc`).
    pub fn cell_axis_reach(self, fc: f64) -> f64 {
        match self {
            CfaLattice::Square => 0.5 * fc,
            CfaLattice::Quincunx => fc,
        }
    }

    /// The point of this lattice (lattice frequency `fc`, cycles/px) nearest to `p`.
    pub fn nearest(self, p: [f64; 2], fc: f64) -> [f64; 2] {
        let (x, y) = (p[0] / fc, p[1] / fc);
        match self {
            CfaLattice::Square => [x.round() * fc, y.round() * fc],
            CfaLattice::Quincunx => {
                // (a, b) with a + b even is the integer lattice of u = (x + y)/2,
                // v = (x − y)/2 (a scaled rotation, so nearest there is nearest here).
                let (u, v) = (((x + y) / 2.0).round(), ((x - y) / 2.0).round());
                [(u + v) * fc, (u - v) * fc]
            }
        }
    }
}

impl Optics {
    /// From catalog devices.
    pub fn new(camera: &Camera, screen: &Screen) -> Optics {
        Optics {
            focal_length_mm: camera.focal_length_mm,
            pixel_pitch_mm: camera.output_pitch_um() * 1e-3,
            cfa_period_px: camera.cfa_period_px() as f64,
            screen_pitch_mm: screen.lattice_pitch_um() * 1e-3,
            harmonics: crate::lattice::Harmonics::of(screen),
            lattice: CfaLattice::Square,
        }
    }

    /// These optics with the aliasing lattice of the analysis channel `channel`.
    pub fn with_channel(self, channel: crate::image_ops::Channel) -> Optics {
        Optics {
            lattice: CfaLattice::of(channel),
            ..self
        }
    }

    /// CFA lattice frequency `f_c = 1/P`, cycles/px.
    pub fn cfa_frequency(&self) -> f64 {
        1.0 / self.cfa_period_px
    }

    /// Lattice vector of the X raster, `g_X = (1/P, 0)`.
    pub fn lattice_x(&self) -> [f64; 2] {
        [self.cfa_frequency(), 0.0]
    }

    /// Lattice vector of the Y raster, `g_Y = (0, −1/P)` (screen +Y is image up).
    pub fn lattice_y(&self) -> [f64; 2] {
        [0.0, -self.cfa_frequency()]
    }

    /// Eq. 8 inverted with image distance `v`: depth (mm) of a screen patch whose raster projects
    /// at `f_p` cycles/px, `Z = v·T_s·f_p/c`.
    pub fn depth_mm(&self, f_p: f64, image_distance_mm: f64) -> f64 {
        image_distance_mm * self.screen_pitch_mm * f_p / self.pixel_pitch_mm
    }

    /// Eq. 8 forward: projected raster frequency (cycles/px) of a patch at depth `depth_mm`.
    pub fn projected_frequency(&self, depth_mm: f64, image_distance_mm: f64) -> f64 {
        depth_mm * self.pixel_pitch_mm / (image_distance_mm * self.screen_pitch_mm)
    }

    /// Distance (mm) of a lens focused on the patch it images at `f_p` cycles/px, and the image
    /// distance (mm) it implies.
    ///
    /// `thin_lens = false` is the paper's pinhole of focal length `f`: `d = f·K` with
    /// `K = T_s·f_p/c`. `thin_lens = true` solves `d = v·K` with `v = f·d/(d − f)`
    /// self-consistently, which has the closed form `d = f·(1 + K)`, `v = f·(1 + K)/K`.
    pub fn focused_distance_mm(&self, f_p: f64, thin_lens: bool) -> (f64, f64) {
        let k = self.screen_pitch_mm * f_p / self.pixel_pitch_mm;
        let f = self.focal_length_mm;
        if thin_lens {
            (f * (1.0 + k), f * (1.0 + k) / k)
        } else {
            (f * k, f)
        }
    }

    /// Critical distance (mm) where `f_p = f_c` and the moiré frequency vanishes:
    /// `d_c = f·T_s/(P·c)` (paper), or `f·(1 + T_s/(P·c))` for the focused thin lens.
    pub fn critical_distance_mm(&self, thin_lens: bool) -> f64 {
        self.focused_distance_mm(self.cfa_frequency(), thin_lens).0
    }

    /// Focal length in pixels for image distance `v`: `v/c`.
    pub fn focal_px(&self, image_distance_mm: f64) -> f64 {
        image_distance_mm / self.pixel_pitch_mm
    }
}

/// `|a − b|` of 2-vectors.
pub fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Whether `|a − b| < r` (as `hypot` decides it): the squared distance settles all but the
/// near-ties, which take the exact distance (the lattice search and the cluster pairing compare thousands of candidates).
pub(crate) fn nearer_than(a: [f64; 2], b: [f64; 2], r: f64) -> bool {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    let q = dx * dx + dy * dy;
    let r2 = r * r;
    if q > r2 * (1.0 + 1e-9) {
        false
    } else if q < r2 * (1.0 - 1e-9) {
        true
    } else {
        dx.hypot(dy) < r
    }
}

/// Wraps an angle in radians to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let mut a = a % (2.0 * std::f64::consts::PI);
    if a <= -std::f64::consts::PI {
        a += 2.0 * std::f64::consts::PI;
    } else if a > std::f64::consts::PI {
        a -= 2.0 * std::f64::consts::PI;
    }
    a
}

/// Eq. 12 re-derived in the image frame and solved in closed form.
///
/// With image axes x right and y **up**, the CFA frequency along +x and the raster (rotated by
/// `−θ`, see the module docs), `f_m = (f_c − f_p cos θ, f_p sin θ)`, so
/// `tan θ_m = f_p sin θ/(f_c − f_p cos θ)` — the paper's Eq. 12 written for the moiré direction
/// in the image rather than in the screen frame. By the sine rule,
/// `sin(θ + θ_m) = (f_c/f_p)·sin θ_m`, giving two roots `asin(·) − θ_m` and `π − asin(·) − θ_m`;
/// the root with the smaller `|θ|` is returned (rolls beyond ±90° are outside the model).
/// `theta_m_rad` is the direction of the **signed** moiré vector `f_m = f_c − f_p`, in the up
/// frame, and `f_p` comes from the distance (Eq. 8).
///
/// # Errors
/// [`EstimateError::NonFinite`] when `|f_c sin θ_m / f_p| > 1` (inconsistent inputs).
pub fn roll_from_eq12(theta_m_rad: f64, f_p: f64, f_c: f64) -> Result<f64, EstimateError> {
    let s = f_c / f_p * theta_m_rad.sin();
    if !s.is_finite() || s.abs() > 1.0 + 1e-12 {
        return Err(EstimateError::NonFinite("Eq. 12 (|f_c sin θ_m / f_p| > 1)"));
    }
    let a = s.clamp(-1.0, 1.0).asin();
    let r1 = wrap_pi(a - theta_m_rad);
    let r2 = wrap_pi(std::f64::consts::PI - a - theta_m_rad);
    Ok(if r1.abs() <= r2.abs() { r1 } else { r2 })
}

/// The quarter turn `(a, b) ↦ (b, −a)` that maps the X-raster moiré vector to the Y-raster one
/// (square pixels, fronto-parallel, any roll).
pub fn partner(k: [f64; 2]) -> [f64; 2] {
    [k[1], -k[0]]
}

struct Multilateration<'a> {
    pois_mm: &'a [[f64; 3]],
    distances_mm: &'a [f64],
}

impl CostFunction for Multilateration<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let mut s = 0.0;
        for (q, d) in self.pois_mm.iter().zip(self.distances_mm) {
            let r = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
            s += (r - d).abs();
        }
        Ok(s)
    }
}

/// Eq. 10: `P* = argmin_P Σ |‖S_i − P‖ − d_i|` by Nelder–Mead (argmin) from `init_mm`. The POIs
/// lie in the screen plane, so the mirror solution `z < 0` is folded to the viewer's side.
/// Returns the position (mm) and the mean absolute residual (mm).
///
/// # Errors
/// [`EstimateError::Solver`] if the optimiser fails, [`EstimateError::NonFinite`] on NaN.
pub fn multilaterate(
    pois_mm: &[[f64; 3]],
    distances_mm: &[f64],
    init_mm: [f64; 3],
) -> Result<([f64; 3], f64), EstimateError> {
    if pois_mm.len() != distances_mm.len() || pois_mm.len() < 3 {
        return Err(EstimateError::Solver {
            stage: "multilateration",
            message: "need ≥ 3 POIs with one distance each".into(),
        });
    }
    for d in distances_mm {
        crate::errors::finite(*d, "POI distance")?;
    }
    let scale = init_mm.iter().map(|v| v.abs()).fold(0.0, f64::max).max(1.0);
    let step = 0.02 * scale;
    let mut simplex = vec![init_mm.to_vec()];
    for i in 0..3 {
        let mut p = init_mm.to_vec();
        p[i] += step;
        simplex.push(p);
    }
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-9 * scale)
        .map_err(|e| EstimateError::Solver {
            stage: "multilateration",
            message: e.to_string(),
        })?;
    let problem = Multilateration {
        pois_mm,
        distances_mm,
    };
    let res = Executor::new(problem, solver)
        .configure(|s| s.max_iters(4000))
        .run()
        .map_err(|e| EstimateError::Solver {
            stage: "multilateration",
            message: e.to_string(),
        })?;
    let best = res
        .state()
        .get_best_param()
        .cloned()
        .ok_or(EstimateError::Solver {
            stage: "multilateration",
            message: "no solution".into(),
        })?;
    let cost = res.state().get_best_cost();
    let p = [best[0], best[1], best[2].abs()];
    for v in p {
        crate::errors::finite(v, "multilateration")?;
    }
    Ok((p, cost / pois_mm.len() as f64))
}

/// A pose's world→camera rotation `r`, optical centre `c` (screen frame, mm) and translation
/// `t = −r·c` (mm), computed once per pose ([`PinholeModel::frame`]).
#[derive(Debug, Clone, Copy)]
pub struct PoseFrame {
    r: Matrix3<f64>,
    c: Vector3<f64>,
    t: Vector3<f64>,
}

/// A full pinhole (plus Brown–Conrady distortion) model of the camera looking at the screen,
/// with the virtual origin at the screen origin.
#[derive(Debug, Clone, Copy)]
pub struct PinholeModel {
    /// Pose (target must be the origin: positions are relative to the virtual origin).
    pub pose: Pose,
    /// Focal length in pixels (image distance / pitch).
    pub focal_px: f64,
    /// Principal point `(col, row)`.
    pub principal_px: [f64; 2],
    /// Distortion `[k1, k2, p1, p2, k3]` (OpenCV).
    pub distortion: [f64; 5],
}

impl PinholeModel {
    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Pixel of screen point `(X, Y, 0)` (mm, screen frame), or `None` behind the camera.
    pub fn project(&self, xy_mm: [f64; 2]) -> Option<[f64; 2]> {
        self.project_with(&self.pose.r_w2c(), &self.pose.t_w2c_mm(), xy_mm)
    }

    /// [`Self::project`] with the world→camera rotation and translation computed once by the
    /// caller (they cost more trigonometry than the projection itself).
    fn project_with(
        &self,
        r_w2c: &Matrix3<f64>,
        t_w2c_mm: &Vector3<f64>,
        xy_mm: [f64; 2],
    ) -> Option<[f64; 2]> {
        let xc = r_w2c * Vector3::new(xy_mm[0], xy_mm[1], 0.0) + t_w2c_mm;
        if xc.z <= 1e-9 {
            return None;
        }
        let (x, y) = self.distort(xc.x / xc.z, xc.y / xc.z);
        Some([
            self.principal_px[0] + self.focal_px * x,
            self.principal_px[1] + self.focal_px * y,
        ])
    }

    /// Screen point (mm) seen at pixel `px`, or `None` if the ray misses the screen plane.
    pub fn back_project(&self, px: [f64; 2]) -> Option<[f64; 2]> {
        self.back_project_with(&self.pose.r_w2c(), &self.pose.camera_center_mm(), px)
    }

    /// [`Self::back_project`] with the world→camera rotation and the optical centre (screen
    /// frame, mm) computed once by the caller.
    fn back_project_with(
        &self,
        r_w2c: &Matrix3<f64>,
        centre_mm: &Vector3<f64>,
        px: [f64; 2],
    ) -> Option<[f64; 2]> {
        let xd = (px[0] - self.principal_px[0]) / self.focal_px;
        let yd = (px[1] - self.principal_px[1]) / self.focal_px;
        // Undistort by fixed-point iteration (distortion is small at phone-lens levels).
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (dx, dy) = self.distort(x, y);
            let (ex, ey) = (dx - xd, dy - yd);
            x -= ex;
            y -= ey;
            if ex.abs().max(ey.abs()) < 1e-15 {
                break;
            }
        }
        let d = r_w2c.transpose() * Vector3::new(x, y, 1.0);
        if d.z.abs() < 1e-12 {
            return None;
        }
        let t = -centre_mm.z / d.z;
        if t <= 0.0 {
            return None;
        }
        let s = centre_mm + d * t;
        Some([s.x, s.y])
    }

    /// The pose's world→camera rotation, optical centre and translation, for any number of
    /// [`Self::raster_frequencies_in`] calls (one rotation costs more trigonometry than a
    /// projection).
    pub fn frame(&self) -> PoseFrame {
        let r_uvw = self.pose.rotation_uvw();
        // OpenCV camera axes in screen coordinates: x = u, y = −v, z = −w (as `Pose::r_w2c`).
        let c2w = Matrix3::from_columns(&[
            r_uvw.column(0).into_owned(),
            -r_uvw.column(1),
            -r_uvw.column(2),
        ]);
        let r = c2w.transpose();
        let c = self.pose.virtual_origin_mm() + r_uvw.column(2) * self.pose.distance_mm;
        let t = -(r * c);
        PoseFrame { r, c, t }
    }

    /// Local projected raster frequencies `(f_pX, f_pY)` (cycles/px) at pixel `px` for screen
    /// pitch `pitch_mm`: `J^{-T}·(1/T_s, 0)` and `J^{-T}·(0, 1/T_s)` with `J = ∂pixel/∂(X, Y)`
    /// (central differences).
    pub fn raster_frequencies(&self, px: [f64; 2], pitch_mm: f64) -> Option<([f64; 2], [f64; 2])> {
        self.raster_frequencies_in(&self.frame(), px, pitch_mm)
    }

    /// [`Self::raster_frequencies`] with the pose's [`PoseFrame`] computed once by the caller.
    pub fn raster_frequencies_in(
        &self,
        frame: &PoseFrame,
        px: [f64; 2],
        pitch_mm: f64,
    ) -> Option<([f64; 2], [f64; 2])> {
        let PoseFrame { r, c, t } = frame;
        let s = self.back_project_with(r, c, px)?;
        let h = 1e-3 * pitch_mm.max(1e-3);
        let pxp = self.project_with(r, t, [s[0] + h, s[1]])?;
        let pxm = self.project_with(r, t, [s[0] - h, s[1]])?;
        let pyp = self.project_with(r, t, [s[0], s[1] + h])?;
        let pym = self.project_with(r, t, [s[0], s[1] - h])?;
        let j = Matrix2::new(
            (pxp[0] - pxm[0]) / (2.0 * h),
            (pyp[0] - pym[0]) / (2.0 * h),
            (pxp[1] - pxm[1]) / (2.0 * h),
            (pyp[1] - pym[1]) / (2.0 * h),
        );
        let jit = j.try_inverse()?.transpose();
        let fx = jit * Vector2::new(1.0 / pitch_mm, 0.0);
        let fy = jit * Vector2::new(0.0, 1.0 / pitch_mm);
        Some(([fx.x, fx.y], [fy.x, fy.y]))
    }

    /// Local signed moiré vectors `(k_X, k_Y) = (g_X − f_pX, g_Y − f_pY)` at pixel `px`.
    pub fn moire_vectors(&self, px: [f64; 2], optics: &Optics) -> Option<([f64; 2], [f64; 2])> {
        let (fx, fy) = self.raster_frequencies(px, optics.screen_pitch_mm)?;
        let (gx, gy) = (optics.lattice_x(), optics.lattice_y());
        Some((
            [gx[0] - fx[0], gx[1] - fx[1]],
            [gy[0] - fy[0], gy[1] - fy[1]],
        ))
    }
}

/// Distance-only estimate at the image centre from both projected raster frequency vectors:
/// with `M = [f_pX f_pY] = (d/(f_px·T_s))·A^{-T}`, where `A` (the in-plane block of the
/// rotation) has singular values `1` and `cos(tilt)`, the smaller singular value of `M` is
/// `d/(f_px·T_s)` for any tilt. Returns `(σ_min, σ_max)` of `M` in cycles/px;
/// `acos(σ_min/σ_max)` is the tilt of the optical axis from the screen normal.
pub fn centre_singular_values(f_px: [f64; 2], f_py: [f64; 2]) -> (f64, f64) {
    let m = Matrix2::new(f_px[0], f_py[0], f_px[1], f_py[1]);
    let sv = m.svd(false, false).singular_values;
    (sv[0].min(sv[1]), sv[0].max(sv[1]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use moire_model::Catalog;

    // The paper's printed forms of Eq. 9, the per-raster roll, and Eq. 13 (Rodrigues): the
    // estimator takes the vector route (singular values of `M`, the centre pose fit), and these
    // check that the pinhole model and the paper's formulas agree.

    /// Projected raster frequency `|f_p| = |g − f_m|` (cycles/px) from a signed moiré vector and the
    /// lattice vector `g` it aliased against (Eq. 6 solved for `f_p`; the vector form of Eq. 9).
    pub fn projected_from_moire(f_m: [f64; 2], lattice: [f64; 2]) -> f64 {
        dist2(lattice, f_m)
    }

    /// Eq. 9 as printed: `f_p = √(f_c² − (f_m sin θ_m)²) − f_m cos θ_m`, with `θ_m` the moiré
    /// direction measured from the projected raster's propagation direction. Multiply by
    /// `v·T_s/c` (see [`Optics::depth_mm`]) for the distance.
    ///
    /// # Errors
    /// [`EstimateError::NonFinite`] when `|f_m sin θ_m| > f_c` (no real solution).
    pub fn eq9_projected_frequency(
        f_m: f64,
        theta_m_rad: f64,
        f_c: f64,
    ) -> Result<f64, EstimateError> {
        let s = f_m * theta_m_rad.sin();
        let r = f_c * f_c - s * s;
        if r < 0.0 {
            return Err(EstimateError::NonFinite("Eq. 9 (|f_m sin θ_m| > f_c)"));
        }
        Ok(r.sqrt() - f_m * theta_m_rad.cos())
    }

    /// Roll (rad) from the signed X-raster moiré vector (pixel frame): `atan2(−k_row, 1/P − k_col)`.
    /// Exact for a fronto-parallel camera; a robust closed form (no search, no domain issues).
    pub fn roll_from_moire_x(k_x: [f64; 2], f_c: f64) -> f64 {
        (-k_x[1]).atan2(f_c - k_x[0])
    }

    /// Roll (rad) from the signed Y-raster moiré vector (pixel frame): `atan2(−k_col, 1/P + k_row)`.
    pub fn roll_from_moire_y(k_y: [f64; 2], f_c: f64) -> f64 {
        (-k_y[0]).atan2(f_c + k_y[1])
    }

    /// Eq. 13: the camera axes from the optical axis `w` (unit, screen → camera) and the roll.
    ///
    /// `m̂ = (w_z, 0, −w_x)/‖·‖` is the horizontal unit vector perpendicular to `w` (the paper's
    /// `OP_M`, `M_y = 0`, `M_x/M_z = −w_z/w_x`), oriented toward screen +X; `û` is `m̂` rotated about
    /// `ŵ` by `θ` (Rodrigues), `v̂ = ŵ × û`. With roll 0 this is exactly `moire_model::Pose`'s `u`
    /// for any yaw and pitch, and positive roll turns `u` toward `v` as in `Pose`.
    ///
    /// # Errors
    /// [`EstimateError::NonFinite`] if `w` is (anti)parallel to screen Y or not finite.
    pub fn axes_from_w_and_roll(
        w: [f64; 3],
        roll_rad: f64,
    ) -> Result<moire_model::Axes, EstimateError> {
        let w = Vector3::from(w);
        let n = w.norm();
        if !(n.is_finite() && n > 0.0) {
            return Err(EstimateError::NonFinite("optical axis"));
        }
        let w = w / n;
        let m = Vector3::new(w.z, 0.0, -w.x);
        let mn = m.norm();
        if mn < 1e-9 {
            return Err(EstimateError::NonFinite(
                "Eq. 13 (optical axis parallel to screen Y)",
            ));
        }
        let m = m / mn;
        let (s, c) = roll_rad.sin_cos();
        let u = m * c + w.cross(&m) * s + w * (w.dot(&m) * (1.0 - c));
        let v = w.cross(&u);
        Ok(moire_model::Axes {
            u: u.into(),
            v: v.into(),
            w: w.into(),
        })
    }

    fn devices() -> (Camera, Screen) {
        let cat = Catalog::builtin();
        (cat.camera("C1").expect("C1"), cat.screen("S1").expect("S1"))
    }

    fn fronto_model(d: f64, roll_deg: f64, optics: &Optics, v: f64) -> PinholeModel {
        PinholeModel {
            pose: Pose {
                target_mm: [0.0, 0.0],
                distance_mm: d,
                yaw_deg: 0.0,
                pitch_deg: 0.0,
                roll_deg,
            },
            focal_px: optics.focal_px(v),
            principal_px: [0.0, 0.0],
            distortion: [0.0; 5],
        }
    }

    #[test]
    fn critical_distance_of_c1_s1() {
        let (c, s) = devices();
        let o = Optics::new(&c, &s);
        let dc = o.critical_distance_mm(false);
        assert!((dc - 4.3 * 0.2058 / (2.0 * 0.0014)).abs() < 1e-9);
        assert!((dc - 316.05).abs() < 0.1, "{dc}");
        assert!(o.critical_distance_mm(true) > dc);
    }

    #[test]
    fn thin_lens_distance_is_self_consistent() {
        let (c, s) = devices();
        let o = Optics::new(&c, &s);
        for f_p in [0.3, 0.45, 0.55, 0.7] {
            let (d, v) = o.focused_distance_mm(f_p, true);
            assert!((v - c.image_distance_mm(d)).abs() < 1e-9);
            assert!((o.depth_mm(f_p, v) - d).abs() < 1e-9);
        }
    }

    #[test]
    fn eq9_round_trip_through_the_pinhole_model() {
        // Distance → moiré vector (full model) → Eq. 9 (vector form and printed form) → distance.
        let (c, s) = devices();
        let o = Optics::new(&c, &s);
        for (d, roll) in [(250.0, 0.0), (280.0, 7.0), (360.0, -5.0), (420.0, 12.0)] {
            let v = c.image_distance_mm(d);
            let m = fronto_model(d, roll, &o, v);
            let (kx, ky) = m.moire_vectors([0.0, 0.0], &o).expect("model");
            let fpx = projected_from_moire(kx, o.lattice_x());
            let fpy = projected_from_moire(ky, o.lattice_y());
            assert!(
                (o.depth_mm(fpx, v) - d).abs() < 1e-6,
                "{d} {roll}: {}",
                o.depth_mm(fpx, v)
            );
            assert!((o.depth_mm(fpy, v) - d).abs() < 1e-6);
            assert!((o.focused_distance_mm(fpx, true).0 - d).abs() < 1e-6);
            // Printed Eq. 9: θ_m measured from the raster direction (angle of f_pX = roll in the
            // (col,row) frame).
            let fmag = (kx[0] * kx[0] + kx[1] * kx[1]).sqrt();
            let theta_m = kx[1].atan2(kx[0]) - roll.to_radians();
            let fp9 = eq9_projected_frequency(fmag, theta_m, o.cfa_frequency()).expect("eq9");
            assert!(
                (o.depth_mm(fp9, v) - d).abs() < 1e-6,
                "eq9 {}",
                o.depth_mm(fp9, v)
            );
            // Partner relation of the two rasters.
            let p = partner(kx);
            assert!(dist2(p, ky) < 1e-9, "{p:?} {ky:?}");
        }
    }

    #[test]
    fn roll_sign_and_eq12_round_trip() {
        let (c, s) = devices();
        let o = Optics::new(&c, &s);
        let fc = o.cfa_frequency();
        for (d, roll) in [
            (260.0, 4.0),
            (300.0, -9.0),
            (350.0, 6.0),
            (400.0, -15.0),
            (230.0, 25.0),
        ] {
            let v = c.image_distance_mm(d);
            let m = fronto_model(d, roll, &o, v);
            // Screen +X appears along (cos θ, sin θ) in (col, row): i.e. rotated by −θ on the
            // displayed (row-down) image.
            let p0 = m.project([0.0, 0.0]).expect("p0");
            let p1 = m.project([1.0, 0.0]).expect("p1");
            let ang = (p1[1] - p0[1]).atan2(p1[0] - p0[0]).to_degrees();
            assert!((ang - roll).abs() < 1e-9, "{ang} vs {roll}");
            let (kx, ky) = m.moire_vectors([0.0, 0.0], &o).expect("model");
            assert!((roll_from_moire_x(kx, fc).to_degrees() - roll).abs() < 1e-9);
            assert!((roll_from_moire_y(ky, fc).to_degrees() - roll).abs() < 1e-9);
            // Eq. 12 in the up frame: θ_m = atan2(−k_row, k_col); f_p from the distance.
            let theta_m = (-kx[1]).atan2(kx[0]);
            let fp = o.projected_frequency(d, v);
            let r = roll_from_eq12(theta_m, fp, fc).expect("eq12").to_degrees();
            assert!((r - roll).abs() < 1e-6, "eq12 {r} vs {roll} at {d}");
        }
    }

    #[test]
    fn rodrigues_matches_model_pose() {
        for (yaw, pitch, roll) in [
            (0.0, 0.0, 0.0),
            (10.0, -5.0, 8.0),
            (-12.0, 7.0, -20.0),
            (3.0, 14.0, 45.0),
        ] {
            let pose = Pose {
                target_mm: [0.0, 0.0],
                distance_mm: 300.0,
                yaw_deg: yaw,
                pitch_deg: pitch,
                roll_deg: roll,
            };
            let truth = pose.axes();
            let est = axes_from_w_and_roll(truth.w, f64::to_radians(roll)).expect("axes");
            for (a, b) in [(est.u, truth.u), (est.v, truth.v), (est.w, truth.w)] {
                let e = (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt();
                assert!(e < 1e-12, "{yaw} {pitch} {roll}: {a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn multilateration_round_trip() {
        let a: f64 = 40.0;
        let pois = [[0.0, a, 0.0], [0.0, -a, 0.0], [-a, 0.0, 0.0], [a, 0.0, 0.0]];
        for p in [
            [0.0f64, 0.0, 300.0],
            [25.0, -10.0, 280.0],
            [-60.0, 35.0, 350.0],
        ] {
            let d: Vec<f64> = pois
                .iter()
                .map(|q| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .collect();
            let (est, res) = multilaterate(&pois, &d, [0.0, 0.0, 300.0]).expect("solve");
            let e = (0..3).map(|i| (est[i] - p[i]).powi(2)).sum::<f64>().sqrt();
            assert!(e < 1e-3, "{p:?} → {est:?}");
            assert!(res < 1e-4);
        }
        assert!(multilaterate(&pois, &[1.0, f64::NAN, 1.0, 1.0], [0.0, 0.0, 1.0]).is_err());
    }

    #[test]
    fn centre_singular_values_give_distance_under_tilt() {
        let (c, s) = devices();
        let o = Optics::new(&c, &s);
        let v = c.image_distance_mm(300.0);
        let m = PinholeModel {
            pose: Pose {
                target_mm: [0.0, 0.0],
                distance_mm: 300.0,
                yaw_deg: 12.0,
                pitch_deg: -8.0,
                roll_deg: 5.0,
            },
            focal_px: o.focal_px(v),
            principal_px: [0.0, 0.0],
            distortion: [0.0; 5],
        };
        let (fx, fy) = m
            .raster_frequencies([0.0, 0.0], o.screen_pitch_mm)
            .expect("f");
        let (smin, _) = centre_singular_values(fx, fy);
        assert!((o.depth_mm(smin, v) - 300.0).abs() < 1e-6);
    }
}
