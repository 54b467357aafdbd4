//! The full model's field fit (beyond the paper): rival explanations of the centre's peaks and
//! both tilt signs screened on a coarse ROI grid, the finalists fitted on the full grid with
//! sub-bin peaks, and the residual gate.

use moire_model::Pose;

use crate::branch::{self, Branch, resolve_branch};
use crate::colour_phase;
use crate::diagnostics::{self, BranchReport, FullReport};
use crate::errors::EstimateError;
use crate::geometry;
use crate::options::EstimateOptions;
use crate::poi::Ctx;
use crate::spectrum;
use crate::track::{full_track, refine_hypothesis};
use crate::{full, lattice};

/// What the field fit starts from: the photo, the devices, the centre's reading and its rivals.
pub(crate) struct Inputs<'a> {
    /// The photo, devices, options, channel and centre part of the run.
    pub(crate) ctx: &'a Ctx<'a>,
    /// The chosen reading of the centre's peaks, refined.
    pub(crate) hyp: &'a lattice::Hypothesis,
    /// Every hypothesis of the lattice search, best first.
    pub(crate) hyps: &'a [lattice::Hypothesis],
    pub(crate) prior: &'a lattice::Prior,
    pub(crate) phases: &'a spectrum::Memo<'a>,
    pub(crate) layout: &'a colour_phase::PhaseLayout,
    pub(crate) expected: (f64, f64),
    pub(crate) centre_memo: &'a spectrum::Memo<'a>,
    /// The chosen reading's branch decision.
    pub(crate) branch: &'a BranchReport,
    /// The paper pipeline's centre pose and multilateration pose of the chosen reading.
    pub(crate) centre_pose: Pose,
    pub(crate) ml_pose: Pose,
}

