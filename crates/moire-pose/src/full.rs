//! Full-model mode: the local moiré vectors of a grid of ROIs, converted to local projected
//! raster frequencies `f_p = g − f_m` of both lattice directions, fitted by least squares with
//! the screen→image homography of a pinhole camera (distance, two tilts, roll; thin-lens image
//! distance and the camera's distortion included) using argmin's Nelder–Mead.
//!
//! Residuals are measured in moiré frequency (equivalently in `f_p`, since `g` is fixed).

use argmin::core::CostFunction;
use moire_model::{Camera, Pose};

use crate::diagnostics::{FullReport, FullRoiReport};
use crate::errors::EstimateError;
use crate::geometry::{Optics, PinholeModel};
use crate::image_ops::{Channel, Rect};
use crate::image_view::ImageView;
use crate::lattice::Feature;
use crate::options::EstimateOptions;
use crate::roi::{RoiSpectrum, roi_side_px};
use crate::simplex;
use crate::spectrum::Fft;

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

impl<'a> FitProblem<'a> {
    /// A problem with no ROIs yet, for `camera` on a `size` photo, parameterised around `init`.
    fn new(
        camera: &'a Camera,
        optics: &Optics,
        options: &EstimateOptions,
        size: (u32, u32),
        init: Pose,
    ) -> FitProblem<'a> {
        FitProblem {
            rois: &[],
            optics: *optics,
            camera,
            lens_correction: options.lens_correction,
            d_init_mm: init.distance_mm,
            principal_px: [(size.0 as f64 - 1.0) / 2.0, (size.1 as f64 - 1.0) / 2.0],
        }
    }

    /// Whether parameters `p` are inside the fit's domain (distance factor > 0.1, tilts
    /// < 1.4 rad): outside, the costs return a wall.
    fn in_bounds(p: &[f64]) -> bool {
        p[0] > -0.9 && p[1].abs() < 1.4 && p[2].abs() < 1.4
    }

    /// The same problem over `rois`.
    fn on<'b>(&self, rois: &'b [RoiMeas]) -> FitProblem<'b>
    where
        'a: 'b,
    {
        FitProblem { rois, ..*self }
    }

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
        let frame = m.frame();
        self.rois
            .iter()
            .map(|r| {
                let (fx, fy) =
                    m.raster_frequencies_in(&frame, r.pixel, self.optics.screen_pitch_mm)?;
                Some(r.features.iter().map(|f| residual(r, f, fx, fy)).collect())
            })
            .collect()
    }
}

/// Feature `f` of ROI `r`: its residual (model − measured signed alias) under the local
/// raster `(fx, fy)`, and its weight `ln SNR` (times the ROI's).
fn residual(r: &RoiMeas, f: &Feature, fx: [f64; 2], fy: [f64; 2]) -> ([f64; 2], f64) {
    let p = f.predict(fx, fy);
    (
        [p[0] - f.k[0], p[1] - f.k[1]],
        r.weight * f.snr.max(1.0).ln(),
    )
}

impl CostFunction for FitProblem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        if !FitProblem::in_bounds(p) {
            return Ok(1e30);
        }
        // `residuals` summed as it goes (the simplex evaluates this thousands of times per
        // fit; the same terms in the same order as summing its vectors, from `Iterator::sum`'s
        // −0).
        let m = self.model(self.pose(p));
        let frame = m.frame();
        let mut s = -0.0f64;
        for r in self.rois {
            let Some((fx, fy)) =
                m.raster_frequencies_in(&frame, r.pixel, self.optics.screen_pitch_mm)
            else {
                return Ok(1e30);
            };
            for f in &r.features {
                let (a, w) = residual(r, f, fx, fy);
                s += w * (a[0] * a[0] + a[1] * a[1]);
            }
        }
        Ok(if s.is_finite() {
            s / (SIGMA_K * SIGMA_K)
        } else {
            1e30
        })
    }
}

