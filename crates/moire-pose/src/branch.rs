//! The side of the critical distance and the identity of the rasters (Eq. 14 ambiguity):
//! colour phase, paper-model and working-range rules.

use crate::colour_phase;
use crate::diagnostics::{BranchCandidate, BranchReport, ColourPhaseReport, Decision};
use crate::errors::EstimateError;
use crate::geometry::{self, Optics, Side};
use crate::lattice;
use crate::options::{BranchRule, EstimateOptions};
use crate::spectrum::{self};

/// The mean error of a phase that fits by chance (uniform on ±180°), degrees.
const CHANCE_PHASE_ERROR_DEG: f64 = 90.0;

/// Colour-phase errors of hypothesis `h` (weighted by `ln SNR`): over the features whose
/// expected phase tells the side (it differs from its mirror's), against their expected
/// phases and against the mirror side's (the negated ones); and over the features whose
/// expected phase is the CFA term alone ([`colour_phase::cfa_only_phase`]) or that term turned
/// by half a turn ([`colour_phase::antiphase`], PenTile's diagonals), which tell which peak is
/// which raster. A feature blended with a stronger raster's harmonic in the centre part
/// ([`lattice::BlendTest::blends`]) carries a mixture of phases and is left out. `NaN` where no feature of
/// that kind exists.
pub(crate) fn phase_error(
    h: &lattice::Hypothesis,
    phases: &spectrum::Memo<'_>,
    layout: &colour_phase::PhaseLayout,
    optics: &Optics,
    options: &EstimateOptions,
) -> PhaseErrors {
    let (mut se, mut me, mut sw, mut ie, mut iw) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let err = |meas: f64, exp: f64| {
        geometry::wrap_pi((meas - exp).to_radians())
            .to_degrees()
            .abs()
    };
    let test = lattice::BlendTest {
        fpx: h.fpx,
        fpy: h.fpy,
        fc: optics.cfa_frequency(),
        lattice: optics.lattice,
        side_px: phases.prep.width.min(phases.prep.height) as f64,
        strengths: [true, false].map(|x| h.best_pure(x).map_or(0.0, |f| f.snr)),
        blend_bins: options.blend_bins,
        source_ratio: options.blend_source_ratio,
    };
    for f in h.features.iter().filter(|f| !test.blends(f)) {
        let exp = colour_phase::expected_phase_deg(layout, f.n, f.m, f.g);
        let (meas, _) = phases.relative_phase_deg(f.k);
        let w = f.snr.max(1.0).ln();
        if colour_phase::cfa_only_phase(layout, f.n, f.m)
            || colour_phase::antiphase(layout, f.n, f.m)
        {
            ie += w * err(meas, exp);
            iw += w;
        }
        if exp.to_radians().sin().abs() > options.side_phase_min_sin {
            se += w * err(meas, exp);
            me += w * err(meas, -exp);
            sw += w;
        }
    }
    let mean = |s: f64, w: f64| if w > 0.0 { s / w } else { f64::NAN };
    PhaseErrors {
        side_deg: mean(se, sw),
        mirror_deg: mean(me, sw),
        identity_deg: mean(ie, iw),
    }
}

/// A reading's colour-phase errors ([`phase_error`]), degrees.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PhaseErrors {
    /// Over the side-telling features, against the reading's side.
    pub(crate) side_deg: f64,
    /// The same features against the mirror side.
    pub(crate) mirror_deg: f64,
    /// Over the CFA-only (and antiphase) features.
    pub(crate) identity_deg: f64,
}

/// The side of the critical distance of reading `h`: near when its mean projected raster
/// frequency is below the lattice frequency `fc`.
pub(crate) fn side_of(h: &lattice::Hypothesis, fc: f64) -> Side {
    let mean_fp = (h.fpx[0].hypot(h.fpx[1]) + h.fpy[0].hypot(h.fpy[1])) / 2.0;
    if mean_fp < fc { Side::Near } else { Side::Far }
}

/// How far (cycles/px) the paper model's aliases of `h`'s fundamentals
/// ([`lattice::Harmonics::natural_aliases`]) lie outside their alias cell (`|k| ≤ f_c/2` per
/// axis): 0 for a reading of the paper's model.
pub(crate) fn natural_excess(h: &lattice::Hypothesis, optics: &Optics) -> f64 {
    let fc = optics.cfa_frequency();
    let [kx, ky] = optics.harmonics.natural_aliases(h.fpx, h.fpy, fc);
    [kx[0], kx[1], ky[0], ky[1]]
        .iter()
        .map(|v| (v.abs() - fc / 2.0).max(0.0))
        .fold(0.0, f64::max)
}

