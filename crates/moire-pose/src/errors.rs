//! The typed failures of the estimator. Every failure is reported as an [`EstimateError`]; the
//! estimator never panics on bad input and never returns a made-up pose.

use serde::Serialize;
use thiserror::Error;

/// Why no pose could be estimated.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EstimateError {
    /// The bytes are not a decodable PNG/JPEG image (or exceed the decoder limits).
    #[error("cannot decode the photo: {0}")]
    Decode(String),
    /// The pixel buffer does not match the layout it was described with (too short, or a
    /// stride shorter than a row).
    #[error("invalid image buffer: {0}")]
    InvalidImage(String),
    /// The image is too small for a centre part and ROIs of useful size.
    #[error(
        "image is {width_px}×{height_px} px; at least {min_side_px} px on the short side are needed"
    )]
    ImageTooSmall {
        /// Image width in pixels.
        width_px: u32,
        /// Image height in pixels.
        height_px: u32,
        /// Smallest accepted short side in pixels.
        min_side_px: u32,
    },
    /// The camera or screen description is physically implausible.
    #[error("invalid {device} description: field `{field}`: {message}")]
    InvalidDevice {
        /// `camera` or `screen`.
        device: &'static str,
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// No spectral peak stands out of the background in the analysed region: no moiré.
    #[error("no moiré found in {region}: best peak SNR {best_snr:.1} below {min_snr:.1}")]
    NoMoire {
        /// Which region was analysed (`centre part`, `ROI I_L`, …).
        region: String,
        /// Peak-to-background power ratio of the best candidate.
        best_snr: f64,
        /// Required ratio.
        min_snr: f64,
    },
    /// A moiré peak was found, but its frequency lies outside the band that can be resolved
    /// (too close to the critical distance, or too far from it: a peak beyond the band's far
    /// edge stronger than any in it, [`crate::EstimateOptions::max_beyond_band_power_ratio`]).
    #[error(
        "moiré frequency {frequency_cyc_per_px:.4} cycles/px is outside the resolvable band [{min_cyc_per_px:.4}, {max_cyc_per_px:.4}]"
    )]
    OutOfBand {
        /// The measured frequency magnitude in cycles per pixel.
        frequency_cyc_per_px: f64,
        /// Lower edge of the band.
        min_cyc_per_px: f64,
        /// Upper edge of the band.
        max_cyc_per_px: f64,
    },
    /// No projected raster explains the centre part's peaks as aliases of its harmonics: the
    /// peaks are not a screen raster's moiré (screen content, or a raster the model lacks).
    #[error("no raster explains the centre part's {peaks} peaks as moiré")]
    NoRaster {
        /// Peaks found in the centre part.
        peaks: usize,
    },
    /// The readings of the centre's peaks all lie outside the working range the branch rule
    /// allows: widen the range or use the colour-phase rule.
    #[error("no reading of the centre's peaks lies in the working range {rule}")]
    OutsideWorkingRange {
        /// The rule in force.
        rule: String,
    },
    /// One pose cannot explain the moiré field (the full mode's ROI grid, or the paper mode's
    /// centre and four POIs): typically a fundamental beyond the resolvable band leaving only
    /// harmonics and neighbouring aliases; or no pose could be fitted at all (too few POIs
    /// measured), which leaves the reading unchecked. Move the camera nearer to or farther
    /// from the critical distance.
    #[error("{}", field_misfit_message(region, *residual_cyc_per_px, *limit_cyc_per_px))]
    FieldMisfit {
        /// `ROI grid` (full mode) or `centre and POIs` (paper mode).
        region: &'static str,
        /// RMS residual of the best pose, cycles/px (NaN where no pose could be fitted).
        residual_cyc_per_px: f64,
        /// The accepted residual (`full_max_residual_cyc_per_px` in full mode,
        /// `max_residual_cyc_per_px` in paper mode), cycles/px.
        limit_cyc_per_px: f64,
    },
    /// The centre's strongest peaks, read as the rasters' fundamentals, are achromatic: blue
    /// and red in phase with equal amplitude, as screen content is (the same image in every
    /// colour) and a fundamental's alias is not (its blue and red samples sit on CFA sites half
    /// a lattice period apart, so their phases differ by the CFA term plus the subpixel offset).
    /// Show a uniform image (white) while measuring.
    #[error(
        "the centre's moiré peaks are screen content, not moiré: blue–red phase {phase_x_deg:.1}° / {phase_y_deg:.1}° (X / Y reading), amplitude ratio {amplitude_ratio:.3}, where moiré would show {expected_x_deg:.0}° / {expected_y_deg:.0}°"
    )]
    ScreenContent {
        /// Measured blue-vs-red phase of the X-raster reading's peak, degrees.
        phase_x_deg: f64,
        /// Measured blue-vs-red phase of the Y-raster reading's peak, degrees.
        phase_y_deg: f64,
        /// Blue-to-red amplitude ratio of the X-raster reading's peak.
        amplitude_ratio: f64,
        /// Phase a moiré alias of the X reading would show, degrees.
        expected_x_deg: f64,
        /// Phase a moiré alias of the Y reading would show, degrees.
        expected_y_deg: f64,
    },
    /// The red or the blue primary is dark (a red, blue, cyan or yellow screen): the centre
    /// part's mean blue-to-red ratio is beyond `max_ratio` or below its inverse, so the dark
    /// primary's plane holds only the others' light through crosstalk and the colour matrix.
    /// The relative phase of the R and B planes is then the same whatever the reading, and
    /// neither the side of `d_c` nor which peak is which raster can be read from it. Show
    /// white (or any mix that lights both red and blue).
    #[error(
        "the red or the blue primary is dark: mean blue-to-red ratio {blue_red_ratio:.3} of the centre part, outside 1/{max_ratio} … {max_ratio}: the colour phase cannot tell the side or the rasters apart"
    )]
    SinglePrimary {
        /// Mean blue-to-red ratio of the centre part (linear).
        blue_red_ratio: f64,
        /// The option `single_primary_max_ratio`.
        max_ratio: f64,
    },
    /// The chosen reading's CFA-only colour phases (features whose blue-vs-red phase is the
    /// CFA term alone, exact whatever the crosstalk, demosaic and colour matrix) fit worse
    /// than chance: its peaks are not this raster's aliases under this reading (typically a fundamental beyond the resolvable band,
    /// or a roll beyond the search's ±`max_roll_deg`, read as another raster).
    #[error(
        "the reading of the centre's peaks contradicts their colour phases: CFA-only phase error {error_deg:.0}°, limit {limit_deg:.0}° (a fundamental beyond the band or a roll beyond the search range)"
    )]
    ColourIdentity {
        /// The reading's `ln SNR`-weighted mean CFA-only phase error, degrees.
        error_deg: f64,
        /// The accepted error (`max_identity_error_deg`), degrees.
        limit_deg: f64,
    },
    /// The chosen reading's side-telling colour phases (features whose expected blue-vs-red
    /// phase differs from its mirror's) fit the mirror side, and better than the reading's own:
    /// the colour phase contradicts the side or the lattice shift the reading took (typically
    /// a working-range fallback near the colour Nyquist, where the true reading is missing
    /// from the candidates).
    #[error(
        "the colour phase contradicts the reading's side: its side phases fit the mirror side by {mirror_error_deg:.0}° (a fit: below {fit_limit_deg:.0}°) and its own by {error_deg:.0}° (at most {margin_deg:.0}° worse allowed)"
    )]
    ColourSide {
        /// The reading's `ln SNR`-weighted mean side-phase error, degrees.
        error_deg: f64,
        /// The same features' error against the mirror side's expected phases, degrees.
        mirror_error_deg: f64,
        /// Below this the mirror side fits (`side_phase_max_error_deg`), degrees.
        fit_limit_deg: f64,
        /// The accepted lead of the mirror side (`side_mirror_margin_deg`), degrees.
        margin_deg: f64,
    },
    /// Paper mode: the centre pose's posture (the centre's tilt and roll, the
    /// multilateration's tilt direction) and the pose one fit to the centre part's and the four
    /// POIs' moiré turn the camera differently by more than the mode can stand behind: the
    /// multilateration's tilt is off (its sign, or a magnitude the centre part alone does not
    /// pin).
    #[error(
        "the centre pose's posture and the POIs' moiré disagree by {difference_deg:.1}° (mean over the camera axes), limit {limit_deg:.1}°"
    )]
    PoiPosture {
        /// Mean angle between the two poses' camera axes, degrees.
        difference_deg: f64,
        /// The accepted difference (`max_poi_posture_deg`), degrees.
        limit_deg: f64,
    },
    /// Full mode: the field fit's distance σ is a larger fraction of the distance than the
    /// mode can stand behind: the moiré field does not pin the pose (typically two
    /// explanations fitting it alike near the band's edge).
    #[error(
        "the field fit does not pin the distance: σ {sigma_mm:.3} mm at {distance_mm:.1} mm, above {:.2} % of it",
        100.0 * limit_frac
    )]
    Unpinned {
        /// The fit's distance σ, mm.
        sigma_mm: f64,
        /// The fitted distance, mm.
        distance_mm: f64,
        /// The accepted σ as a fraction of the distance (`full_max_sigma_frac`).
        limit_frac: f64,
    },
    /// Full mode: the field fit prefers another explanation of the centre's peaks than the
    /// reading the colour phase confirmed, and the two give different distances: the moiré
    /// field is disturbed (screen content modulating the raster, typically), so neither is
    /// trusted. Show a uniform image while measuring.
    #[error(
        "the centre's colour-confirmed reading ({centre_mm:.1} mm) and the field fit's rival reading ({field_mm:.1} mm) differ by more than {:.0} %: the moiré field is disturbed (screen content?)",
        100.0 * limit_frac
    )]
    RivalReadings {
        /// Distance of the centre's reading, mm.
        centre_mm: f64,
        /// Distance of the field fit's reading, mm.
        field_mm: f64,
        /// The accepted relative difference (`full_rival_max_shift_frac`).
        limit_frac: f64,
    },
    /// The colour phase did not tell the side of the critical distance (a layout whose phase
    /// cannot, PenTile: B's moiré is R's turned by 180° on both sides; or an inconclusive
    /// phase, the near side assumed), and the readings of both sides fit: the full mode's
    /// field within its gate, or the paper mode's POIs within theirs, and, where the layout can
    /// tell the side (stripes), neither fits by the rival margin (2×) better than the other. The
    /// photo does not say which side it is (a nearly fronto-parallel view has no perspective
    /// change to tell them).
    #[error(
        "the colour phase does not tell the side of the critical distance here, and the moiré fits both: near {near_mm:.1} mm ({near_rms_cyc_per_px:.1e} cycles/px RMS) and far {far_mm:.1} mm ({far_rms_cyc_per_px:.1e}), limit {limit_cyc_per_px:.1e}"
    )]
    SideUndecided {
        /// Distance of the near-side reading, mm.
        near_mm: f64,
        /// Its residual, cycles/px RMS: the field fit's (full mode) or the POI fit's (paper).
        near_rms_cyc_per_px: f64,
        /// Distance of the far-side reading, mm.
        far_mm: f64,
        /// Its residual, cycles/px RMS.
        far_rms_cyc_per_px: f64,
        /// The gate both are within: `full_max_residual_cyc_per_px` (full mode) or
        /// `max_residual_cyc_per_px` (paper).
        limit_cyc_per_px: f64,
    },
    /// The raster peak a region's measurement needs shares the window's main lobe with a
    /// stronger raster's harmonic ([`crate::lattice::BlendTest::blends`]): the peak found there is a
    /// mixture, and its frequency measures neither raster.
    #[error(
        "in {region} the ({n}, {m}) raster peak is blended with a stronger raster's harmonic (within {bins:.1} bins): its frequency measures neither"
    )]
    Blended {
        /// Which region was analysed (`ROI I_L`, …).
        region: String,
        /// The peak's harmonic along the lattice cell's X frequency.
        n: i32,
        /// The peak's harmonic along the lattice cell's Y frequency.
        m: i32,
        /// The least separation accepted, in bins of the region (`blend_bins`).
        bins: f64,
    },
    /// A computation produced NaN or infinity (degenerate input or geometry).
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// An optimiser failed or did not converge to an acceptable solution.
    #[error("solver failed in {stage}: {message}")]
    Solver {
        /// Which stage (`multilateration`, `full model`).
        stage: &'static str,
        /// The optimiser's message.
        message: String,
    },
    /// An option value is out of its documented range.
    #[error("invalid option `{option}`: {message}")]
    InvalidOption {
        /// The offending option.
        option: &'static str,
        /// What is wrong with it.
        message: String,
    },
}

