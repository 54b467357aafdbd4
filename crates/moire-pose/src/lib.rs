//! # moire-pose
//!
//! The MoiréPose estimator (MobiCom 2022, `shared/paper/moirepose.md` §5–§7): the camera's
//! 6-DoF pose relative to the screen's virtual origin from the moiré that the camera's colour
//! filter array (CFA) makes with the projected screen raster.
//!
//! Pipeline ([`estimate`]), each step its own function:
//! 1. [`image_ops::centre_part`] (§5.1) and the analysis channel ([`image_ops::Channel`]; the
//!    moiré is chromatic, so the default picks the chroma signal with the strongest peak), with
//!    the paper's optional enhancement [`image_ops::enhance_paper`].
//! 2. [`spectrum`]: Hann-windowed FFT, adaptive binarisation into impulse clusters, sub-bin
//!    refinement on the continuous DTFT ([`spectrum::refine_peak`]).
//! 3. The two clusters `C_v` (X raster, vertical splines) and `C_h` (Y raster, horizontal
//!    splines); the Eq. 14 ambiguity and the X/Y identity resolved by a working-range rule
//!    ([`BranchRule`]) and the measured B-vs-R colour phase ([`geometry::expected_phases_deg`]).
//! 4. POIs `I_U I_D I_L I_R` on the centre part's boundary with their ROIs; distances by Eq. 9
//!    (vector form, thin-lens corrected); multilateration Eq. 10 ([`geometry::multilaterate`]).
//! 5. Roll (Eq. 12, closed form), `u` by Rodrigues (Eq. 13), `v = w × u`.
//! 6. Thumbnail range extension (§6.3, [`thumbnail`]).
//! 7. Optional full-model fit of distance, tilts and roll to local moiré vectors ([`full`]).
//!
//! Conventions: screen frame origin at the active-area centre, X right, Y up, Z toward the
//! viewer, mm; camera frame OpenCV; `(u, v, w) = (x_cv, −y_cv, −z_cv)` in screen axes; image
//! pixel centres at integer `(col, row)`, row down; the photo is assumed to be the full frame or a
//! centred crop (principal point at the image centre). Roll sign as `moire_model::Pose`: positive
//! roll turns `u` toward `v`; for such a roll the raster appears rotated by `−roll` on the
//! displayed image (see [`geometry`]).
//!
//! Confidence (heuristic, in [0, 1]): product of an SNR term `clamp(log10(SNR_min/min_snr)/2, 0,
//! 1)`, a consistency term `exp(−(r/(0.01·d))²)` with `r` the multilateration residual, and a
//! colour term (1 if the colour phase agrees with the chosen branch, 0.7 if inconclusive, 0.4 if
//! it disagrees); in full mode also `exp(−(rms/0.002)²)` of the frequency residual.
#![deny(missing_docs)]

pub mod diagnostics;
pub mod errors;
pub mod full;
pub mod geometry;
pub mod image_ops;
pub mod image_view;
pub mod lattice;
pub mod simplex;
pub mod spectrum;
pub mod thumbnail;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod testutil;

use moire_model::{Axes, Camera, Screen};
use serde::Serialize;

pub use diagnostics::Diagnostics;
pub use errors::EstimateError;
pub use image_ops::{Channel, Rect, centre_part, decode_photo};
pub use image_view::ImageView;

use diagnostics::{BranchCandidate, BranchReport, ColourPhaseReport, PeakReport, PoiReport};
use errors::finite;
use geometry::{Optics, Side};
use image_ops::Plane;
use spectrum::{Cluster, Prepared};

/// Which estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The paper's method: four POI distances, multilateration, roll from the centre.
    #[default]
    Paper,
    /// The paper's method as initial value, then a least-squares fit of distance, two tilts and
    /// roll to the local moiré vectors of a grid of ROIs (a screen→image homography).
    Full,
}

/// How to resolve the near/far ambiguity of Eq. 14 (and which cluster is which raster).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BranchRule {
    /// Assume `d < d_c` (the paper's choice, §9).
    #[default]
    Near,
    /// Assume `d > d_c`.
    Far,
    /// Take the hypothesis whose distance lies in `[min_mm, max_mm]`.
    RangeMm {
        /// Lower end of the working range, mm.
        min_mm: f64,
        /// Upper end, mm.
        max_mm: f64,
    },
    /// Decide by the B-vs-R colour phase of the X-raster moiré; falls back to `Near` when the
    /// phase is inconclusive (symmetric layout, or measurement matching no hypothesis).
    ColourPhase,
}

impl BranchRule {
    /// Whether the rule admits candidate `c` (the colour-phase rule admits all).
    fn allows(&self, c: &BranchCandidate) -> bool {
        match *self {
            BranchRule::Near => c.side == Side::Near,
            BranchRule::Far => c.side == Side::Far,
            BranchRule::RangeMm { min_mm, max_mm } => {
                c.distance_mm >= min_mm && c.distance_mm <= max_mm
            }
            BranchRule::ColourPhase => true,
        }
    }
}

/// Options of [`estimate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EstimateOptions {
    /// Estimator.
    pub mode: Mode,
    /// Thumbnail range extension (§6.3) for moiré above `max_direct_frac · f_c`. When off,
    /// such moiré is [`EstimateError::OutOfBand`].
    pub thumbnail: bool,
    /// Thin-lens correction: the image distance `v = f·d/(d − f)` of a phone focused on the
    /// screen instead of the paper's `f`.
    pub lens_correction: bool,
    /// Sub-bin frequency refinement (off: FFT grid with parabolic interpolation).
    pub subbin: bool,
    /// Convert each POI's depth (what Eq. 8 measures) to the length of its ray,
    /// `Z·√(1 + ρ²/f_px²)`, before Eq. 10 (the paper uses the depth; at its POI spacing that
    /// biases the distance by ≈ 1.3 %).
    pub ray_correction: bool,
    /// Analysis channel ([`Channel::Auto`]: strongest peak among the candidates).
    pub channel: Channel,
    /// Apply the paper's enhancement chain (§5.1) before the FFT.
    pub enhance: bool,
    /// Near/far rule.
    pub branch: BranchRule,
    /// Use the colour phase to tell the X-raster cluster from the Y-raster one when it is
    /// conclusive (otherwise: the hypothesis with the smallest roll).
    pub colour_identification: bool,
    /// Minimum peak-to-background power ratio of a moiré peak.
    pub min_snr: f64,
    /// Cycles of moiré an ROI should span (ROI side = cycles / f, clamped).
    pub roi_cycles: f64,
    /// Smallest ROI side, px (clamped to the centre part's side).
    pub roi_min_side_px: u32,
    /// Fewest moiré cycles across the centre part (sets the band's low edge).
    pub min_cycles: f64,
    /// Upper band edge for direct measurement, fraction of `f_c` (paper: 0.15 cycles/px for
    /// Bayer = 0.3·f_c).
    pub max_direct_frac: f64,
    /// Upper band edge with the thumbnail method, fraction of `f_c` (must stay below the
    /// colour lattice's Nyquist 0.5·f_c).
    pub max_thumbnail_frac: f64,
    /// Full mode: ROIs per side of the grid.
    pub full_grid: usize,
    /// Full mode: side of the ROI grid as a fraction of the image's short side.
    pub full_extent_frac: f64,
    /// Largest accepted RMS residual of the pose fitted to the moiré field, cycles/px: the
    /// full mode's ROI grid, the paper mode's centre + four POIs. A larger misfit means the
    /// peaks are not one raster under one pose (typically a fundamental beyond the band,
    /// leaving only harmonics): an [`EstimateError::Inconsistent`] instead of a pose. Good
    /// fits on simulator photos stay below 10⁻³; misread ones are above 10⁻². The paper mode
    /// also consults its POIs on the rival readings of the centre where the chosen one fits
    /// worse than this.
    pub max_residual_cyc_per_px: f64,
}

impl Default for EstimateOptions {
    fn default() -> Self {
        EstimateOptions {
            mode: Mode::Paper,
            thumbnail: true,
            lens_correction: true,
            subbin: true,
            ray_correction: true,
            channel: Channel::Auto,
            enhance: false,
            branch: BranchRule::Near,
            colour_identification: true,
            min_snr: 40.0,
            roi_cycles: 16.0,
            roi_min_side_px: 128,
            min_cycles: 6.0,
            max_direct_frac: 0.3,
            max_thumbnail_frac: 0.49,
            full_grid: 5,
            full_extent_frac: 0.6,
            max_residual_cyc_per_px: 3e-3,
        }
    }
}

impl EstimateOptions {
    /// The paper as printed: pinhole of focal length `f`, POI depths used as distances,
    /// enhancement on, grid-bin frequencies.
    pub fn paper_literal() -> Self {
        EstimateOptions {
            lens_correction: false,
            ray_correction: false,
            enhance: true,
            subbin: false,
            ..Default::default()
        }
    }

    fn validate(&self) -> Result<(), EstimateError> {
        let bad = |option: &'static str, message: &str| {
            Err(EstimateError::InvalidOption {
                option,
                message: message.into(),
            })
        };
        if !(self.min_snr.is_finite() && self.min_snr > 1.0) {
            return bad("min_snr", "must be a finite ratio > 1");
        }
        if !(self.roi_cycles.is_finite() && self.roi_cycles >= 2.0) {
            return bad("roi_cycles", "must be ≥ 2");
        }
        if !(self.min_cycles.is_finite() && self.min_cycles >= 1.0) {
            return bad("min_cycles", "must be ≥ 1");
        }
        if !(self.max_direct_frac > 0.0
            && self.max_direct_frac <= self.max_thumbnail_frac
            && self.max_thumbnail_frac < 0.5)
        {
            return bad(
                "max_direct_frac",
                "need 0 < max_direct_frac ≤ max_thumbnail_frac < 0.5",
            );
        }
        if self.full_grid < 2 || !(self.full_extent_frac > 0.0 && self.full_extent_frac <= 1.0) {
            return bad(
                "full_grid",
                "need full_grid ≥ 2 and 0 < full_extent_frac ≤ 1",
            );
        }
        if self.max_residual_cyc_per_px.is_nan() || self.max_residual_cyc_per_px <= 0.0 {
            return bad("max_residual_cyc_per_px", "must be > 0");
        }
        if let BranchRule::RangeMm { min_mm, max_mm } = self.branch
            && !(min_mm.is_finite() && max_mm.is_finite() && min_mm < max_mm)
        {
            return bad("branch", "range needs finite min_mm < max_mm");
        }
        Ok(())
    }
}

