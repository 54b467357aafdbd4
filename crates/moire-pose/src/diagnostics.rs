//! What the estimator measured and decided, for reports and debugging (serde `Serialize`).
//!
//! Frequency vectors are `[k_col, k_row]` in cycles/px (row axis down); angles in degrees.

use serde::Serialize;

use crate::geometry::Side;
use crate::image_ops::{Channel, Rect};
use crate::thumbnail::{ThumbnailPeak, ThumbnailRatio};

/// One measured moiré peak.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PeakReport {
    /// Frequency vector, cycles/px, as signed after branch resolution where applicable.
    pub k: [f64; 2],
    /// Magnitude `f` (Eq. 5), cycles/px.
    pub f_cyc_per_px: f64,
    /// Direction `θ = atan2(−k_row, k_col)` (Eq. 5 with the image y axis up), degrees.
    pub theta_deg: f64,
    /// Peak power over the band's median power.
    pub snr: f64,
    /// Cramér–Rao-style standard error of each frequency component, cycles/px.
    pub sigma_f_cyc_per_px: f64,
}

/// The colour-phase measurement (B moiré relative to R moiré) and what it implies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ColourPhaseReport {
    /// Measured phase at the chosen X-raster moiré vector, degrees.
    pub measured_x_deg: f64,
    /// Measured phase at the chosen Y-raster moiré vector, degrees.
    pub measured_y_deg: f64,
    /// `|F_B|/|F_R|` at the X-raster vector.
    pub amplitude_ratio_x: f64,
    /// Expected phase at the chosen X-raster feature under the chosen hypothesis, degrees.
    pub expected_near_x_deg: f64,
    /// Expected Y-raster phase (either side), degrees.
    pub expected_y_deg: f64,
    /// Whether the layout makes the phase informative and the measurement fits a hypothesis.
    pub conclusive: bool,
    /// The side the phase alone indicates (if conclusive).
    pub indicated_side: Option<Side>,
}

/// One hypothesis of the branch resolution (which cluster is the X raster, and its sign).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BranchCandidate {
    /// Signed X-raster moiré vector.
    pub k_x: [f64; 2],
    /// Signed Y-raster moiré vector.
    pub k_y: [f64; 2],
    /// Side of the critical distance implied.
    pub side: Side,
    /// Roll implied, degrees.
    pub roll_deg: f64,
    /// Distance to the virtual origin implied (centre, lens model applied), mm.
    pub distance_mm: f64,
    /// Weighted mean absolute colour-phase error of the features whose expected phase
    /// depends on the subpixel offsets (the near/far evidence), degrees.
    pub phase_error_deg: f64,
    /// Weighted mean absolute colour-phase error of the features whose expected phase is the
    /// CFA term alone (no subpixel offset along their raster, e.g. the Y raster of an RGB
    /// stripe): evidence on which peak is which raster, insensitive to colour crosstalk and
    /// demosaicing, degrees (NaN when there is no such feature).
    pub identity_phase_error_deg: f64,
    /// The same features as `phase_error_deg`, their error against the mirror side's expected
    /// phases (the negated ones), degrees: where the two are alike the colour phase is blind
    /// to the side (measured phases near 0° or 180°), where this one is smaller it points to
    /// the other side (NaN when there is no such feature).
    pub mirror_phase_error_deg: f64,
    /// RMS residual of one pose fitted to the centre and the four POIs under this reading, cycles/px
    /// (`NaN` where it was not evaluated: the POIs are consulted only for the chosen reading,
    /// and for the others where the colour phase did not decide or the chosen one misfits).
    pub poi_residual_cyc_per_px: f64,
    /// Whether the identity test ruled this reading out (another reading fitted the CFA-only
    /// phases within `identity_trust_deg` and this one fitted worse by `identity_margin_deg`):
    /// the branch rules never choose it; only the POIs can, as a rival of a reading that
    /// misfits them.
    pub identity_ruled_out: bool,
}

/// What chose a reading of the centre's peaks among the lattice-equivalent candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    /// The working-range rule alone (one candidate it admits).
    WorkingRange,
    /// [`crate::BranchRule::ColourPhase`] with an inconclusive phase: the near side assumed.
    NearAssumed,
    /// The colour phase, conclusive over all candidates: the reading fits and leads every
    /// other by `side_phase_margin_deg`.
    ColourPhase,
    /// The colour phase by a wide lead only: the reading fits better than chance, not within
    /// `side_phase_max_error_deg`, and leads every other by `side_phase_wide_margin_deg`.
    /// It decides the side, but it does not confirm the reading against the full mode's
    /// rival explanations ([`Decision::confirms_reading`]).
    ColourPhaseWide,
    /// The colour phase among the paper-model variants (fundamental aliased against `g_X`,
    /// `g_Y`), with its smaller margin.
    ColourPhasePaperModel,
    /// The working-range rule, then the colour phase among its paper-model variants.
    WorkingRangeColourPhase,
    /// The working-range rule, then the smallest roll.
    WorkingRangeMinRoll,
}

