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
use crate::lattice::Feature;
use crate::{EstimateOptions, measure_features, roi_side_px};

/// One ROI's measurement: the labelled raster features found there.
#[derive(Debug, Clone)]
struct RoiMeas {
    pixel: [f64; 2],
    features: Vec<Feature>,
    snr: f64,
    /// Weight of this ROI's features (the centre part counts as many ROIs).
    weight: f64,
}

/// Per-feature residual vectors of one ROI, with their weights.
type Residuals = Vec<([f64; 2], f64)>;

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

    /// Per ROI, the residual (model − measured) of each feature's signed alias, weighted by
    /// `w = ln SNR` (returned alongside).
    fn residuals(&self, pose: Pose) -> Option<Vec<Residuals>> {
        let m = self.model(pose);
        self.rois
            .iter()
            .map(|r| {
                let (fx, fy) = m.raster_frequencies(r.pixel, self.optics.screen_pitch_mm)?;
                Some(
                    r.features
                        .iter()
                        .map(|f| {
                            let p = f.predict(fx, fy);
                            (
                                [p[0] - f.k[0], p[1] - f.k[1]],
                                r.weight * f.snr.max(1.0).ln(),
                            )
                        })
                        .collect(),
                )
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
            .flatten()
            .map(|(a, w)| w * (a[0] * a[0] + a[1] * a[1]))
            .sum();
        Ok(if s.is_finite() {
            s / (SIGMA_K * SIGMA_K)
        } else {
            1e30
        })
    }
}

fn nelder_mead<P: CostFunction<Param = Vec<f64>, Output = f64>>(
    problem: P,
    start: Vec<f64>,
    steps: [f64; 4],
) -> Result<(Vec<f64>, u64, P), EstimateError> {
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
    track: &[Feature],
    init: Pose,
) -> Result<(Pose, FullReport), EstimateError> {
    let (w, h) = image.dimensions();
    let principal_px = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
    let short = w.min(h) as f64;
    let extent = options.full_extent_frac * short;
    let n = options.full_grid;
    let centre_side = w.min(h) / 3;
    let fc = optics.cfa_frequency();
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
            let Some((fx, fy)) = model0.raster_frequencies(px, optics.screen_pitch_mm) else {
                continue;
            };
            let side = track
                .iter()
                .map(|f| {
                    let (_, k) = crate::lattice::alias(fx, fy, f.n, f.m, fc);
                    roi_side_px(k, options, centre_side)
                })
                .min()
                .unwrap_or(centre_side);
            let Some(rect) = Rect::centred_clipped(px[0], px[1], side, w, h) else {
                continue;
            };
            let c = rect.centre();
            let Some((fx, fy)) = model0.raster_frequencies(c, optics.screen_pitch_mm) else {
                continue;
            };
            let region = format!("full ROI {i},{j}");
            let Ok(local) =
                measure_features(image, rect, channel, options, track, fx, fy, fc, &region)
            else {
                continue;
            };
            let snr = local.features.iter().map(|f| f.snr).fold(0.0, f64::max);
            rois.push(RoiMeas {
                pixel: c,
                features: local.features,
                snr,
                weight: 1.0,
            });
        }
    }
    // The centre part's own (refined) features: the best-measured point of all.
    rois.push(RoiMeas {
        pixel: principal_px,
        features: track.to_vec(),
        snr: track.iter().map(|f| f.snr).fold(0.0, f64::max),
        weight: 1.0,
    });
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
    // One pass of outlier rejection: a feature latched onto a wrong peak in an outer ROI
    // (residual > 5× the median and > 2·10⁻⁴ cycles/px) is dropped and the fit repeated.
    let res0 = problem
        .residuals(problem.pose(&p2))
        .ok_or(EstimateError::NonFinite("full-model residuals"))?;
    let mut norms: Vec<f64> = res0
        .iter()
        .flatten()
        .map(|(a, _)| a[0].hypot(a[1]))
        .collect();
    norms.sort_by(f64::total_cmp);
    let med = norms.get(norms.len() / 2).copied().unwrap_or(0.0);
    let cut = (5.0 * med).max(2e-4);
    let mut kept = rois.clone();
    let mut dropped = 0usize;
    for (r, rr) in kept.iter_mut().zip(&res0) {
        let before = r.features.len();
        let mut it = rr.iter();
        r.features
            .retain(|_| it.next().is_some_and(|(a, _)| a[0].hypot(a[1]) <= cut));
        dropped += before - r.features.len();
    }
    kept.retain(|r| !r.features.is_empty());
    let (p_optics, p_lc, p_d0, p_pp) = (
        problem.optics,
        problem.lens_correction,
        problem.d_init_mm,
        problem.principal_px,
    );
    let _ = problem;
    let (rois, p2, it2) = if dropped > 0 && kept.len() >= 3 {
        let problem2 = FitProblem {
            rois: &kept,
            optics: p_optics,
            camera,
            lens_correction: p_lc,
            d_init_mm: p_d0,
            principal_px: p_pp,
        };
        let (p3, it3, _) = nelder_mead(problem2, p2, [1e-4, 1e-3, 1e-3, 1e-4])?;
        (kept, p3, it2 + it3)
    } else {
        (rois, p2, it2)
    };
    let problem = FitProblem {
        rois: &rois,
        optics: p_optics,
        camera,
        lens_correction: p_lc,
        d_init_mm: p_d0,
        principal_px: p_pp,
    };
    let pose = problem.pose(&p2);
    finite_pose(&pose, "full-model fit")?;
    let res = problem
        .residuals(pose)
        .ok_or(EstimateError::NonFinite("full-model residuals"))?;
    let mut sq = 0.0;
    let mut count = 0usize;
    let mut reports = Vec::new();
    for (r, rr) in rois.iter().zip(&res) {
        for (a, _) in rr {
            sq += a[0] * a[0] + a[1] * a[1];
            count += 2;
        }
        let pick = |x: bool| {
            r.features
                .iter()
                .zip(rr)
                .find(|(f, _)| if x { f.m == 0 } else { f.n == 0 })
                .map_or(([f64::NAN; 2], [f64::NAN; 2]), |(f, (a, _))| (f.k, *a))
        };
        let (kx, ax) = pick(true);
        let (ky, ay) = pick(false);
        reports.push(FullRoiReport {
            pixel: r.pixel,
            k_x: kx,
            k_y: ky,
            residual_x: ax,
            residual_y: ay,
            snr: r.snr,
        });
    }
    let rms = (sq / count.max(1) as f64).sqrt();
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