/// Whether the layout's expected colour phases (`expected`, degrees, X and Y raster) can tell
/// the side of the critical distance: one of them differs from its mirror (its sine is above
/// `side_phase_min_sin`). RGB stripes: the X raster's ±60°; PenTile: never (180° on both).
pub(crate) fn layout_tells_side(expected: (f64, f64), options: &EstimateOptions) -> bool {
    [expected.0, expected.1]
        .iter()
        .any(|e| e.to_radians().sin().abs() > options.side_phase_min_sin)
}

/// The other side's reading of `h` that the branch resolution weighed when the colour phase
/// left the side to be assumed: of the equivalents of `h` on the other side
/// ([`lattice::equivalents`]), the one nearest in roll, then in distance, to the report's
/// other-side candidate of least phase error. `None` when the report has no such candidate or
/// no equivalent lies on that side.
///
/// Why not [`other_side`]: its least-roll rule can pick an equivalent the field misfits while
/// the branch's own candidate is the true reading (S4 × C7 at 5234 mm, roll 8°: the branch's far
/// candidate was the truth, `other_side` gave roll −17° and misfitted by 10⁻²).
pub(crate) fn assumed_side_rival(
    h: &lattice::Hypothesis,
    prior: &lattice::Prior,
    optics: &Optics,
    options: &EstimateOptions,
    report: &BranchReport,
) -> Option<lattice::Hypothesis> {
    let side = side_of(h, optics.cfa_frequency());
    let target = report
        .candidates
        .iter()
        .filter(|c| c.side != side && !c.identity_ruled_out)
        .min_by(|a, b| a.phase_error_deg.total_cmp(&b.phase_error_deg))?;
    let gap = |e: &lattice::Hypothesis| {
        (
            (e.polar_roll().to_degrees() - target.roll_deg).abs(),
            (reading_distance_mm(e, optics, options) - target.distance_mm).abs(),
        )
    };
    other_side_equivalents(h, prior, optics).min_by(|a, b| {
        let (ga, gb) = (gap(a), gap(b));
        ga.0.total_cmp(&gb.0).then(ga.1.total_cmp(&gb.1))
    })
}

/// The reading of the other side of the critical distance that predicts the same peaks as `h`
/// ([`lattice::equivalents`]): of the paper's model if one is (else the least outside its alias
/// cell), the least roll among those. `None` when no such reading is plausible.
pub(crate) fn other_side(
    h: &lattice::Hypothesis,
    prior: &lattice::Prior,
    optics: &Optics,
) -> Option<lattice::Hypothesis> {
    other_side_equivalents(h, prior, optics).min_by(|a, b| {
        natural_excess(a, optics)
            .total_cmp(&natural_excess(b, optics))
            .then(a.polar_roll().abs().total_cmp(&b.polar_roll().abs()))
    })
}

/// The equivalents of `h` ([`lattice::equivalents`]: readings that predict the same peaks)
/// on the other side of the critical distance.
fn other_side_equivalents(
    h: &lattice::Hypothesis,
    prior: &lattice::Prior,
    optics: &Optics,
) -> impl Iterator<Item = lattice::Hypothesis> {
    let fc = optics.cfa_frequency();
    let side = side_of(h, fc);
    lattice::equivalents(h, prior)
        .into_iter()
        .filter(move |e| side_of(e, fc) != side)
}

/// Distance (mm) of reading `h` at the image centre: the smaller singular value of its
/// projected raster through the focused lens.
pub(crate) fn reading_distance_mm(
    h: &lattice::Hypothesis,
    optics: &Optics,
    options: &EstimateOptions,
) -> f64 {
    let (smin, _) = geometry::centre_singular_values(h.fpx, h.fpy);
    optics.focused_distance_mm(smin, options.lens_correction).0
}