impl Decision {
    /// Whether the colour phase decided (not a working-range assumption or the least roll).
    pub fn by_colour_phase(self) -> bool {
        self.confirms_reading() || self == Decision::ColourPhaseWide
    }

    /// Whether the colour phase decided with a fit, so that a rival explanation of the same
    /// peaks may relabel the reading but not move it (full mode,
    /// [`crate::EstimateError::RivalReadings`]). A wide lead without a fit does not: it
    /// also arises between two wrong readings mirrored about the critical distance when the
    /// true one is not among the candidates (S1 × C1 at 204 mm, roll 18°: 73.5° against
    /// 163.8° for readings at 511 and 514 mm, where the field's rival was right).
    pub fn confirms_reading(self) -> bool {
        matches!(
            self,
            Decision::ColourPhase | Decision::ColourPhasePaperModel
        )
    }
}

impl std::fmt::Display for Decision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Decision::WorkingRange => "working range",
            Decision::NearAssumed => "working range (colour phase inconclusive, near side assumed)",
            Decision::ColourPhase => "colour phase",
            Decision::ColourPhaseWide => "colour phase (a wide lead, no fit)",
            Decision::ColourPhasePaperModel => "colour phase among the paper-model variants",
            Decision::WorkingRangeColourPhase => {
                "working range + colour phase among the paper-model variants"
            }
            Decision::WorkingRangeMinRoll => "working range + minimum roll",
        })
    }
}

/// The paper mode's POI field check replacing a reading: both readings' RMS misfits of the
/// centre and the four POIs under one pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoiOverride {
    /// Misfit of the reading taken, cycles/px.
    pub chosen_residual_cyc_per_px: f64,
    /// Misfit of the reading it replaced, cycles/px.
    pub replaced_residual_cyc_per_px: f64,
}

/// How the ambiguity of Eq. 14 (and the X/Y identity of the clusters) was resolved.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BranchReport {
    /// The rule in force.
    pub rule: String,
    /// Side chosen.
    pub side: Side,
    /// What decided among the candidates.
    pub decided_by: Decision,
    /// Set where the POI field check replaced the reading `decided_by` chose.
    pub poi_override: Option<PoiOverride>,
    /// Whether the side was assumed: the colour-phase rule was in force but the colour phase
    /// did not decide (`decided_by` is not [`Decision::by_colour_phase`]: the near side
    /// assumed, then the least roll among its readings). The paper mode then checks the other
    /// side's POIs ([`crate::EstimateError::SideUndecided`]), the full mode its field where the
    /// near side had one reading ([`Decision::NearAssumed`]); a forced rule is the caller's
    /// assumption.
    pub side_assumed: bool,
    /// All hypotheses considered.
    pub candidates: Vec<BranchCandidate>,
    /// Index of the chosen one in `candidates`.
    pub chosen: usize,
}

/// One point of interest (§6.2.1).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoiReport {
    /// `I_U`, `I_D`, `I_L`, `I_R`.
    pub name: String,
    /// Pixel position `(col, row)` of the ROI centre actually used.
    pub pixel: [f64; 2],
    /// ROI rectangle.
    pub roi: Rect,
    /// Which cluster gave the distance: `C_h` (Y raster, horizontal splines) or `C_v`.
    pub cluster: String,
    /// Local moiré peak.
    pub peak: PeakReport,
    /// Depth of the screen patch along the optical axis (Eq. 8–9), mm.
    pub depth_mm: f64,
    /// Distance used in the multilateration, mm (depth × ray factor if ray correction is on).
    pub distance_mm: f64,
    /// Standard error of the distance from the frequency error, mm.
    pub sigma_distance_mm: f64,
    /// The POI's assumed screen position `S_i` relative to the virtual origin, mm.
    pub screen_point_mm: [f64; 3],
}

/// One ROI of the full-model fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FullRoiReport {
    /// Pixel of the ROI centre.
    pub pixel: [f64; 2],
    /// Measured X-raster moiré vector.
    pub k_x: [f64; 2],
    /// Measured Y-raster moiré vector.
    pub k_y: [f64; 2],
    /// Model minus measurement after the fit, X raster.
    pub residual_x: [f64; 2],
    /// Model minus measurement after the fit, Y raster.
    pub residual_y: [f64; 2],
    /// Smaller of the two peak SNRs.
    pub snr: f64,
}

