//! # moire-pose
//!
//! The MoiréPose estimator (MobiCom 2022, `shared/paper/moirepose.md` §5–§7): the camera's
//! 6-DoF pose relative to the screen's virtual origin from the moiré that the camera's colour
//! filter array (CFA) makes with the projected screen raster.
//!
//! Use: [`Estimator::new`] once per camera, screen and option set (it keeps the FFT plans and
//! a pool of region-sized buffers), then [`Estimator::estimate`] per photo on a borrowed
//! [`ImageView`] (8-bit sRGB or 16-bit linear, any stride; only the centre part and the ROIs
//! are read). [`estimate`] does both, keeping the thread's last estimator.
//!
//! Pipeline (`run`, in this order; each stage is a module, and the modules form no cycle):
//! 1. Centre part and channel, §5.1: [`image_ops::centre_part`], [`channel`] (the moiré is
//!    chromatic: the candidate colour combination whose two clusters are strongest, candidates
//!    that cannot win skipped by an exact bound), optional enhancement
//!    [`image_ops::enhance_paper`].
//! 2. Spectrum and peaks, §5.2 / Eq. 5: `centre` over [`spectrum`] (Hann-windowed FFT,
//!    adaptive binarisation into impulse clusters), with the thumbnail path of §6.3 / Eq. 11
//!    ([`thumbnail`]) for peaks above the direct band.
//! 3. Lattice labelling: [`lattice::search`] explains every peak as an alias of a raster
//!    harmonic under one projected raster `M = [f_pX f_pY]`, against the lattice points the
//!    analysis channel carries ([`geometry::CfaLattice`]: green's quincunx, R/B's square).
//! 4. Side and identity (Eq. 14 ambiguity): `branch`, by the B-vs-R colour phase
//!    ([`colour_phase::expected_phase_deg`]) and the working-range rule ([`BranchRule`]);
//!    the reading is refused where its peaks are screen content or its CFA-only colour phases
//!    fit worse than chance ([`EstimateError::check`] names each refusal).
//! 5. Distance (Eq. 9, vector form: the smaller singular value of `M`, thin lens),
//!    POIs and multilateration (§6.2, Eq. 10: [`geometry::multilaterate`]), the centre pose
//!    (§7) and the roll of Eq. 12 ([`geometry::roll_from_eq12`], a diagnostic): `poi`, whose
//!    POI field check chooses among rival readings.
//! 6. Full mode: the field fit of distance, tilts and roll to a grid of ROIs (`field`, with
//!    the fits in [`full`], ROI spectra in `roi`, the simplex in [`simplex`]).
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
pub mod colour_phase;
mod confidence;
pub mod diagnostics;
pub mod errors;
mod field;
pub mod full;
pub mod geometry;
pub mod image_ops;
pub mod image_view;
pub mod lattice;
pub mod options;
mod poi;
pub mod pool;
mod roi;
mod simd;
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

pub use channel::{ChannelChoice, ChannelScore, PairRule, analysis_planes, select_channel};
pub use diagnostics::Diagnostics;
pub use errors::{Check, EstimateError};
pub use image_ops::{Channel, Rect, centre_part, decode_photo};
pub use image_view::ImageView;
pub use options::{BranchRule, EstimateOptions, Mode};
pub use roi::roi_side_px;

use branch::resolve_branch;
use centre::{measure_centre, peak_report};
use confidence::confidence;
use poi::{CentreReading, Ctx, Reading, choose_reading};
use track::refine_hypothesis;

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
    /// (residual scatter through the Jacobian; [`diagnostics::FullReport::sigma`]) times
    /// [`EstimateOptions::full_sigma_scale`], the factor measured across the 28 pairs for the
    /// ROI features' correlated errors. Paper mode: the centre's Cramér–Rao-style
    /// floor combined with the perspective error of the centre part on a tilted screen,
    /// `d·(tan θ·tan φ)²` (θ the centre's tilt, φ the centre part's half-angle).
    pub sigma_distance_mm: f64,
    /// Estimator used.
    pub mode: Mode,
    /// What was measured and decided.
    pub diagnostics: Diagnostics,
}

/// Smallest accepted short side of the photo, px (centre part ≥ 64 px).
pub const MIN_IMAGE_SIDE_PX: u32 = 192;