/// Reading `h` as a branch candidate: its X and Y peaks, side, roll, distance and colour-phase
/// errors (no POI residual yet).
pub(crate) fn candidate(
    h: &lattice::Hypothesis,
    prior: &lattice::Prior,
    phases: &spectrum::Memo<'_>,
    layout: &colour_phase::PhaseLayout,
    optics: &Optics,
    options: &EstimateOptions,
) -> BranchCandidate {
    let fc = optics.cfa_frequency();
    let errs = phase_error(h, phases, layout, optics, options);
    let fx = h.best_pure(true).or_else(|| h.features.first().copied());
    let fy = h.best_pure(false);
    let (n, m) = prior.harmonics.fundamentals()[1];
    BranchCandidate {
        k_x: fx.map_or([f64::NAN; 2], |f| f.k),
        k_y: fy.map_or(
            lattice::alias(h.fpx, h.fpy, n, m, fc, prior.lattice).1,
            |f| f.k,
        ),
        side: side_of(h, fc),
        roll_deg: h.polar_roll().to_degrees(),
        distance_mm: reading_distance_mm(h, optics, options),
        phase_error_deg: errs.side_deg,
        identity_phase_error_deg: errs.identity_deg,
        mirror_phase_error_deg: errs.mirror_deg,
        poi_residual_cyc_per_px: f64::NAN,
        identity_ruled_out: false,
    }
}