/// The estimated pose and how it was obtained.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseEstimate {
    /// Camera optical centre relative to the virtual origin, screen axes, mm.
    pub position_mm: [f64; 3],
    /// Camera axes `u, v, w` in screen axes.
    pub axes: Axes,
    /// Distance from the optical centre to the virtual origin, mm.
    pub distance_mm: f64,
    /// Roll about the optical axis (moire_model::Pose convention), degrees.
    pub roll_deg: f64,
    /// Yaw of the optical axis (moire_model::Pose convention), degrees.
    pub yaw_deg: f64,
    /// Pitch of the optical axis (moire_model::Pose convention), degrees.
    pub pitch_deg: f64,
    /// Standard error of `distance_mm`, mm. Full mode: the least-squares error of the fit
    /// (residual scatter through the Jacobian). Paper mode: the centre's Cramér–Rao-style
    /// floor combined with half the disagreement between the centre's distance and the
    /// multilateration's, the paper pipeline's only internal check of its own model error.
    pub sigma_distance_mm: f64,
    /// Estimator used.
    pub mode: Mode,
    /// What was measured and decided.
    pub diagnostics: Diagnostics,
}

/// Smallest accepted short side of the photo, px (centre part ≥ 64 px).
pub const MIN_IMAGE_SIDE_PX: u32 = 192;

/// Estimates the camera pose from a photo of the screen: [`Estimator::new`] then
/// [`Estimator::estimate`] (a caller estimating many photos of the same devices keeps the
/// [`Estimator`], which keeps its FFT plans).
///
/// # Errors
/// As [`Estimator::new`] and [`Estimator::estimate`].
pub fn estimate<'a>(
    image: impl Into<ImageView<'a>>,
    camera: &Camera,
    screen: &Screen,
    options: &EstimateOptions,
) -> Result<PoseEstimate, EstimateError> {
    Estimator::new(camera, screen, options)?.estimate(&image.into())
}

/// The estimator for one camera, screen and option set, built once and used for any number of
/// photos: it keeps the FFT plans of the region sizes it has seen.
pub struct Estimator {
    camera: Camera,
    screen: Screen,
    options: EstimateOptions,
    fft: spectrum::Fft,
}

impl Estimator {
    /// Validates the devices and options.
    ///
    /// # Errors
    /// [`EstimateError::InvalidDevice`], [`EstimateError::UnsupportedDevice`] (PenTile screens),
    /// [`EstimateError::InvalidOption`].
    pub fn new(
        camera: &Camera,
        screen: &Screen,
        options: &EstimateOptions,
    ) -> Result<Estimator, EstimateError> {
        options.validate()?;
        camera
            .validate()
            .map_err(|(field, message)| EstimateError::InvalidDevice {
                device: "camera",
                field,
                message,
            })?;
        screen
            .validate()
            .map_err(|(field, message)| EstimateError::InvalidDevice {
                device: "screen",
                field,
                message,
            })?;
        if screen.layout == moire_model::SubpixelLayout::Pentile {
            // Its R and B emitters form a checkerboard: the chroma raster is the diagonal lattice
            // of pitch √2·T at 45°, which the stripe model would read as another distance and
            // roll.
            return Err(EstimateError::UnsupportedDevice {
                device: "screen",
                field: "layout",
                message: "PenTile is not modelled (stripe and LED-cluster rasters are)".into(),
            });
        }
        Ok(Estimator {
            camera: camera.clone(),
            screen: screen.clone(),
            options: *options,
            fft: spectrum::Fft::default(),
        })
    }

    /// Estimates the camera pose from a photo of the screen, reading only the centre part and
    /// the ROIs of `image`.
    ///
    /// # Errors
    /// [`EstimateError::ImageTooSmall`], [`EstimateError::NoMoire`],
    /// [`EstimateError::OutOfBand`], [`EstimateError::Inconsistent`],
    /// [`EstimateError::NonFinite`], [`EstimateError::Solver`].
    pub fn estimate(&self, image: &ImageView<'_>) -> Result<PoseEstimate, EstimateError> {
        run(*image, &self.camera, &self.screen, &self.options, &self.fft)
    }
}