/// Which check refused a photo: the stable, snake_case name of an [`EstimateError`] variant,
/// for reports that count refusals (`moire estimate --json`, the bench's refusal table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Check {
    /// [`EstimateError::Decode`].
    Decode,
    /// [`EstimateError::InvalidImage`].
    InvalidImage,
    /// [`EstimateError::ImageTooSmall`].
    ImageTooSmall,
    /// [`EstimateError::InvalidDevice`].
    InvalidDevice,
    /// [`EstimateError::NoMoire`].
    NoMoire,
    /// [`EstimateError::OutOfBand`].
    OutOfBand,
    /// [`EstimateError::NoRaster`].
    NoRaster,
    /// [`EstimateError::OutsideWorkingRange`].
    OutsideWorkingRange,
    /// [`EstimateError::FieldMisfit`].
    FieldMisfit,
    /// [`EstimateError::ScreenContent`].
    ScreenContent,
    /// [`EstimateError::SinglePrimary`].
    SinglePrimary,
    /// [`EstimateError::ColourIdentity`].
    ColourIdentity,
    /// [`EstimateError::ColourSide`].
    ColourSide,
    /// [`EstimateError::Unpinned`].
    Unpinned,
    /// [`EstimateError::PoiPosture`].
    PoiPosture,
    /// [`EstimateError::RivalReadings`].
    RivalReadings,
    /// [`EstimateError::SideUndecided`].
    SideUndecided,
    /// [`EstimateError::Blended`].
    Blended,
    /// [`EstimateError::NonFinite`].
    NonFinite,
    /// [`EstimateError::Solver`].
    Solver,
    /// [`EstimateError::InvalidOption`].
    InvalidOption,
}