/// Where the fits' simplex stops: cost spread below 10⁻¹² (of costs in units of
/// [`SIGMA_K`]²), or collapsed to 10⁻¹³ in every parameter (relative distance and radians:
/// 4·10⁻¹¹ mm at 400 mm), or 3000 iterations.
const FIT_STOP: simplex::Stop = simplex::Stop {
    sd_tolerance: 1e-12,
    collapse_tolerance: 1e-13,
    max_iters: 3000,
};

/// Nelder–Mead from `start` with initial steps `steps`; returns the best parameters, the
/// iterations and the problem.
fn nelder_mead<P: CostFunction<Param = Vec<f64>, Output = f64>>(
    problem: P,
    start: Vec<f64>,
    steps: [f64; 4],
) -> Result<(Vec<f64>, u64, P), EstimateError> {
    let start: [f64; 4] = start.try_into().map_err(|_| EstimateError::Solver {
        stage: "full model",
        message: "four parameters expected".into(),
    })?;
    let mut scratch = start.to_vec();
    let mut failure = None;
    let m = simplex::minimise(
        |p| {
            scratch.copy_from_slice(p);
            match problem.cost(&scratch) {
                Ok(c) => c,
                Err(e) => {
                    failure.get_or_insert(e);
                    f64::INFINITY
                }
            }
        },
        start,
        steps,
        FIT_STOP,
    );
    if let Some(e) = failure {
        return Err(EstimateError::Solver {
            stage: "full model",
            message: e.to_string(),
        });
    }
    Ok((m.param.to_vec(), m.iterations, problem))
}

/// The fitted pose must pin its distance: `sigma_mm` (the fit's distance σ, NaN where its
/// covariance is singular) within `full_max_sigma_frac` of `distance_mm`.
///
/// # Errors
/// [`EstimateError::Unpinned`].
pub(crate) fn check_sigma(
    sigma_mm: f64,
    distance_mm: f64,
    options: &EstimateOptions,
) -> Result<(), EstimateError> {
    let limit_frac = options.full_max_sigma_frac;
    if sigma_mm.is_nan() || sigma_mm > limit_frac * distance_mm {
        return Err(EstimateError::Unpinned {
            sigma_mm,
            distance_mm,
            limit_frac,
        });
    }
    Ok(())
}

/// No start was given to fit (an internal error: every caller passes at least one).
pub(crate) fn no_start() -> EstimateError {
    EstimateError::Solver {
        stage: "full model",
        message: "no start to fit".into(),
    }
}

/// A fitted pose and its report.
pub type Fitted = (Pose, FullReport);

/// Pixels of the ROI grid's centres: `grid × grid` points around `principal_px` over the
/// central square of side `full_extent_frac` × the short side `short_px`.
fn grid_pixels(principal_px: [f64; 2], short_px: f64, options: &EstimateOptions) -> Vec<[f64; 2]> {
    let extent = options.full_extent_frac * short_px;
    let n = options.full_grid;
    let at = |k: usize| extent * (k as f64 / (n - 1) as f64 - 0.5);
    (0..n)
        .flat_map(|j| (0..n).map(move |i| [principal_px[0] + at(i), principal_px[1] + at(j)]))
        .collect()
}

/// The ROI around grid pixel `px` for the tracked features under `model`: enough cycles of
/// the coarsest predicted alias, clipped to the image.
fn grid_roi(
    model: &PinholeModel,
    px: [f64; 2],
    track: &[Feature],
    optics: &Optics,
    options: &EstimateOptions,
    size: (u32, u32),
) -> Option<Rect> {
    let (w, h) = size;
    let fc = optics.cfa_frequency();
    let centre_side = w.min(h) / 3;
    let (fx, fy) = model.raster_frequencies(px, optics.screen_pitch_mm)?;
    let side = track
        .iter()
        .map(|f| {
            let (_, k) = crate::lattice::alias(fx, fy, f.n, f.m, fc, optics.lattice);
            roi_side_px(k, options, centre_side)
        })
        .min()
        .unwrap_or(centre_side);
    Rect::centred_clipped(px[0], px[1], side, w, h)
}