/// Estimates the camera pose from a photo of the screen: [`Estimator::estimate`] of an
/// [`Estimator`] for `camera`, `screen` and `options`. The calling thread keeps the last such
/// estimator (its FFT plans and its buffers, about ten centre-part-sized arrays), so a loop
/// over photos of the same devices and options builds it once; other devices or options
/// replace it. Callers that want to own that memory keep an [`Estimator`] themselves.
///
/// # Errors
/// As [`Estimator::new`] and [`Estimator::estimate`].
pub fn estimate<'a>(
    image: impl Into<ImageView<'a>>,
    camera: &Camera,
    screen: &Screen,
    options: &EstimateOptions,
) -> Result<PoseEstimate, EstimateError> {
    thread_local! {
        static LAST: std::cell::RefCell<Option<Estimator>> = const { std::cell::RefCell::new(None) };
    }
    let image = image.into();
    LAST.with(|last| {
        let mut last = last.borrow_mut();
        let fits =
            |e: &Estimator| e.camera == *camera && e.screen == *screen && e.options == *options;
        if !last.as_ref().is_some_and(fits) {
            *last = Some(Estimator::new(camera, screen, options)?);
        }
        match &*last {
            Some(e) => e.estimate(&image),
            None => Estimator::new(camera, screen, options)?.estimate(&image),
        }
    })
}

/// The estimator for one camera, screen and option set, built once and used for any number of
/// photos: it keeps the FFT plans of the region sizes it has seen and a pool of region-sized
/// buffers (the centre part's arrays are megasamples; reusing them spares the page faults and
/// zeroing of fresh ones on every photo).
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
    /// [`EstimateError::InvalidDevice`], [`EstimateError::InvalidOption`].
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
    /// [`EstimateError::ScreenContent`], [`EstimateError::ColourIdentity`],
    /// [`EstimateError::RivalReadings`], [`EstimateError::SideUndecided`],
    /// [`EstimateError::NonFinite`], [`EstimateError::Solver`];
    /// [`EstimateError::check`] names the check.
    pub fn estimate(&self, image: &ImageView<'_>) -> Result<PoseEstimate, EstimateError> {
        run(*image, &self.camera, &self.screen, &self.options, &self.fft)
    }
}

/// The pipeline of [`Estimator::estimate`] on validated devices and options: the stages in
/// the order of the module list above, each a typed value handed to the next.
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
    let mut notes = Vec::new();

    // 1–2. Centre part and channel (§5.1); spectrum and peaks (§5.2, Eq. 5), with the
    //      thumbnail path (§6.3).
    let centre = analyse_centre(image, Optics::new(camera, screen), options, fft, &mut notes)?;
    branch::check_primaries(centre.blue_red_ratio, options)?;
    let optics = &centre.optics;
    let phases = spectrum::Memo::new(&centre.prep_rb);
    let centre_memo = spectrum::Memo::new(&centre.meas.prep);

    // 3. Lattice labelling: one projected raster explaining every peak.
    let prior = lattice_prior(options, optics, centre.rect.width, centre.meas.band_used);
    let hyps = lattice::search(&centre.meas.peaks, &prior);
    if hyps.is_empty() {
        return Err(EstimateError::NoRaster {
            peaks: centre.meas.peaks.len(),
        });
    }

    // 4. Side and identity by the colour phase (the Eq. 14 ambiguity) and the branch rule.
    let layout = colour_phase::PhaseLayout::new(camera, screen);
    let expected = colour_phase::expected_phases_deg(camera, screen);
    let mut branch = resolve_branch(&hyps, &prior, &phases, &layout, expected, optics, options)?;
    branch::check_reading(&branch, options)?;
    refine_hypothesis(&mut branch.hyp, &centre_memo, options.subbin);

    // 5. Distance (Eq. 9), POIs and multilateration (§6.2, Eq. 10), the centre pose (§7); the
    //    POIs' field check chooses among rival readings.
    let ctx = centre.context(image, fft, camera, options);
    let Reading {
        hyp,
        reading,
        report,
        colour,
    } = choose_reading(&ctx, branch, &centre_memo)?;
    notes.extend(reading.notes.iter().cloned());
    let mut diag = Diagnostics {
        band_cyc_per_px: centre.reported_band,
        channel_scores: centre.channel_scores.clone(),
        centre_clusters: centre.meas.clusters.clone(),
        centre_peaks: centre.meas.peaks.clone(),
        thumbnail: centre.meas.thumbnail.clone(),
        ..centre_diagnostics(&ctx, &reading, &hyp, report, colour, notes)
    };
    // The reading's colour phases, once the reading is final (the full mode checks the
    // explanation its field fit chooses).
    if options.mode == Mode::Paper {
        branch::colour_check_report(&diag.branch, options)?;
    }

    // 6. The pose: the paper's centre pose, or the full model's field fit.
    let (pose, sigma_distance_mm) = match options.mode {
        Mode::Paper => paper_pose(&reading, optics, centre.rect.width, options)?,
        Mode::Full => {
            let (pose, report, note) = field::fit_field(&field::Inputs {
                ctx: &ctx,
                hyp: &hyp,
                hyps: &hyps,
                prior: &prior,
                phases: &phases,
                layout: &layout,
                expected,
                centre_memo: &centre_memo,
                branch: &diag.branch,
                centre_pose: reading.centre_pose,
                ml_pose: reading.ml_pose,
            })?;
            diag.notes.extend(note);
            let sigma = report.sigma[0];
            full::check_sigma(sigma, pose.distance_mm, options)?;
            diag.full = Some(report);
            (pose, options.full_sigma_scale * sigma)
        }
    };
    let position_mm: [f64; 3] = pose.camera_position_rel_mm().into();
    for v in position_mm {
        finite(v, "position")?;
    }

    // 7. Confidence and diagnostics.
    diag.confidence = confidence(&diag, options, pose.distance_mm);
    drop(ctx);
    centre.give_back(&fft.pool);
    Ok(PoseEstimate {
        position_mm,
        axes: pose.axes(),
        distance_mm: pose.distance_mm,
        roll_deg: pose.roll_deg,
        yaw_deg: pose.yaw_deg,
        pitch_deg: pose.pitch_deg,
        sigma_distance_mm,
        mode: options.mode,
        diagnostics: diag,
    })
}

