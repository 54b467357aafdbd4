//! The estimator's options: the mode, the near/far rule, and every threshold, each with the
//! reason for its default.

use serde::Serialize;

use crate::channel::PairRule;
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
    /// Least separation, in bins of the analysed region, between a feature's alias and a
    /// stronger raster's harmonic for the feature to be measured there
    /// ([`crate::lattice::BlendTest::blends`]): 2, the Hann window's main-lobe half-width.
    pub blend_bins: f64,
    /// How much stronger (power) a raster must be than a feature for its harmonics to blend
    /// the feature's peak ([`crate::lattice::BlendTest::blends`]): 10. The second harmonic of a raster
    /// carries a few per cent of its fundamental's power (RGB stripes: a weak Y fundamental at
    /// 1/70 of the X one was read 145° off in colour phase under it), so rasters of comparable
    /// strength keep both fundamentals.
    pub blend_source_ratio: f64,
    /// Fewest moiré cycles across the centre part (sets the band's low edge).
    pub min_cycles: f64,
    /// Upper band edge for direct measurement, fraction of `f_c` (paper: 0.15 cycles/px for
    /// Bayer = 0.3·f_c).
    pub max_direct_frac: f64,
    /// Upper band edge with the thumbnail method, fraction of `f_c` (must stay below the
    /// colour lattice's Nyquist 0.5·f_c).
    pub max_thumbnail_frac: f64,
    /// Largest power of a bin beyond the band's far edge (`max_thumbnail_frac·f_c`) but
    /// inside the analysis channel's alias cell, as a multiple of the strongest in-band peak's;
    /// a stronger one is [`EstimateError::OutOfBand`]: the moiré lies beyond the band and the
    /// band holds only its harmonics and cross terms, which other rasters explain too. 1: as
    /// strong as the band's strongest peak. On four 28-pair runs (seeds 4545, 9494, 8383,
    /// 5151; the full mode's answers) the 7 wrong poses beyond the band measured 1.5–7·10³
    /// (median 10); of the 714 right answers in band one measured 2.2 (S3 × C2, 282 mm, roll
    /// 24°: its centre moiré at 0.242 cycles/px chirps across the edge), the rest at most 0.87
    /// (median 1.3·10⁻³).
    pub max_beyond_band_power_ratio: f64,
    /// Full mode: ROIs per side of the grid.
    pub full_grid: usize,
    /// Full mode: side of the ROI grid as a fraction of the image's short side.
    pub full_extent_frac: f64,
    /// Largest accepted RMS residual of the paper mode's pose fitted to the moiré of its
    /// centre and POIs, cycles/px. A larger misfit means the peaks are not one raster under one
    /// pose (typically a fundamental beyond the band, leaving only harmonics): an
    /// [`EstimateError::FieldMisfit`] instead of a pose. On four 28-pair runs (seeds 4545,
    /// 9494, 1212, 8383; 644 right answers) the right paper answers' POI residuals had a median
    /// of 4·10⁻⁵, 99 % below 1.0·10⁻³ and all below 2.7·10⁻³. The paper mode also consults its POIs on the
    /// rival readings of the centre where the chosen one fits worse than this.
    pub max_residual_cyc_per_px: f64,
    /// Largest accepted RMS residual of the full mode's field fit over the ROI grid, cycles/px
    /// ([`EstimateError::FieldMisfit`]). With the outlier passes, on four 28-pair runs (seeds
    /// 4545, 9494, 1212, 8383; 707 right answers under a 3·10⁻³ gate) the right fits had a
    /// median of 3·10⁻⁵, 99 % below 2.8·10⁻⁴ and all but one (1.6 % off, 2.4·10⁻³) at most
    /// 1.0·10⁻³, while the wrong poses above 10⁻³ fitted by 1.4–2.3·10⁻³ (exact aliases beyond
    /// the band) and readings of harmonics misfit by 10⁻². Wrong poses below it fit like right
    /// ones (down to 10⁻⁵), which is why the colour and σ checks stand beside this gate.
    pub full_max_residual_cyc_per_px: f64,
    /// Channel selection: the cluster and partner tests of the candidates' pair score.
    pub pair_rule: PairRule,
    /// Lattice search: projected raster frequencies considered, fractions of `f_c` (0.35–1.9:
    /// distances from about 0.5·d_c to 2.9·d_c, wider than any camera's working range). The
    /// lower end is raised to `1 − max_thumbnail_frac` (0.51): a slower raster has no alias in
    /// the band.
    pub raster_frac_range: [f64; 2],
    /// Lattice search: largest roll considered, degrees (a phone held within 40° of upright;
    /// beyond 45° the X and Y rasters trade places).
    pub max_roll_deg: f64,
    /// Lattice search: largest tilt of the centre's projected raster considered, degrees (the
    /// smaller singular value of `M` at least cos 30° of the larger; the paper's range is ±20°).
    pub max_tilt_deg: f64,
    /// Lattice search: distance within which a peak matches a predicted alias, centre-part FFT
    /// bins (3: the grid estimate's half bin plus a tilt's spread of the harmonics).
    pub peak_match_bins: f64,
    /// Lattice search: an absent X fundamental is penalised up to this fraction of the band
    /// searched (0.9: a fundamental at the band's edge may be lost to the window's leakage).
    pub penalty_band_frac: f64,
    /// Most centre peaks handed to the lattice search, strongest first (weaker ones explain
    /// little and are matched by chance).
    pub max_peaks: usize,
    /// Factor by which a rival reading's POI misfit must beat the chosen one's to replace it (so
    /// that noise in the POI residuals does not overturn the colour phase or the branch rule);
    /// in paper mode also the lead by which one side's POI fit decides a side the colour phase
    /// left open (within it, both fitting within `max_residual_cyc_per_px` is
    /// [`crate::EstimateError::SideUndecided`]).
    pub poi_rival_margin: f64,
    /// The POIs overrule the branch's reading only where it misfits them by more than this,
    /// cycles/px (true readings misfit by 1e-5–7e-4 on 46 photos of S1/S3 × C1–C4, tilt to 15°
    /// and roll to 30°; the readings the POIs rightly replaced misfit by 3e-3–2e-2; below this
    /// a rival's better fit is model error, and one such rival 2.4× farther replaced a true
    /// reading that fitted to 1.4e-5).
    pub poi_rival_min_residual_cyc_per_px: f64,
    /// Thumbnail ratios `δ` searched (§6.3), `[min, max]` (0.2–0.95: 1/δ up to 5 recovers
    /// moiré up to the colour lattice's Nyquist; δ → 1 is the photo itself).
    pub thumbnail_delta_range: [f64; 2],
    /// The CFA-only colour phases decide which peak is which raster only when the best reading
    /// fits them within this, degrees (on 28 S1 × C1 renders the true reading fitted within
    /// 0.1–7.8° mostly, but by 24–64° near the colour Nyquist, where a wrong one could fit
    /// better).
    pub identity_trust_deg: f64,
    /// When trusted, readings whose CFA-only phase error exceeds the best one's by more than
    /// this are dropped, degrees (where the best fitted within 10°, swapped readings were 19°
    /// and more worse).
    pub identity_margin_deg: f64,
    /// A reading whose X and Y peaks both measure a blue-vs-red phase within this of 0° is
    /// screen content, not moiré ([`EstimateError::ScreenContent`]), where a moiré alias of the
    /// reading would show a phase more than three times this away from 0°, degrees (content is
    /// the same image in every colour: 1.5–4.5° on the checkerboard photos that were read as
    /// moiré on S1 × C1; the true readings of 27 white-screen photos over six pairs measured
    /// 9.5° and more on the X peak, and where their Y peak sat near 0° their X peak was 73° or
    /// more away from it: 7° lies between).
    pub content_max_phase_deg: f64,
    /// ... and whose X peak's blue-to-red amplitude ratio is within this of 1 (content is the
    /// same image in R and B after white balance: 1.000–1.001 on those checkerboard photos;
    /// a single-primary screen, whose R and B planes both carry the lit primary's moiré
    /// through the colour correction and so also measure ≈ 0°, measured 14 for blue). The
    /// 5 % is assumed: room for a white balance a few per cent off the screen's white.
    pub content_max_ratio_dev: f64,
    /// Largest mean blue-to-red ratio of the centre part (linear), and the inverse the
    /// smallest, for the colour phase to be read ([`EstimateError::SinglePrimary`] beyond):
    /// on a red or blue screen one plane is the other's copy, and the readings it let through
    /// were 35–2458 mm off on the seed-2028 factor sweeps. White screens measured 0.85–1.00
    /// (the 28 pairs of the quick plan, the S1 × C1 and S4 × C7 factor photos), green 1.02,
    /// red 0.014–0.034, blue 19–46: 4 lies between with a margin of 3.4× or more each way.
    pub single_primary_max_ratio: f64,
    /// Largest CFA-only colour-phase error ([`EstimateError::ColourIdentity`]) of the final
    /// reading, degrees (90°: the mean error of a phase that fits by chance; true readings
    /// fitted within 0–39° on 27 photos over six pairs and 24–64° near the colour Nyquist on
    /// S1 × C1, the wrong readings of peaks beyond the band or of a −45° roll 95–144°, one of
    /// them decided by the colour phase at 132°).
    pub max_identity_error_deg: f64,
    /// Largest lead of the mirror side ([`EstimateError::ColourSide`]): where the final
    /// reading's side-telling features fit the mirror side's expected phases (within
    /// `side_phase_max_error_deg`), they may fit them better than the reading's own by at most
    /// this, degrees (5°: on 85 true readings of the 28-pair range run, most near the colour
    /// Nyquist, the mirror never led by more than 0.4°, where the phases sit near 0° or 180°
    /// and tell neither side, and 5.4° under JPEG 4:2:0 at quality 75 (S4 × C7, refused); wrong
    /// poses had it fitting by 33–56° and leading by 8–54°).
    pub side_mirror_margin_deg: f64,
    /// Full mode: largest distance σ of the field fit, as a fraction of the distance
    /// ([`EstimateError::Unpinned`]; 10⁻³ of the fit's least-squares σ, before
    /// [`Self::full_sigma_scale`]: the mode answers to 1 %, and a σ above 0.1 % leaves that
    /// 1 % under 7 calibrated σ; over the 28-pair
    /// range run all 2940 accurate full-mode answers had σ ≤ 0.088 % of their distance, 99 %
    /// ≤ 0.047 %, while 12 of its 41 wrong poses were above 0.1 %).
    pub full_max_sigma_frac: f64,
    /// Full mode: the factor from the field fit's least-squares distance σ to the reported
    /// [`crate::PoseEstimate::sigma_distance_mm`] (1.5). The least-squares σ treats every ROI
    /// feature as an independent measurement, but what the fit leaves is mostly model misfit
    /// that varies smoothly across the ROI grid, so its errors are correlated and the σ is too
    /// small: the median of |distance error| / σ was 1.07 over the 2 900 accurate in-band
    /// answers of the 28-pair range run and 1.00 over 167 of a fresh 28-pair bench run
    /// (seed 6161), where an honest σ of a normal error gives 0.67. ×1.5 brings both to
    /// 0.67–0.71 and every screen of the bench run into 0.56–0.72; on a seed it was not chosen
    /// on (7272, 151 answers) the scaled σ gives 0.61, every screen 0.58–0.65.
    /// [`Self::full_max_sigma_frac`] applies to the unscaled σ.
    pub full_sigma_scale: f64,
    /// Paper mode: largest mean angle between the camera axes of the centre pose and of the
    /// pose fitted to the centre part's and the four POIs' moiré ([`EstimateError::PoiPosture`]),
    /// degrees (2°: where a posture error becomes a wrong pose. On the range-run photos whose
    /// centre pose was off by more than 3° with the distance right, the difference matched
    /// that posture error to 0.3° on 15 of 16 (1.5° on the 16th), so it measures the error.
    /// A posture error tilts the camera's position about the origin as well: the paper mode's
    /// answers with a difference above 1° were off in position by 2.2–2.6 % of the distance
    /// per degree (25 answers over a 28-pair bench run, seed 8383, and the S1 × C1 and
    /// S4 × C7 factor sweeps), so the wrong-pose bound of 5 % falls at 1.9–2.3°, before the
    /// 3° posture bound. Above 2° on those runs and two more fresh 28-pair runs: one right
    /// answer (2.13°, 4.7 % off) and six wrong poses (2.09–2.72°, 5.2–7.0 %)).
    pub max_poi_posture_deg: f64,
    /// Side by the colour phase: a feature's expected blue-vs-red phase tells the side only
    /// where its `|sin|` is above this (0.3: ≥ 17° from 0° and 180°; the side flips the
    /// phase's sign, and a phase near 0° or 180° reads the same on both sides).
    pub side_phase_min_sin: f64,
    /// Side by the colour phase: the best reading's mean phase error must be below this,
    /// degrees (60°: two thirds of the 90° a phase fits by chance on average).
    pub side_phase_max_error_deg: f64,
    /// Side by the colour phase: ... and every other reading's must be worse by more than
    /// this, degrees (35°, set on S1 × C1 photos).
    pub side_phase_margin_deg: f64,
    /// Side by the colour phase, where the best reading does not fit (above
    /// `side_phase_max_error_deg`) but fits better than chance (below 90°): it still decides
    /// when every other reading is worse by more than this, degrees (40°). Near the colour
    /// Nyquist at rolls of 20–30° the true reading's phases fit by 60–90°; the near-side
    /// assumption that otherwise decides took a reading that fitted by 133° against the true
    /// one's 76° (S3 × C3, 366 mm, roll −26°: 104 mm off). On 448 photos (a 28-pair bench
    /// run, seed 8383, and the S1 × C1 and S4 × C7 factor sweeps, seed 2028) 17 best readings
    /// fitted by 60–90°: 16 were the true one (leading the next by 2–108°), the wrong one led
    /// by 9°; 40° keeps 4× that and decides 7 of the 16. The same lead bounds the paper
    /// mode's POI check: a reading the colour phase chose is traded only for a rival whose side
    /// phases fit within this of its own (S2 × C5, 155 mm: 25° against the POIs' rival's 85°,
    /// 231 mm off).
    pub side_phase_wide_margin_deg: f64,
    /// The same margin among the readings of the paper's model only (each fundamental
    /// against its own lattice point, `g_X` and `g_Y`), degrees (15°, set on S1 × C1 photos:
    /// that pool holds only the side and the raster identity, not the lattice shifts across
    /// the alias cell, so a smaller gap decides).
    pub paper_model_phase_margin_deg: f64,
    /// A reading whose fundamental lies outside its alias cell by less than this fraction
    /// of `f_c` stays in the branch rule's pool (0.06: a roll of ≈ ±25° near `d_c` carries
    /// the true X fundamental just across the cell's edge).
    pub alias_cell_excess_frac: f64,
    /// Full mode: most alternative explanations of the centre's peaks screened.
    pub full_alternatives: usize,
    /// Full mode: an alternative is screened when its lattice-search score is at least this
    /// fraction of the best one's (a pair of second harmonics scores half of the same peaks
    /// read as fundamentals).
    pub full_alternative_score_frac: f64,
    /// Full mode: factor by which a rival explanation's coarse residual must beat the centre's
    /// own (and the window of finalists around the leader's).
    pub full_rival_margin: f64,
    /// Full mode: largest relative distance change by which the field fit's rival explanation
    /// may move a reading the colour phase confirmed ([`EstimateError::RivalReadings`]; rivals
    /// that relabelled such readings moved them by ≤ 0.4 % on S1 × C1 and S3 × C6, the one that
    /// misread horizontal-stripe content by 8 %).
    pub full_rival_max_shift_frac: f64,
    /// Full mode: largest residual on the full grid, cycles/px RMS (7·10⁻⁴), at which the field
    /// fit's rival may still move a colour-confirmed reading, where that reading's own
    /// explanation misfits the field beyond `full_max_residual_cyc_per_px`. On three fresh 28-pair
    /// runs (seeds 8383, 9494, 1212) 14 photos were refused by `rival_readings`: in 7 the
    /// rival was right and fitted by 2.8·10⁻⁶–4.5·10⁻⁴ while the confirmed reading's
    /// explanation misfitted by 1.4·10⁻²–2.6·10⁻²; the wrong rivals that fitted within the
    /// gate did so by 1.2·10⁻³–2.0·10⁻³.
    pub full_rival_fit_cyc_per_px: f64,
    /// Full mode: most screened poses fitted on the full grid with sub-bin peaks, besides the
    /// centre's own explanation's best start, which is always fitted there when a rival leads
    /// the screening.
    pub full_finalists: usize,
    /// Full mode: starts on a ring of tilt axes where only one raster is seen.
    pub full_ring_starts: usize,
    /// Full mode: least tilt of the ring starts, degrees (a start at zero tilt has no axis to
    /// move along).
    pub full_ring_min_tilt_deg: f64,
    /// Full mode: side of the coarse ROI grid explanations are screened on.
    pub full_screen_grid: usize,
    /// Full mode: most passes of outlier rejection after the field fit, each followed by a
    /// refit; the passes stop early when one drops nothing (0: no rejection). ROIs straddling
    /// the screen's edge misread their peaks by 1–6·10⁻² cycles/px and bias the first fit so
    /// that a single pass keeps the milder of them.
    pub full_outlier_passes: usize,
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
            blend_bins: 2.0,
            blend_source_ratio: 10.0,
            min_cycles: 6.0,
            max_direct_frac: 0.3,
            max_thumbnail_frac: 0.49,
            max_beyond_band_power_ratio: 1.0,
            full_grid: 5,
            full_extent_frac: 0.6,
            max_residual_cyc_per_px: 3e-3,
            full_max_residual_cyc_per_px: 1.2e-3,
            pair_rule: PairRule::default(),
            raster_frac_range: [0.35, 1.9],
            max_roll_deg: 40.0,
            max_tilt_deg: 30.0,
            peak_match_bins: 3.0,
            penalty_band_frac: 0.9,
            max_peaks: 12,
            poi_rival_margin: 2.0,
            poi_rival_min_residual_cyc_per_px: 1e-3,
            thumbnail_delta_range: [0.2, 0.95],
            identity_trust_deg: 10.0,
            identity_margin_deg: 15.0,
            content_max_phase_deg: 7.0,
            content_max_ratio_dev: 0.05,
            single_primary_max_ratio: 4.0,
            max_identity_error_deg: 90.0,
            side_mirror_margin_deg: 5.0,
            max_poi_posture_deg: 2.0,
            full_max_sigma_frac: 1e-3,
            full_sigma_scale: 1.5,
            side_phase_min_sin: 0.3,
            side_phase_max_error_deg: 60.0,
            side_phase_margin_deg: 35.0,
            side_phase_wide_margin_deg: 40.0,
            paper_model_phase_margin_deg: 15.0,
            alias_cell_excess_frac: 0.06,
            full_alternatives: 3,
            full_alternative_score_frac: 0.35,
            full_rival_margin: 2.0,
            full_rival_max_shift_frac: 0.02,
            full_rival_fit_cyc_per_px: 7e-4,
            full_finalists: 2,
            full_ring_starts: 8,
            full_ring_min_tilt_deg: 8.0,
            full_screen_grid: 3,
            full_outlier_passes: 4,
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
        if !(self.blend_bins.is_finite() && self.blend_bins >= 0.0) {
            return bad("blend_bins", "must be a finite number of bins ≥ 0");
        }
        if !(self.blend_source_ratio.is_finite() && self.blend_source_ratio > 0.0) {
            return bad("blend_source_ratio", "must be a finite ratio > 0");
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
        if self.max_beyond_band_power_ratio.is_nan() || self.max_beyond_band_power_ratio <= 0.0 {
            return bad("max_beyond_band_power_ratio", "must be > 0 (infinity: off)");
        }
        if self.full_grid < 2 {
            return bad("full_grid", "must be ≥ 2");
        }
        if !(self.full_extent_frac > 0.0 && self.full_extent_frac <= 1.0) {
            return bad("full_extent_frac", "need 0 < full_extent_frac ≤ 1");
        }
        if self.max_residual_cyc_per_px.is_nan() || self.max_residual_cyc_per_px <= 0.0 {
            return bad("max_residual_cyc_per_px", "must be > 0");
        }
        if self.full_max_residual_cyc_per_px.is_nan() || self.full_max_residual_cyc_per_px <= 0.0 {
            return bad("full_max_residual_cyc_per_px", "must be > 0");
        }
        let [f0, f1] = self.raster_frac_range;
        if !(f0 > 0.0 && f0 < f1 && f1.is_finite()) {
            return bad("raster_frac_range", "need 0 < min < max, finite");
        }
        if !(self.max_roll_deg > 0.0 && self.max_roll_deg < 90.0) {
            return bad("max_roll_deg", "must be in (0, 90)");
        }
        if !(self.max_tilt_deg > 0.0 && self.max_tilt_deg < 90.0) {
            return bad("max_tilt_deg", "must be in (0, 90)");
        }
        if !(self.peak_match_bins.is_finite() && self.peak_match_bins > 0.0) {
            return bad("peak_match_bins", "must be a finite number of bins > 0");
        }
        if !(self.penalty_band_frac > 0.0 && self.penalty_band_frac <= 1.0) {
            return bad("penalty_band_frac", "must be in (0, 1]");
        }
        if self.max_peaks == 0 {
            return bad("max_peaks", "must be ≥ 1");
        }
        if !(self.poi_rival_margin.is_finite() && self.poi_rival_margin >= 1.0) {
            return bad("poi_rival_margin", "must be a finite factor ≥ 1");
        }
        if !(self.poi_rival_min_residual_cyc_per_px.is_finite()
            && self.poi_rival_min_residual_cyc_per_px >= 0.0)
        {
            return bad(
                "poi_rival_min_residual_cyc_per_px",
                "must be finite and ≥ 0",
            );
        }
        let [d0, d1] = self.thumbnail_delta_range;
        if !(d0 > 0.0 && d0 < d1 && d1 <= 1.0) {
            return bad("thumbnail_delta_range", "need 0 < min < max ≤ 1");
        }
        if !(self.identity_trust_deg >= 0.0 && self.identity_margin_deg >= 0.0) {
            return bad("identity_trust_deg", "the identity angles must be ≥ 0");
        }
        if !(self.content_max_phase_deg >= 0.0 && self.content_max_phase_deg < 60.0) {
            return bad("content_max_phase_deg", "must be in [0, 60) degrees");
        }
        if !(self.content_max_ratio_dev >= 0.0 && self.content_max_ratio_dev < 1.0) {
            return bad("content_max_ratio_dev", "must be in [0, 1)");
        }
        if self.single_primary_max_ratio.is_nan() || self.single_primary_max_ratio <= 1.0 {
            return bad(
                "single_primary_max_ratio",
                "must be a ratio > 1 (infinity: off)",
            );
        }
        if self.max_identity_error_deg.is_nan() || self.max_identity_error_deg <= 0.0 {
            return bad("max_identity_error_deg", "must be > 0 degrees (180: off)");
        }
        if self.max_poi_posture_deg.is_nan() || self.max_poi_posture_deg <= 0.0 {
            return bad("max_poi_posture_deg", "must be > 0 degrees (180: off)");
        }
        if self.side_mirror_margin_deg.is_nan() {
            return bad(
                "side_mirror_margin_deg",
                "must be a number of degrees (180: off)",
            );
        }
        if self.full_max_sigma_frac.is_nan() || self.full_max_sigma_frac <= 0.0 {
            return bad("full_max_sigma_frac", "must be > 0 (infinity: off)");
        }
        if !(self.full_sigma_scale.is_finite() && self.full_sigma_scale > 0.0) {
            return bad("full_sigma_scale", "must be a finite number > 0");
        }
        if !(self.side_phase_min_sin >= 0.0 && self.side_phase_min_sin < 1.0) {
            return bad("side_phase_min_sin", "must be in [0, 1)");
        }
        if !(self.side_phase_max_error_deg > 0.0
            && self.side_phase_margin_deg >= 0.0
            && self.paper_model_phase_margin_deg >= 0.0)
        {
            return bad(
                "side_phase_max_error_deg",
                "the side-phase limit must be > 0 and its margins ≥ 0 degrees",
            );
        }
        if self.side_phase_wide_margin_deg.is_nan() || self.side_phase_wide_margin_deg < 0.0 {
            return bad(
                "side_phase_wide_margin_deg",
                "must be ≥ 0 degrees (infinity: off)",
            );
        }
        if !(self.alias_cell_excess_frac >= 0.0 && self.alias_cell_excess_frac < 0.5) {
            return bad("alias_cell_excess_frac", "must be in [0, 0.5)");
        }
        if !(self.full_alternative_score_frac > 0.0 && self.full_alternative_score_frac <= 1.0) {
            return bad("full_alternative_score_frac", "must be in (0, 1]");
        }
        if self.full_rival_fit_cyc_per_px.is_nan() || self.full_rival_fit_cyc_per_px < 0.0 {
            return bad(
                "full_rival_fit_cyc_per_px",
                "must be ≥ 0 cycles/px (0: a confirmed reading is never moved)",
            );
        }
        if self.full_rival_max_shift_frac.is_nan() || self.full_rival_max_shift_frac <= 0.0 {
            return bad("full_rival_max_shift_frac", "must be > 0");
        }
        if !(self.full_rival_margin.is_finite() && self.full_rival_margin >= 1.0) {
            return bad("full_rival_margin", "must be a finite factor ≥ 1");
        }
        if self.full_finalists == 0 || self.full_ring_starts == 0 || self.full_screen_grid < 2 {
            return bad(
                "full_finalists",
                "need full_finalists ≥ 1, full_ring_starts ≥ 1 and full_screen_grid ≥ 2",
            );
        }
        if !(self.full_ring_min_tilt_deg > 0.0 && self.full_ring_min_tilt_deg < 90.0) {
            return bad("full_ring_min_tilt_deg", "must be in (0, 90)");
        }
        let p = self.pair_rule;
        if !(p.min_bin_snr.is_finite() && p.min_bin_snr > 1.0) {
            return bad("pair_rule.min_bin_snr", "must be a finite ratio > 1");
        }
        if !(p.min_angle_deg >= 0.0 && p.min_angle_deg < 90.0) {
            return bad("pair_rule.min_angle_deg", "must be in [0, 90)");
        }
        if !(p.magnitude_ratio > 0.0 && p.magnitude_ratio < 1.0) {
            return bad("pair_rule.magnitude_ratio", "must be in (0, 1)");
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

    #[test]
    fn a_sigma_scale_must_be_a_positive_number() {
        for bad in [0.0, -1.5, f64::NAN, f64::INFINITY] {
            let o = EstimateOptions {
                full_sigma_scale: bad,
                ..Default::default()
            };
            match o.validate() {
                Err(EstimateError::InvalidOption { option, .. }) => {
                    assert_eq!(option, "full_sigma_scale", "{bad}")
                }
                other => panic!("{bad}: {other:?}"),
            }
        }
        assert!(EstimateOptions::default().validate().is_ok());
    }

    #[test]
    fn the_new_colour_and_rival_limits_are_validated_by_name() {
        let named = |o: EstimateOptions| match o.validate() {
            Err(EstimateError::InvalidOption { option, .. }) => option,
            other => panic!("{other:?}"),
        };
        for bad in [-1.0, f64::NAN] {
            let o = EstimateOptions {
                side_phase_wide_margin_deg: bad,
                ..Default::default()
            };
            assert_eq!(named(o), "side_phase_wide_margin_deg", "{bad}");
            let o = EstimateOptions {
                full_rival_fit_cyc_per_px: bad,
                ..Default::default()
            };
            assert_eq!(named(o), "full_rival_fit_cyc_per_px", "{bad}");
        }
        // Infinity turns the wide lead off; 0 never lets a rival move a confirmed reading.
        let off = EstimateOptions {
            side_phase_wide_margin_deg: f64::INFINITY,
            full_rival_fit_cyc_per_px: 0.0,
            ..Default::default()
        };
        assert!(off.validate().is_ok());
    }
}