/// The pipeline of [`Estimator::estimate`] on validated devices and options.
fn run(
    image: ImageView<'_>,
    camera: &Camera,
    screen: &Screen,
    options: &EstimateOptions,
    fft: &spectrum::Fft,
) -> Result<PoseEstimate, EstimateError> {
    let (w, h) = image.dimensions();
    if w.min(h) < MIN_IMAGE_SIDE_PX {
        return Err(EstimateError::ImageTooSmall {
            width_px: w,
            height_px: h,
            min_side_px: MIN_IMAGE_SIDE_PX,
        });
    }
    let optics = Optics::new(camera, screen);
    let fc = optics.cfa_frequency();
    let centre = centre_part(w, h);
    let principal = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
    let mut notes = Vec::new();

    // Step 1: centre part, channel.
    let rgb = image.rgb_planes(centre);
    let band_lo = options.min_cycles / centre.width as f64;
    let band_hi = options.max_thumbnail_frac * fc;
    let ChannelChoice {
        channel,
        scores: channel_scores,
        spectrum: centre_spectrum,
    } = select_channel(fft, &rgb, options.channel, band_lo, band_hi);
    let planes = analysis_planes(&rgb, channel, options.enhance);

    // Step 2–3: spectrum of the centre part, its peaks, and the raster hypothesis explaining them.
    let centre_meas = measure_centre(
        fft,
        &planes,
        // The enhancement changes the planes: their spectrum is not the selection's.
        centre_spectrum.filter(|_| !options.enhance),
        options,
        band_lo,
        fc,
        &mut notes,
    )?;
    let prep_rb = spectrum::prepare(&[rgb[0].clone(), rgb[2].clone()]);
    let phases = spectrum::Memo::new(&prep_rb);
    let centre_memo = spectrum::Memo::new(&centre_meas.prep);
    let layout = lattice::PhaseLayout::new(camera, screen);
    let expected = geometry::expected_phases_deg(camera, screen);
    let bin = 1.0 / centre.width as f64;
    let prior = lattice::Prior {
        fc,
        fp_range: [0.35 * fc, 1.9 * fc],
        max_roll: 40f64.to_radians(),
        min_sv_ratio: 30f64.to_radians().cos(),
        tol: 3.0 * bin,
        penalty_band: [options.min_cycles * bin, 0.9 * centre_meas.band_used],
    };
    let hyps = lattice::search(&centre_meas.peaks, &prior);
    if hyps.is_empty() {
        return Err(EstimateError::Inconsistent(format!(
            "no raster hypothesis explains the centre peaks {:?}",
            centre_meas
                .peaks
                .iter()
                .take(4)
                .map(|p| p.k)
                .collect::<Vec<_>>()
        )));
    }
    let Branch {
        mut hyp,
        report: mut branch,
        colour,
        conclusive,
        variants,
    } = resolve_branch(&hyps, &prior, &phases, &layout, expected, &optics, options)?;
    refine_hypothesis(&mut hyp, &centre_memo, options.subbin);
    let ctx = Ctx {
        image,
        fft,
        camera,
        optics: &optics,
        options,
        channel,
        centre,
        principal,
        prep: &centre_meas.prep,
        rois: Default::default(),
    };
    let mut reading = read_centre(&ctx, &hyp)?;
    branch.candidates[branch.chosen].poi_residual_cyc_per_px = reading.poi_residual;
    // Where the colour phase did not decide, or the reading misfits the POIs, the POIs decide
    // among the readings the rule admits: each predicts the moiré at the four POIs through its
    // own pose, and only the photo's raster predicts the perspective change between them.
    let misfits =
        reading.poi_residual.is_nan() || reading.poi_residual > options.max_residual_cyc_per_px;
    if !conclusive || misfits {
        let mut best: Option<(usize, lattice::Hypothesis, CentreReading)> = None;
        for (i, alt) in variants.iter().enumerate() {
            if i == branch.chosen || !options.branch.allows(&branch.candidates[i]) {
                continue;
            }
            let mut alt = alt.clone();
            refine_hypothesis(&mut alt, &centre_memo, options.subbin);
            let Ok(r) = read_centre(&ctx, &alt) else {
                continue;
            };
            branch.candidates[i].poi_residual_cyc_per_px = r.poi_residual;
            let lead = best
                .as_ref()
                .map_or(reading.poi_residual / POI_RIVAL_MARGIN, |b| {
                    b.2.poi_residual
                });
            if r.poi_residual < lead || (lead.is_nan() && r.poi_residual.is_finite()) {
                best = Some((i, alt, r));
            }
        }
        if let Some((i, alt, r)) = best {
            branch.chosen = i;
            branch.side = branch.candidates[i].side;
            branch.decided_by = format!(
                "POI field check ({}: {:.1e} vs {:.1e} cycles/px)",
                branch.decided_by, r.poi_residual, reading.poi_residual
            );
            hyp = alt;
            reading = r;
        }
    }
    notes.extend(reading.notes.iter().cloned());
    let CentreReading {
        k_x,
        k_y,
        snr_x,
        snr_y,
        sigma_fx,
        sigma_fy,
        d0,
        v,
        centre_sigma,
        centre_tilt_deg,
        roll_x,
        roll_y,
        pois,
        ml_residual,
        dist_ml,
        ml_pose,
        centre_pose,
        poi_residual,
        roll_eq12,
        ..
    } = reading;
    let mut diag = Diagnostics {
        image_size_px: [w, h],
        centre_part: centre,
        channel,
        channel_scores,
        enhanced: options.enhance,
        band_cyc_per_px: [
            band_lo,
            if options.thumbnail {
                band_hi
            } else {
                options.max_direct_frac * fc
            },
        ],
        centre_x: peak_report(k_x, snr_x, sigma_fx),
        centre_y: peak_report(k_y, snr_y, sigma_fy),
        centre_clusters: centre_meas.clusters.clone(),
        thumbnail: centre_meas.thumbnail.clone(),
        colour_phase: colour,
        branch,
        raster: hyp.clone(),
        image_distance_mm: v,
        critical_distance_mm: optics.critical_distance_mm(options.lens_correction),
        centre_distance_mm: d0,
        centre_sigma_distance_mm: centre_sigma,
        centre_tilt_deg,
        pois,
        multilateration_residual_mm: ml_residual,
        poi_residual_cyc_per_px: poi_residual,
        multilateration_distance_mm: dist_ml,
        roll_eq12_deg: roll_eq12,
        roll_vectors_deg: [roll_x.to_degrees(), roll_y.to_degrees()],
        full: None,
        confidence: 0.0,
        notes,
    };

    let (position_mm, axes, distance_mm, roll_deg, yaw_deg, pitch_deg, sigma_distance_mm) =
        match options.mode {
            Mode::Paper => {
                if poi_residual > options.max_residual_cyc_per_px {
                    return Err(EstimateError::Inconsistent(format!(
                        "no pose explains the moiré at the centre and the four POIs (fit residual {poi_residual:.1e} cycles/px RMS, limit {:.0e}) under any reading of the centre's peaks: a fundamental beyond the resolvable band leaves only harmonics and neighbouring aliases",
                        options.max_residual_cyc_per_px
                    )));
                }
                let p = centre_pose.camera_position_rel_mm();
                let disagreement = 0.5 * (centre_pose.distance_mm - dist_ml);
                (
                    p.into(),
                    centre_pose.axes(),
                    centre_pose.distance_mm,
                    centre_pose.roll_deg,
                    centre_pose.yaw_deg,
                    centre_pose.pitch_deg,
                    centre_sigma.hypot(disagreement),
                )
            }
            Mode::Full => {
                // Other explanations of the centre's peaks (e.g. harmonics read as fundamentals, or
                // the other raster's peak taken for this one), each with its own branch
                // resolution: the moiré field over the image tells them apart where the centre
                // cannot (a wrong raster implies a wrong tilt, hence a wrong perspective change).
                let mut explanations = vec![hyp.clone()];
                let top = hyps[0].score;
                for alt in hyps
                    .iter()
                    .filter(|a| a.score >= FULL_ALTERNATIVE_SCORE_FRAC * top)
                {
                    if explanations.len() > FULL_ALTERNATIVES {
                        break;
                    }
                    let Ok(Branch {
                        hyp: mut h,
                        report: alt_branch,
                        ..
                    }) = resolve_branch(
                        std::slice::from_ref(alt),
                        &prior,
                        &phases,
                        &layout,
                        expected,
                        &optics,
                        options,
                    )
                    else {
                        continue;
                    };
                    // Which peak is which raster is settled by the CFA-only colour phases where
                    // the layout has them (a fronto-parallel field cannot tell a swapped reading).
                    let id_of = |b: &BranchReport| b.candidates[b.chosen].identity_phase_error_deg;
                    let best_id = id_of(&diag.branch).min(id_of(&alt_branch));
                    if best_id <= IDENTITY_TRUST_DEG
                        && id_of(&alt_branch) > id_of(&diag.branch) + IDENTITY_PHASE_MARGIN_DEG
                    {
                        continue;
                    }
                    refine_hypothesis(&mut h, &centre_memo, options.subbin);
                    let same = |e: &lattice::Hypothesis| {
                        geometry::dist2(e.fpx, h.fpx) < prior.tol
                            && geometry::dist2(e.fpy, h.fpy) < prior.tol
                    };
                    if !explanations.iter().any(same) {
                        explanations.push(h);
                    }
                }
                // The centre fixes |tilt| but not its sign; the multilateration's sign can be wrong
                // when the POI distances are close. Each explanation starts from both signs.
                let mut starts: Vec<(usize, moire_model::Pose)> = Vec::new();
                for (i, h) in explanations.iter().enumerate() {
                    let base = if i == 0 {
                        centre_pose
                    } else {
                        let (smin, _) = geometry::centre_singular_values(h.fpx, h.fpy);
                        let (d, _) = optics.focused_distance_mm(smin, options.lens_correction);
                        let p0 = moire_model::Pose {
                            distance_mm: d,
                            roll_deg: h.polar_roll().to_degrees(),
                            ..ml_pose
                        };
                        full::fit_centre(camera, &optics, options, principal, h.fpx, h.fpy, p0)
                            .unwrap_or(p0)
                    };
                    if h.best_pure(true).is_none() || h.best_pure(false).is_none() {
                        // One raster seen: the other was assumed a quarter turn of it, so the
                        // centre says nothing about the tilt's axis, and the multilateration's
                        // axis can be off by more than the fit's basin (on a 14.6° tilt at
                        // 436 mm, a start 95° off the true axis stalled at 2·10⁻² cycles/px RMS,
                        // one 10° off converged). Starts on a ring of axes.
                        let tilt = base
                            .yaw_deg
                            .hypot(base.pitch_deg)
                            .max(FULL_RING_MIN_TILT_DEG);
                        for k in 0..FULL_RING_STARTS {
                            let phi = std::f64::consts::TAU * k as f64 / FULL_RING_STARTS as f64;
                            starts.push((
                                i,
                                moire_model::Pose {
                                    yaw_deg: tilt * phi.cos(),
                                    pitch_deg: tilt * phi.sin(),
                                    ..base
                                },
                            ));
                        }
                        continue;
                    }
                    let mirrored = moire_model::Pose {
                        yaw_deg: -base.yaw_deg,
                        pitch_deg: -base.pitch_deg,
                        ..base
                    };
                    let alt = full::fit_centre(
                        camera, &optics, options, principal, h.fpx, h.fpy, mirrored,
                    )
                    .unwrap_or(mirrored);
                    starts.push((i, base));
                    starts.push((i, alt));
                }
                let fit_from = |(i, pose): (usize, moire_model::Pose), opts: &EstimateOptions| {
                    let track = full_track(&explanations[i]);
                    full::fit(image, fft, camera, &optics, opts, channel, &track, pose)
                };
                let better = |a: &full::Fitted, b: &full::Fitted| {
                    b.1.residual_rms_cyc_per_px < a.1.residual_rms_cyc_per_px
                };
                let (pose, report) = if starts.len() <= 2 {
                    let mut best: Option<full::Fitted> = None;
                    let mut first_err = None;
                    for st in starts {
                        match fit_from(st, options) {
                            Ok(f) if best.as_ref().is_none_or(|b| better(b, &f)) => best = Some(f),
                            Ok(_) => {}
                            Err(e) => {
                                first_err.get_or_insert(e);
                            }
                        }
                    }
                    match (best, first_err) {
                        (Some(b), _) => b,
                        (None, Some(e)) => return Err(e),
                        (None, None) => {
                            return Err(EstimateError::Inconsistent("no full-model start".into()));
                        }
                    }
                } else {
                    // Screen every start on a coarse grid with FFT-bin peaks (a wrong explanation
                    // misfits by ~10⁻² cycles/px, a bin is ~10⁻³), then fit the best on the full
                    // grid with sub-bin peaks.
                    let coarse = EstimateOptions {
                        full_grid: FULL_SCREEN_GRID.min(options.full_grid),
                        subbin: false,
                        ..*options
                    };
                    let tracks: Vec<(Vec<lattice::Feature>, moire_model::Pose)> = starts
                        .iter()
                        .map(|&(i, pose)| (full_track(&explanations[i]), pose))
                        .collect();
                    let fits = full::screen(image, fft, camera, &optics, &coarse, channel, &tracks);
                    let mut screened = Vec::new();
                    let mut coarse_fits: Vec<(usize, moire_model::Pose, f64)> = Vec::new();
                    let mut best: Option<(usize, full::Fitted)> = None;
                    let mut first_err = None;
                    // The centre's own explanation keeps the lead unless a rival fits the field
                    // clearly better (bin-limited residuals of two good fits differ by < 2×).
                    let handicap = |i: usize| if i == 0 { 1.0 } else { FULL_RIVAL_MARGIN };
                    let beats = |i: usize, b: &full::Fitted, a: &(usize, full::Fitted)| {
                        b.1.residual_rms_cyc_per_px * handicap(i)
                            < a.1.1.residual_rms_cyc_per_px * handicap(a.0)
                    };
                    for (st, fitted) in starts.iter().copied().zip(fits) {
                        // A failed start is reported at its initial pose, with no residual.
                        let (pose, rms, features) = match &fitted {
                            Ok(f) => (f.0, f.1.residual_rms_cyc_per_px, f.1.features),
                            Err(_) => (st.1, f64::NAN, 0),
                        };
                        screened.push(diagnostics::FullCandidate {
                            distance_mm: pose.distance_mm,
                            roll_deg: pose.roll_deg,
                            tilt_deg: pose.yaw_deg.hypot(pose.pitch_deg),
                            residual_rms_cyc_per_px: rms,
                            features,
                        });
                        if fitted.is_ok() {
                            coarse_fits.push((st.0, pose, rms));
                        }
                        match fitted {
                            Ok(f) if best.as_ref().is_none_or(|b| beats(st.0, &f, b)) => {
                                best = Some((st.0, f));
                            }
                            Ok(_) => {}
                            Err(e) => {
                                first_err.get_or_insert(e);
                            }
                        }
                    }
                    let Some((i, (p, coarse_best))) = best else {
                        return Err(first_err
                            .unwrap_or(EstimateError::Inconsistent("no full-model start".into())));
                    };
                    // Finalists: the leader, and the distinct poses whose coarse residual is
                    // within the rival margin of it. Bin-level peaks cannot tell such poses
                    // apart (a nearly fronto-parallel view at roll 25° read two ways fitted to
                    // 2.2·10⁻³ and 2.8·10⁻³); sub-bin peaks over the full grid can (the wrong
                    // reading then misfits by 10⁻³, the right one by 3·10⁻⁵).
                    let near_rms = FULL_RIVAL_MARGIN * coarse_best.residual_rms_cyc_per_px;
                    let mut finalists: Vec<(usize, moire_model::Pose)> = vec![(i, p)];
                    let mut by_rms = coarse_fits.clone();
                    by_rms.sort_by(|a, b| a.2.total_cmp(&b.2));
                    for (j, q, rms) in by_rms {
                        let distinct = finalists.iter().all(|(_, f)| {
                            (f.distance_mm - q.distance_mm).abs() > 0.01 * f.distance_mm
                                || geometry::wrap_pi((f.roll_deg - q.roll_deg).to_radians()).abs()
                                    > 1f64.to_radians()
                        });
                        if rms < near_rms && distinct && finalists.len() < FULL_FINALISTS {
                            finalists.push((j, q));
                        }
                    }
                    let mut chosen: Option<(usize, full::Fitted)> = None;
                    let mut last_err = None;
                    for (j, q) in finalists {
                        match fit_from((j, q), options) {
                            Ok(f) if chosen.as_ref().is_none_or(|c| beats(j, &f, c)) => {
                                chosen = Some((j, f));
                            }
                            Ok(_) => {}
                            Err(e) => last_err = Some(e),
                        }
                    }
                    let Some((i, (pose, mut report))) = chosen else {
                        return Err(last_err
                            .unwrap_or(EstimateError::Inconsistent("no full-model start".into())));
                    };
                    if i != 0 {
                        diag.notes.push(format!(
                        "full model: the field over the image favours another explanation of the centre's peaks ({:.1} mm, roll {:.2}°) over the centre's ({:.1} mm)",
                        pose.distance_mm, pose.roll_deg, centre_pose.distance_mm
                    ));
                    }
                    report.screened = screened;
                    (pose, report)
                };
                let sigma = report.sigma[0];
                let rms = report.residual_rms_cyc_per_px;
                if rms.is_nan() || rms > options.max_residual_cyc_per_px {
                    return Err(EstimateError::Inconsistent(format!(
                        "the full model misfits the moiré field by {rms:.1e} cycles/px RMS (limit {:.0e}): its peaks are not one raster under one pose (a fundamental beyond the resolvable band leaves only harmonics)",
                        options.max_residual_cyc_per_px
                    )));
                }
                diag.full = Some(report);
                let pos = pose.camera_position_rel_mm();
                (
                    pos.into(),
                    pose.axes(),
                    pose.distance_mm,
                    pose.roll_deg,
                    pose.yaw_deg,
                    pose.pitch_deg,
                    sigma,
                )
            }
        };
    for v in position_mm {
        finite(v, "position")?;
    }
    diag.confidence = confidence(&diag, options, distance_mm);
    Ok(PoseEstimate {
        position_mm,
        axes,
        distance_mm,
        roll_deg,
        yaw_deg,
        pitch_deg,
        sigma_distance_mm,
        mode: options.mode,
        diagnostics: diag,
    })
}