/// Fits the full model to the field; returns the pose, its report and a note when a rival
/// explanation of the centre's peaks won.
///
/// # Errors
/// [`EstimateError::FieldMisfit`] when the best fit's residual exceeds
/// `full_max_residual_cyc_per_px`; the fits' own errors when every start fails.
pub(crate) fn fit_field(
    inputs: &Inputs<'_>,
) -> Result<(Pose, FullReport, Option<String>), EstimateError> {
    let &Ctx {
        image,
        fft,
        camera,
        optics,
        options,
        channel,
        principal,
        ..
    } = inputs.ctx;
    let Inputs {
        hyp,
        hyps,
        prior,
        phases,
        layout,
        expected,
        centre_memo,
        centre_pose,
        ml_pose,
        ..
    } = *inputs;
    let optics = *optics;
    let mut note = None;
    // Other explanations of the centre's peaks (e.g. harmonics read as fundamentals, or
    // the other raster's peak taken for this one), each with its own branch
    // resolution: the moiré field over the image tells them apart where the centre
    // cannot (a wrong raster implies a wrong tilt, hence a wrong perspective change).
    let mut explanations = vec![hyp.clone()];
    // Two explanations are one where both projected rasters agree within the match tolerance.
    let same_reading = |a: &lattice::Hypothesis, b: &lattice::Hypothesis| {
        geometry::dist2(a.fpx, b.fpx) < prior.tol && geometry::dist2(a.fpy, b.fpy) < prior.tol
    };
    // Each explanation's colour support: its reading's colour-phase errors (the final one
    // must pass [`branch::colour_check`]) and whether the colour phase confirmed its reading
    // (decided it with a fit).
    let support_of = |b: &BranchReport| {
        (
            b.candidates[b.chosen],
            b.decided_by.confirms_reading() && b.poi_override.is_none(),
        )
    };
    let mut support = vec![support_of(inputs.branch)];
    let top = hyps[0].score;
    for alt in hyps
        .iter()
        .filter(|a| a.score >= options.full_alternative_score_frac * top)
    {
        if explanations.len() > options.full_alternatives {
            break;
        }
        let Ok(Branch {
            hyp: mut h,
            report: alt_branch,
            ..
        }) = resolve_branch(
            std::slice::from_ref(alt),
            prior,
            phases,
            layout,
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
        let best_id = id_of(inputs.branch).min(id_of(&alt_branch));
        if branch::identity_ruled_out(id_of(&alt_branch), best_id, options) {
            continue;
        }
        refine_hypothesis(&mut h, centre_memo, options.subbin);
        if !explanations.iter().any(|e| same_reading(e, &h)) {
            explanations.push(h);
            support.push(support_of(&alt_branch));
        }
    }
    // Where the layout's colour phase cannot tell the side (PenTile), the branch only assumed
    // one: the other side's reading of the same peaks is a rival, and only the field's
    // perspective change can rule one side out.
    // Where the colour phase could tell the side but did not here, and the near side's one
    // reading was assumed (`NearAssumed`), the other side's candidate the branch weighed is
    // that rival.
    // Where the least roll chose among the near side's readings (`side_assumed` alone), that
    // rival only checks the side: the chosen pose's side must lead it by the rival margin, and
    // the rival is never taken. Taking it there turned S1 × C3 at 217 mm (whose true reading
    // misfitted the field near the colour Nyquist by 3.5·10⁻³) into 548 mm, a far reading
    // fitted on 9 features by 1.7·10⁻⁴. Refusing catches S4 × C6 at 5069 mm, returned 46 %
    // short before: a far reading (6290 mm) fitted by 2.7·10⁻⁴, the near one by 4.1·10⁻⁴.
    // Without a rival nothing more is fitted: extra finalists only add chances for a wrong
    // reading to fit (S2 × C1 at 113 mm, both candidates far: one fitted within the gate).
    let layout_untold = !branch::layout_tells_side(expected, options);
    let assumed = inputs.branch.decided_by == diagnostics::Decision::NearAssumed;
    let side_untold = layout_untold || assumed;
    let least_roll = !side_untold && inputs.branch.side_assumed;
    let fc = optics.cfa_frequency();
    let rival = if layout_untold {
        branch::other_side(hyp, prior, &optics)
    } else if assumed || least_roll {
        branch::assumed_side_rival(hyp, prior, &optics, options, inputs.branch)
    } else {
        None
    };
    // The rival's index among the explanations.
    let mut rival_index = None;
    if let Some(mut h) = rival {
        refine_hypothesis(&mut h, centre_memo, options.subbin);
        if !explanations.iter().any(|e| same_reading(e, &h)) {
            let c = branch::candidate(&h, prior, phases, layout, &optics, options);
            support.push((c, false));
            rival_index = Some(explanations.len());
            explanations.push(h);
        }
    }
    let side_of_expl: Vec<geometry::Side> = explanations
        .iter()
        .map(|e| branch::side_of(e, fc))
        .collect();
    // The centre fixes |tilt| but not its sign; the multilateration's sign can be wrong
    // when the POI distances are close. Each explanation starts from both signs.
    let mut starts: Vec<(usize, moire_model::Pose)> = Vec::new();
    for (i, h) in explanations.iter().enumerate() {
        let base = if i == 0 {
            centre_pose
        } else {
            let p0 = moire_model::Pose {
                distance_mm: branch::reading_distance_mm(h, &optics, options),
                roll_deg: h.polar_roll().to_degrees(),
                ..ml_pose
            };
            full::fit_centre(camera, &optics, options, principal, h.fpx, h.fpy, p0).unwrap_or(p0)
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
                .max(options.full_ring_min_tilt_deg);
            for k in 0..options.full_ring_starts {
                let phi = std::f64::consts::TAU * k as f64 / options.full_ring_starts as f64;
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
        let alt = full::fit_centre(camera, &optics, options, principal, h.fpx, h.fpy, mirrored)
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
        // The centre's own explanation only.
        branch::colour_check(&support[0].0, options)?;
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
        // One pass of outlier rejection there: the screening only ranks the starts at bin
        // precision, and on its nine ROIs a wrong start could shed the features that misfit
        // it over repeated passes (more passes here are not measured).
        let coarse = EstimateOptions {
            full_grid: options.full_screen_grid.min(options.full_grid),
            subbin: false,
            full_outlier_passes: 1,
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
        let handicap = |i: usize| {
            if i == 0 {
                1.0
            } else {
                options.full_rival_margin
            }
        };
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
        let near_rms = options.full_rival_margin * coarse_best.residual_rms_cyc_per_px;
        let mut finalists: Vec<(usize, moire_model::Pose)> = vec![(i, p)];
        let mut by_rms = coarse_fits.clone();
        by_rms.sort_by(|a, b| a.2.total_cmp(&b.2));
        for (j, q, rms) in by_rms {
            let distinct = finalists.iter().all(|(_, f)| {
                (f.distance_mm - q.distance_mm).abs() > 0.01 * f.distance_mm
                    || geometry::wrap_pi((f.roll_deg - q.roll_deg).to_radians()).abs()
                        > 1f64.to_radians()
            });
            if rms < near_rms && distinct && finalists.len() < options.full_finalists {
                finalists.push((j, q));
            }
        }
        // The centre's own explanation is always among them: a rival can lead it on
        // bin-level peaks and then misfit the sub-bin field (S4 × C2 at 5.1 m: the near-side
        // rival led by 9.0·10⁻⁴ against 2.8·10⁻³ on the coarse grid and misfitted by
        // 8.0·10⁻³ on the full one, where the centre's fitted 3.1·10⁻⁴). Its best start may
        // be a finalist already (within the margin of the leader): one full fit is enough.
        if i != 0 {
            let centre_best = coarse_fits
                .iter()
                .filter(|c| c.0 == 0)
                .min_by(|a, b| a.2.total_cmp(&b.2));
            if let Some(&(j, q, _)) = centre_best
                && !finalists.contains(&(j, q))
            {
                finalists.push((j, q));
            }
        }
        // With the side untold, each side's best start is fitted on the full grid, so that
        // the field can rule the other one out (or leave the photo undecided, below), and so
        // is the other side's rival's best start: on a coarse grid another explanation of
        // that side can lead it on a few features (S4 × C7 at 5234 mm: 3.9·10⁻⁴ on 3 features
        // against the true rival's 1.5·10⁻³ on 12, which fitted the full grid by 1.1·10⁻⁵).
        if side_untold || (least_roll && rival_index.is_some()) {
            let best_of = |keep: &dyn Fn(usize) -> bool| {
                coarse_fits
                    .iter()
                    .filter(|c| keep(c.0))
                    .min_by(|a, b| a.2.total_cmp(&b.2))
                    .map(|&(j, q, _)| (j, q))
            };
            let mut extra = vec![
                best_of(&|j| side_of_expl[j] == geometry::Side::Near),
                best_of(&|j| side_of_expl[j] == geometry::Side::Far),
            ];
            if let Some(r) = rival_index {
                extra.push(best_of(&|j| j == r));
            }
            for f in extra.into_iter().flatten() {
                if !finalists.contains(&f) {
                    finalists.push(f);
                }
            }
        }
        let mut chosen: Option<(usize, full::Fitted)> = None;
        let mut last_err = None;
        // The centre's own explanation's best residual on the full grid.
        let mut centre_rms = f64::INFINITY;
        // Each side's best full fit, `(rms, distance)`: near, far.
        let mut side_best = [(f64::INFINITY, f64::NAN); 2];
        for (j, q) in finalists {
            match fit_from((j, q), options) {
                Ok(f) => {
                    if j == 0 {
                        centre_rms = centre_rms.min(f.1.residual_rms_cyc_per_px);
                    }
                    let s = &mut side_best[usize::from(side_of_expl[j] == geometry::Side::Far)];
                    if f.1.residual_rms_cyc_per_px < s.0 {
                        *s = (f.1.residual_rms_cyc_per_px, f.0.distance_mm);
                    }
                    let checks_only = least_roll && rival_index == Some(j);
                    if !checks_only && chosen.as_ref().is_none_or(|c| beats(j, &f, c)) {
                        chosen = Some((j, f));
                    }
                }
                Err(e) => last_err = Some(e),
            }
        }
        let Some((i, (pose, mut report))) = chosen else {
            return Err(last_err.unwrap_or_else(full::no_start));
        };
        let [(near_rms, near_mm), (far_rms, far_mm)] = side_best;
        let gate = options.full_max_residual_cyc_per_px;
        // Where only this photo's colour phase left the side open, a side whose fit is the
        // rival margin better than the other's decides it (the rival handicap has chosen it
        // already); where the layout never tells the side (PenTile) both fitting within the
        // gate leaves it undecided. (On four S5 × C1 seeds the margin would have answered 6
        // in-band photos right, 2.7–41× apart, and returned one beyond the band, roll 27°,
        // 31° off in posture, whose near reading led by 2.2×.)
        let close = near_rms.max(far_rms) < options.full_rival_margin * near_rms.min(far_rms);
        let untold_unled =
            side_untold && near_rms <= gate && far_rms <= gate && (layout_untold || close);
        // The chosen pose's side must lead the other by the rival margin where the least roll
        // assumed the side (the chosen may be another explanation of the centre's peaks, of
        // either side: beyond the band, S3 × C1 at 343 mm, the true far one fitted by
        // 5.3·10⁻⁵ against the assumed near side's 1.8·10⁻²).
        let own = usize::from(side_of_expl[i] == geometry::Side::Far);
        let (own_rms, other_rms) = (side_best[own].0, side_best[1 - own].0);
        let least_roll_unled = least_roll
            && rival_index.is_some()
            && other_rms <= gate
            && own_rms * options.full_rival_margin > other_rms;
        if untold_unled || least_roll_unled {
            return Err(EstimateError::SideUndecided {
                near_mm,
                near_rms_cyc_per_px: near_rms,
                far_mm,
                far_rms_cyc_per_px: far_rms,
                limit_cyc_per_px: gate,
            });
        }
        let shift = (pose.distance_mm - centre_pose.distance_mm).abs() / centre_pose.distance_mm;
        let relabels = i != 0 && shift <= options.full_rival_max_shift_frac;
        // A rival that relabels the centre's reading (its pose within the shift limit) gives the
        // centre's pose, which the centre reading's colour phases vouch for as well as its own
        // (S2 × C7 at 132 mm, roll 21°: the relabelling fitted the field by 8.7·10⁻⁶ against
        // 3.9·10⁻⁵, its CFA-only phases by 106°, the centre reading's by 10°).
        if !(relabels && branch::colour_check(&support[0].0, options).is_ok()) {
            branch::colour_check(&support[i].0, options)?;
            // A relabelling with no CFA-only feature of its own cannot vouch for which peak is
            // which raster: the centre reading's CFA-only phases judge the pose (S4 × C3 at
            // 2.6 m, roll −25°, beyond the band: the centre's reading misfitted them by 126°,
            // its relabelling had none, and the pose came out 1.2 m off).
            if relabels && support[i].0.identity_phase_error_deg.is_nan() {
                branch::identity_check(&support[0].0, options)?;
            }
        }
        // A rival explanation may relabel the peaks of a reading the colour phase confirmed
        // (the same pose, better fitted), not move it: two explanations of one set of peaks
        // that both fit the field and give different poses leave the photo undecided. Unless
        // the field rules the confirmed reading out (its own explanation misfits beyond the
        // gate, which would refuse it alone) and the rival fits it as true readings do.
        let centre_ruled_out = centre_rms.is_finite()
            && centre_rms > options.full_max_residual_cyc_per_px
            && report.residual_rms_cyc_per_px <= options.full_rival_fit_cyc_per_px;
        if i != 0 && support[0].1 && shift > options.full_rival_max_shift_frac && !centre_ruled_out
        {
            return Err(EstimateError::RivalReadings {
                centre_mm: centre_pose.distance_mm,
                field_mm: pose.distance_mm,
                limit_frac: options.full_rival_max_shift_frac,
            });
        }
        if i != 0 {
            note = Some(format!(
                "full model: the field over the image favours another explanation of the centre's peaks ({:.1} mm, roll {:.2}°) over the centre's ({:.1} mm)",
                pose.distance_mm, pose.roll_deg, centre_pose.distance_mm
            ));
        }
        report.screened = screened;
        (pose, report)
    };
    let rms = report.residual_rms_cyc_per_px;
    if rms.is_nan() || rms > options.full_max_residual_cyc_per_px {
        return Err(EstimateError::FieldMisfit {
            region: "ROI grid",
            residual_cyc_per_px: rms,
            limit_cyc_per_px: options.full_max_residual_cyc_per_px,
        });
    }
    Ok((pose, report, note))
}