/// Resolves the near/far ambiguity (Eq. 14): the best-scoring raster hypothesis and its mirror
/// explain the same peaks; the working-range rule or the colour phase picks one.
pub(crate) fn resolve_branch(
    hyps: &[lattice::Hypothesis],
    prior: &lattice::Prior,
    phases: &spectrum::Memo<'_>,
    layout: &colour_phase::PhaseLayout,
    expected: (f64, f64),
    optics: &Optics,
    options: &EstimateOptions,
) -> Result<Branch, EstimateError> {
    let fc = optics.cfa_frequency();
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
    let mut cands: Vec<BranchCandidate> = variants
        .iter()
        .map(|h| candidate(h, prior, phases, layout, optics, options))
        .collect();
    // Which peak is which raster: when some hypothesis fits its CFA-only phases closely, those
    // that fit clearly worse are out (at large rolls the two rasters' peaks are otherwise
    // interchangeable). Hypotheses without such a feature are kept.
    let best_id = cands
        .iter()
        .map(|c| c.identity_phase_error_deg)
        .filter(|e| e.is_finite())
        .fold(f64::INFINITY, f64::min);
    // They stay candidates for the POIs' rival check (`poi::choose_reading`): the CFA-only
    // phase of a fundamental can be off by tens of degrees (S2 × C2 at 149 mm, roll 26.6°: the
    // true reading 37.7° off, a far one 8.7°; the POIs fit the true one 100× better).
    for c in &mut cands {
        c.identity_ruled_out = identity_ruled_out(c.identity_phase_error_deg, best_id, options);
    }
    let eligible: Vec<usize> = (0..cands.len())
        .filter(|&i| !cands[i].identity_ruled_out)
        .collect();
    let hyp_of = variants;
    // Colour phase among a pool: conclusive when the best candidate fits
    // (`side_phase_max_error_deg`) and every other one fits clearly worse
    // (`side_phase_margin_deg`), or when it fits better than chance (90°) and every other one
    // fits worse by the wider `side_phase_wide_margin_deg`.
    let layout_tells_side = layout_tells_side(expected, options);
    let errors: Vec<f64> = cands.iter().map(|c| c.phase_error_deg).collect();
    let decide = |pool: &[usize], margin: f64, wide: Option<f64>| {
        let (best, lead) = colour_decision(
            &errors,
            pool,
            options.side_phase_max_error_deg,
            margin,
            wide,
        );
        let lead = if layout_tells_side {
            lead
        } else {
            Lead::Undecided
        };
        (best, lead)
    };
    let (phase_pick, global_lead) = decide(
        &eligible,
        options.side_phase_margin_deg,
        Some(options.side_phase_wide_margin_deg),
    );
    // Within the pool a rule admits, a wide lead counts only where it led every reading: one
    // far ahead of the other near-side readings may trail a far-side one (S1 × C4 at 190 mm:
    // 64° against the near side's 133°, but the far side's 67°; taken, 74 mm off).
    let conclusive = global_lead != Lead::Undecided;
    let pool_wide = conclusive.then_some(options.side_phase_wide_margin_deg);
    let by_phase = |pool: &[usize]| decide(pool, options.side_phase_margin_deg, pool_wide);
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
    let excess = |h: &lattice::Hypothesis| natural_excess(h, optics);
    let mut decided_by = Decision::WorkingRange;
    let rule = match options.branch {
        BranchRule::ColourPhase if conclusive => BranchRule::ColourPhase,
        BranchRule::ColourPhase => {
            decided_by = Decision::NearAssumed;
            BranchRule::Near
        }
        r => r,
    };
    let mut pool: Vec<usize> = eligible
        .iter()
        .copied()
        .filter(|&i| allowed(&cands[i], rule))
        .collect();
    if pool.is_empty() && options.branch == BranchRule::ColourPhase {
        // Nothing on the near side (large roll): any side.
        pool.clone_from(&eligible);
    }
    let near_cell: Vec<usize> = pool
        .iter()
        .copied()
        .filter(|&i| excess(&hyp_of[i]) < options.alias_cell_excess_frac * fc)
        .collect();
    if !near_cell.is_empty() {
        pool = near_cell;
    }
    // Within the paper-model (natural) variants a smaller colour margin decides.
    // ColourPhase: all paper-model variants; a working-range rule: those it allows.
    let natural_pool: Vec<usize> = eligible
        .iter()
        .copied()
        .filter(|&i| excess(&hyp_of[i]) == 0.0)
        .filter(|&i| options.branch == BranchRule::ColourPhase || allowed(&cands[i], rule))
        .collect();
    let natural_pick = match decide(&natural_pool, options.paper_model_phase_margin_deg, None) {
        (Some(a), Lead::Fit) => Some(a),
        _ => None,
    };
    let chosen = match by_phase(&pool) {
        _ if natural_pick.is_some()
            && ((options.branch == BranchRule::ColourPhase && !conclusive)
                || (options.branch != BranchRule::ColourPhase
                    && options.colour_identification)) =>
        {
            decided_by = if options.branch == BranchRule::ColourPhase {
                Decision::ColourPhasePaperModel
            } else {
                Decision::WorkingRangeColourPhase
            };
            natural_pick
        }
        (Some(i), lead)
            if lead != Lead::Undecided
                && (options.colour_identification || options.branch == BranchRule::ColourPhase) =>
        {
            if options.branch == BranchRule::ColourPhase {
                decided_by = if lead == Lead::Wide {
                    Decision::ColourPhaseWide
                } else {
                    Decision::ColourPhase
                };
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
                decided_by = Decision::WorkingRangeMinRoll;
            }
            min_roll(p)
        }
    };
    let Some(chosen) = chosen else {
        return Err(EstimateError::OutsideWorkingRange {
            rule: format!("{:?}", options.branch),
        });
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
            colour_phase::expected_phase_deg(layout, f.n, f.m, f.g)
        }),
        expected_y_deg: fy.map_or(expected.1, |f| {
            colour_phase::expected_phase_deg(layout, f.n, f.m, f.g)
        }),
        conclusive,
        indicated_side,
    };
    let report = BranchReport {
        rule: format!("{:?}", options.branch),
        side: c.side,
        decided_by,
        poi_override: None,
        side_assumed: options.branch == BranchRule::ColourPhase && !decided_by.by_colour_phase(),
        candidates: cands,
        chosen,
    };
    Ok(Branch {
        hyp: h,
        report,
        colour,
        conclusive: decided_by.by_colour_phase(),
        layout_tells_side,
        variants: hyp_of,
    })
}

/// How the colour phase's best reading leads the others ([`colour_decision`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Lead {
    /// It does not decide.
    Undecided,
    /// It fits, and every other reading fits worse by the margin.
    Fit,
    /// It fits better than chance only, and every other reading fits worse by the wide margin.
    Wide,
}

/// The best colour-phase fit among the candidates `pool` (indices into `errors`, their mean
/// side-phase errors in degrees; `NaN` ones are skipped) and how it leads: [`Lead::Fit`] when
/// it fits (below `max_error_deg`) and every other one fits worse by more than `margin_deg`;
/// else, where `wide_margin_deg` is given, [`Lead::Wide`] when it fits better than chance
/// (below 90°) and every other one fits worse by more than that.
fn colour_decision(
    errors: &[f64],
    pool: &[usize],
    max_error_deg: f64,
    margin_deg: f64,
    wide_margin_deg: Option<f64>,
) -> (Option<usize>, Lead) {
    let mut v: Vec<usize> = pool
        .iter()
        .copied()
        .filter(|&i| errors[i].is_finite())
        .collect();
    v.sort_by(|&i, &j| errors[i].total_cmp(&errors[j]));
    let Some(&best) = v.first() else {
        return (None, Lead::Undecided);
    };
    let e0 = errors[best];
    let gap = v.get(1).map_or(f64::INFINITY, |&j| errors[j] - e0);
    let lead = if e0 < max_error_deg && gap > margin_deg {
        Lead::Fit
    } else if wide_margin_deg.is_some_and(|w| e0 < CHANCE_PHASE_ERROR_DEG && gap > w) {
        Lead::Wide
    } else {
        Lead::Undecided
    };
    (Some(best), lead)
}

