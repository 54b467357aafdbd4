//! One reading of the centre's peaks through the paper's pipeline: centre distance (Eq. 9,
//! vector form), the POIs and their ROIs (§6.2.1), multilateration (Eq. 10), the centre pose
//! (§7: roll and tilt from the centre's projected raster) and the POI field check.

use moire_model::Camera;

use crate::MIN_IMAGE_SIDE_PX;
use crate::branch::{self, Branch};
use crate::diagnostics::{BranchReport, ColourPhaseReport, PoiOverride, PoiReport};
use crate::errors::{EstimateError, finite};
use crate::geometry::{self, Optics};
use crate::image_ops::{Channel, Rect};
use crate::image_view::ImageView;
use crate::options::EstimateOptions;
use crate::roi::{RoiSpectrum, roi_side_px};
use crate::spectrum::{self};
use crate::track::{refine_hypothesis, tracked_features};
use crate::{full, lattice};

/// What the photo gives the paper's pipeline for one reading of the centre's peaks.
pub(crate) struct Ctx<'a> {
    pub(crate) image: ImageView<'a>,
    pub(crate) fft: &'a spectrum::Fft,
    pub(crate) camera: &'a Camera,
    pub(crate) optics: &'a Optics,
    pub(crate) options: &'a EstimateOptions,
    pub(crate) channel: Channel,
    pub(crate) centre: Rect,
    pub(crate) principal: [f64; 2],
    pub(crate) prep: &'a spectrum::Prepared,
    /// POI spectra measured so far: rival readings of the same peaks mostly ask for the same
    /// POI rectangles.
    pub(crate) rois: std::cell::RefCell<Vec<(Rect, std::rc::Rc<RoiSpectrum>)>>,
}

impl Ctx<'_> {
    /// The spectrum of `rect`, measured once.
    pub(crate) fn roi_spectrum(&self, rect: Rect) -> std::rc::Rc<RoiSpectrum> {
        if let Some((_, sp)) = self.rois.borrow().iter().find(|(r, _)| *r == rect) {
            return sp.clone();
        }
        let sp = std::rc::Rc::new(RoiSpectrum::measure(
            self.image,
            self.fft,
            rect,
            self.channel,
            self.options,
        ));
        self.rois.borrow_mut().push((rect, sp.clone()));
        sp
    }
}

/// The paper's pipeline (§6) for one reading `hyp` of the centre's peaks: centre distance and
/// its σ, the POIs and their distances, the multilateration, the centre pose, and the POI
/// field check.
pub(crate) struct CentreReading {
    pub(crate) k_x: [f64; 2],
    pub(crate) k_y: [f64; 2],
    pub(crate) snr_x: f64,
    pub(crate) snr_y: f64,
    pub(crate) sigma_fx: f64,
    pub(crate) sigma_fy: f64,
    pub(crate) d0: f64,
    pub(crate) v: f64,
    pub(crate) centre_sigma: f64,
    pub(crate) centre_tilt_deg: f64,
    pub(crate) roll_x: f64,
    pub(crate) roll_y: f64,
    pub(crate) pois: Vec<PoiReport>,
    pub(crate) ml_residual: f64,
    pub(crate) dist_ml: f64,
    pub(crate) ml_pose: moire_model::Pose,
    pub(crate) centre_pose: moire_model::Pose,
    pub(crate) poi_residual: f64,
    /// Mean angle between the centre pose's camera axes and those of the pose fitted to the
    /// centre and the four POIs, degrees (`NaN` where that fit fails).
    pub(crate) poi_posture_deg: f64,
    pub(crate) roll_eq12: Option<f64>,
    pub(crate) notes: Vec<String>,
    /// A fundamental of the centre part's reading blended there with the other raster's
    /// harmonic ([`EstimateError::Blended`]): the centre's raster, hence the paper mode's
    /// distance and tilt, is off by the mixture. (A POI's blended peak is left out of the POI
    /// fit, [`crate::roi::RoiSpectrum::features`]; the paper mode answers from the centre.)
    pub(crate) blended: Option<EstimateError>,
}