/// The tracked features measured in one ROI's spectrum, predicted by `model` at the ROI's
/// centre; `None` where the model does not see the screen there or nothing is found.
fn roi_meas(
    spectrum: &RoiSpectrum,
    rect: Rect,
    model: &PinholeModel,
    track: &[Feature],
    optics: &Optics,
    options: &EstimateOptions,
) -> Option<RoiMeas> {
    let c = rect.centre();
    let (fx, fy) = model.raster_frequencies(c, optics.screen_pitch_mm)?;
    // Under tilt the moiré speeds up across the image: where a feature's predicted alias is
    // beyond the resolvable band (toward the colour Nyquist) its local peak is not measurable.
    let fc = optics.cfa_frequency();
    let band_hi = options.max_thumbnail_frac * fc;
    let labels: Vec<Feature> = track
        .iter()
        .filter(|f| {
            let (_, k) = crate::lattice::alias(fx, fy, f.n, f.m, fc, optics.lattice);
            k[0].hypot(k[1]) <= band_hi
        })
        .copied()
        .collect();
    if labels.is_empty() {
        return None;
    }
    // An ROI without a usable peak is skipped, so its error text is not kept.
    let local = spectrum
        .features(
            options,
            &labels,
            fx,
            fy,
            fc,
            optics.lattice,
            "full-model ROI",
        )
        .ok()?;
    // A peak measured outside the lattice's alias cell (nearer another lattice point than the
    // origin) is no alias of the label's lattice point: the raster's alias has crossed the
    // colour Nyquist there and the peak found is its mirror's neighbour (Quad Bayer, S2 × C6 at
    // 194 mm, roll −24°: such peaks, measured at 0.134–0.138 cycles/px against the Nyquist
    // 0.125, misfit the true pose by 1–3·10⁻² cycles/px across a third of the grid).
    let features: Vec<Feature> = local
        .features
        .into_iter()
        .filter(|f| optics.lattice.nearest(f.k, fc) == [0.0, 0.0])
        .collect();
    if features.is_empty() {
        return None;
    }
    let snr = features.iter().map(|f| f.snr).fold(0.0, f64::max);
    Some(RoiMeas {
        pixel: c,
        features,
        snr,
        weight: 1.0,
    })
}

/// The centre part's own (refined) features: the best-measured point of all, less those
/// blended there with a stronger raster's harmonic ([`crate::lattice::BlendTest::blends`]; the centre
/// part of a `size` photo is the region they were measured on).
fn centre_meas(
    principal_px: [f64; 2],
    track: &[Feature],
    optics: &Optics,
    options: &EstimateOptions,
    size: (u32, u32),
) -> RoiMeas {
    let features = match crate::lattice::solve_features(track, 1e-3) {
        Some((fpx, fpy)) => {
            let test = crate::lattice::BlendTest {
                fpx,
                fpy,
                fc: optics.cfa_frequency(),
                lattice: optics.lattice,
                side_px: crate::centre_part(size.0, size.1).width as f64,
                strengths: crate::lattice::fundamental_snrs(track),
                blend_bins: options.blend_bins,
                source_ratio: options.blend_source_ratio,
            };
            track.iter().filter(|f| !test.blends(f)).copied().collect()
        }
        None => track.to_vec(),
    };
    RoiMeas {
        pixel: principal_px,
        snr: features.iter().map(|f| f.snr).fold(0.0, f64::max),
        features,
        weight: 1.0,
    }
}

/// Measures the ROI grid around the initial pose's predictions and fits distance, yaw, pitch
/// and roll. ROIs whose peaks are too weak are skipped; at least 3 must remain.
///
/// # Errors
/// [`EstimateError::NoMoire`] if fewer than 3 ROIs have a usable moiré,
/// [`EstimateError::Solver`] / [`EstimateError::NonFinite`] if the fit fails.
// The photo, its FFT plans, the devices, the options, the channel, the labels and the start:
// each is an independent input of one fit.
#[allow(clippy::too_many_arguments)]
pub fn fit(
    image: ImageView<'_>,
    fft: &Fft,
    camera: &Camera,
    optics: &Optics,
    options: &EstimateOptions,
    channel: Channel,
    track: &[Feature],
    init: Pose,
) -> Result<Fitted, EstimateError> {
    screen(
        image,
        fft,
        camera,
        optics,
        options,
        channel,
        &[(track.to_vec(), init)],
    )
    .pop()
    .unwrap_or_else(|| Err(no_start()))
}