/// Whether a reading whose CFA-only phases fit by `identity_deg` is ruled out by the identity
/// test, the best reading fitting by `best_deg` (degrees): the best fits within
/// `identity_trust_deg` and this one fits worse by more than `identity_margin_deg`. A `NaN`
/// (no CFA-only feature) rules nothing out.
pub(crate) fn identity_ruled_out(
    identity_deg: f64,
    best_deg: f64,
    options: &EstimateOptions,
) -> bool {
    best_deg <= options.identity_trust_deg
        && identity_deg.is_finite()
        && identity_deg > best_deg + options.identity_margin_deg
}

/// The outcome of [`resolve_branch`].
pub(crate) struct Branch {
    /// The chosen reading.
    pub(crate) hyp: lattice::Hypothesis,
    /// The decision, for the diagnostics.
    pub(crate) report: BranchReport,
    /// The colour phases behind it.
    pub(crate) colour: ColourPhaseReport,
    /// Whether the colour phase decided (not a working-range assumption or the least roll).
    pub(crate) conclusive: bool,
    /// Whether the layout's colour phase can tell the side at all ([`layout_tells_side`];
    /// never on PenTile).
    pub(crate) layout_tells_side: bool,
    /// Every candidate reading, in the order of `report.candidates`.
    pub(crate) variants: Vec<lattice::Hypothesis>,
}

/// The screen-content check of the chosen reading: its peaks must not be achromatic (both
/// measured blue-vs-red phases at 0° and equal blue and red amplitudes, where a moiré alias
/// would show another phase). The
/// reading's CFA-only phases are checked once the reading is final ([`colour_check`]: the
/// paper mode after its POI check, the full mode on the explanation its field fit chooses).
///
/// # Errors
/// [`EstimateError::ScreenContent`].
pub(crate) fn check_reading(
    branch: &Branch,
    options: &EstimateOptions,
) -> Result<(), EstimateError> {
    let c = &branch.colour;
    let t = options.content_max_phase_deg;
    let near_zero = |deg: f64| geometry::wrap_pi(deg.to_radians()).to_degrees().abs();
    if near_zero(c.measured_x_deg) <= t
        && near_zero(c.measured_y_deg) <= t
        && (c.amplitude_ratio_x - 1.0).abs() <= options.content_max_ratio_dev
        && (near_zero(c.expected_near_x_deg) > 3.0 * t || near_zero(c.expected_y_deg) > 3.0 * t)
    {
        return Err(EstimateError::ScreenContent {
            phase_x_deg: c.measured_x_deg,
            phase_y_deg: c.measured_y_deg,
            amplitude_ratio: c.amplitude_ratio_x,
            expected_x_deg: c.expected_near_x_deg,
            expected_y_deg: c.expected_y_deg,
        });
    }
    Ok(())
}

/// The colour phase needs the R and B planes to carry primaries of their own: on a red or a
/// blue screen (the centre part's mean blue-to-red ratio `blue_red_ratio`, linear, beyond
/// `single_primary_max_ratio` or below its inverse) one plane is the other's copy through
/// crosstalk and the colour matrix, so their phase cannot tell the side or the rasters.
///
/// # Errors
/// [`EstimateError::SinglePrimary`].
pub(crate) fn check_primaries(
    blue_red_ratio: f64,
    options: &EstimateOptions,
) -> Result<(), EstimateError> {
    let max = options.single_primary_max_ratio;
    if blue_red_ratio > max || blue_red_ratio * max < 1.0 {
        return Err(EstimateError::SinglePrimary {
            blue_red_ratio,
            max_ratio: max,
        });
    }
    Ok(())
}