/// Fit of distance, yaw, pitch and roll to the centre's projected raster `M = [f_pX f_pY]`
/// (4 numbers, 4 unknowns). `M` fixes the distance, the roll and the tilt's magnitude and
/// axis exactly; the sign of the tilt is not observable at the centre, so the fit starts from
/// (and stays on the side of) `init`, whose tilt comes from the multilateration.
///
/// # Errors
/// [`EstimateError::Solver`] if Nelder–Mead fails.
pub fn fit_centre(
    camera: &Camera,
    optics: &Optics,
    options: &EstimateOptions,
    principal_px: [f64; 2],
    fpx: [f64; 2],
    fpy: [f64; 2],
    init: Pose,
) -> Result<Pose, EstimateError> {
    struct Centre<'a> {
        base: FitProblem<'a>,
        fpx: [f64; 2],
        fpy: [f64; 2],
    }
    impl CostFunction for Centre<'_> {
        type Param = Vec<f64>;
        type Output = f64;
        fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
            if !(p[0] > -0.9 && p[1].abs() < 1.4 && p[2].abs() < 1.4) {
                return Ok(1e30);
            }
            let m = self.base.model(self.base.pose(p));
            let Some((fx, fy)) =
                m.raster_frequencies(self.base.principal_px, self.base.optics.screen_pitch_mm)
            else {
                return Ok(1e30);
            };
            let s = (fx[0] - self.fpx[0]).powi(2)
                + (fx[1] - self.fpx[1]).powi(2)
                + (fy[0] - self.fpy[0]).powi(2)
                + (fy[1] - self.fpy[1]).powi(2);
            Ok(if s.is_finite() {
                s / (SIGMA_K * SIGMA_K)
            } else {
                1e30
            })
        }
    }
    let problem = Centre {
        base: FitProblem {
            rois: &[],
            optics: *optics,
            camera,
            lens_correction: options.lens_correction,
            d_init_mm: init.distance_mm,
            principal_px,
        },
        fpx,
        fpy,
    };
    // Keep a tilt away from zero so that its direction (from `init`) is not lost.
    let (mut yaw, mut pitch) = (init.yaw_deg.to_radians(), init.pitch_deg.to_radians());
    let t = yaw.hypot(pitch);
    if t < 0.02 {
        let (c, s) = if t > 0.0 {
            (yaw / t, pitch / t)
        } else {
            (1.0, 0.0)
        };
        yaw = 0.02 * c;
        pitch = 0.02 * s;
    }
    let start = vec![0.0, yaw, pitch, init.roll_deg.to_radians()];
    let (p1, _, problem) = nelder_mead(problem, start, [0.005, 0.03, 0.03, 0.01])?;
    let (p2, _, problem) = nelder_mead(problem, p1, [1e-4, 3e-3, 3e-3, 1e-4])?;
    let pose = problem.base.pose(&p2);
    finite_pose(&pose, "centre fit")?;
    Ok(pose)
}

/// Every fitted pose parameter is finite, else [`EstimateError::NonFinite`] naming the fit.
fn finite_pose(pose: &Pose, what: &'static str) -> Result<(), EstimateError> {
    for v in [
        pose.distance_mm,
        pose.yaw_deg,
        pose.pitch_deg,
        pose.roll_deg,
    ] {
        crate::errors::finite(v, what)?;
    }
    Ok(())
}