/// Fits each start (tracked features and initial pose, e.g. rival explanations of the centre's
/// peaks) on one shared set of ROI spectra, laid out for the first start: the image is
/// transformed once, however many starts are compared.
pub fn screen(
    image: ImageView<'_>,
    fft: &Fft,
    camera: &Camera,
    optics: &Optics,
    options: &EstimateOptions,
    channel: Channel,
    starts: &[(Vec<Feature>, Pose)],
) -> Vec<Result<Fitted, EstimateError>> {
    let (w, h) = image.dimensions();
    let Some((track0, init0)) = starts.first() else {
        return Vec::new();
    };
    let layout = FitProblem::new(camera, optics, options, (w, h), *init0);
    let model0 = layout.model(*init0);
    let spectra: Vec<(Rect, RoiSpectrum)> =
        grid_pixels(layout.principal_px, w.min(h) as f64, options)
            .into_iter()
            .filter_map(|px| {
                let rect = grid_roi(&model0, px, track0, optics, options, (w, h))?;
                Some((
                    rect,
                    RoiSpectrum::measure(image, fft, rect, channel, options),
                ))
            })
            .collect();
    starts
        .iter()
        .map(|(track, init)| {
            let problem0 = FitProblem::new(camera, optics, options, (w, h), *init);
            let model = problem0.model(*init);
            let mut rois: Vec<RoiMeas> = spectra
                .iter()
                .filter_map(|(rect, sp)| roi_meas(sp, *rect, &model, track, optics, options))
                .collect();
            rois.push(centre_meas(
                problem0.principal_px,
                track,
                optics,
                options,
                (w, h),
            ));
            fit_measured(rois, problem0, *init, options, options.full_outlier_passes)
        })
        .collect()
}

/// Nelder–Mead fit of distance, yaw, pitch and roll to measured ROIs (`template` gives the
/// camera, optics and parameterisation), at most `passes` passes of outlier rejection each
/// followed by a refit, and the report.
fn fit_measured(
    rois: Vec<RoiMeas>,
    template: FitProblem<'_>,
    init: Pose,
    options: &EstimateOptions,
    passes: usize,
) -> Result<Fitted, EstimateError> {
    if rois.len() < 3 {
        return Err(EstimateError::NoMoire {
            region: "full-model ROI grid".into(),
            best_snr: 0.0,
            min_snr: options.min_snr,
        });
    }
    let problem = template.on(&rois);
    let start = vec![
        0.0,
        init.yaw_deg.to_radians(),
        init.pitch_deg.to_radians(),
        init.roll_deg.to_radians(),
    ];
    let (p1, it1, problem) = nelder_mead(problem, start, [0.01, 0.03, 0.03, 0.01])?;
    // Restart from the best vertex with a small simplex: Nelder–Mead can stall on a degenerate
    // simplex; a restart is the standard cure.
    let (p2, it2, _) = nelder_mead(problem, p1, [1e-4, 1e-3, 1e-3, 1e-4])?;
    // Outlier rejection, then the fit is repeated, until a pass drops nothing (at most
    // `passes`): ROIs off a small screen see only its edge's leakage, latch onto wrong peaks
    // by 1–6·10⁻² cycles/px and pull the first fit so far that the ROIs on the screen misfit
    // by 3–7·10⁻³, and one pass's cut (5× that median) keeps the milder outliers (S1 × C5 at
    // 598 mm: 6.6·10⁻³ RMS after one pass, 5·10⁻⁵ once the passes stop dropping).
    let (mut rois, mut p2, mut it2) = (rois, p2, it2);
    for _ in 0..passes {
        let problem = template.on(&rois);
        let res = problem
            .residuals(problem.pose(&p2))
            .ok_or(EstimateError::NonFinite("full-model residuals"))?;
        let Some(kept) = reject_outliers(&rois, &res) else {
            break;
        };
        let (p3, it3, _) = nelder_mead(template.on(&kept), p2, [1e-4, 1e-3, 1e-3, 1e-4])?;
        (rois, p2, it2) = (kept, p3, it2 + it3);
    }
    let problem = template.on(&rois);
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
                .find(|(f, _)| f.pure(x))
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
    let sigma = covariance_sigma(&problem, &p2);
    let report = FullReport {
        rois: reports,
        residual_rms_cyc_per_px: rms,
        distance_mm: pose.distance_mm,
        yaw_deg: pose.yaw_deg,
        pitch_deg: pose.pitch_deg,
        roll_deg: pose.roll_deg,
        iterations: it1 + it2,
        features: count / 2,
        sigma,
        screened: Vec::new(),
    };
    Ok((pose, report))
}

