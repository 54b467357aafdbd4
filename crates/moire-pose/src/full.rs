//! Full-model mode: the local moiré vectors of a grid of ROIs, converted to local projected
//! raster frequencies `f_p = g − f_m` of both lattice directions, fitted by least squares with
//! the screen→image homography of a pinhole camera (distance, two tilts, roll; thin-lens image
//! distance and the camera's distortion included) using argmin's Nelder–Mead.
//!
//! Residuals are measured in moiré frequency (equivalently in `f_p`, since `g` is fixed).

use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use image::RgbImage;
use moire_model::{Camera, Pose};

use crate::diagnostics::{FullReport, FullRoiReport};
use crate::errors::EstimateError;
use crate::geometry::{Optics, PinholeModel};
use crate::image_ops::{Channel, Rect};
use crate::{EstimateOptions, measure_local, roi_side_px};

/// One ROI's measurement.
#[derive(Debug, Clone, Copy)]
struct RoiMeas {
    pixel: [f64; 2],
    k_x: [f64; 2],
    k_y: [f64; 2],
    snr: f64,
}

/// Parameterisation: `[d/d_init − 1, yaw, pitch, roll]` (angles in radians), so that all four
/// have comparable scales for the simplex.
struct FitProblem<'a> {
    rois: &'a [RoiMeas],
    optics: Optics,
    camera: &'a Camera,
    lens_correction: bool,
    d_init_mm: f64,
    principal_px: [f64; 2],
}

/// Frequency scale for the cost (cycles/px): typical measurement error.
const SIGMA_K: f64 = 1e-4;

impl FitProblem<'_> {
    fn pose(&self, p: &[f64]) -> Pose {
        Pose {
            target_mm: [0.0, 0.0],
            distance_mm: self.d_init_mm * (1.0 + p[0]),
            yaw_deg: p[1].to_degrees(),
            pitch_deg: p[2].to_degrees(),
            roll_deg: p[3].to_degrees(),
        }
    }

    fn model(&self, pose: Pose) -> PinholeModel {
        let v = if self.lens_correction {
            self.camera.image_distance_mm(pose.distance_mm)
        } else {
            self.camera.focal_length_mm
        };
        PinholeModel {
            pose,
            focal_px: self.optics.focal_px(v),
            principal_px: self.principal_px,
            distortion: self.camera.distortion,
        }
    }

    fn residuals(&self, pose: Pose) -> Option<Vec<([f64; 2], [f64; 2])>> {
        let m = self.model(pose);
        self.rois
            .iter()
            .map(|r| {
                let (kx, ky) = m.moire_vectors(r.pixel, &self.optics)?;
                Some((
                    [kx[0] - r.k_x[0], kx[1] - r.k_x[1]],
                    [ky[0] - r.k_y[0], ky[1] - r.k_y[1]],
                ))
            })
            .collect()
    }
}

impl CostFunction for FitProblem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        if !(p[0] > -0.9 && p[1].abs() < 1.4 && p[2].abs() < 1.4) {
            return Ok(1e30);
        }
        let Some(res) = self.residuals(self.pose(p)) else {
            return Ok(1e30);
        };
        let s: f64 = res
            .iter()
            .map(|(a, b)| a[0] * a[0] + a[1] * a[1] + b[0] * b[0] + b[1] * b[1])
            .sum();
        Ok(if s.is_finite() {
            s / (SIGMA_K * SIGMA_K)
        } else {
            1e30
        })
    }
}

fn nelder_mead(
    problem: FitProblem<'_>,
    start: Vec<f64>,
    steps: [f64; 4],
) -> Result<(Vec<f64>, u64, FitProblem<'_>), EstimateError> {
    let mut simplex = vec![start.clone()];
    for (i, s) in steps.iter().enumerate() {
        let mut p = start.clone();
        p[i] += s;
        simplex.push(p);
    }
    let err = |e: argmin::core::Error| EstimateError::Solver {
        stage: "full model",
        message: e.to_string(),
    };
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-12)
        .map_err(err)?;
    let res = Executor::new(problem, solver)
        .configure(|s| s.max_iters(3000))
        .run()
        .map_err(err)?;
    let iters = res.state().get_iter();
    let best = res
        .state()
        .get_best_param()
        .cloned()
        .ok_or(EstimateError::Solver {
            stage: "full model",
            message: "no solution".into(),
        })?;
    let problem = res.problem.problem.ok_or(EstimateError::Solver {
        stage: "full model",
        message: "problem lost".into(),
    })?;
    Ok((best, iters, problem))
}

