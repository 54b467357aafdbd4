//! # moire-pose
//!
//! The MoiréPose estimator (MobiCom 2022, `shared/paper/moirepose.md` §5–§7): the camera's
//! 6-DoF pose relative to the screen's virtual origin from the moiré that the camera's colour
//! filter array (CFA) makes with the projected screen raster.
//!
//! Use: [`Estimator::new`] once per camera, screen and option set (it keeps the FFT plans),
//! then [`Estimator::estimate`] per photo on a borrowed [`ImageView`] (8-bit sRGB or 16-bit
//! linear, any stride; only the centre part and the ROIs are read). [`estimate`] does both.
//!
//! Pipeline (`run`, in this order; each stage is a module):
//! 1. Centre part and channel, §5.1: [`image_ops::centre_part`], [`channel`] (the moiré is
//!    chromatic: the candidate colour combination whose two clusters are strongest), optional
//!    enhancement [`image_ops::enhance_paper`].
//! 2. Spectrum and peaks, §5.2 / Eq. 5: `centre` over [`spectrum`] (Hann-windowed FFT,
//!    adaptive binarisation into impulse clusters), with the thumbnail path of §6.3 / Eq. 11
//!    ([`thumbnail`]) for peaks above the direct band.
//! 3. Lattice labelling: [`lattice::search`] explains every peak as an alias of a raster
//!    harmonic under one projected raster `M = [f_pX f_pY]`.
//! 4. Side and identity (Eq. 14 ambiguity): `branch`, by the B-vs-R colour phase
//!    ([`lattice::expected_phase_deg`]) and the working-range rule ([`BranchRule`]).
//! 5. Distance (Eq. 9, vector form: the smaller singular value of `M`, thin lens),
//!    POIs and multilateration (§6.2, Eq. 10: [`geometry::multilaterate`]) and the centre
//!    pose (§7): `poi`; the POI field check chooses among rival readings.
//! 6. Full mode: the field fit of distance, tilts and roll to a grid of ROIs ([`full`], ROI
//!    spectra in `roi`, simplex in [`simplex`]).
//! 7. Confidence and diagnostics: `confidence`, [`diagnostics`].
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

mod branch;
mod centre;
pub mod channel;
mod confidence;
pub mod diagnostics;
pub mod errors;
pub mod full;
pub mod geometry;
pub mod image_ops;
pub mod image_view;
pub mod lattice;
pub mod options;
mod poi;
mod roi;
pub mod simplex;
pub mod spectrum;
pub mod thumbnail;
mod track;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod testutil;

use moire_model::{Axes, Camera, Screen};
use serde::Serialize;

pub use channel::{ChannelChoice, analysis_planes, select_channel};
pub use diagnostics::Diagnostics;
pub use errors::EstimateError;
pub use image_ops::{Channel, Rect, centre_part, decode_photo};
pub use image_view::ImageView;
pub use options::{BranchRule, EstimateOptions, Mode};
pub use roi::roi_side_px;

use branch::{Branch, IDENTITY_PHASE_MARGIN_DEG, IDENTITY_TRUST_DEG, resolve_branch};
use centre::{measure_centre, peak_report};
use confidence::confidence;
use poi::{CentreReading, Ctx, read_centre};
use track::{full_track, refine_hypothesis};

use diagnostics::BranchReport;
use errors::finite;
use geometry::Optics;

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
    /// [`EstimateError::OutOfBand`], [`EstimateError::NoRaster`],
    /// [`EstimateError::OutsideWorkingRange`], [`EstimateError::FieldMisfit`],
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
        return Err(EstimateError::NoRaster {
            peaks: centre_meas.peaks.len(),
        });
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
            branch.poi_override = Some(diagnostics::PoiOverride {
                chosen_residual_cyc_per_px: r.poi_residual,
                replaced_residual_cyc_per_px: reading.poi_residual,
            });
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
                    return Err(EstimateError::FieldMisfit {
                        region: "centre and POIs",
                        residual_cyc_per_px: poi_residual,
                        limit_cyc_per_px: options.max_residual_cyc_per_px,
                    });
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
                            return Err(full::no_start());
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
                        return Err(first_err.unwrap_or_else(full::no_start));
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
                        return Err(last_err.unwrap_or_else(full::no_start));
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
                    return Err(EstimateError::FieldMisfit {
                        region: "ROI grid",
                        residual_cyc_per_px: rms,
                        limit_cyc_per_px: options.max_residual_cyc_per_px,
                    });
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
