//! The typed failures of the estimator. Every failure is reported as an [`EstimateError`]; the
//! estimator never panics on bad input and never returns a made-up pose.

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
    /// The device is valid but of a kind the estimator does not model (it refuses rather than
    /// read the photo with the wrong raster).
    #[error("unsupported {device}: field `{field}`: {message}")]
    UnsupportedDevice {
        /// `camera` or `screen`.
        device: &'static str,
        /// The field whose value is not modelled.
        field: &'static str,
        /// What is not modelled, and what is.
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
    /// (too close to the critical distance, or too far from it).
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
    /// harmonics and neighbouring aliases. Move the camera nearer to or farther from the
    /// critical distance.
    #[error(
        "no pose explains the moiré of the {region}: fit residual {residual_cyc_per_px:.1e} cycles/px RMS, limit {limit_cyc_per_px:.0e} (a fundamental beyond the resolvable band leaves only harmonics)"
    )]
    FieldMisfit {
        /// `ROI grid` (full mode) or `centre and POIs` (paper mode).
        region: &'static str,
        /// RMS residual of the best pose, cycles/px.
        residual_cyc_per_px: f64,
        /// The accepted residual (`max_residual_cyc_per_px`), cycles/px.
        limit_cyc_per_px: f64,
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

/// Returns `Ok(v)` when `v` is finite, else [`EstimateError::NonFinite`] naming `what`.
pub(crate) fn finite(v: f64, what: &'static str) -> Result<f64, EstimateError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(EstimateError::NonFinite(what))
    }
}