/// What the photo gives the paper's pipeline for one reading of the centre's peaks.
struct Ctx<'a> {
    image: ImageView<'a>,
    fft: &'a spectrum::Fft,
    camera: &'a Camera,
    optics: &'a Optics,
    options: &'a EstimateOptions,
    channel: Channel,
    centre: Rect,
    principal: [f64; 2],
    prep: &'a spectrum::Prepared,
    /// POI spectra measured so far: rival readings of the same peaks mostly ask for the same
    /// POI rectangles.
    rois: std::cell::RefCell<Vec<(Rect, std::rc::Rc<RoiSpectrum>)>>,
}

impl Ctx<'_> {
    /// The spectrum of `rect`, measured once.
    fn roi_spectrum(&self, rect: Rect) -> std::rc::Rc<RoiSpectrum> {
        if let Some((_, sp)) = self.rois.borrow().iter().find(|(r, _)| *r == rect) {
            return sp.clone();
        }
        let sp = std::rc::Rc::new(RoiSpectrum::measure(
            self.image,
            self.fft,
            rect,
            self.channel,
            self.options,
        ));
        self.rois.borrow_mut().push((rect, sp.clone()));
        sp
    }
}

/// The paper's pipeline (§6) for one reading `hyp` of the centre's peaks: centre distance and
/// its σ, the POIs and their distances, the multilateration, the centre pose, and the POI
/// field check.
struct CentreReading {
    k_x: [f64; 2],
    k_y: [f64; 2],
    snr_x: f64,
    snr_y: f64,
    sigma_fx: f64,
    sigma_fy: f64,
    d0: f64,
    v: f64,
    centre_sigma: f64,
    centre_tilt_deg: f64,
    roll_x: f64,
    roll_y: f64,
    pois: Vec<PoiReport>,
    ml_residual: f64,
    dist_ml: f64,
    ml_pose: moire_model::Pose,
    centre_pose: moire_model::Pose,
    poi_residual: f64,
    roll_eq12: Option<f64>,
    notes: Vec<String>,
}

/// Runs [`CentreReading`]'s steps for `hyp`.
///
/// # Errors
/// A POI outside the image, a non-finite intermediate, or a POI without moiré.
fn read_centre(ctx: &Ctx<'_>, hyp: &lattice::Hypothesis) -> Result<CentreReading, EstimateError> {
    let Ctx {
        image,
        camera,
        optics,
        options,
        centre,
        principal,
        prep,
        ..
    } = *ctx;
    let optics = *optics;
    let (w, h) = image.dimensions();
    let fc = optics.cfa_frequency();
    let mut notes = Vec::new();
    let fx = hyp
        .best_pure(true)
        .or_else(|| hyp.features.first().copied())
        .ok_or_else(|| EstimateError::Inconsistent("no X-raster feature".into()))?;
    let fy = hyp.best_pure(false);
    if hyp.features.len() < 2 && fy.is_none() {
        notes.push("only one raster feature: Y raster assumed a quarter turn of X".into());
    }
    let k_x = fx.k;
    let k_y = fy.map_or_else(|| lattice::alias(hyp.fpx, hyp.fpy, 0, 1, fc).1, |f| f.k);
    let (fpx, fpy) = (hyp.fpx, hyp.fpy);
    let (smin, smax) = geometry::centre_singular_values(fpx, fpy);
    let (d0, v) = optics.focused_distance_mm(smin, options.lens_correction);
    finite(d0, "centre distance")?;
    finite(v, "image distance")?;
    let f_px = optics.focal_px(v);
    let snr_x = fx.snr;
    let snr_y = fy.map_or(snr_x, |f| f.snr);
    let sigma_fx = spectrum::crb_sigma_frequency(prep, snr_x) / fx.order().max(1) as f64;
    let sigma_fy = fy.map_or(sigma_fx, |f| {
        spectrum::crb_sigma_frequency(prep, f.snr) / f.order().max(1) as f64
    });
    let sigma_f0 = sigma_fx.max(sigma_fy);
    let k_to_mm = v * optics.screen_pitch_mm / optics.pixel_pitch_mm;
    let centre_sigma = if options.lens_correction {
        optics.focal_length_mm * optics.screen_pitch_mm / optics.pixel_pitch_mm * sigma_f0
    } else {
        k_to_mm * sigma_f0
    };
    let centre_tilt_deg = (smin / smax).clamp(-1.0, 1.0).acos().to_degrees();

    // Roll from both raster vectors: angle of f_pX, of the quarter-turned f_pY, and the
    // polar rotation of M (refined under tilt below).
    let roll_x = fpx[1].atan2(fpx[0]);
    let roll_y = (-fpy[0]).atan2(-fpy[1]);
    let roll_polar = hyp.polar_roll();
    finite(roll_polar, "roll")?;

    // Step 4: POIs and their distances.
    let side_c = centre.width as f64;
    let rho = side_c / 2.0;
    let pois_px = [
        ("I_U", [principal[0], principal[1] - rho], false),
        ("I_D", [principal[0], principal[1] + rho], false),
        ("I_L", [principal[0] - rho, principal[1]], true),
        ("I_R", [principal[0] + rho, principal[1]], true),
    ];
    let track = tracked_features(hyp);
    let has_y = hyp.features.iter().any(|f| f.m != 0);
    let mut pois = Vec::new();
    let mut poi_features = Vec::new();
    let mut screen_pts = Vec::new();
    let mut dists = Vec::new();
    for (name, px, horizontal) in pois_px {
        // I_L, I_R: the Y raster (unaffected by left/right perspective); I_U, I_D: the X raster.
        let use_y = horizontal && has_y;
        let roi_side = roi_side_px(if use_y { k_y } else { k_x }, options, centre.width);
        let rect = Rect::centred_clipped(px[0], px[1], roi_side, w, h).ok_or(
            EstimateError::ImageTooSmall {
                width_px: w,
                height_px: h,
                min_side_px: MIN_IMAGE_SIDE_PX,
            },
        )?;
        let local = ctx.roi_spectrum(rect).features(
            options,
            &track,
            fpx,
            fpy,
            fc,
            &format!("ROI {name}"),
        )?;
        let (lx, ly) = lattice::solve_local(&local.features, fpx, fpy, 1e-3)
            .ok_or(EstimateError::NonFinite("local raster"))?;
        let f_p = if use_y {
            ly[0].hypot(ly[1])
        } else {
            lx[0].hypot(lx[1])
        };
        let peak = local.primary(use_y);
        let depth = optics.depth_mm(f_p, v);
        let c = rect.centre();
        poi_features.push((c, local.features.clone()));
        let rho_i = ((c[0] - principal[0]).powi(2) + (c[1] - principal[1]).powi(2)).sqrt();
        let ray = if options.ray_correction {
            (1.0 + (rho_i / f_px).powi(2)).sqrt()
        } else {
            1.0
        };
        let dist = finite(depth * ray, "POI distance")?;
        // S_i: the paper's cross (0, ±a), (±a, 0), a = d0·ρ/f_px, turned by the roll so that it
        // follows the image directions it was sampled along.
        let a = d0 * rho_i / f_px;
        let dir_img = [
            (c[0] - principal[0]) / rho_i.max(1e-9),
            (c[1] - principal[1]) / rho_i.max(1e-9),
        ];
        // Image (col, row) direction → screen (X, Y) for roll θ: col → (cos θ, sin θ), row → (sin θ, −cos θ).
        let (s, co) = roll_polar.sin_cos();
        let sx = dir_img[0] * co + dir_img[1] * s;
        let sy = dir_img[0] * s - dir_img[1] * co;
        let sp = [a * sx, a * sy, 0.0];
        screen_pts.push(sp);
        dists.push(dist);
        pois.push(PoiReport {
            name: name.into(),
            pixel: c,
            roi: rect,
            cluster: if use_y { "C_h" } else { "C_v" }.into(),
            peak,
            depth_mm: depth,
            distance_mm: dist,
            sigma_distance_mm: k_to_mm * peak.sigma_f_cyc_per_px * ray,
            screen_point_mm: sp,
        });
    }
    let (p_ml, ml_residual) = geometry::multilaterate(&screen_pts, &dists, [0.0, 0.0, d0])?;
    let dist_ml = (p_ml[0] * p_ml[0] + p_ml[1] * p_ml[1] + p_ml[2] * p_ml[2]).sqrt();
    finite(dist_ml, "camera distance")?;
    let wv = [p_ml[0] / dist_ml, p_ml[1] / dist_ml, p_ml[2] / dist_ml];

    // Step 5: posture. The centre's M determines distance, |tilt| and roll exactly (up to the
    // sign of the tilt, which the multilateration gives): fit the pinhole model to it.
    let ml_pose = moire_model::Pose {
        target_mm: [0.0, 0.0],
        distance_mm: d0,
        yaw_deg: wv[0].atan2(wv[2]).to_degrees(),
        pitch_deg: wv[1].clamp(-1.0, 1.0).asin().to_degrees(),
        roll_deg: roll_polar.to_degrees(),
    };
    let centre_pose =
        full::fit_centre(camera, &optics, options, principal, fpx, fpy, ml_pose).unwrap_or(ml_pose);
    // The paper's POIs double as a field check: one pose must explain the moiré at the centre
    // and at all four, under every label the reading tracks. (Checking a lone raster's labels
    // only, as the full model fits, let readings built on a wrong cross term pass: 436 mm, tilt
    // 14.6°, +1.8 %; it also returned two photos refused with all labels, S2 × C7 and S3 × C3,
    // right to −0.64 % and −0.12 %. A wrong pose is the worse outcome.) A reading of the centre that is not the photo's raster (a fundamental
    // beyond the band, leaving a harmonic or a neighbouring alias) implies the wrong
    // perspective change between them. (The centre pose's own prediction is not the test: its
    // tilt is only as good as the multilateration, a few degrees, which alone misfits the POIs
    // by up to 3·10⁻³ cycles/px.)
    let poi_residual = full::refit_rms(
        camera,
        &optics,
        options,
        (w, h),
        centre_pose,
        &track,
        &poi_features,
    );
    let theta_m = (-k_x[1]).atan2(k_x[0]);
    let roll_eq12 = if fx.n == 1 && fx.m == 0 {
        geometry::roll_from_eq12(theta_m, optics.projected_frequency(d0, v), fc)
            .ok()
            .map(f64::to_degrees)
    } else {
        None
    };

    Ok(CentreReading {
        k_x,
        k_y,
        snr_x,
        snr_y,
        sigma_fx,
        sigma_fy,
        d0,
        v,
        centre_sigma,
        centre_tilt_deg,
        roll_x,
        roll_y,
        pois,
        ml_residual,
        dist_ml,
        ml_pose,
        centre_pose,
        poi_residual,
        roll_eq12,
        notes,
    })
}