/// Stages 1–2 of [`run`]: the centre part, its analysis channel and the channel's optics,
/// the spectrum's peaks, and the R and B planes the colour phase reads.
struct CentreAnalysis {
    /// The centre part (§5.1), image pixels.
    rect: Rect,
    /// The channel and the optics of its CFA sub-lattice.
    channel: Channel,
    optics: Optics,
    /// Each candidate channel's score.
    channel_scores: Vec<ChannelScore>,
    /// Mean blue-to-red ratio of the centre part, linear (which primaries light the screen).
    blue_red_ratio: f64,
    /// The band searched for peaks, as reported: `[min_cycles / side, upper]` cycles/px, the
    /// upper edge the thumbnail's where the thumbnail path is on, else the direct band's.
    reported_band: [f64; 2],
    /// Peaks, clusters, thumbnail and the analysis planes, prepared.
    meas: centre::CentreMeasurement,
    /// The R and B planes of the centre part, prepared as the channel selection prepared them.
    prep_rb: spectrum::Prepared,
}

impl CentreAnalysis {
    /// The context of the POI and field stages over this centre part of `image`.
    fn context<'a>(
        &'a self,
        image: ImageView<'a>,
        fft: &'a spectrum::Fft,
        camera: &'a Camera,
        options: &'a EstimateOptions,
    ) -> Ctx<'a> {
        let (w, h) = image.dimensions();
        Ctx {
            image,
            fft,
            camera,
            optics: &self.optics,
            options,
            channel: self.channel,
            centre: self.rect,
            principal: [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0],
            prep: &self.meas.prep,
            rois: Default::default(),
        }
    }

    /// Returns the prepared planes to the pool.
    fn give_back(self, pool: &pool::Pool) {
        pool.give_prepared(self.prep_rb);
        pool.give_prepared(self.meas.prep);
    }
}