/// [`colour_check`] of the reading a branch report settled on (after the paper mode's POI
/// check, which may replace the branch rule's pick).
///
/// # Errors
/// [`EstimateError::ColourIdentity`], [`EstimateError::ColourSide`].
pub(crate) fn colour_check_report(
    report: &BranchReport,
    options: &EstimateOptions,
) -> Result<(), EstimateError> {
    colour_check(&report.candidates[report.chosen], options)
}

/// The final reading `c` must fit its colour phases, whatever decided its side (the side
/// phases of readings that fitted their CFA-only phases worse than chance had "decided"
/// wrongly too; a working-range fallback or the POIs may pick a reading the phases
/// contradict): its CFA-only phases within `max_identity_error_deg`; and its side-telling
/// features must not fit the mirror side's expected phases — within
/// `side_phase_max_error_deg`, a fit — better than its own by more than
/// `side_mirror_margin_deg`. That side test applies under [`BranchRule::ColourPhase`] only: a
/// forced rule (near, far, a distance range) is the caller's assumption of the side, which the
/// colour phase's indicated side in the diagnostics may contradict. Where neither side fits
/// (a colour phase degraded by chroma subsampling, a green screen's leakage, content that
/// modulates the primaries) it tests nothing, nor where an error is `NaN` (no such feature).
/// The paper mode checks its centre reading, the full mode the explanation its field fit
/// chose.
///
/// # Errors
/// [`EstimateError::ColourIdentity`], [`EstimateError::ColourSide`].
pub(crate) fn colour_check(
    c: &BranchCandidate,
    options: &EstimateOptions,
) -> Result<(), EstimateError> {
    identity_check(c, options)?;
    let side_is_read = options.branch == BranchRule::ColourPhase;
    if side_is_read
        && c.mirror_phase_error_deg < options.side_phase_max_error_deg
        && c.phase_error_deg - c.mirror_phase_error_deg > options.side_mirror_margin_deg
    {
        return Err(EstimateError::ColourSide {
            error_deg: c.phase_error_deg,
            mirror_error_deg: c.mirror_phase_error_deg,
            fit_limit_deg: options.side_phase_max_error_deg,
            margin_deg: options.side_mirror_margin_deg,
        });
    }
    Ok(())
}

