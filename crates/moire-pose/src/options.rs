//! The estimator's options: the mode, the near/far rule, and every threshold, each with the
//! reason for its default.

use serde::Serialize;

use crate::diagnostics::BranchCandidate;
use crate::errors::EstimateError;
use crate::geometry::Side;
use crate::image_ops::Channel;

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
    pub(crate) fn allows(&self, c: &BranchCandidate) -> bool {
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
    /// leaving only harmonics): an [`EstimateError::FieldMisfit`] instead of a pose. Good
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

    /// The options a front end names in words (the CLI's `--mode`, `--branch`, `--literal`;
    /// the Python package's keywords): `mode` is `paper` or `full`; `branch` is `near`, `far`
    /// or `colour` (`color`); `literal` starts from [`EstimateOptions::paper_literal`] instead
    /// of the defaults.
    ///
    /// # Errors
    /// [`EstimateError::InvalidOption`] naming the option and the accepted words.
    pub fn from_names(mode: &str, branch: &str, literal: bool) -> Result<Self, EstimateError> {
        let mut options = if literal {
            EstimateOptions::paper_literal()
        } else {
            EstimateOptions::default()
        };
        options.mode = match mode {
            "paper" => Mode::Paper,
            "full" => Mode::Full,
            m => {
                return Err(EstimateError::InvalidOption {
                    option: "mode",
                    message: format!("`{m}`: expected paper or full"),
                });
            }
        };
        options.branch = match branch {
            "near" => BranchRule::Near,
            "far" => BranchRule::Far,
            "colour" | "color" => BranchRule::ColourPhase,
            b => {
                return Err(EstimateError::InvalidOption {
                    option: "branch",
                    message: format!("`{b}`: expected near, far or colour"),
                });
            }
        };
        Ok(options)
    }

    pub(crate) fn validate(&self) -> Result<(), EstimateError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_from_names() {
        let o = EstimateOptions::from_names("full", "colour", false).expect("full");
        assert_eq!((o.mode, o.branch), (Mode::Full, BranchRule::ColourPhase));
        assert_eq!(o.min_snr, EstimateOptions::default().min_snr);
        let lit = EstimateOptions::from_names("paper", "far", true).expect("literal");
        assert_eq!(lit.branch, BranchRule::Far);
        assert!(!lit.lens_correction && lit.enhance);
        let err = EstimateOptions::from_names("quick", "near", false).expect_err("mode");
        assert_eq!(
            err,
            EstimateError::InvalidOption {
                option: "mode",
                message: "`quick`: expected paper or full".into()
            }
        );
        assert!(EstimateOptions::from_names("paper", "middle", false).is_err());
    }
}