/// The centre part of the photo, its channel (the candidate whose moiré clusters are
/// strongest, or the requested one), and its spectrum's peaks.
///
/// # Errors
/// The centre measurement's: no moiré, or a moiré outside the band.
fn analyse_centre(
    image: ImageView<'_>,
    optics: Optics,
    options: &EstimateOptions,
    fft: &spectrum::Fft,
    notes: &mut Vec<String>,
) -> Result<CentreAnalysis, EstimateError> {
    let (w, h) = image.dimensions();
    let fc = optics.cfa_frequency();
    let pool = &fft.pool;
    let rect = centre_part(w, h);
    let band = [
        options.min_cycles / rect.width as f64,
        options.max_thumbnail_frac * fc,
    ];
    let rgb = image.rgb_planes_in(rect, pool);
    let mean = |p: &image_ops::Plane| p.data.iter().sum::<f64>() / p.data.len().max(1) as f64;
    let blue_red_ratio = mean(&rgb[2]) / mean(&rgb[0]);
    let mut prep_rgb = spectrum::prepare_in(&rgb, pool);
    let choice = select_channel(
        fft,
        &prep_rgb,
        options.channel,
        band[0],
        band[1],
        &options.pair_rule,
    );
    let channel = choice.channel;
    let planes = analysis_planes(&rgb, channel, options.enhance, pool);
    pool.give_planes(rgb);
    // The enhancement changes the planes: their spectrum is not the selection's.
    let known = choice.spectrum.filter(|_| !options.enhance);
    let meas = measure_centre(
        fft,
        &planes,
        known,
        options,
        band[0],
        fc,
        optics.harmonics,
        optics.with_channel(channel).lattice,
        notes,
    )?;
    pool.give_planes(planes);
    Ok(CentreAnalysis {
        rect,
        channel,
        // The aliases of the chosen channel's samples lie on its own CFA sub-lattice's points.
        optics: optics.with_channel(channel),
        channel_scores: choice.scores,
        blue_red_ratio,
        reported_band: [
            band[0],
            if options.thumbnail {
                band[1]
            } else {
                options.max_direct_frac * fc
            },
        ],
        meas,
        prep_rb: colour_phase_planes(&mut prep_rgb, pool),
    })
}

/// The lattice search's prior from the options, for a centre part of `side_px` whose peaks
/// were searched up to `band_used` cycles/px.
fn lattice_prior(
    options: &EstimateOptions,
    optics: &Optics,
    side_px: u32,
    band_used: f64,
) -> lattice::Prior {
    let bin = 1.0 / side_px as f64;
    let fc = optics.cfa_frequency();
    lattice::Prior {
        fc,
        lattice: optics.lattice,
        harmonics: optics.harmonics,
        // A raster slower than (1 − max_thumbnail_frac)·f_c is nearer the origin than any
        // lattice point by more than the band's edge (the nearest non-zero point lies f_c away):
        // none of its aliases is an in-band moiré, so a reading there is screen content or a
        // harmonic read as the fundamental, never a pose to return.
        fp_range: [
            options.raster_frac_range[0].max(1.0 - options.max_thumbnail_frac) * fc,
            options.raster_frac_range[1] * fc,
        ],
        max_roll: options.max_roll_deg.to_radians(),
        min_sv_ratio: options.max_tilt_deg.to_radians().cos(),
        tol: options.peak_match_bins * bin,
        penalty_band: [
            options.min_cycles * bin,
            options.penalty_band_frac * band_used,
        ],
    }
}

/// The colour phase's R and B planes (prepared as the channel selection prepared them), taken
/// from the prepared R, G, B planes; the G plane goes back to the pool.
fn colour_phase_planes(prep_rgb: &mut spectrum::Prepared, pool: &pool::Pool) -> spectrum::Prepared {
    let rb = spectrum::Prepared {
        planes: vec![
            std::mem::take(&mut prep_rgb.planes[0]),
            std::mem::take(&mut prep_rgb.planes[2]),
        ],
        ..*prep_rgb
    };
    pool.give_real(std::mem::take(&mut prep_rgb.planes[1]));
    rb
}