/// Runs [`CentreReading`]'s steps for `hyp`.
///
/// # Errors
/// A POI outside the image, a non-finite intermediate, or a POI without moiré.
pub(crate) fn read_centre(
    ctx: &Ctx<'_>,
    hyp: &lattice::Hypothesis,
) -> Result<CentreReading, EstimateError> {
    let Ctx {
        image,
        camera,
        optics,
        options,
        centre,
        principal,
        prep,
        ..
    } = *ctx;
    let optics = *optics;
    let (w, h) = image.dimensions();
    let fc = optics.cfa_frequency();
    let mut notes = Vec::new();
    let fx = hyp
        .best_pure(true)
        .or_else(|| hyp.features.first().copied())
        .ok_or(EstimateError::NoRaster { peaks: 0 })?;
    let fy = hyp.best_pure(false);
    if hyp.features.len() < 2 && fy.is_none() {
        notes.push("only one raster feature: Y raster assumed a quarter turn of X".into());
    }
    let k_x = fx.k;
    let k_y = fy.map_or_else(
        || {
            let (n, m) = optics.harmonics.fundamentals()[1];
            lattice::alias(hyp.fpx, hyp.fpy, n, m, fc, optics.lattice).1
        },
        |f| f.k,
    );
    let (fpx, fpy) = (hyp.fpx, hyp.fpy);
    let (smin, smax) = geometry::centre_singular_values(fpx, fpy);
    let (d0, v) = optics.focused_distance_mm(smin, options.lens_correction);
    finite(d0, "centre distance")?;
    finite(v, "image distance")?;
    let f_px = optics.focal_px(v);
    let snr_x = fx.snr;
    let snr_y = fy.map_or(snr_x, |f| f.snr);
    let sigma_fx = spectrum::crb_sigma_frequency(prep, snr_x) / fx.order().max(1) as f64;
    let sigma_fy = fy.map_or(sigma_fx, |f| {
        spectrum::crb_sigma_frequency(prep, f.snr) / f.order().max(1) as f64
    });
    let sigma_f0 = sigma_fx.max(sigma_fy);
    let k_to_mm = v * optics.screen_pitch_mm / optics.pixel_pitch_mm;
    let centre_sigma = if options.lens_correction {
        optics.focal_length_mm * optics.screen_pitch_mm / optics.pixel_pitch_mm * sigma_f0
    } else {
        k_to_mm * sigma_f0
    };
    let centre_tilt_deg = (smin / smax).clamp(-1.0, 1.0).acos().to_degrees();

    // Roll from both raster vectors: angle of f_pX, of the quarter-turned f_pY, and the
    // polar rotation of M (refined under tilt below).
    let roll_x = fpx[1].atan2(fpx[0]);
    let roll_y = (-fpy[0]).atan2(-fpy[1]);
    let roll_polar = hyp.polar_roll();
    finite(roll_polar, "roll")?;

    // Step 4: POIs and their distances.
    let side_c = centre.width as f64;
    let rho = side_c / 2.0;
    let pois_px = [
        ("I_U", [principal[0], principal[1] - rho], false),
        ("I_D", [principal[0], principal[1] + rho], false),
        ("I_L", [principal[0] - rho, principal[1]], true),
        ("I_R", [principal[0] + rho, principal[1]], true),
    ];
    let track = tracked_features(hyp);
    let has_y = hyp.features.iter().any(|f| f.m != 0);
    let mut pois = Vec::new();
    let mut poi_features = Vec::new();
    // A fundamental blended in the centre part itself sets the centre's raster, hence its
    // distance and tilt, off by the mixture (S1 × C6 at 198 mm, tilt 7.4°: the tilt read 11.2°).
    let test = lattice::BlendTest {
        fpx,
        fpy,
        fc,
        lattice: optics.lattice,
        side_px: prep.width.min(prep.height) as f64,
        strengths: [snr_x, fy.map_or(0.0, |f| f.snr)],
        blend_bins: options.blend_bins,
        source_ratio: options.blend_source_ratio,
    };
    let blended = [Some(fx), fy].into_iter().flatten().find_map(|f| {
        test.blends(&f).then(|| EstimateError::Blended {
            region: "centre part".into(),
            n: f.n,
            m: f.m,
            bins: options.blend_bins,
        })
    });
    let mut screen_pts = Vec::new();
    let mut dists = Vec::new();
    for (name, px, horizontal) in pois_px {
        // I_L, I_R: the Y raster (unaffected by left/right perspective); I_U, I_D: the X raster.
        let use_y = horizontal && has_y;
        let roi_side = roi_side_px(if use_y { k_y } else { k_x }, options, centre.width);
        let rect = Rect::centred_clipped(px[0], px[1], roi_side, w, h).ok_or(
            EstimateError::ImageTooSmall {
                width_px: w,
                height_px: h,
                min_side_px: MIN_IMAGE_SIDE_PX,
            },
        )?;
        let local = ctx.roi_spectrum(rect).features(
            options,
            &track,
            fpx,
            fpy,
            fc,
            ctx.optics.lattice,
            &format!("ROI {name}"),
        )?;
        let (lx, ly) = lattice::solve_local(&local.features, fpx, fpy, 1e-3)
            .ok_or(EstimateError::NonFinite("local raster"))?;
        let f_p = if use_y {
            ly[0].hypot(ly[1])
        } else {
            lx[0].hypot(lx[1])
        };
        let peak = local.primary(use_y);
        let depth = optics.depth_mm(f_p, v);
        let c = rect.centre();
        poi_features.push((c, local.features.clone()));
        let rho_i = ((c[0] - principal[0]).powi(2) + (c[1] - principal[1]).powi(2)).sqrt();
        let ray = if options.ray_correction {
            (1.0 + (rho_i / f_px).powi(2)).sqrt()
        } else {
            1.0
        };
        let dist = finite(depth * ray, "POI distance")?;
        // S_i: the paper's cross (0, ±a), (±a, 0), a = d0·ρ/f_px, turned by the roll so that it
        // follows the image directions it was sampled along.
        let a = d0 * rho_i / f_px;
        let dir_img = [
            (c[0] - principal[0]) / rho_i.max(1e-9),
            (c[1] - principal[1]) / rho_i.max(1e-9),
        ];
        // Image (col, row) direction → screen (X, Y) for roll θ: col → (cos θ, sin θ), row → (sin θ, −cos θ).
        let (s, co) = roll_polar.sin_cos();
        let sx = dir_img[0] * co + dir_img[1] * s;
        let sy = dir_img[0] * s - dir_img[1] * co;
        let sp = [a * sx, a * sy, 0.0];
        screen_pts.push(sp);
        dists.push(dist);
        pois.push(PoiReport {
            name: name.into(),
            pixel: c,
            roi: rect,
            cluster: if use_y { "C_h" } else { "C_v" }.into(),
            peak,
            depth_mm: depth,
            distance_mm: dist,
            sigma_distance_mm: k_to_mm * peak.sigma_f_cyc_per_px * ray,
            screen_point_mm: sp,
        });
    }
    let (p_ml, ml_residual) = geometry::multilaterate(&screen_pts, &dists, [0.0, 0.0, d0])?;
    let dist_ml = (p_ml[0] * p_ml[0] + p_ml[1] * p_ml[1] + p_ml[2] * p_ml[2]).sqrt();
    finite(dist_ml, "camera distance")?;
    let wv = [p_ml[0] / dist_ml, p_ml[1] / dist_ml, p_ml[2] / dist_ml];

    // Step 5: posture. The centre's M determines distance, |tilt| and roll exactly (up to the
    // sign of the tilt, which the multilateration gives): fit the pinhole model to it.
    let ml_pose = moire_model::Pose {
        target_mm: [0.0, 0.0],
        distance_mm: d0,
        yaw_deg: wv[0].atan2(wv[2]).to_degrees(),
        pitch_deg: wv[1].clamp(-1.0, 1.0).asin().to_degrees(),
        roll_deg: roll_polar.to_degrees(),
    };
    let centre_pose =
        full::fit_centre(camera, &optics, options, principal, fpx, fpy, ml_pose).unwrap_or(ml_pose);
    // The paper's POIs double as a field check: one pose must explain the moiré at the centre
    // and at all four, under every label the reading tracks. (Checking a lone raster's labels
    // only, as the full model fits, let readings built on a wrong cross term pass: 436 mm, tilt
    // 14.6°, +1.8 %; it also returned two photos refused with all labels, S2 × C7 and S3 × C3,
    // right to −0.64 % and −0.12 %. A wrong pose is the worse outcome.) A reading of the centre that is not the photo's raster (a fundamental
    // beyond the band, leaving a harmonic or a neighbouring alias) implies the wrong
    // perspective change between them. (The centre pose's own prediction is not the test: its
    // tilt is only as good as the multilateration, a few degrees, which alone misfits the POIs
    // by up to 3·10⁻³ cycles/px.)
    let poi_fit = full::refit(
        camera,
        &optics,
        options,
        (w, h),
        centre_pose,
        &track,
        &poi_features,
    );
    let poi_residual = poi_fit.map_or(f64::NAN, |f| f.1);
    // How far the POIs' own pose turns the camera from the centre pose: the posture the
    // paper's multilateration gives must agree with the moiré it was measured from.
    let poi_posture_deg =
        poi_fit.map_or(f64::NAN, |f| centre_pose.axes().mean_angle_deg(&f.0.axes()));
    let theta_m = (-k_x[1]).atan2(k_x[0]);
    let roll_eq12 = if fx.n == 1 && fx.m == 0 {
        geometry::roll_from_eq12(theta_m, optics.projected_frequency(d0, v), fc)
            .ok()
            .map(f64::to_degrees)
    } else {
        None
    };

    Ok(CentreReading {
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
        poi_posture_deg,
        roll_eq12,
        notes,
        blended,
    })
}