/// Measures the ROI grid around the initial pose's predictions and fits distance, yaw, pitch
/// and roll. ROIs whose peaks are too weak are skipped; at least 3 must remain.
///
/// # Errors
/// [`EstimateError::NoMoire`] if fewer than 3 ROIs have a usable moiré,
/// [`EstimateError::Solver`] / [`EstimateError::NonFinite`] if the fit fails.
pub fn fit(
    image: &RgbImage,
    camera: &Camera,
    optics: &Optics,
    options: &EstimateOptions,
    channel: Channel,
    init: Pose,
) -> Result<(Pose, FullReport), EstimateError> {
    let (w, h) = image.dimensions();
    let principal_px = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
    let short = w.min(h) as f64;
    let extent = options.full_extent_frac * short;
    let n = options.full_grid;
    let centre_side = w.min(h) / 3;
    let band_hi = options.max_thumbnail_frac * optics.cfa_frequency();
    let problem0 = FitProblem {
        rois: &[],
        optics: *optics,
        camera,
        lens_correction: options.lens_correction,
        d_init_mm: init.distance_mm,
        principal_px,
    };
    let model0 = problem0.model(init);
    let mut rois = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let px = [
                principal_px[0] + extent * (i as f64 / (n - 1) as f64 - 0.5),
                principal_px[1] + extent * (j as f64 / (n - 1) as f64 - 0.5),
            ];
            let Some((kx, ky)) = model0.moire_vectors(px, optics) else {
                continue;
            };
            let side =
                roi_side_px(kx, options, centre_side).min(roi_side_px(ky, options, centre_side));
            let Some(rect) = Rect::centred_clipped(px[0], px[1], side, w, h) else {
                continue;
            };
            let c = rect.centre();
            let region = format!("full ROI {i},{j}");
            let (Ok(mx), Ok(my)) = (
                measure_local(image, rect, channel, options, kx, band_hi, &region),
                measure_local(image, rect, channel, options, ky, band_hi, &region),
            ) else {
                continue;
            };
            rois.push(RoiMeas {
                pixel: c,
                k_x: mx.k,
                k_y: my.k,
                snr: mx.snr.min(my.snr),
            });
        }
    }
    if rois.len() < 3 {
        return Err(EstimateError::NoMoire {
            region: "full-model ROI grid".into(),
            best_snr: 0.0,
            min_snr: options.min_snr,
        });
    }
    let problem = FitProblem {
        rois: &rois,
        ..problem0
    };
    let start = vec![
        0.0,
        init.yaw_deg.to_radians(),
        init.pitch_deg.to_radians(),
        init.roll_deg.to_radians(),
    ];
    let (p1, it1, problem) = nelder_mead(problem, start, [0.01, 0.03, 0.03, 0.01])?;
    // Restart from the best vertex with a small simplex: Nelder–Mead can stall on a degenerate
    // simplex; a restart is the standard cure.
    let (p2, it2, problem) = nelder_mead(problem, p1, [1e-4, 1e-3, 1e-3, 1e-4])?;
    let pose = problem.pose(&p2);
    for v in [
        pose.distance_mm,
        pose.yaw_deg,
        pose.pitch_deg,
        pose.roll_deg,
    ] {
        crate::errors::finite(v, "full-model fit")?;
    }
    let res = problem
        .residuals(pose)
        .ok_or(EstimateError::NonFinite("full-model residuals"))?;
    let mut sq = 0.0;
    let mut reports = Vec::new();
    for (r, (a, b)) in rois.iter().zip(&res) {
        sq += a[0] * a[0] + a[1] * a[1] + b[0] * b[0] + b[1] * b[1];
        reports.push(FullRoiReport {
            pixel: r.pixel,
            k_x: r.k_x,
            k_y: r.k_y,
            residual_x: *a,
            residual_y: *b,
            snr: r.snr,
        });
    }
    let rms = (sq / (4 * rois.len()) as f64).sqrt();
    let report = FullReport {
        rois: reports,
        residual_rms_cyc_per_px: rms,
        distance_mm: pose.distance_mm,
        yaw_deg: pose.yaw_deg,
        pitch_deg: pose.pitch_deg,
        roll_deg: pose.roll_deg,
        iterations: it1 + it2,
    };
    Ok((pose, report))
}