/// Result of the full-model fit (distance, two tilts and roll).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FullReport {
    /// ROIs used.
    pub rois: Vec<FullRoiReport>,
    /// RMS of the frequency residuals over all vectors and components, cycles/px.
    pub residual_rms_cyc_per_px: f64,
    /// Fitted distance to the virtual origin, mm.
    pub distance_mm: f64,
    /// Fitted yaw (moire_model::Pose convention), degrees.
    pub yaw_deg: f64,
    /// Fitted pitch, degrees.
    pub pitch_deg: f64,
    /// Fitted roll, degrees.
    pub roll_deg: f64,
    /// Optimiser iterations.
    pub iterations: u64,
    /// Features (vectors) in the final fit, over all ROIs.
    pub features: usize,
    /// Least-squares standard errors of `[distance (mm), yaw, pitch, roll (degrees)]`: the
    /// weighted residual scatter propagated through the fit's Jacobian, `s²·(JᵀWJ)⁻¹`. It
    /// includes model misfit (it grows with the residual), not only measurement noise.
    pub sigma: [f64; 4],
    /// The explanations of the centre's peaks that were screened on a coarse ROI grid before
    /// the final fit (empty when there was only one), in the order tried.
    pub screened: Vec<FullCandidate>,
}

/// One explanation of the centre's peaks screened by the full model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FullCandidate {
    /// Distance of the coarse fit, mm.
    pub distance_mm: f64,
    /// Roll of the coarse fit, degrees.
    pub roll_deg: f64,
    /// Tilt of the optical axis of the coarse fit, degrees.
    pub tilt_deg: f64,
    /// RMS residual of the coarse fit, cycles/px (`NaN` when the fit failed).
    pub residual_rms_cyc_per_px: f64,
    /// Features in the coarse fit.
    pub features: usize,
}

/// Everything the estimator measured and decided.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnostics {
    /// Image size `[width, height]`, px.
    pub image_size_px: [u32; 2],
    /// The centre part (§5.1).
    pub centre_part: Rect,
    /// Channel used.
    pub channel: Channel,
    /// Each candidate channel's score and its bound (when chosen automatically).
    pub channel_scores: Vec<crate::channel::ChannelScore>,
    /// Whether the paper's enhancement chain was applied.
    pub enhanced: bool,
    /// Frequency band searched, cycles/px.
    pub band_cyc_per_px: [f64; 2],
    /// The X-raster moiré at the centre (cluster `C_v`, vertical splines), signed.
    pub centre_x: PeakReport,
    /// The Y-raster moiré at the centre (cluster `C_h`, horizontal splines), signed.
    pub centre_y: PeakReport,
    /// All clusters found in the centre spectrum (canonical half-plane), strongest first.
    pub centre_clusters: Vec<crate::spectrum::Cluster>,
    /// The peaks the lattice search explained (canonical half-plane, strongest first): the
    /// clusters of the direct band and the peaks recovered above it, above the noise floor.
    pub centre_peaks: Vec<crate::lattice::Peak>,
    /// Thumbnail ratio and recovered peaks, when the thumbnail path ran.
    pub thumbnail: Option<(ThumbnailRatio, Vec<ThumbnailPeak>)>,
    /// Colour-phase measurement.
    pub colour_phase: ColourPhaseReport,
    /// Branch resolution.
    pub branch: BranchReport,
    /// The chosen raster hypothesis: projected fundamentals `f_pX`, `f_pY` at the centre and
    /// the labelled peaks (raster harmonics' aliases) it explains ([`crate::lattice`]).
    pub raster: crate::lattice::Hypothesis,
    /// Image distance used for all depth conversions, mm.
    pub image_distance_mm: f64,
    /// Critical distance `d_c` for this camera–screen pair and lens model, mm.
    pub critical_distance_mm: f64,
    /// Distance to the virtual origin from the centre alone (smaller singular value), mm.
    pub centre_distance_mm: f64,
    /// Its standard error from the frequency error, mm.
    pub centre_sigma_distance_mm: f64,
    /// Tilt of the optical axis from the screen normal implied at the centre, degrees.
    pub centre_tilt_deg: f64,
    /// Points of interest.
    pub pois: Vec<PoiReport>,
    /// Mean absolute residual of the multilateration (Eq. 10), mm.
    pub multilateration_residual_mm: f64,
    /// RMS residual of one pose fitted to the moiré at the centre part and the four POIs,
    /// cycles/px (`NaN` where the fit fails): the paper mode's consistency check.
    pub poi_residual_cyc_per_px: f64,
    /// Mean angle between the camera axes of the centre pose and of that pose fitted to the
    /// centre part and the four POIs, degrees (`NaN` where the fit fails): the paper mode's
    /// posture check.
    pub poi_posture_deg: f64,
    /// Distance `|P|` of the multilateration (Eq. 10), mm (the reported distance is the
    /// centre's, refined by the centre pose fit).
    pub multilateration_distance_mm: f64,
    /// Roll by Eq. 12 (closed form, from `θ_m` and the distance), degrees.
    pub roll_eq12_deg: Option<f64>,
    /// Roll from the X- and Y-raster moiré vectors, degrees.
    pub roll_vectors_deg: [f64; 2],
    /// Full-model fit, in [`crate::Mode::Full`].
    pub full: Option<FullReport>,
    /// Heuristic confidence in [0, 1] (see the crate docs).
    pub confidence: f64,
    /// Notes on fallbacks taken.
    pub notes: Vec<String>,
}