/// One pass of outlier rejection over the residuals `res` of `rois` at the current fit: the
/// ROIs with their outlying features removed, or `None` when nothing is dropped or fewer than
/// 3 ROIs would remain. A tracked label whose residuals are large in most ROIs (median > 5× the
/// best label's and > 3·10⁻⁴ cycles/px: a harmonic whose peak is biased by a neighbouring alias)
/// is dropped everywhere; then a feature latched onto a wrong peak in one ROI (residual > 5×
/// the median of the remaining ones and > 2·10⁻⁴ cycles/px) is dropped there.
fn reject_outliers(rois: &[RoiMeas], res: &[Residuals]) -> Option<Vec<RoiMeas>> {
    let norm = |a: &[f64; 2]| a[0].hypot(a[1]);
    let mut by_label: Vec<((i32, i32), Vec<f64>)> = Vec::new();
    for (r, rr) in rois.iter().zip(res) {
        for (f, (a, _)) in r.features.iter().zip(rr) {
            match by_label.iter_mut().find(|(l, _)| *l == (f.n, f.m)) {
                Some((_, v)) => v.push(norm(a)),
                None => by_label.push(((f.n, f.m), vec![norm(a)])),
            }
        }
    }
    let label_median: Vec<((i32, i32), f64)> = by_label
        .into_iter()
        .map(|(l, mut v)| {
            v.sort_by(f64::total_cmp);
            (l, v[v.len() / 2])
        })
        .collect();
    let best_label = label_median
        .iter()
        .map(|x| x.1)
        .fold(f64::INFINITY, f64::min);
    let bad_label = |n: i32, m: i32| {
        label_median
            .iter()
            .any(|&(l, med)| l == (n, m) && med > (5.0 * best_label).max(3e-4))
    };
    let mut norms: Vec<f64> = rois
        .iter()
        .zip(res)
        .flat_map(|(r, rr)| {
            r.features
                .iter()
                .zip(rr)
                .filter(|(f, _)| !bad_label(f.n, f.m))
                .map(|(_, (a, _))| norm(a))
        })
        .collect();
    norms.sort_by(f64::total_cmp);
    let med = norms.get(norms.len() / 2).copied().unwrap_or(0.0);
    let cut = (5.0 * med).max(2e-4);
    let mut kept = rois.to_vec();
    let mut dropped = 0usize;
    for (r, rr) in kept.iter_mut().zip(res) {
        let before = r.features.len();
        let mut it = rr.iter();
        r.features.retain(|f| {
            it.next()
                .is_some_and(|(a, _)| norm(a) <= cut && !bad_label(f.n, f.m))
        });
        dropped += before - r.features.len();
    }
    kept.retain(|r| !r.features.is_empty());
    (dropped > 0 && kept.len() >= 3).then_some(kept)
}

