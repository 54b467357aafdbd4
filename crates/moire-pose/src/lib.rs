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

pub use channel::{ChannelChoice, ChannelScore, analysis_planes, select_channel};
pub use diagnostics::Diagnostics;
pub use errors::EstimateError;
pub use image_ops::{Channel, Rect, centre_part, decode_photo};
pub use image_view::ImageView;
pub use options::{BranchRule, EstimateOptions, Mode};
pub use roi::roi_side_px;

use branch::{Branch, resolve_branch};
use centre::{measure_centre, peak_report};
use confidence::confidence;
use poi::{CentreReading, Ctx, read_centre};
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
    let pool = &fft.pool;
    let rgb = image.rgb_planes_in(centre, pool);
    let band_lo = options.min_cycles / centre.width as f64;
    let band_hi = options.max_thumbnail_frac * fc;
    let mut prep_rgb = spectrum::prepare_in(&rgb, pool);
    let ChannelChoice {
        channel,
        scores: channel_scores,
        spectrum: centre_spectrum,
    } = select_channel(fft, &prep_rgb, options.channel, band_lo, band_hi);
    let planes = analysis_planes(&rgb, channel, options.enhance, pool);
    pool.give_planes(rgb);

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
    pool.give_planes(planes);
    // The colour phase's R and B planes, prepared alike.
    let prep_rb = spectrum::Prepared {
        planes: vec![
            std::mem::take(&mut prep_rgb.planes[0]),
            std::mem::take(&mut prep_rgb.planes[2]),
        ],
        ..prep_rgb
    };
    pool.give_real(std::mem::take(&mut prep_rgb.planes[1]));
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
                let (pose, report, note) = field::fit_field(&field::Inputs {
                    image,
                    fft,
                    camera,
                    optics: &optics,
                    options,
                    channel,
                    principal,
                    hyp: &hyp,
                    hyps: &hyps,
                    prior: &prior,
                    phases: &phases,
                    layout: &layout,
                    expected,
                    centre_memo: &centre_memo,
                    branch: &diag.branch,
                    centre_pose,
                    ml_pose,
                })?;
                diag.notes.extend(note);
                let sigma = report.sigma[0];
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
    pool.give_prepared(prep_rb);
    pool.give_prepared(centre_meas.prep);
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

/// Factor by which a rival reading's POI misfit must beat the chosen one's to replace it.
const POI_RIVAL_MARGIN: f64 = 2.0;