/// The CFA-only half of [`colour_check`]: reading `c`'s CFA-only phases within
/// `max_identity_error_deg` (a `NaN` error, no such feature, passes).
///
/// # Errors
/// [`EstimateError::ColourIdentity`].
pub(crate) fn identity_check(
    c: &BranchCandidate,
    options: &EstimateOptions,
) -> Result<(), EstimateError> {
    if c.identity_phase_error_deg > options.max_identity_error_deg {
        return Err(EstimateError::ColourIdentity {
            error_deg: c.identity_phase_error_deg,
            limit_deg: options.max_identity_error_deg,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reading with these measured / expected colour phases and CFA-only phase error (the
    /// numbers are those of bench photos, S1 × C1 RGB stripe: expected +60° for the X reading's
    /// fundamental, 180° for the Y one's).
    fn reading(measured: [f64; 2], identity_deg: f64, decided_by: Decision) -> Branch {
        let hyp = lattice::Hypothesis {
            fpx: [0.5, 0.0],
            fpy: [0.0, -0.5],
            features: Vec::new(),
            cluster: Vec::new(),
            score: 0.0,
        };
        Branch {
            hyp: hyp.clone(),
            report: BranchReport {
                rule: "ColourPhase".into(),
                side: Side::Near,
                decided_by,
                poi_override: None,
                side_assumed: !decided_by.by_colour_phase(),
                candidates: vec![BranchCandidate {
                    k_x: [0.01, 0.0],
                    k_y: [0.0, -0.01],
                    side: Side::Near,
                    roll_deg: 0.0,
                    distance_mm: 317.0,
                    phase_error_deg: 59.0,
                    identity_phase_error_deg: identity_deg,
                    mirror_phase_error_deg: 121.0,
                    poi_residual_cyc_per_px: f64::NAN,
                    identity_ruled_out: false,
                }],
                chosen: 0,
            },
            colour: ColourPhaseReport {
                measured_x_deg: measured[0],
                measured_y_deg: measured[1],
                amplitude_ratio_x: 1.0,
                expected_near_x_deg: 60.0,
                expected_y_deg: 180.0,
                conclusive: decided_by.by_colour_phase(),
                indicated_side: None,
            },
            conclusive: decided_by.by_colour_phase(),
            layout_tells_side: true,
            variants: vec![hyp],
        }
    }

    /// Red and blue screens are single-primary (the centre's mean blue-to-red ratio on the
    /// seed-2028 factor photos: red 0.014–0.034, blue 19–46), white ones are not (0.85–1.00
    /// over the 28 pairs), nor green ones (1.02: both planes are the green's leakage alike).
    #[test]
    fn red_and_blue_screens_are_single_primary() {
        let options = EstimateOptions::default();
        for ratio in [0.014, 0.034, 19.0, 46.0, f64::INFINITY] {
            assert!(
                matches!(
                    check_primaries(ratio, &options),
                    Err(EstimateError::SinglePrimary { .. })
                ),
                "{ratio}"
            );
        }
        for ratio in [0.85, 1.0, 1.024] {
            assert_eq!(check_primaries(ratio, &options), Ok(()), "{ratio}");
        }
    }

    #[test]
    fn achromatic_peaks_are_screen_content() {
        let options = EstimateOptions::default();
        // Checkerboard content read as moiré just off d_c (bench seed 99 job 10, 317 mm for a
        // true 371 mm): blue and red in phase on both readings' peaks.
        let content = reading([-1.52, -1.50], 112.8, Decision::WorkingRangeMinRoll);
        assert!(matches!(
            check_reading(&content, &options),
            Err(EstimateError::ScreenContent { .. })
        ));
        // A true white-screen reading near 0° on the Y peak (expected 0° for it: the X/Y
        // swapped cell at roll ≈ 27°) and far from it on X is moiré.
        let mut swapped = reading([-73.5, 0.3], 0.3, Decision::ColourPhase);
        swapped.colour.expected_near_x_deg = -120.0;
        swapped.colour.expected_y_deg = 0.0;
        assert_eq!(check_reading(&swapped, &options), Ok(()));
        // The closest true reading to content on the sweeps: X 9.5°, Y 179.6°.
        let close = reading([9.5, 179.6], 0.4, Decision::ColourPhasePaperModel);
        assert_eq!(check_reading(&close, &options), Ok(()));
        // A blue screen: R and B both carry the blue primary's moiré through the colour
        // correction (≈ 0° apart), at very different amplitudes: moiré, not content.
        let mut blue = reading([0.1, 0.4], 0.4, Decision::NearAssumed);
        blue.colour.amplitude_ratio_x = 13.96;
        assert_eq!(check_reading(&blue, &options), Ok(()));
        // Where moiré itself would show 0° on both peaks, content cannot be told.
        let mut blind = reading([-1.5, 1.5], 0.0, Decision::ColourPhase);
        blind.colour.expected_near_x_deg = 2.0;
        blind.colour.expected_y_deg = -3.0;
        assert_eq!(check_reading(&blind, &options), Ok(()));
    }

    #[test]
    fn reading_against_its_cfa_phases_is_refused_unless_colour_decided() {
        let paper = EstimateOptions::default();
        // S1 × C1 at 222 mm, roll −27.7°, the fundamental beyond the band: the least-roll
        // reading (312 mm) fitted its CFA-only phases by 143.5° and was returned before.
        let beyond = reading([-48.1, 24.2], 143.5, Decision::WorkingRangeMinRoll);
        assert_eq!(check_reading(&beyond, &paper), Ok(()), "not content");
        assert_eq!(
            colour_check_report(&beyond.report, &paper),
            Err(EstimateError::ColourIdentity {
                error_deg: 143.5,
                limit_deg: 90.0
            })
        );
        // The same where the colour phase "decided" the side (S2 × C6 at 103 mm, roll 25.4°,
        // beyond the Quad Bayer band: 132.5°, 44 mm off).
        let decided = reading([-48.1, 24.2], 132.5, Decision::ColourPhase);
        assert!(colour_check_report(&decided.report, &paper).is_err());
        // Within the chance level: kept (true readings fitted within 39°).
        let fits = reading([46.0, 179.9], 39.4, Decision::WorkingRangeMinRoll);
        assert_eq!(colour_check_report(&fits.report, &paper), Ok(()));
    }

    /// The colour phase's decision among readings, on the candidates of bench photos (mean
    /// side-phase errors, degrees).
    #[test]
    fn the_colour_phase_decides_on_a_fit_or_a_wide_lead() {
        let o = EstimateOptions::default();
        let decide = |errors: &[f64]| {
            let pool: Vec<usize> = (0..errors.len()).collect();
            colour_decision(
                errors,
                &pool,
                o.side_phase_max_error_deg,
                o.side_phase_margin_deg,
                Some(o.side_phase_wide_margin_deg),
            )
        };
        // A fit with the margin: S1 × C1 at 275 mm (27° against 93°).
        assert_eq!(decide(&[93.0, 27.0]), (Some(1), Lead::Fit));
        // A fit without it: undecided.
        assert_eq!(decide(&[50.0, 80.0]), (Some(0), Lead::Undecided));
        // No fit, but better than chance and far ahead: S3 × C3 at 366 mm, roll −26° (the true
        // reading 75.6°, the two others 133.4°; the near side taken instead was 104 mm off).
        assert_eq!(decide(&[75.6, 133.4, 133.4]), (Some(0), Lead::Wide));
        // ... and S1 × C7 at 512 mm, roll −26° (66.2° against 173.8°).
        assert_eq!(decide(&[173.8, 66.2]), (Some(1), Lead::Wide));
        // No fit and a narrow lead: undecided (S1 × C6 at 198 mm, roll 23°: the best, 78.4°,
        // was a wrong reading, 8.7° ahead).
        assert_eq!(decide(&[78.4, 137.6, 87.1, 138.7]).1, Lead::Undecided);
        // Worse than chance: undecided however far ahead.
        assert_eq!(decide(&[95.0, 170.0]).1, Lead::Undecided);
        // Without the wide margin (the paper-model pool, a pool after an undecided side) only
        // a fit decides.
        let pool = [0, 1];
        assert_eq!(
            colour_decision(&[75.6, 133.4], &pool, 60.0, 15.0, None).1,
            Lead::Undecided
        );
        // NaN errors are no candidates; no candidate, no decision.
        assert_eq!(decide(&[f64::NAN, 40.0]), (Some(1), Lead::Fit));
        assert_eq!(decide(&[f64::NAN]), (None, Lead::Undecided));
    }

    /// The side test of [`colour_check`], on the final readings of 28-pair range-run photos
    /// (side error, the same features against the mirror side, degrees).
    #[test]
    fn reading_the_colour_phase_puts_on_the_other_side_is_refused() {
        let colour = EstimateOptions {
            branch: BranchRule::ColourPhase,
            ..Default::default()
        };
        let with = |side: f64, mirror: f64| {
            let mut b = reading([0.0, 0.0], 0.5, Decision::WorkingRangeMinRoll);
            b.report.candidates[0].phase_error_deg = side;
            b.report.candidates[0].mirror_phase_error_deg = mirror;
            b.report
        };
        let side_err = |side: f64, mirror: f64, o: &EstimateOptions| {
            matches!(
                colour_check_report(&with(side, mirror), o),
                Err(EstimateError::ColourSide { .. })
            )
        };
        // Wrong poses: S2 × C3 at 98 mm read at 191 mm (the mirror side fits by 35°, leading
        // by 50°); S1 × C1 at 387 mm read at 250 mm (fits by 53°, leading by 14°).
        for (side, mirror) in [(85.2, 34.8), (66.9, 53.1)] {
            assert!(side_err(side, mirror, &colour), "{side} / {mirror}");
        }
        // True readings: the largest side error (S2 × C7, 76°: its mirror fits worse), and a
        // phase near 0° or 180° that tells neither side (S2 × C7 at 225 mm, 59.8 / 60.2).
        // Where neither side fits, nothing is told: S1 × C1 true readings under JPEG 4:2:0 at
        // quality 75 (104 / 136), on gradient content (151 / 89) and on a green screen
        // (120 / 120).
        for (side, mirror) in [
            (76.2, 87.5),
            (59.8, 60.2),
            (6.9, 96.9),
            (104.0, 136.0),
            (151.0, 89.0),
            (120.0, 120.0),
        ] {
            assert!(!side_err(side, mirror, &colour), "{side} / {mirror}");
        }
        // No side-telling feature: nothing to test.
        assert!(!side_err(f64::NAN, f64::NAN, &colour));
        // A forced side rule is the caller's assumption: not tested against the phase.
        assert!(!side_err(85.2, 34.8, &EstimateOptions::default()));
    }
}