/// The full model fitted from `init` to features measured at a few image pixels (the paper
/// mode's POIs) and the centre part's `track`, and its RMS residual (cycles/px): a consistency
/// check of a reading, without the full mode's ROI grid. `None` where the fit fails.
pub fn refit(
    camera: &Camera,
    optics: &Optics,
    options: &EstimateOptions,
    size: (u32, u32),
    init: Pose,
    track: &[Feature],
    measured: &[([f64; 2], Vec<Feature>)],
) -> Option<(Pose, f64)> {
    let problem0 = FitProblem::new(camera, optics, options, size, init);
    let mut rois: Vec<RoiMeas> = measured
        .iter()
        .map(|(pixel, features)| RoiMeas {
            pixel: *pixel,
            features: features.clone(),
            snr: features.iter().map(|f| f.snr).fold(0.0, f64::max),
            weight: 1.0,
        })
        .collect();
    rois.push(centre_meas(
        problem0.principal_px,
        track,
        optics,
        options,
        size,
    ));
    // One pass: with a handful of POIs a wrong reading could shed the points that misfit it
    // over repeated passes (more passes here are not measured).
    fit_measured(rois, problem0, init, options, 1)
        .ok()
        .map(|f| (f.0, f.1.residual_rms_cyc_per_px))
}

/// Standard errors of `[distance (mm), yaw, pitch, roll (degrees)]` at the optimum `p` of
/// `problem`: the Jacobian of the weighted residual vector by central differences, and
/// `cov = s²·(JᵀJ)⁻¹` with `s² = Σ r²/(N − 4)`. `NaN` where the fit has no redundancy or the
/// normal matrix is singular.
fn covariance_sigma(problem: &FitProblem<'_>, p: &[f64]) -> [f64; 4] {
    let stacked = |q: &[f64]| -> Option<Vec<f64>> {
        let res = problem.residuals(problem.pose(q))?;
        Some(
            res.iter()
                .flatten()
                .flat_map(|(a, w)| {
                    let sw = w.max(0.0).sqrt();
                    [a[0] * sw, a[1] * sw]
                })
                .collect(),
        )
    };
    let nan = [f64::NAN; 4];
    let Some(r0) = stacked(p) else {
        return nan;
    };
    let n = r0.len();
    if n <= 4 {
        return nan;
    }
    // Steps: 1e-6 of the distance, 1e-6 rad (the residuals are smooth in both).
    let mut jac = nalgebra::DMatrix::<f64>::zeros(n, 4);
    for i in 0..4 {
        let h = 1e-6;
        let (mut qp, mut qm) = (p.to_vec(), p.to_vec());
        qp[i] += h;
        qm[i] -= h;
        let (Some(rp), Some(rm)) = (stacked(&qp), stacked(&qm)) else {
            return nan;
        };
        if rp.len() != n || rm.len() != n {
            return nan;
        }
        for j in 0..n {
            jac[(j, i)] = (rp[j] - rm[j]) / (2.0 * h);
        }
    }
    let s2 = r0.iter().map(|v| v * v).sum::<f64>() / (n - 4) as f64;
    let Some(inv) = (jac.transpose() * &jac).try_inverse() else {
        return nan;
    };
    let sd = |i: usize| (s2 * inv[(i, i)]).max(0.0).sqrt();
    [
        problem.d_init_mm * sd(0),
        sd(1).to_degrees(),
        sd(2).to_degrees(),
        sd(3).to_degrees(),
    ]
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
            if !FitProblem::in_bounds(p) {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The σ gate at its default: the largest σ of an accurate full-mode answer on the
    /// 28-pair range run (0.088 % of the distance) passes; wrong poses' 0.102 % and 0.39 % do
    /// not, nor a fit whose covariance is singular.
    #[test]
    fn a_fit_that_does_not_pin_its_distance_is_refused() {
        let options = EstimateOptions::default();
        assert_eq!(check_sigma(0.000_88 * 300.0, 300.0, &options), Ok(()));
        for frac in [0.001_02, 0.003_9] {
            assert!(matches!(
                check_sigma(frac * 300.0, 300.0, &options),
                Err(EstimateError::Unpinned { .. })
            ));
        }
        assert!(check_sigma(f64::NAN, 300.0, &options).is_err());
    }
}