impl Check {
    /// The snake_case name (as serialised).
    pub fn name(self) -> &'static str {
        match self {
            Check::Decode => "decode",
            Check::InvalidImage => "invalid_image",
            Check::ImageTooSmall => "image_too_small",
            Check::InvalidDevice => "invalid_device",
            Check::NoMoire => "no_moire",
            Check::OutOfBand => "out_of_band",
            Check::NoRaster => "no_raster",
            Check::OutsideWorkingRange => "outside_working_range",
            Check::FieldMisfit => "field_misfit",
            Check::ScreenContent => "screen_content",
            Check::SinglePrimary => "single_primary",
            Check::ColourIdentity => "colour_identity",
            Check::ColourSide => "colour_side",
            Check::Unpinned => "unpinned",
            Check::PoiPosture => "poi_posture",
            Check::RivalReadings => "rival_readings",
            Check::SideUndecided => "side_undecided",
            Check::Blended => "blended",
            Check::NonFinite => "non_finite",
            Check::Solver => "solver",
            Check::InvalidOption => "invalid_option",
        }
    }
}

impl std::fmt::Display for Check {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl EstimateError {
    /// Which check refused the photo.
    pub fn check(&self) -> Check {
        match self {
            EstimateError::Decode(_) => Check::Decode,
            EstimateError::InvalidImage(_) => Check::InvalidImage,
            EstimateError::ImageTooSmall { .. } => Check::ImageTooSmall,
            EstimateError::InvalidDevice { .. } => Check::InvalidDevice,
            EstimateError::NoMoire { .. } => Check::NoMoire,
            EstimateError::OutOfBand { .. } => Check::OutOfBand,
            EstimateError::NoRaster { .. } => Check::NoRaster,
            EstimateError::OutsideWorkingRange { .. } => Check::OutsideWorkingRange,
            EstimateError::FieldMisfit { .. } => Check::FieldMisfit,
            EstimateError::ScreenContent { .. } => Check::ScreenContent,
            EstimateError::SinglePrimary { .. } => Check::SinglePrimary,
            EstimateError::ColourIdentity { .. } => Check::ColourIdentity,
            EstimateError::ColourSide { .. } => Check::ColourSide,
            EstimateError::Unpinned { .. } => Check::Unpinned,
            EstimateError::PoiPosture { .. } => Check::PoiPosture,
            EstimateError::RivalReadings { .. } => Check::RivalReadings,
            EstimateError::SideUndecided { .. } => Check::SideUndecided,
            EstimateError::Blended { .. } => Check::Blended,
            EstimateError::NonFinite(_) => Check::NonFinite,
            EstimateError::Solver { .. } => Check::Solver,
            EstimateError::InvalidOption { .. } => Check::InvalidOption,
        }
    }
}

/// Returns `Ok(v)` when `v` is finite, else [`EstimateError::NonFinite`] naming `what`.
pub(crate) fn finite(v: f64, what: &'static str) -> Result<f64, EstimateError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(EstimateError::NonFinite(what))
    }
}