/// Heuristic confidence (see the crate docs).
fn confidence(d: &Diagnostics, options: &EstimateOptions, distance_mm: f64) -> f64 {
    let snr_min = d
        .pois
        .iter()
        .map(|p| p.peak.snr)
        .chain([d.centre_x.snr, d.centre_y.snr])
        .fold(f64::INFINITY, f64::min);
    let s_snr = ((snr_min / options.min_snr).log10() / 2.0).clamp(0.0, 1.0);
    let s_cons = (-(d.multilateration_residual_mm / (0.01 * distance_mm)).powi(2)).exp();
    let s_col = match d.colour_phase.indicated_side {
        Some(side) if d.colour_phase.conclusive => {
            if side == d.branch.side {
                1.0
            } else {
                0.4
            }
        }
        _ => 0.7,
    };
    let s_full = d.full.as_ref().map_or(1.0, |f| {
        (-(f.residual_rms_cyc_per_px / 0.002).powi(2)).exp()
    });
    let c = s_snr * s_cons * s_col * s_full;
    if c.is_finite() { c } else { 0.0 }
}

/// The analysis channel and, where it was chosen by [`select_channel`], the chosen candidate's
/// spectrum of the centre part and its clusters (which the centre measurement reuses).
pub struct ChannelChoice {
    /// The channel.
    pub channel: Channel,
    /// Each candidate's score (empty when the channel was requested).
    pub scores: Vec<(Channel, f64)>,
    /// The chosen candidate's power spectrum and its clusters in the searched band.
    pub spectrum: Option<(spectrum::PowerGrid, spectrum::ClusterSearch)>,
}

/// Chooses the analysis channel: for [`Channel::Auto`] the candidate whose two moiré clusters
/// (strongest and its ≈ 90° partner) have the highest smaller peak-to-background ratio. The
/// candidates are linear combinations of R, G and B, so R, G and B are transformed once (R and
/// G together as one complex transform) and each candidate's spectrum is combined from them.
pub fn select_channel(
    fft: &spectrum::Fft,
    rgb: &[Plane; 3],
    requested: Channel,
    band_lo: f64,
    band_hi: f64,
) -> ChannelChoice {
    if requested != Channel::Auto {
        return ChannelChoice {
            channel: requested,
            scores: Vec::new(),
            spectrum: None,
        };
    }
    let prep = spectrum::prepare(rgb);
    let (nx, ny) = (prep.width, prep.height);
    let (fr, fg) = fft.fft2_pair(&prep.planes[0], &prep.planes[1], nx, ny);
    let ffts = [fr, fg, fft.fft2(&prep.planes[2], nx, ny)];
    // The noise floor of one plane of this region (`noise_floor_power` sums over planes).
    let floor_per_plane = prep.noise_floor_power() / prep.planes.len().max(1) as f64;
    let mut scores = Vec::new();
    let mut best: Option<(Channel, f64, spectrum::PowerGrid, spectrum::ClusterSearch)> = None;
    // One power buffer is refilled per candidate; the leader's is kept.
    let mut spare: Vec<f64> = Vec::new();
    for ch in Channel::CANDIDATES {
        let weights = ch.weights();
        let mut power = std::mem::take(&mut spare);
        power.clear();
        power.resize(nx * ny, 0.0);
        for wt in &weights {
            for (i, a) in power.iter_mut().enumerate() {
                let c = ffts[0][i] * wt[0] + ffts[1][i] * wt[1] + ffts[2][i] * wt[2];
                *a += c.norm_sqr();
            }
        }
        let grid = spectrum::PowerGrid {
            nx,
            ny,
            power,
            noise_floor: floor_per_plane * weights.len() as f64,
        };
        let s = spectrum::find_clusters(&grid, band_lo, band_hi, 4.0);
        let score = pair_score(&s.clusters);
        scores.push((ch, score));
        // The first candidate with the highest score wins.
        if best.as_ref().is_none_or(|b| score > b.1) {
            if let Some((_, _, old, _)) = best.replace((ch, score, grid, s)) {
                spare = old.power;
            }
        } else {
            spare = grid.power;
        }
    }
    match best {
        Some((channel, _, grid, search)) => ChannelChoice {
            channel,
            scores,
            spectrum: Some((grid, search)),
        },
        None => ChannelChoice {
            channel: Channel::ChromaPair,
            scores,
            spectrum: None,
        },
    }
}

/// Score of a cluster list for channel selection: the smaller SNR of the strongest cluster and
/// its best partner (≈ 90° away, similar magnitude), so that a channel in which one raster's
/// moiré cancels (R+B for the Y raster of an RGB stripe, whose R and B moiré are in antiphase)
/// is not chosen.
fn pair_score(clusters: &[Cluster]) -> f64 {
    let Some(a) = clusters.first() else {
        return 0.0;
    };
    let fa = a.k[0].hypot(a.k[1]);
    let b = clusters.iter().skip(1).find(|c| {
        let f = c.k[0].hypot(c.k[1]);
        line_angle_deg(c.k, a.k) > 60.0 && f > 0.6 * fa && f < fa / 0.6
    });
    b.map_or(0.0, |b| a.snr.min(b.snr))
}

/// The analysis planes of a region: the channel's combinations, optionally enhanced.
pub fn analysis_planes(rgb: &[Plane; 3], channel: Channel, enhance: bool) -> Vec<Plane> {
    let planes = channel.planes(rgb);
    if enhance {
        planes.iter().map(image_ops::enhance_paper).collect()
    } else {
        planes
    }
}

/// ROI side (px) for a moiré of vector `k`: enough for `roi_cycles` cycles, at least
/// `roi_min_side_px`, at most the centre part's side (the paper's tentative ROI). The paper's
/// `R' = 4f'` (Nyquist with margin) would give too few cycles for a sub-bin estimate.
pub fn roi_side_px(k: [f64; 2], options: &EstimateOptions, centre_side_px: u32) -> u32 {
    let f = (k[0] * k[0] + k[1] * k[1]).sqrt().max(1e-6);
    let want = (options.roi_cycles / f).ceil();
    let lo = options.roi_min_side_px.min(centre_side_px) as f64;
    want.clamp(lo, centre_side_px as f64) as u32
}

/// Canonical member of `±k`: `k_col > 0`, or `k_col = 0` and `k_row > 0`.
fn canonical(k: [f64; 2]) -> [f64; 2] {
    if k[0] < 0.0 || (k[0] == 0.0 && k[1] < 0.0) {
        [-k[0], -k[1]]
    } else {
        k
    }
}