/// The reading of the centre the pipeline goes on with, and the decision behind it.
pub(crate) struct Reading {
    /// The raster hypothesis read.
    pub(crate) hyp: lattice::Hypothesis,
    /// Its reading through the paper's pipeline.
    pub(crate) reading: CentreReading,
    /// The branch decision, with the POI residuals of the readings tried.
    pub(crate) report: BranchReport,
    /// The colour phases behind the decision.
    pub(crate) colour: ColourPhaseReport,
}

/// Reads the chosen hypothesis of `branch`; where the colour phase did not decide, or the
/// reading misfits the POIs, the POIs decide among the readings the branch rule admits: each
/// predicts the moiré at the four POIs through its own pose, and only the photo's raster
/// predicts the perspective change between them. A rival replaces the chosen reading when the
/// chosen one misfits the POIs by more than `options.poi_rival_min_residual_cyc_per_px` (more
/// than true readings do) and the rival's POI residual is `options.poi_rival_margin` times
/// smaller; where the colour phase chose the reading
/// ([`crate::diagnostics::Decision::by_colour_phase`]), only a rival whose colour phases fit
/// within `options.side_phase_wide_margin_deg` of its own. The rivals include the readings the
/// identity test ruled out ([`crate::diagnostics::BranchCandidate::identity_ruled_out`]) whose
/// CFA-only phases pass the final check (`options.max_identity_error_deg`): a CFA-only phase a few
/// tens of degrees off rules out the true reading, which the POIs then fit far better (S2 × C2
/// at 149 mm: 1.4·10⁻⁵ against the chosen far reading's 1.6·10⁻³); the side check that comes
/// first leaves them out, as the branch did.
///
/// # Errors
/// As [`read_centre`] for the chosen hypothesis.
pub(crate) fn choose_reading(
    ctx: &Ctx<'_>,
    branch: Branch,
    centre_memo: &spectrum::Memo<'_>,
) -> Result<Reading, EstimateError> {
    let Branch {
        mut hyp,
        report: mut branch,
        colour,
        conclusive,
        layout_tells_side,
        variants,
    } = branch;
    let options = ctx.options;
    let mut reading = read_centre(ctx, &hyp)?;
    branch.candidates[branch.chosen].poi_residual_cyc_per_px = reading.poi_residual;
    let misfits =
        reading.poi_residual.is_nan() || reading.poi_residual > options.max_residual_cyc_per_px;
    let fits_as_true_readings = reading.poi_residual <= options.poi_rival_min_residual_cyc_per_px;
    // Each candidate's refined reading, read once for both the open-side check and the POI rivals below.
    let read_variant = |i: usize| {
        let mut alt = variants[i].clone();
        refine_hypothesis(&mut alt, centre_memo, options.subbin);
        read_centre(ctx, &alt).ok().map(|r| (alt, r))
    };
    let mut read: Vec<Option<Option<(lattice::Hypothesis, CentreReading)>>> =
        (0..variants.len()).map(|_| None).collect();
    // Where the side was assumed (`side_assumed`: the colour phase did not decide, the near
    // side taken (§9), then the least roll among its readings): the other side's candidates
    // the branch weighed are read as well (the full mode asks its field instead). On the
    // S4 × C7 factor sweep two photos at 5234 mm (rolls 8° and 19°, nearly fronto-parallel)
    // were returned 16–25 % short; on a fresh seed an S4 × C6 photo at 5069 mm (the least
    // roll among the near side's readings) 46 % short.
    // - The assumed side's best POI fit is weighed against the other side's: where that side
    //   leads by `poi_rival_margin` the reading stands (the POI rivals below may still take a
    //   better one of its side); else, the other side fitting within the gate, the side is
    //   undecided.
    // - Where the assumed side had one reading (`NearAssumed`) and the layout can tell the
    //   side (stripes), the other side leading by the margin takes it. (On six 28-pair seeds
    //   the better fit was the true side on all 12 such photos where it led by 2× or more,
    //   6.4–100×.) Not where the least roll chose among several readings: there exact aliases
    //   on both sides fit the POIs to 10⁻⁶, and a far one (S2 × C2 at 149 mm, roll 21°:
    //   262 mm at 1.6·10⁻⁶) was 35° off. Not on PenTile: beyond the band a far reading that
    //   fitted 23× better than the near one was 26° off in posture (S5, roll 24°).
    if options.mode == crate::Mode::Paper && branch.side_assumed && !misfits {
        let side = branch.candidates[branch.chosen].side;
        let one_reading = branch.decided_by == crate::diagnostics::Decision::NearAssumed;
        // Each side's best POI fit, `(index, residual, distance in mm)`: the assumed side's
        // (the chosen reading's own where it was that side's one reading), and the other
        // side's within the gate.
        let mut same = (
            branch.chosen,
            reading.poi_residual,
            reading.centre_pose.distance_mm,
        );
        let mut other: Option<(usize, f64, f64)> = None;
        for (i, slot) in read.iter_mut().enumerate() {
            let on_side = branch.candidates[i].side == side;
            if i == branch.chosen
                || (on_side && one_reading)
                || !options.branch.allows(&branch.candidates[i])
                || branch.candidates[i].identity_ruled_out
            {
                continue;
            }
            let Some((_, r)) = &*slot.get_or_insert_with(|| read_variant(i)) else {
                continue;
            };
            branch.candidates[i].poi_residual_cyc_per_px = r.poi_residual;
            let fit = (i, r.poi_residual, r.centre_pose.distance_mm);
            if on_side {
                if r.poi_residual < same.1 {
                    same = fit;
                }
            } else if r.poi_residual <= options.max_residual_cyc_per_px
                && other.is_none_or(|(_, best, _)| r.poi_residual < best)
            {
                other = Some(fit);
            }
        }
        if let Some((i, other_residual, other_mm)) = other {
            let margin = options.poi_rival_margin;
            if one_reading && layout_tells_side && other_residual * margin < reading.poi_residual {
                if let Some(Some((alt, r))) = read[i].take() {
                    branch.poi_override = Some(PoiOverride {
                        chosen_residual_cyc_per_px: r.poi_residual,
                        replaced_residual_cyc_per_px: reading.poi_residual,
                    });
                    branch.chosen = i;
                    branch.side = branch.candidates[i].side;
                    return Ok(Reading {
                        hyp: alt,
                        reading: r,
                        report: branch,
                        colour,
                    });
                }
            } else if !layout_tells_side || same.1 * margin >= other_residual {
                let this = (same.2, same.1);
                let that = (other_mm, other_residual);
                let (near, far) = if side == geometry::Side::Near {
                    (this, that)
                } else {
                    (that, this)
                };
                return Err(EstimateError::SideUndecided {
                    near_mm: near.0,
                    near_rms_cyc_per_px: near.1,
                    far_mm: far.0,
                    far_rms_cyc_per_px: far.1,
                    limit_cyc_per_px: options.max_residual_cyc_per_px,
                });
            }
        }
    }
    if (conclusive && !misfits) || fits_as_true_readings {
        return Ok(Reading {
            hyp,
            reading,
            report: branch,
            colour,
        });
    }
    let mut best: Option<(usize, lattice::Hypothesis, CentreReading)> = None;
    // A reading the colour phase chose is not traded for one whose colour phases it rules out
    // by a wide lead on their own: the POIs then misfit for another reason (near the colour
    // Nyquist a POI's moiré may cross it), and the misfit is left to the checks after.
    let colour_bound = branch.decided_by.by_colour_phase().then(|| {
        branch.candidates[branch.chosen].phase_error_deg + options.side_phase_wide_margin_deg
    });
    for (i, slot) in read.iter_mut().enumerate() {
        let c = &branch.candidates[i];
        // A ruled-out reading whose CFA-only phases the final check refuses is no rival: taken,
        // it would turn the chosen reading into a refusal (S5 × C1 at 184 and 195 mm: true
        // readings misfitting the POIs by more than 10⁻³ traded for ones 126° and 180° off).
        let refused_identity = c.identity_ruled_out && branch::identity_check(c, options).is_err();
        if i == branch.chosen || !options.branch.allows(c) || refused_identity {
            continue;
        }
        let phase_deg = c.phase_error_deg;
        if colour_bound.is_some_and(|b| phase_deg > b || phase_deg.is_nan()) {
            continue;
        }
        let Some((alt, r)) = slot.take().unwrap_or_else(|| read_variant(i)) else {
            continue;
        };
        branch.candidates[i].poi_residual_cyc_per_px = r.poi_residual;
        let lead = best
            .as_ref()
            .map_or(reading.poi_residual / options.poi_rival_margin, |b| {
                b.2.poi_residual
            });
        if r.poi_residual < lead || (lead.is_nan() && r.poi_residual.is_finite()) {
            best = Some((i, alt, r));
        }
    }
    if let Some((i, alt, r)) = best {
        branch.chosen = i;
        branch.side = branch.candidates[i].side;
        branch.poi_override = Some(PoiOverride {
            chosen_residual_cyc_per_px: r.poi_residual,
            replaced_residual_cyc_per_px: reading.poi_residual,
        });
        hyp = alt;
        reading = r;
    }
    Ok(Reading {
        hyp,
        reading,
        report: branch,
        colour,
    })
}