/// [`EstimateError::FieldMisfit`]'s message: the residual against its limit, or, where no
/// pose could be fitted (`NaN`), that.
fn field_misfit_message(region: &str, residual_cyc_per_px: f64, limit_cyc_per_px: f64) -> String {
    if residual_cyc_per_px.is_nan() {
        format!(
            "no pose explains the moiré of the {region}: none could be fitted to its features (too few measured), so the reading is unchecked"
        )
    } else {
        format!(
            "no pose explains the moiré of the {region}: fit residual {residual_cyc_per_px:.1e} cycles/px RMS, limit {limit_cyc_per_px:.1e} (a fundamental beyond the resolvable band leaves only harmonics)"
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A refusal with no fitted pose says so, instead of blaming a residual it does not have.
    #[test]
    fn a_field_misfit_without_a_fit_says_none_was_fitted() {
        let none = EstimateError::FieldMisfit {
            region: "centre and POIs",
            residual_cyc_per_px: f64::NAN,
            limit_cyc_per_px: 3e-3,
        }
        .to_string();
        assert!(none.contains("none could be fitted"), "{none}");
        assert!(!none.contains("NaN"), "{none}");
        let misfit = EstimateError::FieldMisfit {
            region: "ROI grid",
            residual_cyc_per_px: 4.3e-3,
            limit_cyc_per_px: 1.2e-3,
        }
        .to_string();
        assert!(misfit.contains("fit residual 4.3e-3"), "{misfit}");
        assert!(misfit.contains("limit 1.2e-3"), "{misfit}");
    }
}