/// The centre part's spectrum and its peaks.
struct CentreMeasurement {
    /// Peaks (canonical, grid/parabolic estimates), strongest first, for the hypothesis search.
    peaks: Vec<lattice::Peak>,
    clusters: Vec<Cluster>,
    thumbnail: Option<(thumbnail::ThumbnailRatio, Vec<thumbnail::ThumbnailPeak>)>,
    prep: Prepared,
    /// Upper band edge the peaks were searched up to, cycles/px.
    band_used: f64,
}

fn peak_report(k: [f64; 2], snr: f64, sigma: f64) -> PeakReport {
    PeakReport {
        k,
        f_cyc_per_px: (k[0] * k[0] + k[1] * k[1]).sqrt(),
        theta_deg: (-k[1]).atan2(k[0]).to_degrees(),
        snr,
        sigma_f_cyc_per_px: sigma,
    }
}

/// Angle in degrees between the lines of `a` and `b` (0–90).
fn line_angle_deg(a: [f64; 2], b: [f64; 2]) -> f64 {
    let d =
        (a[0] * b[0] + a[1] * b[1]).abs() / ((a[0].hypot(a[1])) * (b[0].hypot(b[1]))).max(1e-300);
    d.clamp(0.0, 1.0).acos().to_degrees()
}

/// Most peaks handed to the hypothesis search.
const MAX_PEAKS: usize = 12;

/// Spectrum of the centre part and its peaks; the thumbnail path when the strongest peak is
/// above the direct band.
fn measure_centre(
    fft: &spectrum::Fft,
    planes: &[Plane],
    known: Option<(spectrum::PowerGrid, spectrum::ClusterSearch)>,
    options: &EstimateOptions,
    band_lo: f64,
    fc: f64,
    notes: &mut Vec<String>,
) -> Result<CentreMeasurement, EstimateError> {
    let side = planes.first().map_or(0, |p| p.width.min(p.height));
    let band_direct = options.max_direct_frac * fc;
    let band_ext = options.max_thumbnail_frac * fc;
    let prep = spectrum::prepare(planes);
    // The channel selection searched the same band of the same spectrum.
    let (grid, search) = known.unwrap_or_else(|| {
        let grid = fft.power_grid(&prep);
        let search = spectrum::find_clusters(&grid, band_lo, band_ext, 4.0);
        (grid, search)
    });
    let bg = search.background_power.max(1e-300);
    let best_snr = search.clusters.first().map_or(0.0, |c| c.snr);
    if best_snr < options.min_snr {
        // Is there a strong peak below the band (too close to the critical distance)?
        let low = spectrum::find_clusters(&grid, 1.5 / side.max(1) as f64, band_lo, 4.0);
        if let Some(c) = low.clusters.first()
            && c.snr >= options.min_snr
        {
            return Err(EstimateError::OutOfBand {
                frequency_cyc_per_px: c.k[0].hypot(c.k[1]),
                min_cyc_per_px: band_lo,
                max_cyc_per_px: band_ext,
            });
        }
        return Err(EstimateError::NoMoire {
            region: "centre part".into(),
            best_snr,
            min_snr: options.min_snr,
        });
    }
    // A much stronger peak below the band (too close to the critical distance) leaks over the
    // low band edge: its shoulders are not moiré of their own.
    let (mut low_p, mut low_f) = (0.0f64, 0.0);
    let lo_edge = 1.5 / side.max(1) as f64;
    for j in 0..grid.ny {
        for i in 0..grid.nx {
            let k = [
                spectrum::bin_frequency(i, grid.nx),
                spectrum::bin_frequency(j, grid.ny),
            ];
            let f = k[0].hypot(k[1]);
            if f >= lo_edge && f < band_lo && grid.power[j * grid.nx + i] > low_p {
                low_p = grid.power[j * grid.nx + i];
                low_f = f;
            }
        }
    }
    if low_p > 4.0 * search.clusters[0].peak_power {
        return Err(EstimateError::OutOfBand {
            frequency_cyc_per_px: low_f,
            min_cyc_per_px: band_lo,
            max_cyc_per_px: band_ext,
        });
    }
    let a = search.clusters[0];
    let fa = a.k[0].hypot(a.k[1]);
    let mag = |k: [f64; 2]| k[0].hypot(k[1]);
    let mut peaks: Vec<lattice::Peak> = search
        .clusters
        .iter()
        .filter(|c| mag(c.k) <= band_direct)
        .map(|c| lattice::Peak { k: c.k, snr: c.snr })
        .collect();
    let mut thumb = None;
    let mut band_used = band_direct;
    // Peaks weaker than this are likely noise: the band's median-normalised power is
    // exponential, so about N·2^(−t) of N bins exceed t by chance.
    let n_bins = (side * side).max(16) as f64;
    let floor = (options.min_snr / 2.0).max(n_bins.log2() + 4.0);
    let above = search
        .clusters
        .iter()
        .any(|c| mag(c.k) > band_direct && c.snr >= floor);
    if fa > band_direct && !options.thumbnail {
        return Err(EstimateError::OutOfBand {
            frequency_cyc_per_px: fa,
            min_cyc_per_px: band_lo,
            max_cyc_per_px: band_direct,
        });
    }
    if options.thumbnail && above {
        // §6.3: the peaks above the direct band are recovered through the thumbnail (Eq. 11).
        let ratio = thumbnail::thumbnail_ratio(planes, 0.2, 0.95);
        let recovered = thumbnail::recover_peaks(fft, planes, &ratio, &prep, band_lo, band_ext, 8);
        if recovered.is_empty() && fa > band_direct {
            return Err(EstimateError::OutOfBand {
                frequency_cyc_per_px: fa,
                min_cyc_per_px: band_lo,
                max_cyc_per_px: band_direct,
            });
        }
        if fa > band_direct {
            notes.push(format!("moiré at {fa:.4} cycles/px is above the direct band ({band_direct:.4}); thumbnail δ = {:.3}", ratio.delta));
        } else {
            notes.push(format!("peaks above the direct band ({band_direct:.4}) recovered by the thumbnail, δ = {:.3}", ratio.delta));
        }
        let tol = 1.5 / side.max(1) as f64;
        for t in &recovered {
            let k = canonical(t.k);
            if mag(k) <= band_direct || peaks.iter().any(|p| geometry::dist2(p.k, k) < tol) {
                continue;
            }
            peaks.push(lattice::Peak {
                k,
                snr: spectrum::power_at(&prep, k) / bg,
            });
        }
        band_used = band_ext;
        thumb = Some((ratio, recovered));
    }
    peaks.sort_by(|a, b| b.snr.total_cmp(&a.snr));
    // Weak peaks explain little and cost matches by chance.
    peaks.retain(|p| p.snr >= floor);
    peaks.truncate(MAX_PEAKS);
    Ok(CentreMeasurement {
        peaks,
        clusters: search.clusters,
        thumbnail: thumb,
        prep,
        band_used,
    })
}

/// Most alternative explanations of the centre's peaks the full model screens.
const FULL_ALTERNATIVES: usize = 3;

/// An alternative explanation is screened when its lattice-search score is at least this
/// fraction of the best one's (a pair of second harmonics scores half of the same peaks read
/// as fundamentals).
const FULL_ALTERNATIVE_SCORE_FRAC: f64 = 0.35;

/// Factor by which a rival reading's POI misfit must beat the chosen one's to replace it.
const POI_RIVAL_MARGIN: f64 = 2.0;

/// Factor by which a rival explanation's coarse residual must beat the centre's own.
const FULL_RIVAL_MARGIN: f64 = 2.0;

/// Most screened poses fitted on the full grid with sub-bin peaks (the leader and the distinct
/// poses within [`FULL_RIVAL_MARGIN`] of its coarse residual).
const FULL_FINALISTS: usize = 2;

/// Starts on a ring of tilt axes where only one raster is seen.
const FULL_RING_STARTS: usize = 8;

/// Least tilt of the ring starts, degrees (a start at zero tilt has no axis to move along).
const FULL_RING_MIN_TILT_DEG: f64 = 8.0;

/// Side of the coarse ROI grid the full model screens explanations on.
const FULL_SCREEN_GRID: usize = 3;

/// Sub-bin refinement of a hypothesis' features on the centre's DTFT, then its projected
/// raster `M` again by least squares over them.
fn refine_hypothesis(h: &mut lattice::Hypothesis, memo: &spectrum::Memo<'_>, subbin: bool) {
    refine_features(h, memo, subbin);
    if let Some((x, y)) = lattice::solve_features(&h.features, 1e-3) {
        h.fpx = x;
        h.fpy = y;
    }
}

/// Sub-bin refinement of each explained feature on the centre's DTFT (the sign is kept).
fn refine_features(h: &mut lattice::Hypothesis, memo: &spectrum::Memo<'_>, subbin: bool) {
    let prep = memo.prep;
    for f in &mut h.features {
        if !subbin {
            continue;
        }
        let (r, p0) = memo.refine(f.k);
        if geometry::dist2(r.k, f.k) < 2.0 / prep.width.min(prep.height).max(1) as f64 {
            if p0 > 0.0 {
                f.snr *= r.power / p0;
            }
            f.k = r.k;
        }
    }
}

/// The features followed into the ROIs: the best of each pure raster; the strongest other
/// one only when a pure raster was not seen.
fn tracked_features(h: &lattice::Hypothesis) -> Vec<lattice::Feature> {
    let mut v: Vec<lattice::Feature> = Vec::new();
    for f in [h.best_pure(true), h.best_pure(false)]
        .into_iter()
        .flatten()
    {
        v.push(f);
    }
    // A harmonic of the raster that was seen adds nothing about the missing one (and its peak
    // is the one most biased by neighbouring aliases): only cross terms qualify.
    let (has_x, has_y) = (h.best_pure(true).is_some(), h.best_pure(false).is_some());
    let mut rest: Vec<lattice::Feature> = h
        .features
        .iter()
        .filter(|f| !v.iter().any(|g| g.n == f.n && g.m == f.m))
        .filter(|f| !(has_x && f.m == 0 || has_y && f.n == 0))
        .copied()
        .collect();
    rest.sort_by(|a, b| b.snr.total_cmp(&a.snr));
    // Extra (cross/harmonic) features only when a pure raster is missing: on rendered photos
    // their local peaks are weaker and biased by neighbouring aliases.
    let limit = if v.len() >= 2 { 2 } else { 3 };
    for f in rest {
        if v.len() >= limit {
            break;
        }
        if !v.iter().any(|g| g.n == f.n && g.m == f.m) {
            v.push(f);
        }
    }
    v
}