/// The paper mode's answer: the centre pose, refused when the POIs misfit it. Its distance
/// error combines the centre's Cramér–Rao floor with the perspective term of a tilted screen
/// ([`perspective_sigma_mm`]).
///
/// # Errors
/// [`EstimateError::Blended`] when a fundamental of the centre part's reading was blended there;
/// [`EstimateError::FieldMisfit`] when the POI residual exceeds the option's limit or there is
/// none.
fn paper_pose(
    reading: &CentreReading,
    optics: &Optics,
    centre_side_px: u32,
    options: &EstimateOptions,
) -> Result<(moire_model::Pose, f64), EstimateError> {
    // No POI fit (too few POIs measured, or the fit failed) leaves the reading unchecked: a
    // refusal, as the full mode's NaN residual is (S4 × C5 at 7.2 m, truth moiré 0.285 beyond
    // the band: a reading 43 % off passed with none).
    if let Some(e) = &reading.blended {
        return Err(e.clone());
    }
    if reading.poi_residual.is_nan() || reading.poi_residual > options.max_residual_cyc_per_px {
        return Err(EstimateError::FieldMisfit {
            region: "centre and POIs",
            residual_cyc_per_px: reading.poi_residual,
            limit_cyc_per_px: options.max_residual_cyc_per_px,
        });
    }
    if reading.poi_posture_deg > options.max_poi_posture_deg {
        return Err(EstimateError::PoiPosture {
            difference_deg: reading.poi_posture_deg,
            limit_deg: options.max_poi_posture_deg,
        });
    }
    let pose = reading.centre_pose;
    let perspective = perspective_sigma_mm(
        pose.distance_mm,
        reading.centre_tilt_deg,
        optics,
        centre_side_px,
    );
    Ok((pose, reading.centre_sigma.hypot(perspective)))
}

/// The paper mode's model error of distance, mm: `d·(tan θ·tan φ)²` for a screen tilted by `θ`
/// (the centre's own tilt, degrees) seen through a centre part of half-angle `φ`
/// (`tan φ = ½·side·c/f`).
///
/// Why: Eq. 9 reads the distance off the centre part's one spectral peak, the mean of the
/// local raster frequency over the part. On a tilted screen the depth of the rays across the
/// part varies by `±tan θ·tan φ` of the distance; the first-order part of the frequency's
/// variation averages out over the symmetric window, the second-order part does not and
/// biases the peak by a fraction of order `(tan θ·tan φ)²`. The coefficient 1 is the order of
/// magnitude, not fitted (crates/moire-pose/README.md, "Standard errors and confidence", gives
/// the measured |error|/σ).
fn perspective_sigma_mm(
    distance_mm: f64,
    tilt_deg: f64,
    optics: &Optics,
    centre_side_px: u32,
) -> f64 {
    let tan_phi = 0.5 * centre_side_px as f64 * optics.pixel_pitch_mm / optics.focal_length_mm;
    distance_mm * (tilt_deg.to_radians().tan() * tan_phi).powi(2)
}

/// The diagnostics of the centre reading (the band, channel scores, clusters and thumbnail
/// are the caller's).
fn centre_diagnostics(
    ctx: &Ctx<'_>,
    r: &CentreReading,
    hyp: &lattice::Hypothesis,
    branch: diagnostics::BranchReport,
    colour_phase: diagnostics::ColourPhaseReport,
    notes: Vec<String>,
) -> Diagnostics {
    let (w, h) = ctx.image.dimensions();
    Diagnostics {
        image_size_px: [w, h],
        centre_part: ctx.centre,
        channel: ctx.channel,
        channel_scores: Vec::new(),
        enhanced: ctx.options.enhance,
        band_cyc_per_px: [0.0; 2],
        centre_x: peak_report(r.k_x, r.snr_x, r.sigma_fx),
        centre_y: peak_report(r.k_y, r.snr_y, r.sigma_fy),
        centre_clusters: Vec::new(),
        centre_peaks: Vec::new(),
        thumbnail: None,
        colour_phase,
        branch,
        raster: hyp.clone(),
        image_distance_mm: r.v,
        critical_distance_mm: ctx.optics.critical_distance_mm(ctx.options.lens_correction),
        centre_distance_mm: r.d0,
        centre_sigma_distance_mm: r.centre_sigma,
        centre_tilt_deg: r.centre_tilt_deg,
        pois: r.pois.clone(),
        multilateration_residual_mm: r.ml_residual,
        poi_residual_cyc_per_px: r.poi_residual,
        poi_posture_deg: r.poi_posture_deg,
        multilateration_distance_mm: r.dist_ml,
        roll_eq12_deg: r.roll_eq12,
        roll_vectors_deg: [r.roll_x.to_degrees(), r.roll_y.to_degrees()],
        full: None,
        confidence: 0.0,
        notes,
    }
}