/// The features the full model follows over the image: [`tracked_features`], except that
/// with one raster seen it follows that raster alone. The other raster's cross terms hang on
/// the centre's guess of it: on a 14.6° tilt at 436 mm a weak (2, −1) label set every start's
/// fit off by 10⁻²–2·10⁻² cycles/px RMS, while the seen raster's field alone fitted from the
/// same starts to 4·10⁻⁵ (it fixes distance, tilt and roll through the perspective).
fn full_track(h: &lattice::Hypothesis) -> Vec<lattice::Feature> {
    match (h.best_pure(true), h.best_pure(false)) {
        (Some(f), None) | (None, Some(f)) => vec![f],
        _ => tracked_features(h),
    }
}

/// Features measured in one ROI.
pub(crate) struct LocalFeatures {
    /// Measured features (label, lattice point and signed `k`), those above the SNR floor.
    pub features: Vec<lattice::Feature>,
    /// Reports in the order measured, `None` where too weak.
    pub reports: Vec<Option<PeakReport>>,
}

impl LocalFeatures {
    /// The report of the best measured pure-raster feature (X or Y), else the first one.
    pub fn primary(&self, y_raster: bool) -> PeakReport {
        let pick = self
            .features
            .iter()
            .zip(self.reports.iter().flatten())
            .filter(|(f, _)| if y_raster { f.n == 0 } else { f.m == 0 })
            .max_by(|a, b| a.0.snr.total_cmp(&b.0.snr))
            .map(|(_, r)| *r);
        pick.or_else(|| self.reports.iter().flatten().next().copied())
            .unwrap_or(peak_report([0.0; 2], 0.0, f64::INFINITY))
    }
}

/// The windowed spectrum of one ROI and its background level, measured once and searched for
/// the features of any number of raster hypotheses.
pub(crate) struct RoiSpectrum {
    prep: Prepared,
    grid: spectrum::PowerGrid,
    /// Median power over the band above 2 cycles per ROI.
    bg: f64,
}

impl RoiSpectrum {
    /// The analysis planes of `rect`, windowed, and their power spectrum.
    pub fn measure(
        image: ImageView<'_>,
        fft: &spectrum::Fft,
        rect: Rect,
        channel: Channel,
        options: &EstimateOptions,
    ) -> RoiSpectrum {
        let rgb = image.rgb_planes(rect);
        let planes = analysis_planes(&rgb, channel, options.enhance);
        let prep = spectrum::prepare(&planes);
        let grid = fft.power_grid(&prep);
        let (nx, ny) = (grid.nx, grid.ny);
        let lo = 2.0 / nx.min(ny) as f64;
        let mut band: Vec<f64> = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let k = [
                    spectrum::bin_frequency(i, nx),
                    spectrum::bin_frequency(j, ny),
                ];
                if k[0].hypot(k[1]) >= lo {
                    band.push(grid.power[j * nx + i]);
                }
            }
        }
        let median = if band.is_empty() {
            0.0
        } else {
            spectrum::median_of(&mut band)
        };
        let bg = median
            .max(grid.noise_floor)
            .max(1e-300);
        RoiSpectrum { prep, grid, bg }
    }

    /// The labelled features `labels`, predicted from the local projected raster
    /// `(fpx, fpy)`: for each, the strongest FFT bin within a search radius of its predicted
    /// alias that is nearer to it than to any other low-order alias of the raster (so a weak
    /// Y-raster peak is not replaced by a strong harmonic), then sub-bin refinement when
    /// `options.subbin`.
    ///
    /// # Errors
    /// [`EstimateError::NoMoire`] when no feature reaches `options.min_snr`;
    /// [`EstimateError::OutOfBand`] when the best one is coarser than `min_cycles` across the
    /// ROI.
    pub fn features(
        &self,
        options: &EstimateOptions,
        labels: &[lattice::Feature],
        fpx: [f64; 2],
        fpy: [f64; 2],
        fc: f64,
        region: &str,
    ) -> Result<LocalFeatures, EstimateError> {
        let (prep, grid, bg) = (&self.prep, &self.grid, self.bg);
        let (nx, ny) = (grid.nx, grid.ny);
        let nmin = nx.min(ny) as f64;
        let lo = 2.0 / nmin;
        // Every low-order alias of the predicted raster (both signs): the Voronoi competitors.
        let mut all = Vec::new();
        for n in 0..=3i32 {
            for m in -3..=3i32 {
                if n == 0 && m == 0 {
                    continue;
                }
                let (_, k) = lattice::alias(fpx, fpy, n, m, fc);
                all.push((n, m, k));
                all.push((n, m, [-k[0], -k[1]]));
            }
        }
        let f_p = fpx[0].hypot(fpx[1]);
        let mut out = LocalFeatures {
            features: Vec::new(),
            reports: Vec::new(),
        };
        let mut best_snr = 0.0f64;
        let mut best_f = 0.0;
        for lab in labels {
            let (g, k_pred) = lattice::alias(fpx, fpy, lab.n, lab.m, fc);
            let radius = 0.05 * f_p * lab.order() as f64 + 4.0 / nmin;
            let mut best = (f64::NEG_INFINITY, k_pred);
            // Only the bins within the radius (frequencies wrap modulo 1 cycle/px).
            let (ri, rj) = (
                (radius * nx as f64).ceil() as isize + 1,
                (radius * ny as f64).ceil() as isize + 1,
            );
            let (ci, cj) = (
                (k_pred[0] * nx as f64).round() as isize,
                (k_pred[1] * ny as f64).round() as isize,
            );
            for dj in -rj..=rj {
                for di in -ri..=ri {
                    let (ii, jj) = (ci + di, cj + dj);
                    let k = [ii as f64 / nx as f64, jj as f64 / ny as f64];
                    if k[0].abs() >= 0.5 || k[1].abs() >= 0.5 {
                        continue;
                    }
                    let d = geometry::dist2(k, k_pred);
                    if d > radius || k[0].hypot(k[1]) < lo {
                        continue;
                    }
                    let i = ii.rem_euclid(nx as isize) as usize;
                    let j = jj.rem_euclid(ny as isize) as usize;
                    let p = grid.power[j * nx + i];
                    if p <= best.0 {
                        continue;
                    }
                    let nearer_other = all.iter().any(|&(n, m, ka)| {
                        !(n == lab.n && m == lab.m) && geometry::dist2(k, ka) < d
                    });
                    if nearer_other {
                        continue;
                    }
                    best = (p, k);
                }
            }
            let k = if options.subbin {
                spectrum::refine_peak(prep, best.1).k
            } else {
                best.1
            };
            let snr = spectrum::power_at(prep, k) / bg;
            // The best SNR over every label, accepted or not: the error below reports it.
            if snr > best_snr {
                best_snr = snr;
                best_f = k[0].hypot(k[1]);
            }
            if !(snr.is_finite() && snr >= options.min_snr) {
                out.reports.push(None);
                continue;
            }
            out.features.push(lattice::Feature {
                n: lab.n,
                m: lab.m,
                g,
                k,
                snr,
            });
            out.reports.push(Some(peak_report(
                k,
                snr,
                spectrum::crb_sigma_frequency(prep, snr) / lab.order().max(1) as f64,
            )));
        }
        let f_lo = options.min_cycles / nmin;
        if best_snr >= options.min_snr && best_f < f_lo && out.features.len() == 1 {
            return Err(EstimateError::OutOfBand {
                frequency_cyc_per_px: best_f,
                min_cyc_per_px: f_lo,
                max_cyc_per_px: options.max_thumbnail_frac * fc,
            });
        }
        if best_snr < options.min_snr {
            return Err(EstimateError::NoMoire {
                region: region.into(),
                best_snr,
                min_snr: options.min_snr,
            });
        }
        Ok(out)
    }
}

/// Colour-phase errors of hypothesis `h` (weighted by `ln SNR`): over the features whose
/// expected phase tells the side (it differs from its mirror's), and over the features whose
/// expected phase is the CFA term alone ([`lattice::cfa_only_phase`], which tell which peak is
/// which raster). `None` where no feature of that kind exists.
fn phase_error(
    h: &lattice::Hypothesis,
    phases: &spectrum::Memo<'_>,
    layout: &lattice::PhaseLayout,
) -> (Option<f64>, Option<f64>) {
    let (mut se, mut sw, mut ie, mut iw) = (0.0, 0.0, 0.0, 0.0);
    for f in &h.features {
        let exp = lattice::expected_phase_deg(layout, f.n, f.m, f.g);
        let (meas, _) = phases.relative_phase_deg(f.k);
        let e = geometry::wrap_pi((meas - exp).to_radians())
            .to_degrees()
            .abs();
        let w = f.snr.max(1.0).ln();
        if lattice::cfa_only_phase(layout, f.n, f.m) {
            ie += w * e;
            iw += w;
        }
        if exp.to_radians().sin().abs() > 0.3 {
            se += w * e;
            sw += w;
        }
    }
    let mean = |s: f64, w: f64| if w > 0.0 { Some(s / w) } else { None };
    (mean(se, sw), mean(ie, iw))
}

/// The CFA-only colour phases decide which peak is which raster only when the best reading
/// fits them within this, degrees. On 28 S1 × C1 renders examined (README) the true reading
/// fitted within 0.1–7.8° in most cases, but by 24–64° in others (a weak Y raster near the
/// colour Nyquist, where the demosaic's phase response and neighbouring aliases bend it), and
/// there a wrong reading could fit better.
const IDENTITY_TRUST_DEG: f64 = 10.0;

/// When trusted, readings whose CFA-only phase error exceeds the best one's by more than this
/// are dropped, degrees. Where the best fitted within 10°, swapped readings were 19° and more
/// worse; the true reading was always the best.
const IDENTITY_PHASE_MARGIN_DEG: f64 = 15.0;

/// Resolves the near/far ambiguity (Eq. 14): the best-scoring raster hypothesis and its mirror
/// explain the same peaks; the working-range rule or the colour phase picks one.
fn resolve_branch(
    hyps: &[lattice::Hypothesis],
    prior: &lattice::Prior,
    phases: &spectrum::Memo<'_>,
    layout: &lattice::PhaseLayout,
    expected: (f64, f64),
    optics: &Optics,
    options: &EstimateOptions,
) -> Result<Branch, EstimateError> {
    let fc = optics.cfa_frequency();
    let side_of = |h: &lattice::Hypothesis| {
        let mean_fp = (h.fpx[0].hypot(h.fpx[1]) + h.fpy[0].hypot(h.fpy[1])) / 2.0;
        if mean_fp < fc { Side::Near } else { Side::Far }
    };
    let dist_of = |h: &lattice::Hypothesis| {
        let (smin, _) = geometry::centre_singular_values(h.fpx, h.fpy);
        optics.focused_distance_mm(smin, options.lens_correction).0
    };
    // Candidates: every plausible hypothesis equivalent to the best-scoring one (same
    // predicted peaks: lattice shifts of f_pX, f_pY and the near/far mirror).
    let top = hyps[0].score;
    let mut variants: Vec<lattice::Hypothesis> = Vec::new();
    for h in hyps
        .iter()
        .filter(|h| h.score >= top - 1e-6 * top.abs().max(1.0))
    {
        for v in lattice::equivalents(h, prior) {
            let dup = variants.iter().any(|u| {
                geometry::dist2(u.fpx, v.fpx) < 1e-6 && geometry::dist2(u.fpy, v.fpy) < 1e-6
            });
            if !dup {
                variants.push(v);
            }
        }
    }
    if variants.is_empty() {
        variants.push(hyps[0].clone());
    }
    let mut cands = Vec::new();
    for h in &variants {
        let (err, id_err) = phase_error(h, phases, layout);
        let fx = h.best_pure(true).or_else(|| h.features.first().copied());
        let fy = h.best_pure(false);
        cands.push(BranchCandidate {
            k_x: fx.map_or([f64::NAN; 2], |f| f.k),
            k_y: fy.map_or(lattice::alias(h.fpx, h.fpy, 0, 1, fc).1, |f| f.k),
            side: side_of(h),
            roll_deg: h.polar_roll().to_degrees(),
            distance_mm: dist_of(h),
            phase_error_deg: err.unwrap_or(f64::NAN),
            identity_phase_error_deg: id_err.unwrap_or(f64::NAN),
            poi_residual_cyc_per_px: f64::NAN,
        });
    }
    // Which peak is which raster: when some hypothesis fits its CFA-only phases closely, those
    // that fit clearly worse are out (at large rolls the two rasters' peaks are otherwise
    // interchangeable). Hypotheses without such a feature are kept.
    let best_id = cands
        .iter()
        .map(|c| c.identity_phase_error_deg)
        .filter(|e| e.is_finite())
        .fold(f64::INFINITY, f64::min);
    let keep: Vec<bool> = cands
        .iter()
        .map(|c| {
            best_id > IDENTITY_TRUST_DEG
                || !c.identity_phase_error_deg.is_finite()
                || c.identity_phase_error_deg <= best_id + IDENTITY_PHASE_MARGIN_DEG
        })
        .collect();
    let mut it = keep.iter();
    variants.retain(|_| *it.next().unwrap_or(&true));
    let mut it = keep.iter();
    cands.retain(|_| *it.next().unwrap_or(&true));
    let hyp_of = variants;
    // Colour phase among a pool: conclusive when the best candidate fits (< 60°) and every
    // other one fits clearly worse (by > 35°).
    let layout_tells_side = expected.0.to_radians().sin().abs() > 0.3;
    // The pool's best colour-phase fit, and whether it is decisive: it fits (< 60°) and every
    // other one fits worse by more than `margin`.
    let decide = |pool: &[usize], margin: f64| -> (Option<usize>, bool) {
        let mut v: Vec<usize> = pool
            .iter()
            .copied()
            .filter(|&i| cands[i].phase_error_deg.is_finite())
            .collect();
        v.sort_by(|&i, &j| {
            cands[i]
                .phase_error_deg
                .total_cmp(&cands[j].phase_error_deg)
        });
        let Some(&best) = v.first() else {
            return (None, false);
        };
        let e0 = cands[best].phase_error_deg;
        let ok = layout_tells_side
            && e0 < 60.0
            && v.get(1)
                .is_none_or(|&j| cands[j].phase_error_deg - e0 > margin);
        (Some(best), ok)
    };
    let by_phase = |pool: &[usize]| decide(pool, 35.0);
    let all: Vec<usize> = (0..cands.len()).collect();
    let (phase_pick, conclusive) = by_phase(&all);
    let indicated_side = if conclusive {
        phase_pick.map(|i| cands[i].side)
    } else {
        None
    };
    let min_roll = |pool: &[usize]| {
        pool.iter()
            .copied()
            .min_by(|&i, &j| cands[i].roll_deg.abs().total_cmp(&cands[j].roll_deg.abs()))
    };

    let allowed = |c: &BranchCandidate, rule: BranchRule| rule.allows(c);
    // The paper's model: the X fundamental aliases against g_X and the Y one against g_Y
    // (`natural`); a variant whose fundamental lies just across the alias cell (roll ≈ ±25°
    // near d_c) stays a contender, decided by the colour phase.
    let excess = |h: &lattice::Hypothesis| {
        let kx = [fc - h.fpx[0], -h.fpx[1]];
        let ky = [-h.fpy[0], -fc - h.fpy[1]];
        [kx[0], kx[1], ky[0], ky[1]]
            .iter()
            .map(|v| (v.abs() - fc / 2.0).max(0.0))
            .fold(0.0, f64::max)
    };
    let mut decided_by = "working range";
    let rule = match options.branch {
        BranchRule::ColourPhase if conclusive => BranchRule::ColourPhase,
        BranchRule::ColourPhase => {
            decided_by = "working range (colour phase inconclusive, near side assumed)";
            BranchRule::Near
        }
        r => r,
    };
    let mut pool: Vec<usize> = (0..cands.len())
        .filter(|&i| allowed(&cands[i], rule))
        .collect();
    if pool.is_empty() && options.branch == BranchRule::ColourPhase {
        // Nothing on the near side (large roll): any side.
        pool = (0..cands.len()).collect();
    }
    let near_cell: Vec<usize> = pool
        .iter()
        .copied()
        .filter(|&i| excess(&hyp_of[i]) < 0.06 * fc)
        .collect();
    if !near_cell.is_empty() {
        pool = near_cell;
    }
    // Within the paper-model (natural) variants a smaller colour margin decides.
    // ColourPhase: all paper-model variants; a working-range rule: those it allows.
    let natural_pool: Vec<usize> = (0..cands.len())
        .filter(|&i| excess(&hyp_of[i]) == 0.0)
        .filter(|&i| options.branch == BranchRule::ColourPhase || allowed(&cands[i], rule))
        .collect();
    let natural_pick = match decide(&natural_pool, 15.0) {
        (Some(a), true) => Some(a),
        _ => None,
    };
    let chosen = match by_phase(&pool) {
        _ if natural_pick.is_some()
            && ((options.branch == BranchRule::ColourPhase && !conclusive)
                || (options.branch != BranchRule::ColourPhase
                    && options.colour_identification)) =>
        {
            decided_by = if options.branch == BranchRule::ColourPhase {
                "colour phase among the paper-model variants"
            } else {
                "working range + colour phase among the paper-model variants"
            };
            natural_pick
        }
        (Some(i), true)
            if options.colour_identification || options.branch == BranchRule::ColourPhase =>
        {
            if options.branch == BranchRule::ColourPhase {
                decided_by = "colour phase";
            }
            Some(i)
        }
        _ => {
            let natural: Vec<usize> = pool
                .iter()
                .copied()
                .filter(|&i| excess(&hyp_of[i]) == 0.0)
                .collect();
            let p = if natural.is_empty() { &pool } else { &natural };
            if p.len() > 1 {
                decided_by = "working range + minimum roll";
            }
            min_roll(p)
        }
    };
    let Some(chosen) = chosen else {
        return Err(EstimateError::Inconsistent(format!(
            "no hypothesis satisfies the working-range rule {:?}",
            options.branch
        )));
    };
    let h = hyp_of[chosen].clone();
    let c = cands[chosen];
    let fx = h.best_pure(true).or_else(|| h.features.first().copied());
    let fy = h.best_pure(false);
    let (mx, rx) = fx.map_or((f64::NAN, f64::NAN), |f| phases.relative_phase_deg(f.k));
    let my = fy.map_or(f64::NAN, |f| phases.relative_phase_deg(f.k).0);
    let colour = ColourPhaseReport {
        measured_x_deg: mx,
        measured_y_deg: my,
        amplitude_ratio_x: rx,
        expected_near_x_deg: fx.map_or(expected.0, |f| {
            lattice::expected_phase_deg(layout, f.n, f.m, f.g)
        }),
        expected_y_deg: fy.map_or(expected.1, |f| {
            lattice::expected_phase_deg(layout, f.n, f.m, f.g)
        }),
        conclusive,
        indicated_side,
    };
    let report = BranchReport {
        rule: format!("{:?}", options.branch),
        side: c.side,
        decided_by: decided_by.into(),
        candidates: cands,
        chosen,
    };
    Ok(Branch {
        hyp: h,
        report,
        colour,
        conclusive: decided_by.starts_with("colour phase"),
        variants: hyp_of,
    })
}

/// The outcome of [`resolve_branch`].
struct Branch {
    /// The chosen reading.
    hyp: lattice::Hypothesis,
    /// The decision, for the diagnostics.
    report: BranchReport,
    /// The colour phases behind it.
    colour: ColourPhaseReport,
    /// Whether the colour phase decided (not a working-range assumption or the least roll).
    conclusive: bool,
    /// Every candidate reading, in the order of `report.candidates`.
    variants: Vec<lattice::Hypothesis>,
}
